"""Analyse logs end to end: each log read block by block through stage 1, with stage 2
beside it in one thread (``beside``). ``analyse_log`` is the one analysis path: the
library API, the registry (``registry.persist``) and the bench call it. No registry here;
the numeric work is in ``stage1`` and ``stage2``."""

from __future__ import annotations

from typing import Callable

from fdi_audit.analysis.beside import Stage2Thread, quick_handover
from fdi_audit.analysis.pieces import Both, PieceStage1
from fdi_audit.analysis.results import AnalysisResult, LogResult
from fdi_audit.analysis.selectors import Selectors, read_args
from fdi_audit.analysis.structure import resolve_model
from fdi_audit.config import Config
from fdi_audit.logs import feed_log, read_log, stream_log
from fdi_audit.offline import two_sided
from fdi_audit.stage1 import default_every
from fdi_audit.stage1.settling import Collector
from fdi_audit.stage2 import Classifier, ClusterState, DecisionDirectedClusterer


def analyze(paths: list[str], config: Config, selectors: Selectors = Selectors(),
            clusters: list[ClusterState] | None = None,
            progress: Callable[[str], None] | None = None, arrays: bool = False,
            trace_every: int | None = 0) -> AnalysisResult:
    """Analyse the logs at ``paths`` in order (``analyse_log``), clustering from
    ``clusters`` (default: none known). ``arrays``: keep each log's samples (``LogData.t``,
    ``u``, ``y``; for plots and annotations); ``trace_every``: see ``analyse_log``. With
    ``[model] auto`` the structure is chosen from the head of the first log first
    (``structure.resolve_model``)."""
    config, model = resolve_model(paths, config, selectors)
    classifier = Classifier(DecisionDirectedClusterer(config.clustering, config.model.dim, clusters))
    results = []
    for path in paths:
        if progress:
            progress(path)
        result, classifier = analyse_log(path, selectors, config, classifier, arrays, trace_every)
        results.append(result)
    finish_segments(results, classifier, config)
    return AnalysisResult(results, classifier.clusterer.clusters, classifier.clusterer.founded, config, model=model)


def finish_segments(results: list[LogResult], classifier: Classifier, config: Config) -> None:
    """Stage 2's final segments of each log (``Classifier.finish``) into ``results``, made
    two-sided (``offline.two_sided``) unless the config is causal."""
    for result, segments in zip(results, classifier.finish()):
        if config.segmentation.two_sided and result.zones is not None:
            segments = two_sided(segments, result.zones, config.model, result.log.pieces, config.detection.window,
                                 config.segmentation.level)
        result.segments = segments


def stage1_log(path: str, selectors: Selectors, config: Config) -> LogResult:
    """Stage 1 alone over the log at ``path``, streamed as ``analyse_log`` streams it: its
    LogData (without samples), its stretches with their patterns and the samples kept around
    its zones. What a fleet worker runs: stage 2 then runs where the registry is
    (``registry.persist.store``)."""
    log, sink = stream_log(path, lambda: PieceStage1(config, str(path)), **read_args(selectors))
    return LogResult(log, sink.finish().stretches, zones=sink.zones)


def analyse_log(path: str, selectors: Selectors, config: Config, before: Classifier, arrays: bool = False,
                trace_every: int | None = 0) -> tuple[LogResult, Classifier]:
    """One log in one pass: (its LogResult: LogData, stretches with their patterns, stage
    1's ``Trace`` or None, the samples kept around its zones; the Classifier after it; its
    segments come from ``finish_segments``). Stage 1 reads the log block by block
    (``logs.stream_log``; whole with ``arrays``); stage 2 clusters the stretches as they settle, in a thread, from a copy of
    ``before`` (left as it was). The stretches are kept so that stage 2 can run again
    without stage 1 (``stage2.feed_stage2``: the registry changed meanwhile). A stream
    pass that does not hold (``stream_log`` may read an MCAP twice) starts stage 2 afresh.
    ``trace_every``: 0 keeps no trace, n > 0 one point every n samples of each piece (in the
    same pass), None at most ``stage1.MAX_POINTS`` points (needs ``arrays``)."""
    passes: list[tuple[Collector, Stage2Thread]] = []
    stage1s: list[PieceStage1] = []

    def begun() -> Classifier:
        classifier = before.fork()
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
                log = read_log(path, **read_args(selectors))
                every = default_every(len(log.y)) if trace_every is None else every
                runner = feed_log(log, sink())
            else:
                log, runner = stream_log(path, sink, **read_args(selectors))
            runner.finish()
    except BaseException:
        if passes:
            passes[-1][1].cancel()
        raise
    kept, beside = passes[-1]
    after = beside.join()
    after.end_log()
    return LogResult(log, kept.stretches, trace=stage1s[-1].trace, zones=stage1s[-1].zones), after
