"""CSV / TSV logs: one row per sample, columns picked by header name.

Handles a UTF-8 BOM, CRLF, quoted fields, '#' comment lines and blank lines; the delimiter
is the most frequent of , tab ; | in the first row. A file without a header row can be read
with column numbers as selectors (``--time 1 --input 2 --output 3``). Time values are in
``time_unit`` (s, ms, us, ns) or ISO-8601 datetimes (naive ones are UTC). Rows are parsed in
blocks of ``BLOCK`` into float64 arrays, so only the numeric columns are held in memory.
Irregular or gappy time stamps are aligned onto a uniform grid (``align``).
"""

from __future__ import annotations

import csv
import itertools
from array import array
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from fdi_audit.errors import LogDataError, LogReadError, SelectorError
from fdi_audit.hash_ahead import open_regular
from fdi_audit.logs.align import align
from fdi_audit.logs.data import (LogData, check_sample_time, listing, one_line, sha256_file,
                                 time_divisor)
from fdi_audit.logs.validate import check_finite, check_increasing

_DELIMITERS = (",", "\t", ";", "|")
BLOCK = 65536
csv.field_size_limit(1 << 20)


def _delimiter(header_line: str, suffix: str) -> str:
    """The most frequent of , tab ; | in the header line (tab first for .tsv); ',' if none."""
    if suffix == ".tsv" and "\t" in header_line:
        return "\t"
    counts = [header_line.count(d) for d in _DELIMITERS]
    return _DELIMITERS[counts.index(max(counts))] if max(counts) else ","


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _iso_seconds(s: str) -> float:
    """ISO-8601 datetime text -> seconds since the Unix epoch (naive = UTC)."""
    d = datetime.fromisoformat(s.strip())
    if d.tzinfo is None:
        d = d.replace(tzinfo=timezone.utc)
    return d.timestamp()


def _column(header: list[str], name: str, flag: str, source: str, fix: str = "") -> int:
    k = header.count(name)
    if k == 0:
        raise SelectorError(f"column {name!r} not found in {source}; available columns: "
                            f"{listing(header)}; pass {flag} COL{fix}")
    if k > 1:
        raise SelectorError(f"column {name!r} appears {k} times in the header of {source}; "
                            f"rename the duplicates or pass {flag} with another column")
    return header.index(name)


def columns_of(cells: list[str], first: str, source: str, time_col: str | None,
               input_col: str, output_col: str, sample_time: float | None):
    """(column names, headerless, time index or None, input index, output index) from the
    first row's stripped ``cells`` (``first``: that row's text). A first row of numbers is
    data: its columns are named 1, 2, ... and must be selected by number."""
    headerless = all(_is_number(h) for h in cells)
    header = cells
    if headerless:
        if not all(str(c).isdigit() for c in (input_col, output_col, time_col or "1")):
            raise LogReadError(f"{source} has no header row (its first row is numbers: "
                               f"{one_line(first, 60)}); add a header line naming the columns, "
                               f"e.g. 't,u,y', or select columns by number: --time 1 "
                               f"--input 2 --output 3")
        header = [str(i + 1) for i in range(len(cells))]
    ui = _column(header, input_col, "--input", source)
    yi = _column(header, output_col, "--output", source)
    ti = None  # a missing time column is fine when sample_time is given
    if time_col is not None and (time_col in header or sample_time is None):
        ti = _column(header, time_col, "--time", source,
                     ", or --sample-time SECONDS if the log has no time column")
    if ti is None and sample_time is None:
        raise LogDataError(f"{source} has no time column, so its sample time is unknown; "
                           f"pass --sample-time SECONDS or --time COL")
    return header, headerless, ti, ui, yi


def _floats(cells: list[str], column: str, lines: list[int], first: int, source: str,
            iso: bool = False) -> np.ndarray:
    """``cells`` as float64, shape (n,); raises naming the first bad cell. ``first``: the
    0-based data row of ``cells[0]``; ``iso``: cells are datetimes."""
    conv = _iso_seconds if iso else float
    try:
        return np.fromiter(map(conv, cells), dtype=np.float64, count=len(cells))
    except (ValueError, OverflowError):
        pass
    for i, c in enumerate(cells):
        try:
            conv(c)
        except (ValueError, OverflowError):
            kind = "an ISO-8601 datetime" if iso else "numeric"
            what = (f"has a non-{kind} value {one_line(repr(c), 40)}" if c.strip()
                    else "is empty")
            if iso:
                what = f"is not an ISO-8601 datetime ({one_line(repr(c), 40)})"
            raise LogDataError(f"column {column!r} {what} at data row {first + i + 1} (line "
                               f"{lines[i]}) of {source}; fix the cell or delete the row"
                               ) from None
    raise AssertionError("unreachable")  # pragma: no cover


def read_csv(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
             output_col: str = "y", time_unit: str = "s",
             sample_time: float | None = None) -> LogData:
    """Read a delimited text log; see the module docstring and ``read_log``."""
    from fdi_audit.logs import csv_fast  # it builds on this module

    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    path = Path(path)
    columns = (time_col, input_col, output_col)
    try:  # the fast path; on anything unusual or wrong the general parser reads it again
        return _log_of(path, csv_fast.parse(path, *columns, sample_time), columns, divisor,
                       sample_time)
    except (csv_fast.Unusual, LogDataError):
        pass
    return _log_of(path, parse_general(path, *columns, sample_time), columns, divisor,
                   sample_time)


def parse_general(path: Path, time_col, input_col, output_col, sample_time):
    """(time (n,) or None, u (n,), y (n,), line numbers, time column name, iso flag) by the
    general parser (every dialect this module reads)."""
    source = path.name
    try:
        with open_regular(path, "r", encoding="utf-8-sig", newline="") as f:
            return _parse(f, path.suffix.lower(), source, time_col, input_col, output_col,
                          sample_time)
    except UnicodeDecodeError:
        raise LogReadError(f"{source} is not UTF-8 text; re-export it as a UTF-8 CSV") from None
    except csv.Error as e:
        raise LogReadError(f"{source} is not valid CSV ({one_line(e)}); check quoting and "
                           f"delimiters or re-export it") from None
    except OSError as e:
        raise LogReadError(f"cannot read {source}: {e.strerror or e}; check that the file "
                           f"exists and is readable") from None


def _log_of(path: Path, parsed, columns, divisor: float, sample_time: float | None) -> LogData:
    """Check the parsed columns (``parse_general``'s tuple; ``columns``: the time, input and
    output selectors) and align them into a LogData."""
    source = path.name
    raw, u, y, lines, tname, iso = parsed
    _, input_col, output_col = columns
    locate = lambda i: f"data row {i + 1} (line {lines[i]})"  # noqa: E731
    check_finite(u, f"column {input_col!r}", source=source, locate=locate)
    check_finite(y, f"column {output_col!r}", source=source, locate=locate)
    sha = sha256_file(path)
    div = 1.0 if iso else divisor
    if sample_time is not None:  # rows uniformly spaced; the time column only gives t0
        t0 = float(raw[0]) / div if raw is not None and np.isfinite(raw[0]) else 0.0
        return LogData(str(path), np.arange(len(u), dtype=np.float64) * sample_time, u, y,
                       sample_time, t0, sha)
    if raw is None:
        raise LogDataError(f"{source} has no time column, so its sample time is unknown; "
                           f"pass --sample-time SECONDS or --time COL")
    if len(u) < 2:
        raise LogDataError(f"{source} has only {len(u)} sample(s), too few to infer the sample "
                           f"time; record a longer log or pass --sample-time SECONDS")
    name = f"time column {tname!r}"
    check_finite(raw, name, source=source, locate=locate)
    with np.errstate(over="ignore", invalid="ignore"):
        t = (raw - raw[0]) / div
    if not np.isfinite(t).all():
        raise LogDataError(f"the time span of {source} overflows float64 ({name}); check "
                           f"--time-unit and the time column")
    check_increasing(t, raw, name, source=source, locate=locate)
    a = align(t, u, t, y, None, source=source)
    return LogData(str(path), a.t - a.t[0], a.u, a.y, a.sample_time,
                   float(raw[0]) / div + float(a.t[0]), sha, pieces=a.pieces, jitter=a.jitter,
                   warnings=a.warnings)


def _parse(f, suffix, source, time_col, input_col, output_col, sample_time):
    """(time (n,) or None, u (n,), y (n,), line numbers, time column name, iso flag)."""
    line_no = [0]

    def lines():
        for i, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                line_no[0] = i
                yield line

    gen = lines()
    first = next(gen, None)
    if first is None:
        raise LogDataError(f"{source} is empty; a CSV log needs a header row such as 't,u,y' "
                           f"and one row per sample")
    reader = csv.reader(itertools.chain([first], gen), delimiter=_delimiter(first, suffix))
    header = [h.strip() for h in next(reader)]
    rows = reader
    names, headerless, ti, ui, yi = columns_of(header, first, source, time_col, input_col,
                                               output_col, sample_time)
    if headerless:
        rows = itertools.chain([header], reader)
    header = names
    need = max(i for i in (ti, ui, yi) if i is not None)
    cols = {"t": [], "u": [], "y": []}
    nums = array("q")  # line number of each data row, for messages
    blocks = {"t": [], "u": [], "y": []}
    done = [0]
    iso = [None]

    def flush():
        if not nums[done[0]:] and done[0]:
            return
        ln = nums[done[0]:]
        for key, name in (("u", input_col), ("y", output_col)):
            blocks[key].append(_floats(cols[key], name, ln, done[0], source))
        if cols["t"]:
            if iso[0] is None:
                iso[0] = not _is_number(cols["t"][0]) and _looks_iso(cols["t"][0])
            blocks["t"].append(_floats(cols["t"], time_col, ln, done[0], source, iso[0]))
        for c in cols.values():
            c.clear()
        done[0] = len(nums)

    for row in rows:
        if not "".join(row).strip():
            continue  # a row of empty cells, e.g. ',,'
        if len(row) <= need or len(row) > len(header):
            _wrong_fields(row, header, headerless, f"data row {len(nums) + 1} (line "
                                                   f"{line_no[0]}) of {source}")
        cols["u"].append(row[ui])
        cols["y"].append(row[yi])
        if ti is not None and (sample_time is None or not nums):
            cols["t"].append(row[ti])
        nums.append(line_no[0])
        if len(cols["u"]) >= BLOCK:
            flush()
    if not nums:
        raise LogDataError(f"{source} has a header ({listing(header)}) but no data rows; "
                           f"export a log with one row per sample")
    if sample_time is not None and cols["t"] and not _is_number(cols["t"][0]) \
            and not _looks_iso(cols["t"][0]):
        cols["t"].clear()  # with --sample-time an unusable time cell only loses t0
    flush()
    raw = np.concatenate(blocks["t"]) if blocks["t"] else None
    return (raw, np.concatenate(blocks["u"]), np.concatenate(blocks["y"]), nums, time_col,
            bool(iso[0]))


def _wrong_fields(row: list[str], header: list[str], headerless: bool, where: str):
    """Raise for a row with too few fields for the selected columns or more than the
    header (a delimiter inside a value, e.g. 1,234.5, would shift the columns)."""
    first = "the first row" if headerless else "the header"
    fix = "fix or delete that row"
    if len(row) > len(header):
        fix = (f"a delimiter inside a value (e.g. the thousands separator of 1,234.5) shifts "
               f"the columns: {fix}, or quote such values")
    raise LogDataError(f"{where} has {len(row)} fields but {first} has {len(header)}; {fix}")


def _looks_iso(s: str) -> bool:
    try:
        _iso_seconds(s)
        return True
    except (ValueError, OverflowError):
        return False
