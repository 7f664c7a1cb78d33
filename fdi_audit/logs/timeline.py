"""Seconds of every sample of a log from a few numbers per gap-free piece (no per-sample array)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


def seconds_of(at: Callable, n: int, sample_time: float, k):
    """``at(k)`` (times [s] of sample indices, valid for 0 <= k < n), extended past the end
    by whole sample times; ``k`` int or int array, result float or float array."""
    k = np.asarray(k)
    past = np.maximum(k - (n - 1), 0)
    out = at(np.minimum(k, n - 1)) + past * sample_time
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class Timeline:
    """Times of a log's samples on its uniform grid: piece p starts at sample ``starts[p]``
    (shape (p,), int) at grid time ``firsts[p]`` [s] and its j-th sample lies at
    ``firsts[p] + sample_time * j``; ``seconds`` measures from ``origin`` (the first
    sample's grid time). The arithmetic is the aligner's, so the seconds are bit-equal to
    the aligned time array.

    Samples used as recorded that are not exactly on the grid (from sample ``kept_from``
    on) keep their own times, but only at the indices ``kept`` (sorted, shape (m,); times
    ``kept_t`` [s] since the first sample): the ones a segment can start or end at. Other
    indices from ``kept_from`` on raise LookupError."""

    starts: np.ndarray
    firsts: np.ndarray
    sample_time: float
    samples: int
    origin: float = 0.0
    kept_from: int = 0
    kept: np.ndarray | None = None
    kept_t: np.ndarray | None = None

    def at(self, k):
        k = np.asarray(k)
        p = np.searchsorted(self.starts, k, side="right") - 1
        on_grid = (self.firsts[p] + self.sample_time * (k - self.starts[p])) - self.origin
        if self.kept is None:
            return on_grid
        i = np.minimum(np.searchsorted(self.kept, k), len(self.kept) - 1)
        off = k >= self.kept_from
        if not np.all(~off | (self.kept[i] == k)):
            raise LookupError(f"the time of sample {k} was not kept while streaming")
        return np.where(off, self.kept_t[i], on_grid)

    def seconds(self, k):
        """Seconds since the first sample of sample index ``k`` (see ``LogData.seconds``)."""
        return seconds_of(self.at, self.samples, self.sample_time, k)
