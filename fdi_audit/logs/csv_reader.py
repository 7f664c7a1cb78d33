"""CSV / TSV logs from the one source (``csv_source.CsvSource``): ``read_csv`` into whole
arrays aligned by ``align``, ``stream_csv`` block by block through ``shared_stream`` into a
sink, keeping no per-sample arrays but every sample's time (``LogData.timeline``). Both give
the same samples, times, pieces and errors (tested)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from fdi_audit.errors import LogDataError
from fdi_audit.logs.align import align
from fdi_audit.logs.csv_source import CsvSource
from fdi_audit.logs.data import LogData
from fdi_audit.logs.shared_stream import Unusual, feed_log, log_of, stream_shared
from fdi_audit.logs.timeline import Timeline


def read_csv(path: str | Path, *, time_col: str | None = "t", input_col: str = "u",
             output_col: str = "y", time_unit: str = "s",
             sample_time: float | None = None) -> LogData:
    """Read a delimited text log (see ``csv_source`` and ``read_log``)."""
    src = CsvSource(path, time_col=time_col, input_col=input_col, output_col=output_col,
                    time_unit=time_unit, sample_time=sample_time)
    parts = list(src.blocks())
    u, y = (np.concatenate([p[i] for p in parts]) for i in (1, 2))
    if src.sample_time is not None:  # rows uniformly spaced; the time column only gives t0
        return LogData(str(src.path), np.arange(len(u), dtype=np.float64) * src.sample_time,
                       u, y, src.sample_time, src.t0, src.sha256)
    _at_least_two(src, len(u))
    t = np.concatenate([p[0] for p in parts])
    a = align(t, u, t, y, None, source=src.source)
    return LogData(str(src.path), a.t - a.t[0], a.u, a.y, a.sample_time, src.t0 + float(a.t[0]),
                   src.sha256, pieces=a.pieces, jitter=a.jitter, warnings=a.warnings)


def _at_least_two(src: CsvSource, n: int) -> None:
    if n < 2:
        raise LogDataError(f"{src.source} has only {n} sample(s), too few to infer the sample "
                           f"time; record a longer log or pass --sample-time SECONDS")


def stream_csv(path: str | Path, sink_factory: Callable, *, time_col: str | None = "t",
               input_col: str = "u", output_col: str = "y", time_unit: str = "s",
               sample_time: float | None = None, block_bytes: int | None = None, sha256=None):
    """(LogData without arrays, the sink that saw the samples) for the CSV at ``path``;
    ``sink_factory()`` makes a fresh sink for each pass (see ``stream_align``). Arguments
    as ``read_csv``; ``block_bytes``: bytes parsed per block; ``sha256`` is not needed (the
    source hashes what it reads) and ignored."""
    kw = dict(time_col=time_col, input_col=input_col, output_col=output_col,
              time_unit=time_unit, sample_time=sample_time)
    src = CsvSource(path, **kw, block_bytes=block_bytes)
    if src.sample_time is not None:
        log, sink = _uniform(src, sink_factory())
    else:
        try:
            plan, steps, aligner, timeline, sink = stream_shared(src.blocks, sink_factory)
        except Unusual:  # under two samples, or no piece: the whole read says why
            log = read_csv(path, **kw)
            return log, feed_log(log, sink_factory())
        log = log_of(src.path, plan, steps, aligner, timeline, src.t0)
    log.sha256 = src.sha256
    return log, sink


def _uniform(src: CsvSource, sink):
    """With a given sample time the rows are uniformly spaced: one piece, no alignment."""
    n = 0
    sink.start_piece(0)
    for _, u, y in src.blocks():
        sink.feed(u, y)
        n += len(y)
    sink.end_piece()
    timeline = Timeline(np.zeros(1, dtype=np.int64), np.zeros(1), src.sample_time, n)
    return LogData(str(src.path), None, None, None, src.sample_time, src.t0, "",
                   pieces=[(0, n)], timeline=timeline), sink
