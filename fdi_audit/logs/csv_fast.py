"""Fast path for the common CSV: plain ASCII numbers, one header line or none, no quotes,
comments or ISO times, every row with the header's number of fields. Byte blocks (2 MB: less
memory than larger ones, no slower) of whole rows are parsed by a numba kernel
(``csv_kernels.parse_rows``) that holds no GIL, into the same float64 as Python's ``float``
of each cell (correctly rounded; cells with more than 19 significant digits that their first
19 do not decide are converted by ``float`` itself).

Anything this path cannot vouch for raises ``Unusual``; the caller then reads the file with
the general parser of ``csv_reader``, which gives the same arrays (tested) and the precise
error messages. numba is imported only here, when a CSV is read."""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from fdi_audit.errors import FdiAuditError
from fdi_audit.logs.csv_reader import _delimiter, columns_of

BLOCK_BYTES = 1 << 21
_SLOW_CELLS = 64  #: room for cells Python converts, per block (more: the block is parsed again)
_BOM = b"\xef\xbb\xbf"


class Unusual(Exception):
    """The fast path cannot read this file with the general parser's exact results."""


@dataclass(frozen=True)
class Layout:
    """Where the data rows start (``offset`` bytes), the ``delimiter``, the 0-based
    columns of time (None: not read), input and output, and the number of ``fields`` of the
    first line (every row must have as many)."""

    offset: int
    delimiter: str
    time: int | None
    input: int
    output: int
    fields: int


def sniff(path: Path, time_col: str | None, input_col: str, output_col: str,
          sample_time: float | None) -> Layout:
    """The layout of ``path`` from its first line; raises Unusual for anything else."""
    try:
        with open(path, "rb") as f:
            line = f.readline(1 << 16)
    except OSError:
        raise Unusual from None
    bom = len(_BOM) if line.startswith(_BOM) else 0
    text = line[bom:]
    if not text.endswith(b"\n") or not text.isascii() or b'"' in text or b"#" in text:
        raise Unusual
    first = text.decode("ascii")
    if not first.strip():
        raise Unusual
    delimiter = _delimiter(first, path.suffix.lower())
    cells = [c.strip() for c in first.rstrip("\r\n").split(delimiter)]
    try:
        _, headerless, ti, ui, yi = columns_of(cells, first, path.name, time_col, input_col,
                                               output_col, sample_time)
    except FdiAuditError:
        raise Unusual from None
    return Layout(bom if headerless else len(line), delimiter, ti, ui, yi, len(cells))


def parse(path: Path, time_col: str | None, input_col: str, output_col: str,
          sample_time: float | None):
    """``csv_reader.parse_general``'s tuple for the whole file, without line numbers (the
    general parser re-reads a file whose values turn out wrong); raises Unusual."""
    layout = sniff(path, time_col, input_col, output_col, sample_time)
    parts = list(zip(*blocks(path, layout)))
    raw = None if layout.time is None else np.concatenate(parts[0])
    return raw, np.concatenate(parts[1]), np.concatenate(parts[2]), _NoLines(), time_col, False


class _NoLines:
    def __getitem__(self, i: int) -> int:
        return 0


def blocks(path: Path, layout: Layout, block_bytes: int = BLOCK_BYTES
           ) -> Iterator[tuple[np.ndarray | None, np.ndarray, np.ndarray]]:
    """(time or None, u, y) float64 arrays, shape (m,) each, per block of whole rows, all
    finite; raises Unusual on any row the general parser might read differently."""
    cols = sorted({c for c in (layout.time, layout.input, layout.output) if c is not None})
    want = np.array(cols, dtype=np.int64)
    rows = 0
    with open(path, "rb", buffering=0) as f:  # one read call (one GIL release) per block
        f.seek(layout.offset)
        for chunk in _whole_rows(f, block_bytes):
            _check(chunk)
            if not chunk.endswith(b"\n"):  # the last row
                chunk += b"\n"
            values = _parse(chunk, layout, want)
            arrays = dict(zip(cols, values))
            rows += values.shape[1]
            yield (None if layout.time is None else arrays[layout.time],
                   arrays[layout.input], arrays[layout.output])
    if rows == 0:
        raise Unusual


def _whole_rows(f, block_bytes: int) -> Iterator[bytes]:
    """The bytes of ``f`` from its position in blocks of about ``block_bytes`` that end in
    LF, but for the last one if the file does not."""
    rest = b""
    while True:
        data = f.read(block_bytes)
        chunk = rest + data
        cut = chunk.rfind(b"\n") + 1 if data else len(chunk)
        chunk, rest = chunk[:cut], chunk[cut:]
        if chunk:
            yield chunk
        elif not data:
            return


def _parse(chunk: bytes, layout: Layout, want: np.ndarray) -> np.ndarray:
    """The wanted columns of the rows in ``chunk``, float64 of shape (len(want), rows)."""
    from fdi_audit.logs import csv_kernels as kernels  # numba: only when a CSV is read

    buf = np.frombuffer(chunk, dtype=np.uint8)
    out = np.empty((len(want), chunk.count(b"\n")), dtype=np.float64)
    args = buf, ord(layout.delimiter), layout.fields, want, out.view(np.uint64)
    slow = np.empty((_SLOW_CELLS, 4), dtype=np.int64)
    n = kernels.parse_rows(*args, slow)
    if n > len(slow):
        slow = np.empty((n, 4), dtype=np.int64)
        n = kernels.parse_rows(*args, slow)
    if n == kernels.UNUSUAL:
        raise Unusual
    for c, row, start, stop in slow[:n].tolist():
        value = float(chunk[start:stop])
        if not math.isfinite(value):
            raise Unusual
        out[c, row] = value
    return out


def prefetched(items: Iterator, depth: int = 2) -> Iterator:
    """``items`` made in a background thread, at most ``depth`` ahead: the CSV and MCAP
    kernels release the GIL while they parse, so parsing overlaps the consumer's work.
    Errors re-raise here; closing the iterator stops the thread."""
    q: queue.Queue = queue.Queue(depth)
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.05)
                return True
            except queue.Full:
                pass
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(("item", item)):
                    return
            put(("done", None))
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            put(("error", e))
        finally:
            items.close()

    threading.Thread(target=produce, daemon=True).start()
    try:
        while True:
            kind, item = q.get()
            if kind == "error":
                raise item
            if kind == "done":
                return
            yield item
    finally:
        stop.set()


def _check(chunk: bytes) -> None:
    """Bytes the general parser treats specially: non-ASCII (UTF-8 check), quotes, comments,
    lone carriage returns."""
    if not chunk.isascii() or b'"' in chunk or b"#" in chunk \
            or (b"\r" in chunk and chunk.count(b"\r") != chunk.count(b"\r\n")):
        raise Unusual
