"""Stage 1 over a log's gap-free pieces as it streams, its settled stretches handed on."""

from __future__ import annotations

from contextlib import nullcontext

from fdi_audit.analysis.beside import Stage2Thread
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError
from fdi_audit.logs import LogData, feed_log
from fdi_audit.offline import ZoneKeeper, ZoneSamples
from fdi_audit.stage1 import Stretch, Trace, ZoneTracker, check_samples, excitation_monitor, min_samples, unexcited_reach
from fdi_audit.stage1.settling import Collector, Settler


class Both:
    """A ``settling.Settler`` target that hands every call to ``keep`` (a Collector) and to
    ``beside`` (a Stage2Thread, which runs while stage 1 is in its kernel)."""

    def __init__(self, keep: Collector, beside: Stage2Thread):
        self.keep, self.beside_ = keep, beside
        self.beside = beside.beside

    def patterns(self, patterns: list) -> None:
        self.keep.patterns(patterns)
        self.beside_.patterns(patterns)

    def stretch(self, stretch: Stretch) -> None:
        self.keep.stretch(stretch)
        self.beside_.stretch(stretch)


def stage1(log: LogData, config: Config) -> list[Stretch]:
    """Stage 1 on each gap-free piece of ``log`` (``LogData.pieces``), see ``PieceStage1``."""
    return feed_log(log, PieceStage1(config, log.path)).finish().stretches


class PieceStage1:
    """Stage 1 on each gap-free piece of a log, fed block by block (a sink of
    ``logs.align``): the estimator and the detector start afresh in every piece, so
    nothing is estimated across a gap and no stretch spans one. The stretches, in log
    indices, go to ``target`` as they settle (``settling.Settler``; default a
    ``settling.Collector`` that keeps them). A piece too short for the detector is one
    transition stretch (test "gap"); a log with no piece long enough fails like a short log.
    With ``trace_every`` > 0 the pieces' traces are joined in ``trace`` (log indices). With
    ``[segmentation] two_sided`` the samples around the transition zones are kept in
    ``zones`` (``offline.ZoneSamples``), else it is None."""

    def __init__(self, config: Config, path: str, target=None, trace_every: int = 0):
        self.config, self.path, self.trace_every = config, path, trace_every
        self.trace = Trace(trace_every) if trace_every > 0 else None
        self.zones = ZoneSamples() if config.segmentation.two_sided else None
        self.keeper = None
        self.target = Collector() if target is None else target
        self.beside = getattr(self.target, "beside", nullcontext)  # see ``analysis.beside``
        self.short: LogDataError | None = None
        self.pieces = self.analysed = 0

    def start_piece(self, start: int) -> None:
        self.start, self.samples = start, 0
        self.tracker = ZoneTracker(self.config, self.trace_every)
        self.monitor = excitation_monitor(self.config)
        self.settler = Settler(self.tracker, self.monitor, unexcited_reach(self.config), start, self.target)
        if self.zones is not None:
            # a zone is located from a tile before it (``offline.refine``), with two tiles more
            # to fit each side's model; its start is backdated by at most a tile and the commit lag
            d = self.config.detection
            self.keeper = ZoneKeeper(start, 3 * d.window, unexcited_reach(self.config) + d.lag + d.window)

    def feed(self, u, y) -> None:
        with self.beside():
            self.tracker.feed(u, y)
        if self.keeper is not None:
            self.keeper.feed(u, y, self.tracker.stretches)
        self.monitor.feed(u)
        self.samples += len(y)
        if self.samples >= min_samples(self.config):  # a shorter piece is one "gap" stretch
            self.settler.advance()

    def end_piece(self) -> None:
        self.pieces += 1
        if self.trace is not None:
            self.trace.append(self.tracker.trace, self.start)
        try:
            check_samples(self.samples, self.config)
        except LogDataError as e:  # too short for two windows
            self.short = e
            self.target.stretch(Stretch("transition", self.start, self.start + self.samples, None, "gap"))
            return
        stretches = self.tracker.finish()
        if self.keeper is not None:
            self.keeper.finish(stretches)
            self.zones.chunks += self.keeper.chunks
            self.keeper = None  # its parts are in the chunks now
        self.settler.finish(stretches)
        self.analysed += 1

    def finish(self):
        """The target, once every piece is in; raises for a log with no piece long enough."""
        if self.short is not None and self.pieces == 1:
            raise self.short
        if not self.analysed:
            raise LogDataError(f"{self.path}: every piece between its gaps is too short: "
                               f"{self.short}")
        return self.target
