"""The samples around stage 1's transition zones, kept as a log streams (the rest of the
log is not held), so that each change can be located afterwards from both sides."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_audit.stage1.settling import final


@dataclass
class Chunk:
    """Samples [start, start + len(u)) of a log (log indices) inside one gap-free piece that
    begins at ``piece_start``; u, y: (n,) float64."""

    start: int
    u: np.ndarray
    y: np.ndarray
    piece_start: int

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

    @property
    def samples(self) -> int:
        return sum(len(c.y) for c in self.chunks)


class ZoneKeeper:
    """Keeps the samples of one gap-free piece (starting at log sample ``offset``) within
    ``pad`` samples of each transition stretch of its ``ZoneTracker``. Call ``feed(u, y,
    stretches)`` after each block is fed to the tracker (its ``stretches``, before a
    ``settling.Settler`` touches them), and ``finish(stretches)`` with the finished ones.
    ``reach`` [samples]: how far before the current sample a new zone can begin (a detection
    backdates the zone to the last committed tile). A zone longer than ``longest`` samples
    (the model does not fit there, ``stage1.stretches.ZONE_BOUND_WINDOWS``) is not kept, so
    memory stays bounded on a log that never converges: the last ``reach + pad`` samples,
    the open zone up to ``longest``, and the kept chunks (``chunks``)."""

    def __init__(self, offset: int, pad: int, reach: int, longest: int):
        self.offset, self.pad, self.reach, self.longest = offset, pad, reach, longest
        self.recent: list[tuple[int, np.ndarray, np.ndarray]] = []  # (piece index, u, y) blocks
        self.k = 0
        self.closed = 0  # stretches [0, closed) can no longer change
        self.taken = 0  # stretches [0, taken) have had their samples kept (or needed none)
        self.chunks: list[Chunk] = []

    def feed(self, u: np.ndarray, y: np.ndarray, stretches: list) -> None:
        self.recent.append((self.k, np.array(u, float), np.array(y, float)))
        self.k += len(y)
        while self.closed < len(stretches) - 1 and final(stretches, self.closed):
            self.closed += 1
        self.take(stretches, self.closed, at_end=False)
        horizon = self.k - self.reach - self.pad
        for i in range(self.taken, len(stretches)):
            s = stretches[i]
            extent = (s.end if i < self.closed else self.k) - s.start
            if s.kind == "transition" and extent <= self.longest:
                horizon = min(horizon, s.start - self.pad)
        while self.recent and self.recent[0][0] + len(self.recent[0][2]) <= horizon:
            self.recent.pop(0)

    def finish(self, stretches: list) -> None:
        self.take(stretches, len(stretches), at_end=True)
        self.recent = []

    def take(self, stretches: list, upto: int, at_end: bool) -> None:
        while self.taken < upto:
            s = stretches[self.taken]
            if s.kind == "transition" and s.end - s.start <= self.longest:
                end = s.end + self.pad
                if end > self.k and not at_end:
                    return  # its right pad is still to come
                self.chunks.append(self.cut(max(0, s.start - self.pad), min(end, self.k)))
            self.taken += 1

    def cut(self, start: int, end: int) -> Chunk:
        """Samples [start, end) of the piece from the recent blocks."""
        us, ys, first = [], [], None
        for k0, u, y in self.recent:
            lo, hi = max(start - k0, 0), min(end - k0, len(y))
            if lo < hi:
                first = k0 + lo if first is None else first
                us.append(u[lo:hi])
                ys.append(y[lo:hi])
        if first is None:
            return Chunk(start + self.offset, np.zeros(0), np.zeros(0), self.offset)
        return Chunk(first + self.offset, np.concatenate(us), np.concatenate(ys), self.offset)
