"""Fast path for the common CSV: plain ASCII numbers, one header line or none, no quotes,
comments or ISO times. Byte blocks (2 MB: less memory than larger ones, no slower) are parsed by pandas' C parser (correctly rounded, the
same float64 as Python's ``float``), ~5x faster than ``numpy.loadtxt``.

Anything this path cannot vouch for raises ``Unusual``; the caller then reads the file with
the general parser of ``csv_reader``, which gives the same arrays (tested) and the precise
error messages. pandas is imported only here, when a CSV is read."""

from __future__ import annotations

import io
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from fdi_audit.errors import FdiAuditError
from fdi_audit.logs.csv_reader import _delimiter, columns_of

BLOCK_BYTES = 1 << 21
_BOM = b"\xef\xbb\xbf"


class Unusual(Exception):
    """The fast path cannot read this file with the general parser's exact results."""


@dataclass(frozen=True)
class Layout:
    """Where the data rows start (``offset`` bytes), the ``delimiter`` and the 0-based
    columns of time (None: not read), input and output."""

    offset: int
    delimiter: str
    time: int | None
    input: int
    output: int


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
    return Layout(bom if headerless else len(line), delimiter, ti, ui, yi)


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
    try:
        import pandas as pd
    except ImportError:
        raise Unusual from None

    cols = sorted({c for c in (layout.time, layout.input, layout.output) if c is not None})
    rows = 0
    with open(path, "rb") as f:
        f.seek(layout.offset)
        rest = b""
        while True:
            data = f.read(block_bytes)
            chunk = rest + data
            cut = chunk.rfind(b"\n") + 1 if data else len(chunk)
            chunk, rest = chunk[:cut], chunk[cut:]
            if not chunk:
                break
            _check(chunk)
            try:
                frame = pd.read_csv(io.BytesIO(chunk), sep=layout.delimiter, header=None,
                                    usecols=cols, dtype=np.float64, engine="c")
            except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
                raise Unusual from None
            arrays = {c: frame[c].to_numpy() for c in cols}
            if any(not np.isfinite(a).all() for a in arrays.values()):
                raise Unusual
            rows += len(frame)
            yield (None if layout.time is None else arrays[layout.time],
                   arrays[layout.input], arrays[layout.output])
    if rows == 0:
        raise Unusual


def prefetched(items: Iterator, depth: int = 2) -> Iterator:
    """``items`` made in a background thread, at most ``depth`` ahead: pandas releases the
    GIL while it tokenizes, so parsing overlaps the consumer's work. Errors re-raise here;
    closing the iterator stops the thread."""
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
