"""``align`` block by block, for input and output recorded at the same timestamps (a CSV).

Given the ``Plan`` (sample time, regular or resampled, gap limits) the aligner turns blocks
of (t, u, y) into the same grid samples ``align`` makes from the whole arrays, with gaps
carried across block boundaries, and hands them to a ``sink``:

    sink.start_piece(start)   # a gap-free piece begins at output sample ``start``
    sink.feed(u, y)           # the piece's next samples, shape (m,) each
    sink.end_piece()

A run's grid points are emitted once the samples they are interpolated from have arrived;
the last samples of each block are carried into the next. Samples used as recorded that
are not exactly on the grid keep their recorded times (``timeline.OffGrid``)."""

from __future__ import annotations

import numpy as np

from fdi_audit.logs.align import grid, grid_count, sample_at
from fdi_audit.logs.step_stats import Plan
from fdi_audit.logs.timeline import OffGrid, Timeline

_EMPTY = np.empty(0)


class NullSink:
    """A sink that drops the samples (a pass that only reads)."""

    def start_piece(self, start: int) -> None:
        pass

    def feed(self, u: np.ndarray, y: np.ndarray) -> None:
        pass

    def end_piece(self) -> None:
        pass


class SharedTimeAligner:
    """Feed ``push(t, u, y)`` blocks (t: seconds since the first sample, strictly increasing
    across blocks), then ``finish()``. ``pieces``, ``dropped`` (runs under two samples) and
    the ``timeline`` describe the output."""

    def __init__(self, plan: Plan, sink):
        self.plan, self.sink = plan, sink
        self.t, self.u, self.y = _EMPTY, _EMPTY, _EMPTY  # carried samples
        self.n = 0  # output samples so far
        self.starts: list[int] = []
        self.firsts: list[float] = []
        self.pieces: list[tuple[int, int]] = []
        self.dropped = 0
        self.run_start: float | None = None  # grid time a of the current run
        self.j = 0  # next grid index of the current run
        self.off_grid = OffGrid()  # regular samples: the recorded times off the grid

    def push(self, t: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
        if self.plan.regular:
            self._push_regular(t, u, y)
            return
        carried = len(self.t)
        bt, bu, by = (np.concatenate([self.t, t]), np.concatenate([self.u, u]),
                      np.concatenate([self.y, y]))
        if self.run_start is None:
            self.run_start = float(bt[0])
        d = np.diff(bt[max(carried - 1, 0):])
        limits = self.plan.limits
        cuts = np.flatnonzero((d > limits.output) | (d > limits.input)) + max(carried - 1, 0)
        for i in cuts:  # a run ends at bt[i]; the next starts at bt[i + 1]
            self._end_run(float(bt[i]), bt, bu, by)
            self.run_start, self.j = float(bt[i + 1]), 0
        self._emit_ready(bt, bu, by)
        keep = max(int(np.searchsorted(bt, bt[-1] - self.plan.ts)) - 1, 0)
        self.t, self.u, self.y = bt[keep:], bu[keep:], by[keep:]

    def _emit_ready(self, bt, bu, by) -> None:
        """Emit the current run's grid points whose samples have all arrived."""
        a, ts, last = self.run_start, self.plan.ts, float(bt[-1])
        top = grid_count(a, last, ts) - 1  # never past the run's own count (monotone in b)
        if top < 1:  # the run may still turn out too short to be a piece
            return
        g = grid(a, ts, self.j, top + 1)
        self._emit(g[: np.count_nonzero(g + 1e-6 * ts < last)], bt, bu, by)  # a prefix: g rises

    def _end_run(self, b: float, bt, bu, by) -> None:
        k = grid_count(self.run_start, b, self.plan.ts)
        if k < 2:
            self.dropped += 1
            return
        self._emit(grid(self.run_start, self.plan.ts, self.j, k, end=b), bt, bu, by)
        self._end_piece()

    def _emit(self, g: np.ndarray, bt, bu, by) -> None:
        if not g.size:
            return
        if self.j == 0:
            self._start_piece(self.run_start)
        uk, yk = sample_at(g, self.plan.ts, bt, bu, bt, by)
        self.sink.feed(uk, yk)
        self.j += len(g)
        self.n += len(g)

    def _start_piece(self, first: float) -> None:
        self.starts.append(self.n)
        self.firsts.append(first)
        self.sink.start_piece(self.n)

    def _end_piece(self) -> None:
        self.pieces.append((self.starts[-1], self.n))
        self.sink.end_piece()

    def _push_regular(self, t, u, y) -> None:
        if not self.starts:
            self._start_piece(float(t[0]))
        first = self.firsts[0]
        on_grid = (first + self.plan.ts * np.arange(self.n, self.n + len(t))) - first
        self.off_grid.add(self.n, t - first, on_grid)
        self.sink.feed(u, y)
        self.n += len(t)

    def finish(self) -> Timeline:
        """Close the last run / piece; the timeline of all output samples."""
        if self.plan.regular:
            if self.starts:
                self._end_piece()
        elif self.run_start is not None:
            self._end_run(float(self.t[-1]), self.t, self.u, self.y)
        origin = self.firsts[0] if self.firsts else 0.0
        return Timeline(np.array(self.starts, dtype=np.int64), np.array(self.firsts),
                        self.plan.ts, self.n, origin, self.off_grid or None)
