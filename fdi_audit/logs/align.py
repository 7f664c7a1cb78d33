"""The one aligner: input and output samples, taken at their own times, onto one uniform
grid, block by block into a sink; a whole log is the stream of one block.

Input u is a held command: zero-order hold. Output y is interpolated linearly. The sample
time is the mean output step within the gap-free runs, a step within ``REGULAR`` of k >= 2
median steps (k - 1 dropped samples) counted as k periods (to 9 digits; the median step
gives the gap limits), unless given: so neither periodic jitter nor dropped samples bias it. A step longer than ``GAP_FACTOR`` sample times (in either
signal) is a gap: the log is split into pieces and nothing is interpolated across it. When
u and y share regular timestamps (every step within ``REGULAR`` of one median step, or of
two: a dropped sample) the samples are used as they are, without resampling, and each
dropped sample is filled in (u held, y the mean of its neighbours): resampling a jittered
log would mix every sample with its neighbours, filling touches one sample per drop.

The grid needs statistics of the whole log (``Stats``), so ``stream_aligned`` reads the
blocks up to twice: shared timestamps align with the plan of the first block's steps and
check at the end that the whole log's plan is the same (else the second pass aligns with
it); input and output at their own times are read once for the plan, then aligned. A sink
takes the grid samples:

    sink.start_piece(start)   # a gap-free piece begins at output sample ``start``
    sink.feed(u, y)           # the piece's next samples, shape (m,) each
    sink.end_piece()

A run's grid point is emitted once both signals have samples past it; each signal keeps
only its samples from the one before the next grid point on."""

from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from fdi_audit.errors import LogDataError
from fdi_audit.logs.data import LogData
from fdi_audit.logs.step_stats import Steps
from fdi_audit.logs.timeline import OffGrid, Timeline

REGULAR = 0.25  #: relative step deviation below which shared timestamps are used as they are
GAP_FACTOR = 3.0

_EMPTY = np.empty(0)


class Unusual(Exception):
    """The blocks cannot be aligned as given (times not finite or not strictly increasing):
    the caller's whole read says what is wrong, and where."""


class TooFew(Unusual):
    """A signal has too few samples to infer the sample time."""


class NoPiece(Unusual):
    """No run of the two signals overlaps for two grid points; ``spans``: ((first, last)
    time of the input, of the output) [s]."""

    def __init__(self, spans):
        super().__init__()
        self.spans = spans

    def message(self, source: str) -> str:
        (u0, u1), (y0, y1) = self.spans
        return (f"input and output of {source} do not overlap in time (input {u0:.6g}..{u1:.6g} "
                f"s, output {y0:.6g}..{y1:.6g} s); pick an input and output recorded together")


@dataclass(frozen=True)
class Plan:
    """How the samples go onto the grid: ``regular`` (shared timestamps used as recorded) or
    resampled on a grid of step ``ts`` [s], split where an output step exceeds ``limit_y``
    or an input step ``limit_u`` [s]."""

    regular: bool
    ts: float
    limit_y: float
    limit_u: float


def _digits9(x: float) -> float:
    return float(f"{x:.9g}")


class Stats:
    """The steps of both signals (one ``Steps`` if they share their timestamps), every time
    kept exactly and compactly; ``plan()`` and ``jitter()`` are those of the whole log."""

    def __init__(self, shared: bool):
        self.shared = shared
        self.y = Steps()
        self.u = self.y if shared else Steps()
        self.spans: list[list[float] | None] = [None, None]  # (first, last) of u, y

    def add(self, tu, du, ty, dy) -> None:
        """Times of each signal and their steps (> 0, seconds), as ``Steps.add``."""
        self.y.add(ty, dy)
        if not self.shared:
            self.u.add(tu, du)
        for i, t in enumerate((tu, ty)):
            if len(t):
                span = self.spans[i]
                self.spans[i] = [float(t[0]) if span is None else span[0], float(t[-1])]

    def ready(self) -> bool:
        """True once the output has a step and the input a sample."""
        return self.y.n > 0 and self.spans[0] is not None

    def plan(self, sample_time: float | None = None) -> Plan:
        median = self.y.median()
        ts = sample_time or _digits9(median)
        limit_y = GAP_FACTOR * ts
        limit_u = GAP_FACTOR * max(ts, self.u.median() if self.u.n else ts)
        if sample_time:
            return Plan(False, ts, limit_y, limit_u)
        if self.shared and on_grid_or_dropped(self.y, ts):
            return Plan(True, ts, limit_y, limit_u)
        total = periods = 0.0  # the mean period within runs: unbiased by jitter and drops
        for d in self.y.steps():
            d = d[d <= limit_y]
            total += float(np.sum(d))
            ratio = d / median
            k = np.rint(ratio)
            periods += float(np.sum(np.where((k >= 2) & (np.abs(ratio - k) <= REGULAR), k, 1.0)))
        mean = _digits9(total / periods) if periods else 0.0
        return Plan(False, mean or ts, limit_y, limit_u)

    def holds(self, used: Plan, exact: Plan) -> bool:
        """True if a pass aligned with ``used`` made the samples ``exact`` would."""
        if (used.regular, used.ts) != (exact.regular, exact.ts):
            return False
        if exact.regular:
            return True
        if self.shared:  # a step splits where it exceeds either limit
            return self.y.cuts_alike(min(used.limit_y, used.limit_u),
                                     min(exact.limit_y, exact.limit_u))
        return (self.y.cuts_alike(used.limit_y, exact.limit_y)
                and self.u.cuts_alike(used.limit_u, exact.limit_u))

    def jitter(self, sample_time: float | None = None, regular: bool = False) -> dict:
        """{"output"|"input": {"median_step", "std", "max_dev"} [s]}: each signal's steps
        about their own mean, steps over GAP_FACTOR * max(sample time, own median) left out
        (sample time: given, or the output's median step to 9 digits); with ``regular``
        (samples used as recorded) the steps over a dropped sample too."""
        ts = sample_time or (_digits9(self.y.median()) if self.y.n else 0.0)
        factor = 1 + REGULAR if regular else GAP_FACTOR
        out = self.y.jitter(lambda median: factor * max(ts, median))
        if self.shared:
            return {"output": out, "input": dict(out)}
        return {"output": out, "input": self.u.jitter(lambda median: GAP_FACTOR * max(ts, median))}


def regular_steps(d: np.ndarray, ts: float) -> bool:
    """True if every step of ``d`` [s] is within REGULAR of one sample time ``ts`` or two (a
    dropped sample)."""
    return bool(np.all((np.abs(d - ts) <= REGULAR * ts) | (np.abs(d - 2 * ts) <= REGULAR * ts)))


def on_grid_or_dropped(steps: Steps, ts: float) -> bool:
    """``regular_steps`` of all of a signal's steps (its extremes decide most logs)."""
    if not (abs(steps.lo - ts) <= REGULAR * ts and steps.hi <= (2 + REGULAR) * ts):
        return False
    return steps.hi <= (1 + REGULAR) * ts or all(regular_steps(d, ts) for d in steps.steps())


def grid_count(a: float, b: float, ts: float) -> int:
    """Number of grid points of step ``ts`` from ``a`` that a run [a, b] [s] holds (the
    last one may still fall a rounding error past b, see ``grid``)."""
    return int(np.floor((b - a) / ts + 1e-9)) + 1


def grid(a: float, ts: float, j0: int, j1: int, end: float | None = None) -> np.ndarray:
    """Grid points j0..j1-1 of a run starting at ``a`` [s], without those past ``end``."""
    g = a + ts * np.arange(j0, j1)
    return g if end is None else g[g <= end + 1e-12 * max(abs(end), 1.0)]


def sample_at(g: np.ndarray, ts: float, tu, u, ty, y) -> tuple[np.ndarray, np.ndarray]:
    """u (held) and y (interpolated) at grid times ``g``; the samples ``tu``, ``ty`` must
    reach past g (by 1e-6 ts for u)."""
    iu = np.clip(np.searchsorted(tu, g + 1e-6 * ts, side="right") - 1, 0, len(tu) - 1)
    return u[iu], np.interp(g, ty, y)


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
        if carried:
            self.t, self.v = np.concatenate([self.t, t]), np.concatenate([self.v, v])
        else:
            self.t, self.v = t, v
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


class Aligner:
    """Feed ``push(tu, u, ty, y)`` blocks (seconds, strictly increasing across blocks;
    either side may be empty; with a regular plan tu is ty), then ``finish()``; ``pieces``,
    ``dropped`` (runs under two grid points) and the ``timeline`` describe the output."""

    def __init__(self, plan: Plan, sink):
        self.plan, self.sink = plan, sink
        self.u, self.y = _Side(plan.limit_u), _Side(plan.limit_y)
        self.n = 0
        self.starts: list[int] = []
        self.firsts: list[float] = []
        self.pieces: list[tuple[int, int]] = []
        self.dropped = 0
        self.lo: float | None = None  # start of the intersected run being emitted
        self.j = 0                    # its next grid index
        self.off_grid = OffGrid()     # regular samples: the recorded times off the grid
        self.last: tuple[float, float, float] | None = None  # regular: the last (t, u, y) fed
        self.filled = 0               # regular: dropped samples filled in

    def push(self, tu, u, ty, y) -> None:
        if self.plan.regular:
            return self._push_regular(ty, u, y)
        self.u.push(tu, u)
        self.y.push(ty, y)
        self._advance(final=False)

    def finish(self) -> Timeline:
        """Close the open runs / piece; the timeline of all output samples."""
        if self.plan.regular:
            if self.starts:
                self._end_piece()
        else:
            for side in (self.u, self.y):
                if side.open is not None:
                    side.ended.append((side.open, side.last))
                    side.open = None
            self._advance(final=True)
        origin = self.firsts[0] if self.firsts else 0.0
        return Timeline(np.array(self.starts, dtype=np.int64), np.array(self.firsts),
                        self.plan.ts, self.n, origin, self.off_grid or None)

    def _push_regular(self, t, u, y) -> None:
        if not len(t):
            return
        if not self.starts:
            self._start_piece(float(t[0]))
        first, ts = self.firsts[0], self.plan.ts
        rel = t - first
        before = np.diff(t, prepend=t[0] if self.last is None else self.last[0])
        after = np.flatnonzero(before > (1 + REGULAR) * ts)  # a sample was dropped before these
        if after.size:  # fill each: u held, y the mean of its neighbours, its time on the grid
            u_prev = np.concatenate(([self.last[1]] if self.last else [], u))[after - (self.last is None)]
            y_prev = np.concatenate(([self.last[2]] if self.last else [], y))[after - (self.last is None)]
            u, y = np.insert(u, after, u_prev), np.insert(y, after, (y_prev + y[after]) / 2)
            rel = np.insert(rel, after, np.nan)
            self.filled += after.size
        self.last = (float(t[-1]), float(u[-1]), float(y[-1]))
        on_grid = (first + ts * np.arange(self.n, self.n + len(rel))) - first
        rel = np.where(np.isnan(rel), on_grid, rel)
        self.off_grid.add(self.n, rel, on_grid)
        self.sink.feed(u, y)
        self.n += len(rel)

    def _advance(self, final: bool) -> None:
        """Intersect the runs of both signals as far as known, emitting grid points."""
        while True:
            ry, ru = self.y.run(), self.u.run()
            if ry is None or ru is None:
                break
            lo = max(ry[0], ru[0])
            if self.lo != lo:
                self.lo, self.j = lo, 0
            by, bu = ry[1], ru[1]
            if by is not None and (bu is not None or by < self.u.last):
                # the y run ends first (or both end): advance y if by < bu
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
        self._end_piece()

    def _emit_ready(self, lo: float, last: float) -> None:
        """Emit the current run's grid points before ``last`` (both signals reach past)."""
        ts = self.plan.ts
        top = grid_count(lo, last, ts) - 1  # never past the run's own count (monotone in b)
        if top < 1:  # the run may still turn out too short to be a piece
            return
        g = grid(lo, ts, self.j, top + 1)
        self._emit(lo, g[: np.count_nonzero(g + 1e-6 * ts < last)])  # a prefix: g rises

    def _emit(self, lo: float, g: np.ndarray) -> None:
        if not g.size:
            return
        if self.j == 0:
            self._start_piece(lo)
        uk, yk = sample_at(g, self.plan.ts, self.u.t, self.u.v, self.y.t, self.y.v)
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


@dataclass
class Streamed:
    """What ``stream_aligned`` made: the plan, the whole log's ``Stats``, the aligner (its
    pieces), the timeline of the samples and the sink that took them."""

    plan: Plan
    stats: Stats
    aligner: Aligner
    timeline: Timeline
    sink: object


def stream_aligned(blocks: Callable[[], Iterator], sink_factory: Callable, shared: bool,
                   sample_time: float | None = None) -> Streamed:
    """Align the (tu, u, ty, y) blocks ``blocks()`` yields (each call a new pass; tu is ty
    if ``shared``) into a fresh sink per aligning pass (``sink_factory()``). Raises
    ``TooFew`` (no output step or no input sample), ``NoPiece``, or ``Unusual``."""
    plan, stats = None, None
    for _ in range(2):
        exact = plan is not None
        sink = sink_factory() if exact or shared else None  # own times: a pass only reads
        with closing(blocks()) as items:
            used, got, aligner = _pass(items, plan, sink, None if exact else Stats(shared),
                                       sample_time)
        if not exact:
            stats = got
            if not stats.ready():
                raise TooFew
            plan = stats.plan(sample_time)
        if aligner is not None and (exact or stats.holds(used, plan)):
            timeline = aligner.finish()
            if not aligner.pieces:
                raise NoPiece(stats.spans)
            return Streamed(plan, stats, aligner, timeline, sink)
    raise Unusual  # pragma: no cover - the second pass has the exact plan


def _pass(items: Iterator, plan: Plan | None, sink, stats: Stats | None, sample_time):
    """One pass: (plan used, Stats or None, aligner or None if it did not feed ``sink``)."""
    aligner, waiting, feeding = None, [], sink is not None
    last: list = [None, None]
    for block in items:
        tu, u, ty, y = block
        if not (len(tu) or len(ty)):
            continue
        dy = _steps(ty, last, 1)
        d = (dy if tu is ty else _steps(tu, last, 0), dy)
        if stats is not None:
            stats.add(tu, d[0], ty, d[1])
        if not feeding:
            continue
        if aligner is None:
            waiting.append(block)
            if plan is None and stats.ready():  # the plan of the first steps, unless known
                plan = stats.plan(sample_time)
            if plan is not None:
                aligner = Aligner(plan, sink)
                for b in waiting:
                    aligner.push(*b)
                waiting = []
            continue
        if plan.regular and dy.size and not regular_steps(dy, plan.ts):
            feeding = False  # a gap or jitter: this pass cannot be right; read the steps on
            continue
        aligner.push(tu, u, ty, y)
    return plan, stats, aligner if feeding else None


def _steps(t: np.ndarray, last: list, i: int) -> np.ndarray:
    """The steps up to times ``t`` of signal ``i`` from its last time ``last[i]``; raises
    Unusual unless they are finite and > 0."""
    if not len(t):
        return _EMPTY
    d = np.diff(t) if last[i] is None else np.diff(np.concatenate(([last[i]], t)))
    if not (np.isfinite(t).all() and (d > 0).all()):
        raise Unusual
    last[i] = t[-1]
    return d


class NullSink:
    """A sink that drops the samples (a pass that only reads)."""

    def start_piece(self, start: int) -> None:
        pass

    def feed(self, u: np.ndarray, y: np.ndarray) -> None:
        pass

    def end_piece(self) -> None:
        pass


class Collect(NullSink):
    """A sink that keeps the samples: ``arrays()`` -> (u, y), shape (n,) each."""

    def __init__(self):
        self.u: list[np.ndarray] = []
        self.y: list[np.ndarray] = []

    def feed(self, u: np.ndarray, y: np.ndarray) -> None:
        self.u.append(u)
        self.y.append(y)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return tuple(x[0] if len(x) == 1 else np.concatenate(x) if x else _EMPTY
                     for x in (self.u, self.y))


def feed_log(log: LogData, sink):
    """Feed the arrays of ``log``, piece by piece, to ``sink``; returns the sink."""
    for a, b in log.pieces:
        sink.start_piece(a)
        sink.feed(log.u[a:b], log.y[a:b])
        sink.end_piece()
    return sink


def collected(log: LogData, sink: Collect) -> LogData:
    """``log`` (streamed into ``sink``) with its arrays: ``t`` from its timeline."""
    log.u, log.y = sink.arrays()
    log.t = log.timeline.at(np.arange(len(log), dtype=np.int64))
    log.timeline = None
    return log


def jitter_warning(max_dev: float, ts: float, source: str) -> list[str]:
    rel = max_dev / ts
    if rel > 0.05:
        return [f"{source}: timestamps jitter by up to {100 * rel:.0f} % of the sample time "
                f"{ts:.6g} s; samples used as recorded"]
    return []


def piece_warnings(pieces: int, dropped: int, source: str) -> list[str]:
    out = []
    if pieces > 1:
        out.append(f"{source} has {pieces - 1} gap(s) longer than {GAP_FACTOR:g} sample times; "
                   f"analysed as {pieces} separate pieces")
    if dropped:
        out.append(f"{source}: {dropped} stretch(es) of under two samples between gaps were "
                   f"dropped")
    return out


def log_of(path: Path, s: Streamed, t0: float, sample_time: float | None = None,
           breaks: int = 0) -> LogData:
    """The LogData (no arrays, ``timeline`` set) of a streamed log: its pieces, jitter and
    the warnings of its alignment; ``t0``: absolute time [s] of the time origin of the
    blocks; ``breaks``: gaps the caller put between episodes (not counted as gaps)."""
    jitter = s.stats.jitter(sample_time, s.plan.regular)
    source = path.name
    if s.plan.regular:
        warnings = jitter_warning(jitter["output"]["max_dev"], s.plan.ts, source)
        if s.aligner.filled:
            warnings.append(f"{source}: {s.aligner.filled} dropped sample(s) filled in (input held, "
                            "output the mean of its neighbours)")
    else:
        warnings = piece_warnings(len(s.aligner.pieces) - breaks, s.aligner.dropped, source)
    return LogData(str(path), None, None, None, s.plan.ts, t0 + s.timeline.origin, "",
                   pieces=s.aligner.pieces, jitter=jitter, warnings=warnings,
                   timeline=s.timeline)


def one_block(*arrays) -> Callable[[], Iterator]:
    """``blocks`` for ``stream_aligned`` of one block, the whole log."""
    def blocks():
        yield arrays
    return blocks


def align(path: Path, tu: np.ndarray, u: np.ndarray, ty: np.ndarray, y: np.ndarray, t0: float,
          sample_time: float | None = None, breaks: int = 0) -> LogData:
    """The LogData (with arrays) of u at ``tu`` and y at ``ty`` (strictly increasing, seconds
    since ``t0`` [s], shape (n_u,), (n_y,)): the stream of one block, collected."""
    source = path.name
    if len(ty) < 2 or len(tu) < 1:
        raise LogDataError(f"{source} has {len(ty)} output and {len(tu)} input sample(s), too "
                           f"few to infer the sample time; record a longer log")
    shared = tu is ty or (len(tu) == len(ty) and np.array_equal(tu, ty))
    try:
        s = stream_aligned(one_block(ty if shared else tu, u, ty, y), Collect, shared,
                           sample_time)
    except NoPiece as e:
        raise LogDataError(e.message(source)) from None
    except Unusual:
        raise LogDataError(f"the output timestamps of {source} do not advance; check --time") \
            from None
    return collected(log_of(path, s, t0, sample_time, breaks), s.sink)
