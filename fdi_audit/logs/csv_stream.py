"""Stream a CSV log through the aligner into a sink, keeping no per-sample arrays.

The result equals ``read_csv`` + ``align`` (tested), but the alignment needs statistics of
the whole log (the median step gives the sample time and the gap limits, the mean step the
grid). A pass therefore runs with a plan guessed from the first block and accumulates the
exact statistics; if they give another plan, the file is streamed again with it (jittered
logs: twice; at most ``MAX_PASSES``). Anything unusual (a dialect the fast parser does not
take, a bad value, a median that cannot be kept exactly) falls back to ``read_csv``, whose
arrays are fed to the sink: same results, its memory, its error messages."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from fdi_audit.logs import csv_fast
from fdi_audit.logs.align import GAP_FACTOR, jitter_warning, piece_warnings
from fdi_audit.logs.csv_reader import read_csv
from fdi_audit.logs.data import LogData, check_sample_time, sha256_file, time_divisor
from fdi_audit.logs.shared_stream import Unusual, stream_shared
from fdi_audit.logs.step_stats import MedianLost, Plan, StepStats
from fdi_audit.logs.timeline import Timeline


def stream_csv(path: str | Path, sink_factory: Callable, *, time_col: str | None = "t",
               input_col: str = "u", output_col: str = "y", time_unit: str = "s",
               sample_time: float | None = None, block_bytes: int | None = None,
               sha256: str | Future | None = None):
    """(LogData without arrays, the sink that saw the samples) for the CSV at ``path``;
    ``sink_factory()`` makes a fresh sink for each pass (see ``stream_align``). Arguments
    as ``read_csv``; ``block_bytes``: bytes read per block (default csv_fast.BLOCK_BYTES);
    ``sha256``: the file's, if known or being computed (a Future; else hashed in a
    background thread meanwhile)."""
    block_bytes = block_bytes or csv_fast.BLOCK_BYTES
    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    path = Path(path)
    with ThreadPoolExecutor(1) as pool:
        sha = pool.submit(sha256_file, path) if sha256 is None else sha256
        try:
            log, sink = _stream(path, sink_factory, divisor, sample_time, block_bytes,
                                (time_col, input_col, output_col))
        except (csv_fast.Unusual, Unusual, MedianLost):
            log = read_csv(path, time_col=time_col, input_col=input_col, output_col=output_col,
                           time_unit=time_unit, sample_time=sample_time)
            return log, feed_log(log, sink_factory())
        log.sha256 = sha if isinstance(sha, str) else sha.result()
        return log, sink


def _stream(path, sink_factory, divisor, sample_time, block_bytes, columns):
    """``stream_csv`` on the fast path (``shared_stream.stream_shared`` over the parsed
    blocks); raises Unusual or MedianLost for the fallback."""
    layout = csv_fast.sniff(path, *columns, sample_time)
    if sample_time is not None:
        return _uniform(path, layout, sample_time, divisor, sink_factory(), block_bytes)
    first = []  # the first raw time

    def blocks():
        for raw, u, y in csv_fast.prefetched(csv_fast.blocks(path, layout, block_bytes)):
            if not first:
                first.append(float(raw[0]))
            with np.errstate(over="ignore", invalid="ignore"):
                t = (raw - first[0]) / divisor
            yield t, u, y

    plan, stats, aligner, timeline, sink = stream_shared(blocks, sink_factory)
    return _log(path, plan, stats, aligner, timeline, first[0] / divisor), sink


def feed_log(log: LogData, sink):
    """Feed the arrays of ``log``, piece by piece, to ``sink``; returns the sink."""
    for a, b in log.pieces:
        sink.start_piece(a)
        sink.feed(log.u[a:b], log.y[a:b])
        sink.end_piece()
    return sink


def _log(path: Path, plan: Plan, stats: StepStats, aligner, timeline: Timeline,
         t0: float) -> LogData:
    jitter = stats.jitter()
    source = path.name
    if plan.regular:
        warnings = jitter_warning(jitter["max_dev"], plan.ts, source)
    else:
        warnings = piece_warnings(len(aligner.pieces), aligner.dropped, GAP_FACTOR, source)
    return LogData(str(path), None, None, None, plan.ts, t0 + timeline.origin,
                   "", pieces=aligner.pieces,
                   jitter={"output": jitter, "input": dict(jitter)}, warnings=warnings,
                   timeline=timeline)


def _uniform(path, layout, sample_time, divisor, sink, block_bytes):
    """With a given sample time the rows are uniformly spaced: one piece, no alignment."""
    n, t0 = 0, None
    sink.start_piece(0)
    for raw, u, y in csv_fast.prefetched(csv_fast.blocks(path, layout, block_bytes)):
        if t0 is None:
            t0 = 0.0 if raw is None else float(raw[0]) / divisor
        sink.feed(u, y)
        n += len(y)
    sink.end_piece()
    timeline = Timeline(np.zeros(1, dtype=np.int64), np.zeros(1), sample_time, n)
    return LogData(str(path), None, None, None, sample_time, t0, "", pieces=[(0, n)],
                   timeline=timeline), sink
