"""The samples around stage 1's transition zones, kept as a log streams (the rest of the
log is not held), so that each zone can be attributed afterwards from both sides."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: at most this many samples are kept per log (16 MB); zones after that are left causal
MAX_KEPT = 1 << 20


@dataclass
class Chunk:
    """Samples [start, start + len(u)) of a log (log indices) inside one gap-free piece;
    u, y: (n,) float64."""

    start: int
    u: np.ndarray
    y: np.ndarray

    @property
    def end(self) -> int:
        return self.start + len(self.y)


@dataclass
class ZoneSamples:
    """One log's kept chunks, in log order (``ZoneKeeper.chunks`` of each piece)."""

    chunks: list[Chunk] = field(default_factory=list)

    def around(self, start: int, end: int) -> Chunk | None:
        """The kept chunk that holds samples [start, end), or None."""
        for c in self.chunks:
            if c.start <= start and end <= c.end:
                return c
        return None


class ZoneKeeper:
    """Keeps the samples of one gap-free piece (starting at log sample ``offset``) that lie
    within ``pad`` samples of a transition stretch of its ``ZoneTracker``, contiguous runs
    as one chunk, at most ``budget`` samples. Call ``feed(u, y, stretches)`` after each
    block is fed to the tracker (its ``stretches``), and ``finish(stretches)`` at the
    piece's end. A sample's fate is decided once it is ``reach`` + ``pad`` samples old: by
    then no zone can be backdated over it (a detection backdates its zone by at most a tile
    and the commit lag). Holds those last samples and the kept chunks (``chunks``)."""

    def __init__(self, offset: int, pad: int, reach: int, budget: int = MAX_KEPT):
        self.offset, self.pad, self.reach, self.budget = offset, pad, reach, budget
        self.recent: list[tuple[int, np.ndarray, np.ndarray]] = []  # (piece index, u, y) blocks
        self.k = 0
        self.kept = 0
        self.zone_from = 0  # the first stretch that may still matter
        self.runs: list[tuple[int, list, list]] = []  # (piece start index, u parts, y parts)

    def feed(self, u: np.ndarray, y: np.ndarray, stretches: list) -> None:
        self.recent.append((self.k, np.array(u, float), np.array(y, float)))  # the source may reuse its buffers
        self.k += len(y)
        horizon = self.k - self.reach - self.pad
        while self.recent and self.recent[0][0] + len(self.recent[0][2]) <= horizon:
            self.decide(*self.recent.pop(0), stretches)

    def finish(self, stretches: list) -> None:
        for block in self.recent:
            self.decide(*block, stretches)
        self.recent = []

    def decide(self, k0: int, u: np.ndarray, y: np.ndarray, stretches: list) -> None:
        """Keep the wanted samples of block [k0, k0 + len(y))."""
        k1 = k0 + len(y)
        wanted = np.zeros(len(y), bool)
        # blocks come in order: what ends a pad before this one never matters again
        while self.zone_from < len(stretches) - 1 and stretches[self.zone_from].end + self.pad <= k0:
            self.zone_from += 1
        zones = [(s.start, self.k if i == len(stretches) - 1 else s.end)
                 for i, s in enumerate(stretches[self.zone_from:], self.zone_from) if s.kind == "transition"]
        for a, b in zones:
            if a - self.pad >= k1:
                continue
            lo, hi = max(a - self.pad, k0), min(b + self.pad, k1)
            if lo < hi:
                wanted[lo - k0:hi - k0] = True
        edges = np.flatnonzero(np.diff(np.concatenate([[0], wanted.view(np.int8), [0]])))
        for lo, hi in zip(edges[::2], edges[1::2]):
            if self.kept + hi - lo > self.budget:
                return
            self.kept += hi - lo
            start = int(k0 + lo)
            part_u, part_y = u[lo:hi].copy(), y[lo:hi].copy()  # a view would keep the whole block
            if self.runs and self.runs[-1][0] + sum(len(p) for p in self.runs[-1][2]) == start:
                self.runs[-1][1].append(part_u)
                self.runs[-1][2].append(part_y)
            else:
                self.runs.append((start, [part_u], [part_y]))

    @property
    def chunks(self) -> list[Chunk]:
        return [Chunk(start + self.offset, np.concatenate(us), np.concatenate(ys))
                for start, us, ys in self.runs]
