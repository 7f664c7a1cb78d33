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
from fdi_audit.hash_ahead import open_regular
from fdi_audit.logs.csv_reader import _delimiter, columns_of

BLOCK_BYTES = 1 << 21
_SLOW_CELLS = 64  #: room for cells Python converts, per block (more: the block is parsed again)
_BOM = b"\xef\xbb\xbf"
_LF, _CR = 10, 13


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
        with open_regular(path) as f:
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
    parse = _BlockParser(layout, np.array(cols, dtype=np.int64))
    rows = 0
    with open_regular(path, "rb", buffering=0) as f:  # one read call (one GIL release) per block
        f.seek(layout.offset)
        for values in _whole_rows(f, block_bytes, parse):
            arrays = dict(zip(cols, values))
            rows += len(values[0])
            yield (None if layout.time is None else arrays[layout.time],
                   arrays[layout.input], arrays[layout.output])
    if rows == 0:
        raise Unusual


class _BlockParser:
    """The kernel's call on a block, with output and scratch arrays reused across blocks."""

    def __init__(self, layout: Layout, want: np.ndarray) -> None:
        from fdi_audit.logs import csv_kernels  # numba: only when a CSV is read

        self.kernels, self.want = csv_kernels, want
        self.delimiter, self.fields = ord(layout.delimiter), layout.fields
        # the fewest bytes of a row: a delimiter or LF per field, a digit per wanted one
        self.min_row = layout.fields + len(want)
        self.out = np.empty((len(want), 0))
        self.slow = np.empty((_SLOW_CELLS, 4), dtype=np.int64)
        self.counts = np.zeros(2, dtype=np.int64)

    def __call__(self, buf: np.ndarray) -> tuple[list[np.ndarray], int]:
        """The wanted columns of the whole rows of ``buf`` (uint8), float64 of shape (rows,)
        each (rows of one array new for this block), and the bytes those rows take (0: ``buf`` has no LF)."""
        rows_max = len(buf) // self.min_row + 1
        if self.out.shape[1] < rows_max:
            self.out = np.empty((len(self.want), rows_max))
        args = buf, self.delimiter, self.fields, self.want, self.out
        n, values = self.kernels.parse_block(*args, self.slow, self.counts)
        if n > len(self.slow):
            self.slow = np.empty((n, 4), dtype=np.int64)
            n, values = self.kernels.parse_block(*args, self.slow, self.counts)
        if n == self.kernels.UNUSUAL:
            raise Unusual
        for c, row, start, stop in self.slow[:n].tolist():
            value = float(buf[start:stop].tobytes())
            if not math.isfinite(value):
                raise Unusual
            values[c, row] = value
        return list(values), int(self.counts[1])


def _whole_rows(f, block_bytes: int, parse: _BlockParser) -> Iterator[list[np.ndarray]]:
    """``parse``'s columns of each block of whole rows read from ``f`` (from its position)
    into one buffer of about ``block_bytes`` (larger if a row needs it). The bytes after a
    block's last LF move to the front for the next read; a last row without LF is given one."""
    buf = np.empty(block_bytes + 1, dtype=np.uint8)  # + 1: room for that LF
    held = 0
    while True:
        if held == len(buf) - 1:  # a row longer than the buffer
            buf = np.concatenate([buf, np.empty(len(buf), dtype=np.uint8)])
        n = f.readinto(memoryview(buf)[held:len(buf) - 1])
        total = held + n
        if n == 0:
            if total == 0:
                return
            if buf[total - 1] == _CR:  # a lone CR, which the general parser reads as LF
                raise Unusual
            buf[total] = _LF
            total += 1
        values, used = parse(buf[:total])
        if used:
            yield values
        held = total - used
        buf[:held] = buf[used:total]  # numpy copies through a temporary where they overlap
        if n == 0:
            return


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
