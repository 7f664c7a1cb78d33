"""CSV / TSV logs: a header row naming the columns, one row per sample, '#' comment lines."""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import numpy as np

from fdi_audit.errors import LogDataError, LogReadError, SelectorError
from fdi_audit.logs.data import (LogData, check_sample_time, listing, one_line, sha256_file,
                                 time_divisor)
from fdi_audit.logs.validate import check_finite, timebase

_DELIMITERS = (",", "\t", ";")


def _delimiter(header_line: str, suffix: str) -> str:
    """The most frequent of , tab ; in the header line (tab first for .tsv); ',' if none."""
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


def _column(header: list[str], name: str, flag: str, source: str, fix: str = "") -> int:
    k = header.count(name)
    if k == 0:
        raise SelectorError(f"column {name!r} not found in {source}; available columns: "
                            f"{listing(header)}; pass {flag} COL{fix}")
    if k > 1:
        raise SelectorError(f"column {name!r} appears {k} times in the header of {source}; "
                            f"rename the duplicates or pass {flag} with another column")
    return header.index(name)


def _floats(cells: list[str], column: str, lines: np.ndarray, source: str) -> np.ndarray:
    """``cells`` as float64, shape (n,); raises naming the first non-numeric cell."""
    try:
        return np.fromiter(map(float, cells), dtype=np.float64, count=len(cells))
    except ValueError:
        pass
    for i, c in enumerate(cells):
        if not _is_number(c):
            what = (f"has a non-numeric value {one_line(repr(c), 40)}" if c.strip()
                    else "is empty")
            raise LogDataError(f"column {column!r} {what} at data row {i + 1} (line {lines[i]}) "
                               f"of {source}; fix the cell or delete the row")
    raise AssertionError("unreachable")  # pragma: no cover


def read_csv(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
             output_col: str = "y", time_unit: str = "s",
             sample_time: float | None = None) -> LogData:
    """Read a delimited text log; columns picked by header name. See ``read_log``."""
    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    path = Path(path)
    source = path.name
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            parsed = _parse(f, path.suffix.lower(), source, time_col, input_col, output_col,
                            sample_time)
    except UnicodeDecodeError:
        raise LogReadError(f"{source} is not UTF-8 text; re-export it as a UTF-8 CSV") from None
    except csv.Error as e:
        raise LogReadError(f"{source} is not valid CSV ({one_line(e)}); check quoting and "
                           f"delimiters or re-export it") from None
    except OSError as e:
        raise LogReadError(f"cannot read {source}: {e.strerror or e}; check that the file "
                           f"exists and is readable") from None
    tcells, ucells, ycells, lines, tname = parsed
    locate = lambda i: f"data row {i + 1} (line {lines[i]})"  # noqa: E731
    u = _floats(ucells, input_col, lines, source)
    y = _floats(ycells, output_col, lines, source)
    raw = None
    if tcells is not None:
        if sample_time is None:
            raw = _floats(tcells, tname, lines, source)
        else:  # the time column only gives t0
            raw = np.array([float(tcells[0]) if _is_number(tcells[0]) else 0.0])
    check_finite(u, f"column {input_col!r}", source=source, locate=locate)
    check_finite(y, f"column {output_col!r}", source=source, locate=locate)
    t, ts, t0 = timebase(raw, divisor, len(u), sample_time, source=source,
                         name=f"time column {tname!r}", locate=locate)
    return LogData(str(path), t, u, y, ts, t0, sha256_file(path))


def _parse(f, suffix, source, time_col, input_col, output_col, sample_time):
    """(time cells or None, input cells, output cells, line numbers (n,), time column name)."""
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
    if all(_is_number(h) for h in header):
        raise LogReadError(f"{source} has no header row (its first row is numbers: "
                           f"{one_line(first, 60)}); add a header line naming the columns, "
                           f"e.g. 't,u,y'")
    ui = _column(header, input_col, "--input", source)
    yi = _column(header, output_col, "--output", source)
    ti = None  # a missing time column is fine when sample_time is given
    if time_col is not None and (time_col in header or sample_time is None):
        ti = _column(header, time_col, "--time", source,
                     ", or --sample-time SECONDS if the log has no time column")
    if ti is None and sample_time is None:
        raise LogDataError(f"{source} has no time column, so its sample time is unknown; "
                           f"pass --sample-time SECONDS or --time COL")
    need = max(i for i in (ti, ui, yi) if i is not None)
    tcells: list[str] | None = None if ti is None else []
    ucells: list[str] = []
    ycells: list[str] = []
    nums: list[int] = []
    for row in reader:
        if not "".join(row).strip():
            continue  # a row of empty cells, e.g. ',,'
        if len(row) <= need:
            raise LogDataError(f"data row {len(ucells) + 1} (line {line_no[0]}) of {source} has "
                               f"{len(row)} fields but the header has {len(header)}; fix or "
                               f"delete that row")
        ucells.append(row[ui])
        ycells.append(row[yi])
        if tcells is not None and (sample_time is None or not tcells):
            tcells.append(row[ti])
        nums.append(line_no[0])
    if not ucells:
        raise LogDataError(f"{source} has a header ({listing(header)}) but no data rows; "
                           f"export a log with one row per sample")
    return tcells, ucells, ycells, np.array(nums), time_col
