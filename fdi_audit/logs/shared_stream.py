"""Stream blocks of samples whose input and output share their timestamps into a sink, on
the grid ``align`` would choose from the whole log (the CSV and the MCAP streams).

``stream_shared(blocks, sink_factory)`` calls ``blocks()`` for each pass; it yields
(t, u, y) blocks, shape (m,) each, t in seconds since the first sample. As ``csv_stream``
does, a pass runs with the plan guessed from the first block and accumulates the exact step
statistics; if they give another plan, the log is streamed again with it (at most
``MAX_PASSES``). Anything the passes cannot vouch for (times not finite or not strictly
increasing, an exact median lost, no piece) raises ``Unusual``: read the log whole.
``paired`` makes such blocks from the two signals of a log when their times are equal."""

from __future__ import annotations

from contextlib import closing
from typing import Callable, Iterator

import numpy as np

from fdi_audit.logs.step_stats import MedianLost, Plan, StepStats, limits_of
from fdi_audit.logs.stream_align import SharedTimeAligner
from fdi_audit.logs.timeline import Timeline

MAX_PASSES = 3
_NONE = np.empty(0)


class Replan(Exception):
    """A pass stopped early: its plan cannot hold; ``plan`` is the better guess."""

    def __init__(self, plan: Plan):
        self.plan = plan


def _guess(d: np.ndarray) -> Plan:
    """The plan of a log whose steps were the first block's ``d``."""
    stats = StepStats(limits_of(float(np.median(d))))
    stats.add(d)
    return stats.plan()


class Unusual(Exception):
    """The blocks cannot be streamed with the whole-log path's exact results."""


def stream_shared(blocks: Callable[[], Iterator], sink_factory: Callable):
    """(plan, StepStats, aligner, timeline, sink) of the pass whose plan held; a fresh sink
    (``sink_factory()``) per pass, see ``stream_align``."""
    plan = None
    for _ in range(MAX_PASSES):
        sink = sink_factory()
        try:
            with closing(blocks()) as items:
                used, stats, aligner, timeline = _pass(items, plan, sink)
            plan = stats.plan()
            if stats.exact() and plan.same_grid(used):
                return plan, stats, aligner, timeline, sink
        except Replan as replan:
            plan = replan.plan
        except MedianLost:
            raise Unusual from None
    raise Unusual  # the plan did not settle


def _pass(items: Iterator, plan: Plan | None, sink):
    """One pass: (plan used, StepStats, aligner, timeline)."""
    stats = aligner = last = None
    for t, u, y in items:
        d = np.diff(t if last is None else np.concatenate([[last], t]))
        if not (np.isfinite(t).all() and (d > 0).all()):
            raise Unusual  # the whole-log path says what is wrong, and where
        if stats is None:
            if d.size == 0:
                raise Unusual
            plan = plan or _guess(d)
            stats, aligner = StepStats(plan.limits), SharedTimeAligner(plan, sink)
        stats.add(d)
        if plan.regular and not stats.regular(plan.ts):
            raise Replan(stats.plan())  # a gap or jitter: this pass cannot be right
        aligner.push(t, u, y)
        last = t[-1]
    if aligner is None:
        raise Unusual
    timeline: Timeline = aligner.finish()
    if not aligner.pieces:
        raise Unusual
    return plan, stats, aligner, timeline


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
