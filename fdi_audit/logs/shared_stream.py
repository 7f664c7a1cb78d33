"""Stream blocks of samples whose input and output share their timestamps into a sink, on
the grid ``align`` would choose from the whole log (the CSV and the one-topic MCAP streams).

``stream_shared(blocks, sink_factory)`` calls ``blocks()`` for each pass; it yields
(t, u, y) blocks, shape (m,) each, t in seconds since the first sample. A pass aligns with
the plan of the first block's steps while it keeps every step (``step_stats.Steps``); at its
end the steps give the whole log's plan. If that is another one, the log is streamed again
with it: two passes at most (jittered or gappy logs whose first block misleads). A regular
plan that meets a step off its grid stops feeding the sink and only reads on. Times not
finite or not strictly increasing, or no piece, raise ``Unusual``: read the log whole.
``paired`` makes such blocks from the two signals of a log when their times are equal."""

from __future__ import annotations

import queue
import threading
from contextlib import closing
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from fdi_audit.logs.align import GAP_FACTOR, REGULAR, jitter_warning, piece_warnings
from fdi_audit.logs.data import LogData
from fdi_audit.logs.step_stats import Plan, Steps
from fdi_audit.logs.stream_align import SharedTimeAligner
from fdi_audit.logs.timeline import Timeline

_NONE = np.empty(0)


class Unusual(Exception):
    """The blocks cannot be streamed with the whole-log path's exact results."""


def stream_shared(blocks: Callable[[], Iterator], sink_factory: Callable):
    """(plan, Steps, aligner, timeline, sink) of the pass whose plan held; a fresh sink
    (``sink_factory()``) per pass, see ``stream_align``."""
    plan = None
    for _ in range(2):
        sink = sink_factory()
        with closing(blocks()) as items:
            used, steps, aligner = _pass(items, plan, sink)
        if steps.n == 0:
            raise Unusual  # under two samples: the whole read says so
        plan = steps.plan()
        if aligner is not None and _holds(used, plan, steps):
            timeline: Timeline = aligner.finish()
            if not aligner.pieces:
                raise Unusual
            return plan, steps, aligner, timeline, sink
    raise Unusual  # pragma: no cover - the second pass has the exact plan


def _holds(used: Plan, exact: Plan, steps: Steps) -> bool:
    """True if a pass aligned with ``used`` made the samples ``exact`` would."""
    if (used.regular, used.ts) != (exact.regular, exact.ts):
        return False
    return exact.regular or steps.cuts_alike(used.limits, exact.limits)


def _pass(items: Iterator, plan: Plan | None, sink):
    """One pass: (plan used, Steps, aligner or None if it stopped feeding)."""
    steps = Steps()
    aligner, last, waiting, feeding = None, None, [], True
    for t, u, y in items:
        if not len(t):
            continue
        d = np.diff(t) if last is None else np.diff(np.concatenate(([last], t)))
        if not (np.isfinite(t).all() and (d > 0).all()):
            raise Unusual  # the whole-log path says what is wrong, and where
        steps.add(t, d)
        last = t[-1]
        if aligner is None:
            waiting.append((t, u, y))
            if steps.n:  # the plan of the first steps, unless known
                plan = plan or steps.plan()
                aligner = SharedTimeAligner(plan, sink)
                for block in waiting:
                    aligner.push(*block)
                waiting = []
            continue
        if feeding and plan.regular and d.size and not (
                abs(float(d.min()) - plan.ts) <= REGULAR * plan.ts
                and abs(float(d.max()) - plan.ts) <= REGULAR * plan.ts):
            feeding = False  # a gap or jitter: this pass cannot be right; read the steps on
        if feeding:
            aligner.push(t, u, y)
    return plan, steps, aligner if feeding else None


def log_of(path: Path, plan: Plan, stats, aligner, timeline: Timeline, t0: float) -> LogData:
    """The LogData (no arrays) of a streamed log: ``stats.jitter()``, the aligner's pieces,
    the warnings ``align`` gives; ``t0``: absolute time [s] of the first recorded sample."""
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


def feed_log(log: LogData, sink):
    """Feed the arrays of ``log``, piece by piece, to ``sink``; returns the sink."""
    for a, b in log.pieces:
        sink.start_piece(a)
        sink.feed(log.u[a:b], log.y[a:b])
        sink.end_piece()
    return sink


class NotShared(Exception):
    """Input and output are not at the same times: align them as two signals."""


def paired(items: Iterator, lookahead: int) -> Iterator:
    """(t, u, y) blocks of input and output at the same times (``align``'s "same") from
    (tu, u, ty, y) blocks (each signal in time order); raises NotShared at the first
    difference, Unusual if one signal runs more than ``lookahead`` samples ahead."""
    pending = [(_NONE, _NONE), (_NONE, _NONE)]  # unmatched (times, values) of u and y
    with closing(items):
        for tu, u, ty, y in items:
            (tu, u), (ty, y) = ((np.concatenate([t0, t]), np.concatenate([v0, v]))
                                for (t0, v0), (t, v) in zip(pending, ((tu, u), (ty, y))))
            m = min(len(tu), len(ty))
            if not np.array_equal(tu[:m], ty[:m]):
                raise NotShared
            if max(len(tu), len(ty)) - m > lookahead:
                raise Unusual
            pending = [(tu[m:], u[m:]), (ty[m:], y[m:])]
            if m:
                yield tu[:m], u[:m], y[:m]
    if len(pending[0][0]) or len(pending[1][0]):
        raise NotShared  # more samples of one signal than of the other


def prefetched(items: Iterator, depth: int = 2) -> Iterator:
    """``items`` made in a background thread, at most ``depth`` ahead (the MCAP stream: its
    kernels release the GIL while they decode, so decoding overlaps the consumer's work).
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
