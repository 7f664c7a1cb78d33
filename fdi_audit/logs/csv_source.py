"""The one CSV source: the dialect sniffed once from the file's head (``sniff``, shared with
``inspect``), then blocks of (t, u, y) float64 parsed by pyarrow's CSV reader (correctly
rounded: bit-equal to Python's ``float`` of each cell), each block checked (finite values,
strictly increasing time) and the file's sha256 taken from the bytes the reader reads.

Dialect: a UTF-8 BOM, CRLF or CR line ends, quoted fields, '#' comment lines and blank lines
before the header, the delimiter the most frequent of , tab ; | in the header line. After it,
pyarrow reads the rows: blank lines, whitespace or comment lines and rows whose selected
cells are all empty are skipped (a cell of blanks is refused as empty); a row with too few
or too many fields is refused (a comment line with exactly a row's number of fields is read
as a row, and refused for its '#' cell). A header of numbers is data (columns selected by
number). Time values are in ``time_unit`` or ISO-8601 datetimes (naive ones are UTC)."""

from __future__ import annotations

import csv
import hashlib
import io
import re
from contextlib import closing
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.compute  # noqa: F401 - pa.compute
import pyarrow.csv as pacsv

from fdi_audit.errors import LogDataError, LogReadError, SelectorError
from fdi_audit.logs.data import check_sample_time, listing, one_line, open_log_file, time_divisor
from fdi_audit.logs.validate import check_finite, check_increasing

BLOCK_BYTES = 1 << 20  #: bytes pyarrow parses per block (1 MB: less memory, no slower)
HEAD_BYTES = 1 << 16   #: bytes read to sniff the dialect (more if the header is longer)
MAX_LINE = 1 << 20     #: the longest header line read
_DELIMITERS = (",", "\t", ";", "|")
_BOM = b"\xef\xbb\xbf"
_CONVERSION = re.compile(r"column #(\d+): Row #(\d+): CSV conversion error to \w+: "
                         r"invalid value '(.*)'\Z", re.S)
csv.field_size_limit(MAX_LINE)


@dataclass(frozen=True)
class Dialect:
    """What the head of a CSV says: the ``delimiter``, the column names (``header``; 1, 2, ...
    when ``headerless``), the first row's text (``first``), the bytes (``offset``) and
    physical lines (``lines``) before the first data row, and that row's cells (``sample``,
    None if the head holds none)."""

    delimiter: str
    header: list[str]
    headerless: bool
    first: str
    offset: int
    lines: int
    sample: list[str] | None


def delimiter_of(line: str, suffix: str) -> str:
    """The most frequent of , tab ; | in ``line`` (tab first for .tsv); ',' if none."""
    if suffix == ".tsv" and "\t" in line:
        return "\t"
    counts = [line.count(d) for d in _DELIMITERS]
    return _DELIMITERS[counts.index(max(counts))] if max(counts) else ","


def is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def iso_seconds(s: str) -> float:
    """ISO-8601 datetime text -> seconds since the Unix epoch (naive = UTC)."""
    d = datetime.fromisoformat(s.strip())
    if d.tzinfo is None:
        d = d.replace(tzinfo=timezone.utc)
    return d.timestamp()


def _looks_iso(s: str) -> bool:
    try:
        iso_seconds(s)
        return True
    except (ValueError, OverflowError):
        return False


def read_head(f) -> tuple[bytes, bool]:
    """(the first bytes of ``f``, whole lines unless the file ends, True if it ended)."""
    head = f.read(HEAD_BYTES)
    ended = len(head) < HEAD_BYTES
    while not ended and len(head) < MAX_LINE and b"\n" not in head and b"\r" not in head:
        more = f.read(HEAD_BYTES)
        ended = len(more) < HEAD_BYTES
        head += more
    return head, ended


def sniff(head: bytes, ended: bool, suffix: str, source: str) -> Dialect:
    """The dialect of a CSV from its ``head`` (``read_head``); raises LogReadError or
    LogDataError for a file that is not a text CSV with a first row."""
    if b"\x00" in head:
        raise LogReadError(f"{source} holds NUL bytes, so it is not a text CSV; pass a CSV "
                           f"log (UTF-8 text, one row per sample) or an MCAP file")
    offset = len(_BOM) if head.startswith(_BOM) else 0
    lines = re.split(rb"(?<=\n)|(?<=\r)(?!\n)", head[offset:])
    if not ended and lines:
        lines.pop()  # perhaps cut short
    try:
        texts = [ln.decode("utf-8") for ln in lines]
    except UnicodeDecodeError:
        raise LogReadError(f"{source} is not UTF-8 text; re-export it as a UTF-8 CSV") from None
    rows: list[tuple[int, int, str]] = []  # (line index, bytes before it, text)
    before = offset
    for i, (raw, text) in enumerate(zip(lines, texts)):
        s = text.strip()
        if s and not s.startswith("#"):
            rows.append((i, before, text))
            if len(rows) == 2:
                break
        before += len(raw)
    if not rows:
        if not ended:
            raise LogReadError(f"{source} has no header or data row in its first "
                               f"{len(head) // 1024} kB; pass a CSV log with one row per line")
        raise LogDataError(f"{source} is empty; a CSV log needs a header row such as 't,u,y' "
                           f"and one row per sample")
    first = rows[0][2]
    delimiter = delimiter_of(first, suffix)
    cells = [[c.strip() for c in split_cells(text, delimiter, source)] for _, _, text in rows]
    headerless = all(is_number(h) for h in cells[0])
    if headerless:
        header = [str(i + 1) for i in range(len(cells[0]))]
        data_at, lines_before, sample = rows[0][1], rows[0][0], cells[0]
    else:
        header = cells[0]
        data_at = rows[0][1] + len(lines[rows[0][0]])
        lines_before = rows[0][0] + 1
        sample = cells[1] if len(cells) > 1 else None
    return Dialect(delimiter, header, headerless, first, data_at, lines_before, sample)


def split_cells(text: str, delimiter: str, source: str) -> list[str]:
    try:
        return next(csv.reader([text.rstrip("\r\n")], delimiter=delimiter), [])
    except csv.Error as e:
        raise LogReadError(f"{source} is not valid CSV ({one_line(e)}); check quoting and "
                           f"delimiters or re-export it") from None


def _column(header: list[str], name: str, flag: str, source: str, fix: str = "") -> int:
    k = header.count(name)
    if k == 0:
        raise SelectorError(f"column {name!r} not found in {source}; available columns: "
                            f"{listing(header)}; pass {flag} COL{fix}")
    if k > 1:
        raise SelectorError(f"column {name!r} appears {k} times in the header of {source}; "
                            f"rename the duplicates or pass {flag} with another column")
    return header.index(name)


def columns_of(d: Dialect, source: str, time_col: str | None, input_col: str,
               output_col: str, sample_time: float | None):
    """(time index or None, input index, output index) of the selected columns."""
    if d.headerless and not all(str(c).isdigit() for c in (input_col, output_col,
                                                           time_col or "1")):
        raise LogReadError(f"{source} has no header row (its first row is numbers: "
                           f"{one_line(d.first, 60)}); add a header line naming the columns, "
                           f"e.g. 't,u,y', or select columns by number: --time 1 "
                           f"--input 2 --output 3")
    ui = _column(d.header, input_col, "--input", source)
    yi = _column(d.header, output_col, "--output", source)
    ti = None  # a missing time column is fine when sample_time is given
    if time_col is not None and (time_col in d.header or sample_time is None):
        ti = _column(d.header, time_col, "--time", source,
                     ", or --sample-time SECONDS if the log has no time column")
    if ti is None and sample_time is None:
        raise LogDataError(f"{source} has no time column, so its sample time is unknown; "
                           f"pass --sample-time SECONDS or --time COL")
    return ti, ui, yi


class _Hashed(io.RawIOBase):
    """``f`` from its position on, as pyarrow reads it, hashing every byte read."""

    def __init__(self, f, digest):
        self.f, self.digest = f, digest

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        b = self.f.read(n)
        self.digest.update(b)
        return b


class CsvSource:
    """The CSV log at ``path`` with its columns selected (arguments as ``read_log``): the
    dialect and the checks once, then ``blocks()`` as often as asked; ``t0`` [s] (absolute
    time of the first sample) and ``sha256`` once a pass has read the whole file."""

    def __init__(self, path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
                 output_col: str = "y", time_unit: str = "s",
                 sample_time: float | None = None, block_bytes: int | None = None):
        self.path, self.source = Path(path), Path(path).name
        self.divisor = time_divisor(time_unit)
        self.sample_time = check_sample_time(sample_time)
        self.block_bytes = block_bytes or BLOCK_BYTES
        self.names = (time_col, input_col, output_col)
        with self._file() as f:
            head, ended = self._read(lambda: read_head(f))
            self.size = f.seek(0, io.SEEK_END)
        self.dialect = d = sniff(head, ended, self.path.suffix.lower(), self.source)
        self.ti, self.ui, self.yi = columns_of(d, self.source, *self.names, self.sample_time)
        self.need = max(i for i in (self.ti, self.ui, self.yi) if i is not None)
        self.fields = len(d.header)  # a first row with fewer fields (a trailing column left out)
        if d.sample is not None and self.need < len(d.sample) < self.fields:
            self.fields = len(d.sample)
        cell = None if self.ti is None or d.sample is None or self.ti >= len(d.sample) \
            else d.sample[self.ti]
        self.iso = cell is not None and not is_number(cell) and _looks_iso(cell)
        self.first_time = None  # [s] the first data row's time, if the head holds it
        if cell is not None and (is_number(cell) or self.iso):
            raw = iso_seconds(cell) if self.iso else float(cell)
            self.first_time = raw / (1.0 if self.iso else self.divisor) if np.isfinite(raw) else None
        self.t0 = (self.first_time or 0.0) if self.sample_time is not None else 0.0
        self.read_time = self.ti is not None and self.sample_time is None
        self.sha256 = ""

    def _file(self):
        return open_log_file(self.path, "pass a CSV log file")

    def _read(self, fn):
        try:
            return fn()
        except OSError as e:
            raise LogReadError(f"cannot read {self.source}: {e.strerror or e}; check that the "
                               f"file exists and is readable") from None

    def blocks(self) -> Iterator[tuple[np.ndarray | None, np.ndarray, np.ndarray]]:
        """(t [s since the first sample] or None when ``sample_time`` is given, u, y),
        float64 of shape (m,) each, per block of rows; raises LogDataError at the first bad
        row. Sets ``t0`` and, at the end, ``sha256``."""
        digest = hashlib.sha256()
        with self._file() as f:
            digest.update(self._read(lambda: f.read(self.dialect.offset)))
            rows = _Rows(self)
            if self.size > self.dialect.offset:  # pyarrow refuses an empty stream
                with closing(self._read(lambda: rows.open(_Hashed(f, digest)))) as reader:
                    yield from self._checked(rows, reader)
            self._read(lambda: digest.update(f.read()))  # empty unless pyarrow stopped short
        if rows.data == 0:
            raise LogDataError(f"{self.source} has a header ({listing(self.dialect.header)}) "
                               f"but no data rows; export a log with one row per sample")
        self.sha256 = digest.hexdigest()

    def _checked(self, rows: "_Rows", reader):
        time_col, input_col, output_col = self.names
        last = None  # (t, raw) of the previous block's last row
        first_raw = None
        for t, u, y in rows.batches(reader):
            if not len(u):
                continue
            locate = rows.locate
            check_finite(u, f"column {input_col!r}", source=self.source, locate=locate)
            check_finite(y, f"column {output_col!r}", source=self.source, locate=locate)
            if t is None:
                rows.data += len(u)
                yield None, u, y
                continue
            name = f"time column {time_col!r}"
            check_finite(t, name, source=self.source, locate=locate)
            if first_raw is None:
                first_raw = float(t[0])
                self.t0 = first_raw / (1.0 if self.iso else self.divisor)
            with np.errstate(over="ignore", invalid="ignore"):
                s = (t - first_raw) / (1.0 if self.iso else self.divisor)
            if not np.isfinite(s).all():
                raise LogDataError(f"the time span of {self.source} overflows float64 "
                                   f"({name}); check --time-unit and the time column")
            if last is None:
                check_increasing(s, t, name, source=self.source, locate=locate)
            else:
                check_increasing(np.r_[last[0], s], np.r_[last[1], t], name,
                                 source=self.source, locate=lambda i: locate(i - 1))
            last = (s[-1], t[-1])
            rows.data += len(u)
            yield s, u, y


class _Rows:
    """pyarrow's reader over a CSV's data rows, with what the messages need: the rows seen
    so far (``data``), the physical lines skipped (``skipped``, numbered from the first data
    line as pyarrow numbers them) and the first malformed row."""

    def __init__(self, src: CsvSource, lenient: bool = False):
        self.src, self.lenient = src, lenient  # lenient: skip every malformed row
        self.data = 0          # data rows handed out before the current batch
        self.next_row = 1      # pyarrow's number of the next row not yet handed out
        self.skipped: list[int] = []
        self.kept: np.ndarray | None = None  # rows of the current batch: their pyarrow numbers
        self.bad: tuple[int, int] | None = None  # (row number, fields) of a malformed row
        self.cols = [i for i in (src.ti if src.read_time else None, src.ui, src.yi)
                     if i is not None]

    def open(self, raw, text: bool = False) -> pacsv.CSVStreamingReader:
        """pyarrow's streaming reader of ``raw`` (positioned at the first data row), the
        selected columns as float64 (ISO times as text), or all as text if ``text``."""
        src, d = self.src, self.src.dialect
        names = [f"c{i}" for i in range(src.fields)]
        wanted = [names[i] for i in sorted(set(self.cols))]
        types = {c: pa.string() if text else pa.float64() for c in wanted}
        if src.read_time and src.iso:
            types[names[src.ti]] = pa.string()
        try:
            return pacsv.open_csv(
                raw,
                read_options=pacsv.ReadOptions(use_threads=False, block_size=src.block_bytes,
                                               column_names=names),
                parse_options=pacsv.ParseOptions(delimiter=d.delimiter, ignore_empty_lines=False,
                                                 invalid_row_handler=self._invalid),
                convert_options=pacsv.ConvertOptions(
                    include_columns=wanted, column_types=types, null_values=[""],
                    strings_can_be_null=False, quoted_strings_can_be_null=not text))
        except pa.ArrowInvalid as e:
            raise self._error(str(e)) from None

    def _invalid(self, row) -> str:
        """pyarrow's call for a row with another number of fields than the data's."""
        text = row.text.strip()
        blank = not text.replace(self.src.dialect.delimiter, "").strip()
        if self.lenient or blank or text.startswith("#"):
            self.skipped.append(row.number)
            return "skip"
        self.bad = (row.number, row.actual_columns)
        return "error"

    def _line(self, number: int) -> int:
        return self.src.dialect.lines + number

    def _data_before(self, number: int) -> int:
        """Data rows before pyarrow's row ``number``, counted by reading the file again up
        to it with every cell as text (an error's message only): the batch that failed is
        not seen, and blank lines in it are no data rows."""
        again = _Rows(self.src, lenient=True)
        data = 0
        with self.src._file() as f:
            f.seek(self.src.dialect.offset)
            with closing(again.open(f, text=True)) as reader:
                for batch in reader:
                    numbers = again._numbers(batch.num_rows)
                    blank = np.ones(batch.num_rows, dtype=bool)
                    for c in batch.columns:
                        blank &= np.asarray(pa.compute.equal(c, ""))
                    data += int(np.count_nonzero(~blank & (numbers < number)))
                    if not batch.num_rows or numbers[-1] >= number:
                        break
                    again.next_row = int(numbers[-1]) + 1
        return data

    def locate(self, i: int) -> str:
        """Words for the ``i``-th row of the current batch (0-based)."""
        number = int(self.kept[i])
        return f"data row {self.data + i + 1} (line {self._line(number)})"

    def batches(self, reader):
        """(t or None, u, y) per batch, rows of empty selected cells dropped."""
        src = self.src
        names = src.names
        while True:
            try:
                batch = reader.read_next_batch()
            except StopIteration:
                return
            except pa.ArrowInvalid as e:
                raise self._error(str(e)) from None
            m = batch.num_rows
            numbers = self._numbers(m)
            columns, nulls = {}, {}
            empty = np.zeros(m, dtype=bool)
            full = np.ones(m, dtype=bool)
            for i in sorted(set(self.cols)):
                col = batch.column(f"c{i}")
                if src.iso and src.read_time and i == src.ti:
                    values = col.to_pylist()
                    null = np.fromiter((v == "" for v in values), dtype=bool, count=m)
                else:
                    values = col.to_numpy(zero_copy_only=False)
                    null = np.asarray(col.is_null()) if col.null_count else np.zeros(m, bool)
                columns[i], nulls[i] = values, null
                empty |= null
                full &= null
            keep = ~full
            if empty.any():
                partly = np.flatnonzero(empty & keep)
                self.kept = numbers[keep]
                if partly.size:
                    k = int(partly[0])
                    column = next(names[j] for j, c in ((1, src.ui), (2, src.yi), (0, src.ti))
                                  if c is not None and c in nulls and nulls[c][k])
                    j = int(np.count_nonzero(keep[:k]))
                    what = ("time column" if column == names[0] else "column")
                    raise LogDataError(f"{what} {column!r} is empty at {self.locate(j)} of "
                                       f"{src.source}; fix the cell or delete the row")
                columns = {c: _take(v, keep) for c, v in columns.items()}
            else:
                self.kept = numbers
            if src.read_time and src.iso:
                columns[src.ti] = self._iso(columns[src.ti])
            t = columns[src.ti] if src.read_time else None
            yield t, columns[src.ui], columns[src.yi]
            self.next_row = int(numbers[-1]) + 1 if m else self.next_row

    def _numbers(self, m: int) -> np.ndarray:
        """pyarrow's row numbers of the next ``m`` rows (the skipped ones left out)."""
        self.skipped = [s for s in self.skipped if s >= self.next_row]
        rows = np.arange(self.next_row, self.next_row + m + len(self.skipped), dtype=np.int64)
        return rows[~np.isin(rows, self.skipped)][:m]

    def _iso(self, values: list[str]) -> np.ndarray:
        try:
            return np.fromiter(map(iso_seconds, values), dtype=np.float64, count=len(values))
        except (ValueError, OverflowError):
            pass
        for i, c in enumerate(values):
            if not _looks_iso(c):
                raise LogDataError(f"time column {self.src.names[0]!r} is not an ISO-8601 "
                                   f"datetime ({one_line(repr(c), 40)}) at {self.locate(i)} of "
                                   f"{self.src.source}; fix the cell or delete the row")
        raise AssertionError("unreachable")  # pragma: no cover

    def _error(self, message: str) -> LogDataError:
        """Our error for pyarrow's ArrowInvalid ``message`` on the batch being read."""
        src = self.src
        if self.bad is not None:
            number, fields = self.bad
            where = (f"data row {self._data_before(number) + 1} (line {self._line(number)}) "
                     f"of {src.source}")
            first = "the first row" if src.dialect.headerless else "the header"
            fix = "fix or delete that row"
            if fields > len(src.dialect.header):
                fix = (f"a delimiter inside a value (e.g. the thousands separator of 1,234.5) "
                       f"shifts the columns: {fix}, or quote such values")
            if src.need < fields <= len(src.dialect.header):  # fewer than the first row
                return LogDataError(f"{where} has {fields} fields but the first data row has "
                                    f"{src.fields}; {fix}")
            return LogDataError(f"{where} has {fields} fields but {first} has "
                                f"{len(src.dialect.header)}; {fix}")
        got = _CONVERSION.search(message)
        if "straddling object" in message:
            return LogReadError(f"{src.source} has a row longer than {src.block_bytes} bytes "
                                f"(after {self.data} data rows); check its quoting and line "
                                f"ends or re-export it")
        if got is None:
            return LogReadError(f"{src.source} is not a CSV pyarrow can read "
                                f"({one_line(message, 120)}); check quoting and delimiters or "
                                f"re-export it")
        col, number, value = int(got[1]), int(got[2]), got[3]
        name = {src.ti: src.names[0], src.ui: src.names[1], src.yi: src.names[2]}.get(col)
        what = "time column" if col == src.ti and name == src.names[0] else "column"
        kind = (f"has a non-numeric value {one_line(repr(value), 40)}" if value.strip()
                else "is empty")
        return LogDataError(f"{what} {name!r} {kind} at data row {self._data_before(number) + 1} "
                            f"(line {self._line(number)}) of {src.source}; fix the cell or "
                            f"delete the row")


def _take(values, keep: np.ndarray):
    if isinstance(values, list):
        return [v for v, k in zip(values, keep) if k]
    return values[keep]
