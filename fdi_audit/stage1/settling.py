"""Stage 1's stretches as they settle, so stage 2 can run beside it. No I/O.

A ``Settler`` watches one gap-free piece's ``ZoneTracker`` and ``ExcitationMonitor`` (fed the
same blocks) and hands a target (a ``stage2.Classifier``, or ``Collector``) the stretches of
``run.finish_stage1`` — unexcited spans marked, indices shifted to the log's — as soon
as nothing fed later can change them:

- a stretch is final once the next one exists and cannot be undone (a converged stretch
  with no tile yet is dropped at a detection, and the transition before it goes on);
- its marking is final once the monitor has settled the spans up to its end
  (``ExcitationMonitor.settled``; marking is local, ``unexcited.mark_into``);
- the marked stretch before is held back until the next one shows whether they merge
  (two unexcited stretches become one).

The tiles of the open converged stretch go out before it ends while no unexcited span has
touched it: they then lie in its first marked part, whatever comes. Handed-over tiles leave
the tracker (it keeps the first, so the stretch still counts as having tiles; its reference
mean is a running sum), so neither holds a long stretch's patterns."""

from __future__ import annotations

from dataclasses import replace

from fdi_audit.stage1.stretches import Pattern, Stretch
from fdi_audit.stage1.unexcited import mark_into


class Settler:
    """Settles the stretches of one piece starting at log sample ``offset`` into
    ``target`` (``patterns(list[Pattern])``, ``stretch(Stretch)``). Call ``advance()``
    after each block fed to both ``tracker`` and ``monitor``, and ``finish(stretches)``
    with the tracker's finished stretches at the piece's end."""

    def __init__(self, tracker, monitor, reach: int, offset: int, target):
        self.tracker, self.monitor, self.reach = tracker, monitor, reach
        self.offset, self.target = offset, target
        self.done = 0  # the tracker's stretches [0, done) are marked
        self.lead: Pattern | None = None  # the first handed-over tile of the open stretch
        self.held: list[Stretch] = []  # the last marked stretch, until the next shows it does not merge

    def advance(self) -> None:
        frontier, spans = self.monitor.settled()
        stretches = self.tracker.stretches
        while (self.done < len(stretches) - 1 and final(stretches, self.done)
               and stretches[self.done].end <= frontier):
            self.mark(stretches[self.done], spans)
        s = stretches[-1]
        if (self.done == len(stretches) - 1 and s.kind == "converged" and s.patterns
                and not (spans and spans[-1][1] > s.start)):  # settled spans start before the frontier
            self.stream(s, frontier)

    def stream(self, s: Stretch, frontier: int) -> None:
        """Hand over the open stretch's committed tiles that end by ``frontier``."""
        first = 0 if self.lead is None else 1
        upto = first
        while upto < len(s.patterns) and s.patterns[upto].end <= frontier:
            upto += 1
        if upto == first:
            return
        self.flush()
        self.target.patterns([self.shifted(p) for p in s.patterns[first:upto]])
        self.lead = s.patterns[0]
        del s.patterns[1:upto]

    def mark(self, s: Stretch, spans: list[tuple[int, int]]) -> None:
        """Mark tracker stretch ``s`` (final) and hand over all but the last result."""
        out = mark_into(self.held, [replace(s)], spans, self.reach)
        s.patterns = []  # the copy has them; the tracker no longer needs them
        for piece in out[:-1]:
            self.emit(piece)
        self.held = out[-1:]
        self.done += 1

    def emit(self, piece: Stretch) -> None:
        patterns = piece.patterns
        if patterns and patterns[0] is self.lead:  # the part whose first tiles went out already
            patterns, self.lead = patterns[1:], None
        self.target.patterns([self.shifted(p) for p in patterns])
        self.target.stretch(replace(piece, start=piece.start + self.offset,
                                    end=piece.end + self.offset, patterns=[],
                                    detected_at=None if piece.detected_at is None
                                    else piece.detected_at + self.offset))

    def flush(self) -> None:
        """Hand over the held stretch: what follows is a converged part with tiles."""
        for piece in self.held:
            self.emit(piece)
        self.held = []

    def finish(self, stretches: list[Stretch]) -> None:
        """The piece ended: settle the rest of the tracker's finished ``stretches``."""
        spans = self.monitor.spans()
        out = mark_into(self.held, stretches[self.done:], spans, self.reach)
        self.held = []
        for piece in out:
            self.emit(piece)
        self.done = len(stretches)

    def shifted(self, p: Pattern) -> Pattern:
        """``p`` in log indices (itself in a piece that starts the log)."""
        return Pattern(p.start + self.offset, p.end + self.offset, p.theta, p.cov) if self.offset else p


def final(stretches: list[Stretch], i: int) -> bool:
    """Whether the tracker can no longer change stretch i (< len - 1): the next is a
    transition, or a converged stretch with a tile (only one without is dropped)."""
    nxt = stretches[i + 1]
    return nxt.kind == "transition" or bool(nxt.patterns)


class Collector:
    """A target that keeps the settled stretches whole, with their patterns (the stretches
    of ``run.finish_stage1``, in log indices)."""

    def __init__(self):
        self.stretches: list[Stretch] = []
        self.pending: list[Pattern] = []

    def patterns(self, patterns: list[Pattern]) -> None:
        self.pending += patterns

    def stretch(self, stretch: Stretch) -> None:
        self.stretches.append(replace(stretch, patterns=self.pending))
        self.pending = []
