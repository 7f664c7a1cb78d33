"""``align`` block by block for input and output recorded at their own times (two topics).

``align`` puts such logs on a grid of step ``ts`` (the mean output step within runs), split
where either signal has a gap: output steps above ``limits_y.output``, input steps above
``limit_u`` (``PairPlan``). The plan needs statistics of the whole log (``PairStats``: the
steps of both signals, kept exactly), so a caller streams once to learn it and once to align
with it.

``stream_pair(blocks, sink_factory)`` runs those two passes. ``PairAligner(plan, sink)``'s
``push(tu, u, ty, y)`` takes blocks of each signal (seconds since the first sample,
strictly increasing across blocks; either may be empty) and feeds the sink
(``stream_align``) the grid samples ``align`` makes: a run's grid point is emitted once
both signals have samples past it, and a run of the intersection ends once both sides know
where it ends. Each signal keeps only its samples from the one before the next grid point
on (plus what has not yet been aligned, bounded by the caller's lookahead)."""

from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass

import numpy as np

from fdi_audit.logs.align import GAP_FACTOR, grid, grid_count, sample_at
from fdi_audit.logs.shared_stream import Unusual
from fdi_audit.logs.step_stats import Below, Limits, Steps, limits_of
from fdi_audit.logs.timeline import Timeline

_EMPTY = np.empty(0)


@dataclass(frozen=True)
class PairPlan:
    """Grid step ``ts`` [s]; the output's gap and jitter limits (``limits_y``, see
    ``step_stats.Limits``) and the input's gap limit ``limit_u`` [s]."""

    ts: float
    limits_y: Limits
    limit_u: float


class PairStats:
    """The steps of both signals, every time kept exactly and compactly (``Steps``): ``plan()``
    and ``jitter()`` are ``align``'s of the whole log."""

    def __init__(self) -> None:
        self.u, self.y = Steps(), Steps()

    def add(self, tu: np.ndarray, du: np.ndarray, ty: np.ndarray, dy: np.ndarray) -> None:
        """Times of each signal and their steps (> 0, seconds), as ``Steps.add``."""
        self.u.add(tu, du)
        self.y.add(ty, dy)

    def plan(self) -> PairPlan:
        """The plan of the whole log; Unusual if a signal has no step."""
        if not (self.u.n and self.y.n):
            raise Unusual  # under two samples of one signal: the whole read says what to do
        median = self.y.median()
        out = Below(limits_of(median).output)
        for d in self.y.steps():
            out.add(d)
        return _plan(median, self.u.median(), out.sum / out.n if out.n else 0.0)

    def jitter(self) -> dict:
        """``align``'s jitter of both signals (the input's about the output's step)."""
        ts = float(f"{self.y.median():.9g}")
        return {"output": self.y.jitter(), "input": self.u.jitter(ts)}


def _plan(median_y: float, median_u: float, mean_y: float) -> PairPlan:
    """align's plan from the exact median steps and the mean output step within runs [s]."""
    limits = limits_of(median_y)
    ts0 = float(f"{median_y:.9g}")
    return PairPlan(float(f"{mean_y:.9g}") or ts0, limits, GAP_FACTOR * max(ts0, median_u))


def stream_pair(blocks, sink_factory):
    """(grid step, PairStats, PairAligner, timeline, sink) of input and output at their own
    times: one pass that only reads (its steps give the exact plan), then the pass that
    aligns into a fresh sink."""
    stats = PairStats()
    _pair_pass(blocks(), stats, None)
    plan = stats.plan()
    sink = sink_factory()
    aligner = PairAligner(plan, sink)
    timeline = _pair_pass(blocks(), None, aligner)
    if not aligner.pieces:
        raise Unusual
    return plan.ts, stats, aligner, timeline, sink


def _pair_pass(items, stats: PairStats | None, aligner: PairAligner | None):
    """Feed (tu, u, ty, y) blocks to ``stats`` or ``aligner``; the aligner's timeline or None."""
    last = [None, None]
    with closing(items):
        for tu, u, ty, y in items:
            steps = []
            for i, t in enumerate((tu, ty)):
                d = np.diff(t if last[i] is None or not len(t) else np.r_[last[i], t])
                if not (np.isfinite(t).all() and (d > 0).all()):
                    raise Unusual  # the whole read says what is wrong, and where
                steps.append(d)
                last[i] = t[-1] if len(t) else last[i]
            if stats is not None:
                stats.add(tu, steps[0], ty, steps[1])
            if aligner is not None:
                aligner.push(tu, u, ty, y)
    return None if aligner is None else aligner.finish()


class _Side:
    """One signal: its carried samples, the runs that have ended and the open one."""

    def __init__(self, limit: float):
        self.limit = limit
        self.t, self.v = _EMPTY, _EMPTY
        self.ended: list[tuple[float, float]] = []
        self.open: float | None = None  # start of the open run

    def push(self, t: np.ndarray, v: np.ndarray) -> None:
        if not len(t):
            return
        carried = len(self.t)
        self.t, self.v = np.concatenate([self.t, t]), np.concatenate([self.v, v])
        if self.open is None:
            self.open = float(self.t[0])
        lo = max(carried - 1, 0)
        for i in (np.flatnonzero(np.diff(self.t[lo:]) > self.limit) + lo).tolist():
            self.ended.append((self.open, float(self.t[i])))
            self.open = float(self.t[i + 1])

    @property
    def last(self) -> float:
        return float(self.t[-1])

    def run(self) -> tuple[float, float | None] | None:
        """(start, end or None if still open) of the earliest run not yet intersected."""
        if self.ended:
            return self.ended[0]
        return None if self.open is None else (self.open, None)

    def trim(self, frontier: float) -> None:
        """Drop the samples before the last one at or before ``frontier``."""
        k = max(int(np.searchsorted(self.t, frontier, side="right")) - 1, 0)
        self.t, self.v = self.t[k:], self.v[k:]


class PairAligner:
    """Feed ``push(tu, u, ty, y)`` blocks, then ``finish()``; ``pieces``, ``dropped`` (runs
    under two samples) and the ``timeline`` describe the output (as ``align``'s)."""

    def __init__(self, plan: PairPlan, sink):
        self.plan, self.sink = plan, sink
        self.u, self.y = _Side(plan.limit_u), _Side(plan.limits_y.output)
        self.n = 0
        self.starts: list[int] = []
        self.firsts: list[float] = []
        self.pieces: list[tuple[int, int]] = []
        self.dropped = 0
        self.lo: float | None = None  # start of the intersected run being emitted
        self.j = 0                    # its next grid index

    def push(self, tu, u, ty, y) -> None:
        self.u.push(tu, u)
        self.y.push(ty, y)
        self._advance(final=False)

    def finish(self) -> Timeline:
        """Close the open runs; the timeline of all output samples."""
        for side in (self.u, self.y):
            if side.open is not None:
                side.ended.append((side.open, side.last))
                side.open = None
        self._advance(final=True)
        origin = self.firsts[0] if self.firsts else 0.0
        return Timeline(np.array(self.starts, dtype=np.int64), np.array(self.firsts),
                        self.plan.ts, self.n, origin)

    def _advance(self, final: bool) -> None:
        """Intersect the runs as far as known (``align._intersect``), emitting grid points."""
        while True:
            ry, ru = self.y.run(), self.u.run()
            if ry is None or ru is None:
                break
            lo = max(ry[0], ru[0])
            if self.lo != lo:
                self.lo, self.j = lo, 0
            by, bu = ry[1], ru[1]
            if by is not None and (bu is not None or by < self.u.last):
                # the y run ends first (or both end): as _intersect, advance y if by < bu
                hi = by if bu is None else min(by, bu)
                self._end_run(lo, hi)
                (self.y if bu is None or by < bu else self.u).ended.pop(0)
            elif bu is not None and bu < self.y.last:
                self._end_run(lo, bu)
                self.u.ended.pop(0)
            else:
                ends = [b for b in (by, bu) if b is not None]
                self._emit_ready(lo, min([self.u.last, self.y.last] + ends))
                break
        if not final:
            self._trim()

    def _end_run(self, lo: float, hi: float) -> None:
        self.lo = None
        if hi < lo:
            return  # the runs do not overlap
        k = grid_count(lo, hi, self.plan.ts)
        if k < 2:
            self.dropped += 1
            return
        self._emit(lo, grid(lo, self.plan.ts, self.j, k, end=hi))
        self.pieces.append((self.starts[-1], self.n))
        self.sink.end_piece()

    def _emit_ready(self, lo: float, last: float) -> None:
        """Emit the current run's grid points before ``last`` (both signals reach past)."""
        ts = self.plan.ts
        top = grid_count(lo, last, ts) - 1
        if top < 1:  # the run may still turn out too short to be a piece
            return
        g = grid(lo, ts, self.j, top + 1)
        self._emit(lo, g[: np.count_nonzero(g + 1e-6 * ts < last)])

    def _emit(self, lo: float, g: np.ndarray) -> None:
        if not g.size:
            return
        if self.j == 0:
            self.starts.append(self.n)
            self.firsts.append(lo)
            self.sink.start_piece(self.n)
        uk, yk = sample_at(g, self.plan.ts, self.u.t, self.u.v, self.y.t, self.y.v)
        self.sink.feed(uk, yk)
        self.j += len(g)
        self.n += len(g)

    def _trim(self) -> None:
        """Keep what the next grid point (or the next run) needs of each signal."""
        ts = self.plan.ts
        for side, shift in ((self.y, 0.0), (self.u, 1e-6 * ts)):
            run = side.run()
            if run is None:
                continue
            frontier = run[0]
            if self.lo is not None:
                frontier = max(frontier, float(grid(self.lo, ts, self.j, self.j + 1)[0]))
            side.trim(frontier + shift)
