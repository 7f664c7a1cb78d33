"""Seconds of every sample of a log from a few numbers per gap-free piece and the recorded
times of the samples off the grid (no per-sample array for samples on the grid)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: a block keeps the positions (uint32) and times of its off-grid samples while that takes
#: fewer bytes than the times of all its samples (float64 each)
_SPARSE_BYTES, _DENSE_BYTES = 12, 8


def seconds_of(at: Callable, n: int, sample_time: float, k):
    """``at(k)`` (times [s] of sample indices, valid for 0 <= k < n), extended past the end
    by whole sample times; ``k`` int or int array, result float or float array."""
    k = np.asarray(k)
    past = np.maximum(k - (n - 1), 0)
    out = at(np.minimum(k, n - 1)) + past * sample_time
    return float(out) if out.ndim == 0 else out


class OffGrid:
    """The recorded times [s since the first sample] of the samples used as recorded that
    are not exactly on the grid, exact, block by block as they were fed (``add``): a block
    keeps nothing if all its samples are on the grid, the positions and times of the few
    that are not, or the times of all its samples: at most 8 bytes per sample."""

    def __init__(self) -> None:
        self.starts: list[int] = []      # first sample index of each kept block
        self.sizes: list[int] = []       # its number of samples
        self.where: list[np.ndarray | None] = []  # positions in it (uint32), None: all
        self.times: list[np.ndarray] = []

    def add(self, start: int, times: np.ndarray, on_grid: np.ndarray) -> None:
        """The samples ``start`` .. ``start + len(times) - 1`` at ``times`` (shape (m,)),
        whose grid times are ``on_grid`` (shape (m,))."""
        off = np.flatnonzero(times != on_grid)
        if not off.size:
            return
        sparse = off.size * _SPARSE_BYTES < len(times) * _DENSE_BYTES
        self.starts.append(start)
        self.sizes.append(len(times))
        self.where.append(off.astype(np.uint32) if sparse else None)
        self.times.append(times[off] if sparse else np.array(times, dtype=np.float64))

    def __bool__(self) -> bool:
        return bool(self.starts)

    @property
    def nbytes(self) -> int:
        return sum(t.nbytes + (0 if w is None else w.nbytes) for w, t in zip(self.where, self.times))

    def apply(self, k: np.ndarray, on_grid: np.ndarray) -> np.ndarray:
        """``on_grid`` (the grid times of the sample indices ``k``, same shape) with the
        recorded times of the off-grid samples among ``k``."""
        out = np.array(on_grid, dtype=np.float64)
        b = np.searchsorted(np.asarray(self.starts), k, side="right") - 1
        for j in np.unique(b[b >= 0]).tolist():
            mask = (b == j) & (k < self.starts[j] + self.sizes[j])
            local = k[mask] - self.starts[j]
            where, times = self.where[j], self.times[j]
            if where is None:
                out[mask] = times[local]
                continue
            i = np.minimum(np.searchsorted(where, local), len(where) - 1)
            hit = where[i] == local
            sub = out[mask]
            sub[hit] = times[i[hit]]
            out[mask] = sub
        return out


@dataclass(frozen=True)
class Timeline:
    """Times of a log's samples on its uniform grid: piece p starts at sample ``starts[p]``
    (shape (p,), int) at grid time ``firsts[p]`` [s] and its j-th sample lies at
    ``firsts[p] + sample_time * j``; ``seconds`` measures from ``origin`` (the first
    sample's grid time). The arithmetic is the aligner's, so the seconds are bit-equal to
    the aligned time array. Samples used as recorded that are not exactly on the grid take
    their recorded times from ``off_grid``: every sample index has its time."""

    starts: np.ndarray
    firsts: np.ndarray
    sample_time: float
    samples: int
    origin: float = 0.0
    off_grid: OffGrid | None = None

    def at(self, k):
        k = np.asarray(k)
        p = np.searchsorted(self.starts, k, side="right") - 1
        on_grid = (self.firsts[p] + self.sample_time * (k - self.starts[p])) - self.origin
        if not self.off_grid:
            return on_grid
        return self.off_grid.apply(np.atleast_1d(k), np.atleast_1d(on_grid)).reshape(k.shape)

    def seconds(self, k):
        """Seconds since the first sample of sample index ``k`` (see ``LogData.seconds``)."""
        return seconds_of(self.at, self.samples, self.sample_time, k)
