"""``read_log`` and ``stream_log``: pick the source by content (MCAP magic) or by suffix
(CSV); a CSV read whole is the stream of one block, collected (``align``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from fdi_audit.errors import LogDataError, LogReadError
from fdi_audit.logs.align import (Collect, NoPiece, TooFew, collected, log_of, one_block,
                                  stream_aligned)
from fdi_audit.logs.csv_source import CsvSource
from fdi_audit.logs.data import LogData, open_log_file
from fdi_audit.logs.timeline import Timeline
from fdi_audit.logs.validate import MagnitudeGuard, check_magnitude, largest

MCAP_MAGIC = b"\x89MCAP0\r\n"
CSV_SUFFIXES = (".csv", ".txt", ".tsv")
_SUPPORTED = ("supported: CSV (.csv, .tsv, .txt) and MCAP (.mcap with JSON, ROS 2 CDR or "
              "protobuf channels)")


def stream_log(path: str | Path, sink_factory, sha256=None, **selectors):
    """(LogData, sink): the log's aligned samples fed piece by piece to a sink made by
    ``sink_factory()`` (see ``align``), whose magnitudes are checked on the way
    (``validate.MagnitudeGuard``). CSV logs and the large MCAP logs the bulk
    path can prove (``mcap_stream``) are streamed in blocks and the LogData keeps no arrays;
    other MCAP logs are read whole (``read_log``). ``sha256``: the file's, if known (or a
    Future of it; a CSV's is taken from the bytes read);
    ``selectors``: the keyword arguments of ``read_log``."""
    p = Path(path)
    kind = log_format(p)
    names = _signal_names(kind, selectors.get("input_col", "u"), selectors.get("output_col", "y"))
    guarded = lambda: MagnitudeGuard(sink_factory(), names, p.name)  # noqa: E731
    if kind == "csv":
        log, guard = stream_csv(p, guarded, **selectors)
    else:
        from fdi_audit.logs.mcap_stream import stream_mcap  # the MCAP libraries: only for MCAP

        log, guard = stream_mcap(p, guarded, sha256=sha256, **selectors)
    guard.finish_check()
    return log, guard.sink


def _signal_names(kind: str, input_col: str, output_col: str) -> tuple[str, str]:
    """How messages name the input and the output of a log of ``kind``."""
    what = "column" if kind == "csv" else "field"
    return f"input {what} {input_col!r}", f"output {what} {output_col!r}"


def checked(log: LogData, kind: str, input_col: str, output_col: str) -> LogData:
    """``log``, once the magnitudes of its input and output are ones the analysis is exact
    for (``validate.check_magnitude``)."""
    for name, a in zip(_signal_names(kind, input_col, output_col), (log.u, log.y)):
        check_magnitude(largest(a), name, source=Path(log.path).name)
    return log


def read_log(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
             output_col: str = "y", time_unit: str = "s",
             sample_time: float | None = None) -> LogData:
    """Read a CSV or MCAP log into uniform arrays (see ``LogData``).

    ``time_col`` names the time column / message field (None: no time column, then
    ``sample_time`` is required); its values are in ``time_unit`` (s, ms, us, ns) or, in CSV,
    ISO-8601 datetimes. A given ``sample_time`` [s] wins over the time column of rows that
    hold both u and y: t = arange(n) * sample_time. CSV: a missing ``time_col`` is an error
    unless ``sample_time`` is given. MCAP: selectors are ``TOPIC:PATH`` (``fields``), u and y
    may be on different topics; ``time_col`` may be "header" (header.stamp), "log_time",
    "publish_time" or a field, and the default "t" falls back to log_time. Irregular or
    gappy timestamps are aligned onto one grid (``align``): see ``LogData.pieces``,
    ``jitter`` and ``warnings``.
    """
    p = Path(path)
    kw = dict(time_col=time_col, input_col=input_col, output_col=output_col,
              time_unit=time_unit, sample_time=sample_time)
    kind = log_format(p)
    if kind == "csv":
        log, sink = stream_csv(p, Collect, whole=True, **kw)
        return checked(collected(log, sink), kind, input_col, output_col)
    from fdi_audit.logs.mcap_reader import read_mcap  # the MCAP libraries: only for MCAP

    return checked(read_mcap(p, **kw), kind, input_col, output_col)


def log_format(p: Path) -> str:
    """"mcap" (by its magic bytes) or "csv" (by suffix); raises for anything else, and for
    a path that is not a regular file (``open_log_file``: every command's log goes
    through here before it is read)."""
    with open_log_file(p, f"pass a log file ({_SUPPORTED})") as f:
        try:
            magic = f.read(len(MCAP_MAGIC))
        except OSError as e:
            raise LogReadError(f"cannot read {p}: {e.strerror or e}; check that the file is "
                               f"readable") from None
    if magic == MCAP_MAGIC:
        return "mcap"
    suffix = p.suffix.lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix == ".mcap":
        raise LogReadError(f"{p.name} is not an MCAP file (it does not start with the MCAP magic "
                           f"bytes); re-export it, or rename it if it is a CSV")
    raise LogReadError(f"{p.name}: unknown log format {suffix or '(no suffix)'!r}; {_SUPPORTED}")


def stream_csv(path: str | Path, sink_factory: Callable, *, time_col: str | None = "t",
               input_col: str = "u", output_col: str = "y", time_unit: str = "s",
               sample_time: float | None = None, block_bytes: int | None = None,
               whole: bool = False):
    """(LogData without arrays, the sink that saw the samples) for the CSV at ``path``
    (``csv_source``); ``sink_factory()`` makes a fresh sink for each pass. Arguments as
    ``read_log``; ``block_bytes``: bytes parsed per block; ``whole``: all rows as one block
    (one pass). With a given sample time the rows are uniformly spaced: one piece."""
    src = CsvSource(path, time_col=time_col, input_col=input_col, output_col=output_col,
                    time_unit=time_unit, sample_time=sample_time, block_bytes=block_bytes)
    if whole:
        parts = list(src.blocks())
        t, u, y = (None if i == 0 and src.sample_time is not None else
                   np.concatenate([p[i] for p in parts]) for i in range(3))
        blocks = one_block(t, u, t, y)
    else:
        blocks = lambda: ((t, u, t, y) for t, u, y in src.blocks())  # noqa: E731
    if src.sample_time is not None:
        log, sink = _uniform(src, blocks(), sink_factory())
    else:
        try:
            s = stream_aligned(blocks, sink_factory, shared=True)
        except TooFew:
            # one row (the source refuses a file without rows)
            raise LogDataError(f"{src.source} has only 1 sample(s), too few to infer the "
                               f"sample time; record a longer log or pass --sample-time "
                               f"SECONDS") from None
        except NoPiece as e:
            raise LogDataError(e.message(src.source)) from None
        log, sink = log_of(src.path, s, src.t0), s.sink
    log.sha256 = src.sha256
    return log, sink


def _uniform(src: CsvSource, blocks, sink):
    n = 0
    sink.start_piece(0)
    for _, u, _, y in blocks:
        sink.feed(u, y)
        n += len(y)
    sink.end_piece()
    timeline = Timeline(np.zeros(1, dtype=np.int64), np.zeros(1), src.sample_time, n)
    return LogData(str(src.path), None, None, None, src.sample_time, src.t0, "",
                   pieces=[(0, n)], timeline=timeline), sink
