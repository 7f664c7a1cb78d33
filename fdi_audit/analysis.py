"""Analyse logs end to end: each log read block by block through stage 1, with stage 2
beside it in one thread (``stage2_thread``). ``analyse_log`` is the one analysis path: the
library API, the registry (``registry.persist``) and the bench call it. No registry here;
the numeric work is in ``pipeline``, ``settling`` and ``stage2``."""

from __future__ import annotations

import copy
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Callable

from fdi_audit.clustering import ClusterState, DecisionDirectedClusterer
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError, SelectorError
from fdi_audit.logs import LogData, feed_log, read_log, stream_log
from fdi_audit.pipeline import (Segment, Stretch, Trace, check_samples, default_every, excitation_monitor, make_tracker,
                                min_samples, unexcited_reach)
from fdi_audit.settling import Collector, Settler
from fdi_audit.stage2 import Classifier
from fdi_audit.stage2_thread import Stage2Thread, quick_handover


@dataclass(frozen=True)
class Selectors:
    """Which columns/fields hold time, input and output, and how to read the time."""

    time: str | None = "t"
    input: str = "u"
    output: str = "y"
    time_unit: str = "s"
    sample_time: float | None = None

    def __post_init__(self):
        if self.input.strip() == self.output.strip():
            raise SelectorError(f"--input and --output both pick {self.input!r}; the input u and output y must "
                                "be different columns or fields (see `fdi-audit inspect`)")


@dataclass
class LogResult:
    """``run_id``: the registry run (None without a registry); ``stored``: True when the
    log had been analysed before and its stored run is reported instead; ``trace``: stage 1's
    per-sample history (``pipeline.Trace``, log indices) when it was asked for."""

    log: LogData
    stretches: list[Stretch]
    segments: list[Segment] = field(default_factory=list)
    run_id: int | None = None
    stored: bool = False
    trace: Trace | None = None


@dataclass
class AnalysisResult:
    logs: list[LogResult]
    clusters: list[ClusterState]
    new_clusters: set[int]
    config: Config
    registry: str | None = None
    system: str | None = None

    def has_new_or_unlabelled(self) -> bool:
        """True if any converged segment is in a cluster new in this run or without a label."""
        labels = {c.id: c.label for c in self.clusters}
        return any(s.kind == "converged" and (s.cluster in self.new_clusters or not labels.get(s.cluster))
                   for r in self.logs for s in r.segments)


def analyze(paths: list[str], config: Config, selectors: Selectors = Selectors(),
            clusters: list[ClusterState] | None = None,
            progress: Callable[[str], None] | None = None, arrays: bool = False,
            trace_every: int | None = 0) -> AnalysisResult:
    """Analyse the logs at ``paths`` in order (``analyse_log``), clustering from
    ``clusters`` (default: none known). ``arrays``: keep each log's samples (``LogData.t``,
    ``u``, ``y``; for plots and annotations); ``trace_every``: see ``analyse_log``."""
    classifier = Classifier(DecisionDirectedClusterer(config.clustering, config.model.dim, clusters))
    results = []
    for path in paths:
        if progress:
            progress(path)
        log, stretches, classifier, trace = analyse_log(path, selectors, config, classifier, arrays, trace_every)
        results.append(LogResult(log, stretches, trace=trace))
    for result, segments in zip(results, classifier.finish()):
        result.segments = segments
    return AnalysisResult(results, classifier.clusterer.clusters, classifier.clusterer.founded, config)


def analyse_log(path: str, selectors: Selectors, config: Config, before: Classifier, arrays: bool = False,
                trace_every: int | None = 0) -> tuple[LogData, list[Stretch], Classifier, Trace | None]:
    """One log in one pass: (its LogData, its stretches with their patterns, the Classifier
    after it, stage 1's ``Trace`` or None). Stage 1 reads the log block by block
    (``logs.stream_log``; whole with ``arrays``); stage 2 clusters the stretches as they settle, in a thread, from a copy of
    ``before`` (left as it was). The stretches are kept so that stage 2 can run again
    without stage 1 (``pipeline.feed_stage2``: the registry changed meanwhile). A stream
    pass that does not hold (``stream_log`` may read an MCAP twice) starts stage 2 afresh.
    ``trace_every``: 0 keeps no trace, n > 0 one point every n samples of each piece (in the
    same pass), None at most ``pipeline.MAX_POINTS`` points (needs ``arrays``)."""
    passes: list[tuple[Collector, Stage2Thread]] = []
    stage1s: list[PieceStage1] = []

    def begun() -> Classifier:
        classifier = copy.deepcopy(before)
        classifier.begin_log()
        return classifier

    def sink() -> PieceStage1:
        if passes:
            passes[-1][1].cancel()
        passes.append((Collector(), Stage2Thread(begun)))
        stage1s.append(PieceStage1(config, str(path), Both(*passes[-1]), every))
        return stage1s[-1]

    if trace_every is None and not arrays:
        raise ValueError("trace_every=None (at most MAX_POINTS points) needs arrays=True: the length is not known ahead")
    every = trace_every or 0
    try:
        with quick_handover():
            if arrays:
                log = read_log(path, **_read_args(selectors))
                every = default_every(len(log.y)) if trace_every is None else every
                runner = feed_log(log, sink())
            else:
                log, runner = stream_log(path, sink, **_read_args(selectors))
            runner.finish()
    except BaseException:
        if passes:
            passes[-1][1].cancel()
        raise
    kept, beside = passes[-1]
    after = beside.join()
    after.end_log()
    return log, kept.stretches, after, stage1s[-1].trace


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
    ``logs.stream_align``): the estimator and the detector start afresh in every piece, so
    nothing is estimated across a gap and no stretch spans one. The stretches, in log
    indices, go to ``target`` as they settle (``settling.Settler``; default a
    ``settling.Collector`` that keeps them). A piece too short for the detector is one
    transition stretch (test "gap"); a log with no piece long enough fails like a short log.
    With ``trace_every`` > 0 the pieces' traces are joined in ``trace`` (log indices)."""

    def __init__(self, config: Config, path: str, target=None, trace_every: int = 0):
        self.config, self.path, self.trace_every = config, path, trace_every
        self.trace = Trace(trace_every) if trace_every > 0 else None
        self.target = Collector() if target is None else target
        self.beside = getattr(self.target, "beside", nullcontext)  # see ``stage2_thread``
        self.short: LogDataError | None = None
        self.pieces = self.analysed = 0

    def start_piece(self, start: int) -> None:
        self.start, self.samples = start, 0
        self.tracker = make_tracker(self.config, self.trace_every)
        self.monitor = excitation_monitor(self.config)
        self.settler = Settler(self.tracker, self.monitor, unexcited_reach(self.config), start, self.target)

    def feed(self, u, y) -> None:
        with self.beside():
            self.tracker.feed(u, y)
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
        self.settler.finish(self.tracker.finish())
        self.analysed += 1

    def finish(self):
        """The target, once every piece is in; raises for a log with no piece long enough."""
        if self.short is not None and self.pieces == 1:
            raise self.short
        if not self.analysed:
            raise LogDataError(f"{self.path}: every piece between its gaps is too short: "
                               f"{self.short}")
        return self.target


def read_logs(paths: list[str], selectors: Selectors) -> list[LogData]:
    return [read_log(p, **_read_args(selectors)) for p in paths]


def _read_args(selectors: Selectors) -> dict:
    return dict(time_col=selectors.time, input_col=selectors.input, output_col=selectors.output,
                time_unit=selectors.time_unit, sample_time=selectors.sample_time)
