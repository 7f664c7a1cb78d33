"""Statistics of a signal's time steps for the aligner (``align.Stats``): the exact median,
sums within a limit, jitter, from every time of the signal kept exactly (a few bytes each)."""

from __future__ import annotations

from typing import Callable, Iterator

import numpy as np

from fdi_audit.logs.timeline import decode, encode

_BINS = 16  #: log2 of the bins of a histogram of the steps' bit patterns (``Steps``)


class Below:
    """Count, min, max, mean and M2 (Chan et al.'s merge) of the values <= ``limit``."""

    def __init__(self, limit: float):
        self.limit = limit
        self.n, self.mean, self.m2 = 0, 0.0, 0.0
        self.min, self.max = np.inf, -np.inf

    def add(self, d: np.ndarray) -> None:
        x = d[d <= self.limit]
        if not x.size:
            return
        m = float(x.mean())
        m2 = float(np.sum((x - m) ** 2))
        n = self.n + x.size
        if self.n:
            delta = m - self.mean
            self.mean += delta * x.size / n
            self.m2 += m2 + delta * delta * self.n * x.size / n
        else:  # one block: numpy's mean and std exactly
            self.mean, self.m2 = m, m2
        self.n = n
        self.min, self.max = min(self.min, float(x.min())), max(self.max, float(x.max()))


class Steps:
    """The recorded times of shared timestamps (``add``: blocks of t [s since the first
    sample], strictly increasing, shape (m,), and their steps), kept exactly and compactly:
    each block ``encode``d against the line from its first to its last time (a byte or two a
    sample for regular times written in decimal, 8 at most). ``n`` steps; ``median()``,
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

    def cuts_alike(self, a: float, b: float) -> bool:
        """True if limits ``a`` and ``b`` [s] split the log at the same steps (those above)."""
        lo, hi = sorted((a, b))
        if lo == hi or hi < self.lo or lo >= self.hi:
            return True
        return not any(np.any((d > lo) & (d <= hi)) for d in self.steps())

    def jitter(self, limit_of: Callable[[float], float]) -> dict:
        """The steps' median_step, and std and max_dev about their mean [s], of the steps up
        to ``limit_of(median)`` [s] (the others are gaps)."""
        if not self.n:
            return {"median_step": float("nan"), "std": 0.0, "max_dev": 0.0}
        median = self.median()
        below = Below(limit_of(median))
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
