"""Statistics of a log's time steps: what ``align`` computes from the whole array of steps
(median, mean within runs, jitter), for a stream.

``Steps`` keeps every time of shared timestamps (exactly, in a few bytes each) and derives
the plan from all their steps at the end of a pass (the CSV and the one-topic MCAP
streams). ``StepStats`` accumulates them in bounded memory for input and output at their
own times (``pair_align``): the median is exact while the values near the running median
are kept (at most ``capacity`` distinct ones), those far below or above are only counted;
a stream whose median leaves the kept values (its rate changes a lot part-way) raises
``MedianLost``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from fdi_audit.logs.align import GAP_FACTOR, REGULAR
from fdi_audit.logs.timeline import decode, encode

_BINS = 16  #: log2 of the bins of a histogram of the steps' bit patterns (``Steps``)


class MedianLost(Exception):
    """The exact median is no longer among the kept values."""


class ExactMedian:
    """``numpy.median`` of all values added (floats, shape (m,) per ``add``)."""

    def __init__(self, capacity: int = 1 << 16):
        self.capacity = capacity
        self.values = np.empty(0)  # sorted distinct kept values
        self.counts = np.empty(0, dtype=np.int64)
        self.lo, self.hi = -np.inf, np.inf  # values outside [lo, hi] are only counted
        self.below = self.above = 0

    @property
    def n(self) -> int:
        return self.below + int(self.counts.sum()) + self.above

    def add(self, x: np.ndarray) -> "ExactMedian":
        low, high = x < self.lo, x > self.hi
        self.below += int(low.sum())
        self.above += int(high.sum())
        x = x[~(low | high)]
        if self.values.size:
            i = np.minimum(np.searchsorted(self.values, x), self.values.size - 1)
            hit = self.values[i] == x
            self.counts += np.bincount(i[hit], minlength=self.values.size)
            x = x[~hit]
        if x.size:
            v, c = np.unique(np.concatenate([self.values, x]), return_counts=True)
            old = np.isin(v, self.values, assume_unique=True)
            c[old] += self.counts - 1
            self.values, self.counts = v, c
        if self.values.size > self.capacity:
            self._shrink()
        return self

    def _shrink(self) -> None:
        """Keep the capacity / 2 distinct values around the current median rank."""
        n = self.n
        cum = np.cumsum(self.counts)
        mid = int(np.searchsorted(cum, (n - 1) // 2 - self.below, side="right"))
        half = self.capacity // 4
        a, b = max(mid - half, 0), min(mid + half, self.values.size)
        self.below += int(self.counts[:a].sum())
        self.above += int(self.counts[b:].sum())
        if a > 0:
            self.lo = float(np.nextafter(self.values[a - 1], np.inf))
        if b < self.values.size:
            self.hi = float(np.nextafter(self.values[b], -np.inf))
        self.values, self.counts = self.values[a:b], self.counts[a:b]

    def median(self) -> float:
        n = self.n
        ranks = np.array([(n - 1) // 2, n // 2]) - self.below
        cum = np.cumsum(self.counts)
        if n == 0 or ranks[0] < 0 or ranks[1] >= (cum[-1] if cum.size else 0):
            raise MedianLost
        mid = self.values[np.searchsorted(cum, ranks, side="right")]
        return float(np.mean(mid[:1] if n % 2 else mid))


@dataclass(frozen=True)
class Limits:
    """Steps above ``output`` [s] split the log (align's gap test on the output), as do steps
    above ``input`` [s] (on the input, the jitter statistics' bound too)."""

    output: float
    input: float


def limits_of(median: float, gap_factor: float = GAP_FACTOR) -> Limits:
    """align's gap limits from the exact median step [s]."""
    ts = float(f"{median:.9g}")
    return Limits(gap_factor * ts, gap_factor * max(ts, median))


class Below:
    """Count, sum, min, max, mean and M2 (Chan et al.'s merge) of the values <= ``limit``,
    and the nearest values on either side of it (to tell whether another limit would
    select the same values)."""

    def __init__(self, limit: float):
        self.limit = limit
        self.n, self.sum, self.mean, self.m2 = 0, 0.0, 0.0, 0.0
        self.min, self.max = np.inf, -np.inf
        self.next_above = np.inf

    def add(self, d: np.ndarray) -> None:
        ok = d <= self.limit
        if not ok.all():
            self.next_above = min(self.next_above, float(d[~ok].min()))
        x = d[ok]
        if not x.size:
            return
        m, s = float(x.mean()), float(np.sum(x))
        m2 = float(np.sum((x - m) ** 2))
        n = self.n + x.size
        delta = m - self.mean
        self.mean += delta * x.size / n
        self.m2 += m2 + delta * delta * self.n * x.size / n
        self.n, self.sum = n, self.sum + s
        self.min, self.max = min(self.min, float(x.min())), max(self.max, float(x.max()))

    def selects_same(self, limit: float) -> bool:
        """True if ``limit`` keeps exactly the values this one kept."""
        return self.max <= limit < self.next_above


class StepStats:
    """Everything ``align`` derives from the steps ``d`` (> 0, seconds) of shared timestamps,
    accumulated with the gap ``limits`` given up front (``plan`` says whether they were right)."""

    def __init__(self, limits: Limits):
        self.median = ExactMedian()
        self.output = Below(limits.output)
        self.input = Below(limits.input)
        self.min, self.max = np.inf, -np.inf

    def add(self, d: np.ndarray) -> None:
        if not d.size:
            return
        self.median.add(d)
        self.output.add(d)
        self.input.add(d)
        self.min, self.max = min(self.min, float(d.min())), max(self.max, float(d.max()))

    def limits(self) -> Limits:
        return limits_of(self.median.median())

    def exact(self) -> bool:
        """True if the limits given up front select the same steps as the exact ones."""
        limits = self.limits()
        return self.output.selects_same(limits.output) and self.input.selects_same(limits.input)

    def regular(self, ts: float) -> bool:
        """True if every step so far is within align's REGULAR of ``ts``."""
        return all(abs(d - ts) <= REGULAR * ts for d in (self.min, self.max))

    def plan(self) -> "Plan":
        """The alignment of the whole log (valid when ``exact()``)."""
        median = self.median.median()
        ts0 = float(f"{median:.9g}")
        if self.regular(ts0):
            return Plan(True, ts0, limits_of(median))
        ts = float(f"{self.output.sum / self.output.n:.9g}") if self.output.n else ts0
        return Plan(False, ts, limits_of(median))

    def jitter(self) -> dict:
        """``align.jitter_of`` of the steps: median_step, std, max_dev [s]."""
        median = self.median.median()
        b = self.input
        if not b.n:
            return {"median_step": median, "std": 0.0, "max_dev": 0.0}
        mean = b.sum / b.n
        return {"median_step": median, "std": float(np.sqrt(b.m2 / b.n)),
                "max_dev": max(abs(b.max - mean), abs(b.min - mean))}


@dataclass(frozen=True)
class Plan:
    """How shared timestamps go onto the grid: ``regular`` (samples used as recorded, sample
    time ``ts``) or resampled on a grid of step ``ts`` [s], split where a step exceeds
    ``limits``."""

    regular: bool
    ts: float
    limits: Limits

    def same_grid(self, other: "Plan") -> bool:
        """True if both plans put the samples on the same grid (given steps the limits of
        both classify alike, see ``StepStats.exact``)."""
        return (self.regular, self.ts) == (other.regular, other.ts)


class Steps:
    """The recorded times of shared timestamps (``add``: blocks of t [s since the first
    sample], strictly increasing, shape (m,), and their steps), kept exactly and compactly:
    each block ``encode``d against the line from its first to its last time (a byte or two a
    sample for regular times written in decimal, 8 at most). ``n`` steps; ``plan()``,
    ``jitter()`` and ``cuts_alike`` are ``align``'s, from all of them, computed in pieces
    (each piece of steps made again from the times: a few passes at the end)."""

    def __init__(self) -> None:
        self.blocks: list[tuple[float, float, int, np.ndarray | None]] = []
        self.n = 0
        self.lo, self.hi = np.inf, -np.inf  # the smallest and largest step
        self._median: float | None = None

    def add(self, t: np.ndarray, d: np.ndarray) -> None:
        """Times ``t`` and the steps ``d`` up to them (shape (m,), or (m - 1,) for the
        first block)."""
        if not len(t):
            return
        self.n += d.size
        if d.size:
            self.lo, self.hi = min(self.lo, float(d.min())), max(self.hi, float(d.max()))
        step = (float(t[-1]) - float(t[0])) / max(len(t) - 1, 1)
        self.blocks.append((float(t[0]), step, len(t), encode(t, _line(float(t[0]), step, len(t)))))
        self._median = None

    @property
    def nbytes(self) -> int:
        return sum(0 if b[3] is None else b[3].nbytes for b in self.blocks)

    def steps(self) -> Iterator[np.ndarray]:
        """The steps [s], block by block."""
        last = None
        for first, step, m, stored in self.blocks:
            t = decode(stored, _line(first, step, m))
            d = np.diff(t) if last is None else np.diff(np.concatenate(([last], t)))
            last = t[-1]
            if d.size:
                yield d

    def median(self) -> float:
        """``numpy.median`` of the steps: histograms of their bit patterns (ordered as the
        steps, all > 0) narrowed to the bin of the middle rank, then exact."""
        if self._median is not None:
            return self._median
        k = (self.n - 1) // 2
        lo, hi = (int(np.float64(v).view(np.int64)) for v in (self.lo, self.hi))
        hi += 1
        below = 0  # steps under lo
        while True:
            shift = max(0, (hi - lo).bit_length() - _BINS)
            counts = np.zeros(((hi - lo - 1) >> shift) + 1, dtype=np.int64)
            for d in self.steps():
                bits = d.view(np.int64)
                bits = bits[(bits >= lo) & (bits < hi)]
                counts += np.bincount((bits - lo) >> shift, minlength=counts.size)
            cum = np.cumsum(counts)
            j = int(np.searchsorted(cum, k - below, side="right"))
            if shift == 0:
                break
            below += int(cum[j - 1]) if j else 0
            lo, hi = lo + (j << shift), min(hi, lo + ((j + 1) << shift))
        value = lambda i: float(np.int64(lo + i).view(np.float64))  # noqa: E731
        a = value(j)
        if self.n % 2:
            self._median = a
        else:  # the next rank: the same step, the next one in the bin, or the next above
            nxt = int(np.searchsorted(cum, k + 1 - below, side="right"))
            b = value(nxt) if nxt < cum.size else self._above(value(cum.size - 1))
            self._median = float(np.mean(np.array([a, b])))
        return self._median

    def _above(self, x: float) -> float:
        return min((float(d[d > x].min()) for d in self.steps() if (d > x).any()), default=x)

    def plan(self) -> Plan:
        """``align``'s alignment of the whole log."""
        median = self.median()
        ts0 = float(f"{median:.9g}")
        limits = limits_of(median)
        if abs(self.lo - ts0) <= REGULAR * ts0 and abs(self.hi - ts0) <= REGULAR * ts0:
            return Plan(True, ts0, limits)
        below = Below(GAP_FACTOR * ts0)
        for d in self.steps():
            below.add(d)
        return Plan(False, float(f"{below.sum / below.n:.9g}") if below.n else ts0, limits)

    def cuts_alike(self, a: Limits, b: Limits) -> bool:
        """True if limits ``a`` and ``b`` split the log at the same steps (a step splits where
        it exceeds either limit)."""
        lo, hi = sorted((min(a.output, a.input), min(b.output, b.input)))
        if lo == hi or hi < self.lo or lo >= self.hi:
            return True
        return not any(np.any((d > lo) & (d <= hi)) for d in self.steps())

    def jitter(self) -> dict:
        """``align.jitter_of`` of the steps: median_step, std, max_dev [s]."""
        median = self.median()
        below = Below(GAP_FACTOR * max(float(f"{median:.9g}"), median))
        for d in self.steps():
            below.add(d)
        if not below.n:
            return {"median_step": median, "std": 0.0, "max_dev": 0.0}
        mean = below.mean
        return {"median_step": median, "std": float(np.sqrt(below.m2 / below.n)),
                "max_dev": max(abs(below.max - mean), abs(below.min - mean))}


_ARANGE = [np.arange(1 << 16, dtype=np.float64)]


def _line(first: float, step: float, m: int) -> np.ndarray:
    """The reference a block of times is encoded against: first + step * arange(m)."""
    if _ARANGE[0].size < m:
        _ARANGE[0] = np.arange(max(m, 2 * _ARANGE[0].size), dtype=np.float64)
    return first + step * _ARANGE[0][:m]
