"""Statistics of a log's time steps, accumulated block by block in bounded memory: what
``align`` computes from the whole array of steps (median, mean within runs, jitter).

The median is exact: the values near the running median are kept (at most ``capacity``
distinct ones), those far below or above are only counted. A stream whose median leaves
the kept values (its rate changes a lot part-way) raises ``MedianLost``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_audit.logs.align import GAP_FACTOR, REGULAR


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
