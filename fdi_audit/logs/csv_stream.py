"""Stream a CSV log through the aligner into a sink, keeping no per-sample arrays.

The result equals ``read_csv`` + ``align`` (tested), but the alignment needs statistics of
the whole log (the median step gives the sample time and the gap limits, the mean step the
grid). A pass therefore runs with a plan guessed from the first block and accumulates the
exact statistics; if they give another plan, the file is streamed again with it (jittered
logs: twice; at most ``MAX_PASSES``). Anything unusual (a dialect the fast parser does not
take, a bad value, a median that cannot be kept exactly) falls back to ``read_csv``, whose
arrays are fed to the sink: same results, its memory, its error messages."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from fdi_audit.logs import csv_fast
from fdi_audit.logs.align import GAP_FACTOR, jitter_warning, piece_warnings
from fdi_audit.logs.csv_reader import read_csv
from fdi_audit.logs.data import LogData, check_sample_time, sha256_file, time_divisor
from fdi_audit.logs.step_stats import MedianLost, Plan, StepStats, limits_of
from fdi_audit.logs.stream_align import SharedTimeAligner
from fdi_audit.logs.timeline import Timeline

MAX_PASSES = 3


class Replan(Exception):
    """A pass stopped early: its plan cannot hold; ``plan`` is the better guess."""

    def __init__(self, plan: Plan):
        self.plan = plan


def stream_csv(path: str | Path, sink_factory: Callable, *, time_col: str | None = "t",
               input_col: str = "u", output_col: str = "y", time_unit: str = "s",
               sample_time: float | None = None, block_bytes: int | None = None,
               sha256: str | None = None):
    """(LogData without arrays, the sink that saw the samples) for the CSV at ``path``;
    ``sink_factory()`` makes a fresh sink for each pass (see ``stream_align``). Arguments
    as ``read_csv``; ``block_bytes``: bytes read per block (default csv_fast.BLOCK_BYTES);
    ``sha256``: the file's, if known (else hashed in a background thread meanwhile)."""
    block_bytes = block_bytes or csv_fast.BLOCK_BYTES
    divisor = time_divisor(time_unit)
    sample_time = check_sample_time(sample_time)
    path = Path(path)
    with ThreadPoolExecutor(1) as pool:
        sha = pool.submit(sha256_file, path) if sha256 is None else None
        try:
            log, sink = _stream(path, sink_factory, divisor, sample_time, block_bytes,
                                (time_col, input_col, output_col))
        except (csv_fast.Unusual, MedianLost):
            log = read_csv(path, time_col=time_col, input_col=input_col, output_col=output_col,
                           time_unit=time_unit, sample_time=sample_time)
            return log, feed_log(log, sink_factory())
        log.sha256 = sha256 or sha.result()
        return log, sink


def _stream(path, sink_factory, divisor, sample_time, block_bytes, columns):
    """``stream_csv`` on the fast path; raises Unusual or MedianLost for the fallback."""
    layout = csv_fast.sniff(path, *columns, sample_time)
    if sample_time is not None:
        return _uniform(path, layout, sample_time, divisor, sink_factory(), block_bytes)
    plan = None
    for _ in range(MAX_PASSES):
        sink = sink_factory()
        try:
            used, stats, aligner, timeline, raw0 = _pass(path, layout, divisor, plan, sink,
                                                         block_bytes)
        except Replan as replan:
            plan = replan.plan
            continue
        plan = stats.plan()
        if stats.exact() and plan.same_grid(used):
            return _log(path, plan, stats, aligner, timeline, raw0 / divisor), sink
    raise csv_fast.Unusual  # the plan did not settle

def feed_log(log: LogData, sink):
    """Feed the arrays of ``log``, piece by piece, to ``sink``; returns the sink."""
    for a, b in log.pieces:
        sink.start_piece(a)
        sink.feed(log.u[a:b], log.y[a:b])
        sink.end_piece()
    return sink


def _pass(path, layout, divisor, plan: Plan | None, sink, block_bytes):
    """One read of the file: (plan used, StepStats, aligner, timeline, first raw time)."""
    stats = aligner = raw0 = last = None
    for raw, u, y in csv_fast.prefetched(csv_fast.blocks(path, layout, block_bytes)):
        if raw0 is None:
            raw0 = raw[0]
        with np.errstate(over="ignore", invalid="ignore"):
            t = (raw - raw0) / divisor
        d = np.diff(t if last is None else np.concatenate([[last], t]))
        if not (np.isfinite(t).all() and (d > 0).all()):
            raise csv_fast.Unusual  # read_csv says what is wrong, and where
        if stats is None:
            if d.size == 0:
                raise csv_fast.Unusual
            plan = plan or _guess(d)
            stats, aligner = StepStats(plan.limits), SharedTimeAligner(plan, sink)
        stats.add(d)
        if plan.regular and not stats.regular(plan.ts):
            raise Replan(stats.plan())  # a gap or jitter: this pass cannot be right
        aligner.push(t, u, y)
        last = t[-1]
    timeline = aligner.finish()
    if not aligner.pieces:
        raise csv_fast.Unusual
    return plan, stats, aligner, timeline, float(raw0)


def _guess(d: np.ndarray) -> Plan:
    """The plan of a log whose steps were the first block's ``d``."""
    stats = StepStats(limits_of(float(np.median(d))))
    stats.add(d)
    return stats.plan()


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
