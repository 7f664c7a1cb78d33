"""Seconds of every sample of a log from a few numbers per gap-free piece and the recorded
times of the samples off the grid, kept exactly and compactly (``encode``: a few bytes a
sample, none for samples on the grid): every sample index has its time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

_DELTAS = (np.int8, np.int16, np.int32)


def encode(values: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """``values`` (float64, shape (m,)) exactly and compactly, given ``ref`` (same shape)
    that ``decode`` is given again: None if they are equal bit for bit, the differences of
    their bit patterns in the smallest of int8, int16, int32 that holds them (both >= 0:
    the patterns of non-negative doubles are ordered as the doubles), else a copy."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    ref = np.ascontiguousarray(ref, dtype=np.float64)
    if values.size and values.min() >= 0 and ref.min() >= 0 and np.isfinite(ref).all():
        delta = values.view(np.int64) - ref.view(np.int64)
        lo, hi = int(delta.min()), int(delta.max())
        if lo == hi == 0:
            return None
        for dtype in _DELTAS:
            if np.iinfo(dtype).min <= lo and hi <= np.iinfo(dtype).max:
                return delta.astype(dtype)
    return values.copy()


def decode(stored: np.ndarray | None, ref: np.ndarray) -> np.ndarray:
    """The values ``encode`` gave ``stored`` for, from the same ``ref``."""
    if stored is None:
        return ref
    if stored.dtype == np.float64:
        return stored
    return (np.ascontiguousarray(ref, dtype=np.float64).view(np.int64) + stored).view(np.float64)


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
    keeps nothing if all its samples are on the grid, else its times ``encode``d against
    their grid times (1, 2 or 4 bytes a sample when they are a few ulps off the grid, as
    times written in decimal are; 8 at most)."""

    def __init__(self) -> None:
        self.starts: list[int] = []      # first sample index of each kept block
        self.sizes: list[int] = []       # its number of samples
        self.stored: list[np.ndarray] = []

    def add(self, start: int, times: np.ndarray, on_grid: np.ndarray) -> None:
        """The samples ``start`` .. ``start + len(times) - 1`` at ``times`` (shape (m,)),
        whose grid times are ``on_grid`` (shape (m,))."""
        stored = encode(times, on_grid)
        if stored is None:
            return
        self.starts.append(start)
        self.sizes.append(len(times))
        self.stored.append(stored)

    def __bool__(self) -> bool:
        return bool(self.starts)

    @property
    def nbytes(self) -> int:
        return sum(s.nbytes for s in self.stored)

    def apply(self, k: np.ndarray, on_grid: np.ndarray) -> np.ndarray:
        """``on_grid`` (the grid times of the sample indices ``k``, same shape) with the
        recorded times of the off-grid samples among ``k``."""
        out = np.array(on_grid, dtype=np.float64)
        b = np.searchsorted(np.asarray(self.starts), k, side="right") - 1
        for j in np.unique(b[b >= 0]).tolist():
            mask = (b == j) & (k < self.starts[j] + self.sizes[j])
            stored = self.stored[j][k[mask] - self.starts[j]]
            out[mask] = decode(stored, out[mask])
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
