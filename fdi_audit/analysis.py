"""Analyse logs end to end: read, stage 1 per log, stage 2 over all logs in order.

This is the application layer the CLI calls; the numeric work is in ``pipeline``."""

from __future__ import annotations

import copy
import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait
from contextlib import nullcontext
from dataclasses import dataclass, field
from functools import cache
from typing import Callable

from fdi_audit.clustering import ClusterState, DecisionDirectedClusterer
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError
from fdi_audit.logs import LogData, feed_log, read_log, stream_log
from fdi_audit.logs.stream_align import NullSink
from fdi_audit.pipeline import (Segment, Stretch, check_samples, classify, excitation_monitor, make_tracker,
                                map_stage1, min_samples, unexcited_reach)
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


@dataclass
class LogResult:
    """``run_id``: the registry run (None without a registry); ``stored``: True when the
    log had been analysed before and its stored run is reported instead."""

    log: LogData
    stretches: list[Stretch]
    segments: list[Segment] = field(default_factory=list)
    run_id: int | None = None
    stored: bool = False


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
            progress: Callable[[str], None] | None = None, jobs: int = 1,
            arrays: bool = False) -> AnalysisResult:
    """Read every log, run stage 1 on it and cluster all patterns in the order the logs were
    given: with one job streamed, stage 2 beside stage 1 (``stages_together``); with ``jobs``
    > 1 or ``arrays`` (the logs' arrays kept, ``stage1_of``) stage 1 in ``jobs`` processes
    first. Both give the same results."""
    for path in paths:
        if progress:
            progress(path)
    clusterer = DecisionDirectedClusterer(config.clustering, config.model.dim, clusters)
    if jobs <= 1 and not arrays:
        logs, classifier = stages_together(paths, selectors, config, clusterer)
        results = [LogResult(log, [], segments) for log, segments in zip(logs, classifier.finish())]
        return AnalysisResult(results, classifier.clusterer.clusters, classifier.clusterer.founded, config)
    results = [LogResult(log, s) for log, s in stage1_of(paths, selectors, config, jobs, arrays)]
    for result, segments in zip(results, classify([r.stretches for r in results], clusterer)):
        result.segments = segments
    return AnalysisResult(results, clusterer.clusters, clusterer.founded, config)


def stages_together(paths: list[str], selectors: Selectors, config: Config,
                    clusterer: DecisionDirectedClusterer, shas: list[str] | None = None,
                    keep_thetas: bool = False, head=None) -> tuple[list[LogData], Classifier]:
    """Stream each log (in order) into stage 1, with stage 2 (``clusterer``) in a thread
    beside it fed the stretches as they settle: (LogData of each log, the Classifier, to
    ``finish()``). The same results as ``stage1_of`` then ``classify``, with neither the
    patterns of a whole log in memory nor stage 2 after stage 1. A stream pass that does not
    hold (``logs.stream_log`` may read a log twice) is clustered again from the state before
    that log. ``shas``: the files' sha256 if known; ``keep_thetas``: see ``Classifier``;
    ``head``: a ``head_start.HeadStart`` of the first log, already under way."""
    state = Classifier(clusterer, keep_thetas=keep_thetas)
    logs = []
    with quick_handover():
        for path, sha in zip(paths, shas or [None] * len(paths)):
            if head is not None and not logs:
                log, state = head.join(state)
            else:
                log, state = log_together(path, sha, selectors, config, lambda before=state: before)
            logs.append(log)
    return logs, state


def log_together(path: str, sha, selectors: Selectors, config: Config,
                 before: Callable[[], Classifier], stop: threading.Event | None = None
                 ) -> tuple[LogData, Classifier]:
    """One log of ``stages_together``: (its LogData, the Classifier after it). Each stream
    pass clusters in its own thread from a copy of ``before()`` (called there: it may wait
    for the registry); the pass that held wins. ``sha``: the file's sha256, a Future of it,
    or None; ``stop``: set to abandon the log (``PieceStage1``)."""
    passes: list[Stage2Thread] = []

    def begun() -> Classifier:
        classifier = copy.deepcopy(before())
        classifier.begin_log()
        return classifier

    def sink() -> PieceStage1:
        if passes:
            passes[-1].cancel()
        passes.append(Stage2Thread(begun))
        return PieceStage1(config, str(path), passes[-1], stop)

    try:
        log, runner = stream_log(path, sink, sha, **_read_args(selectors))
        runner.finish()
    except BaseException:
        if passes:
            passes[-1].cancel()
        raise
    after = passes[-1].join()
    after.end_log()
    return log, after


def stage1(log: LogData, config: Config) -> list[Stretch]:
    """Stage 1 on each gap-free piece of ``log`` (``LogData.pieces``), see ``PieceStage1``."""
    return feed_log(log, PieceStage1(config, log.path)).finish().stretches


class Abandoned(Exception):
    """Stage 1 of a log was stopped from outside (``PieceStage1.stop``)."""


@cache
def excitation_worker() -> ThreadPoolExecutor:
    """The thread that runs the excitation check of a block while stage 1's kernel (which
    releases the GIL) tracks it: the check is numpy work on the block, a tenth of stage 1's
    time on the paper preset, that would otherwise run after the kernel on the same thread
    (measured on a 10 M-sample CSV: 0.3-0.6 s less wall time)."""
    return ThreadPoolExecutor(1, thread_name_prefix="fdi-audit excitation")


os.register_at_fork(after_in_child=excitation_worker.cache_clear)  # a forked --jobs worker has no such thread


class PieceStage1:
    """Stage 1 on each gap-free piece of a log, fed block by block (a sink of
    ``logs.stream_align``): the estimator and the detector start afresh in every piece, so
    nothing is estimated across a gap and no stretch spans one. The stretches, in log
    indices, go to ``target`` as they settle (``settling.Settler``; default a
    ``settling.Collector`` that keeps them). A piece too short for the detector is one
    transition stretch (test "gap"); a log with no piece long enough fails like a short log.
    ``stop``: once set, the next block raises ``Abandoned``."""

    def __init__(self, config: Config, path: str, target=None, stop: threading.Event | None = None):
        self.config, self.path, self.stop = config, path, stop
        self.target = Collector() if target is None else target
        self.beside = getattr(self.target, "beside", nullcontext)  # see ``stage2_thread``
        self.short: LogDataError | None = None
        self.pieces = self.analysed = 0

    def start_piece(self, start: int) -> None:
        self.start, self.samples = start, 0
        self.tracker = make_tracker(self.config)
        self.monitor = excitation_monitor(self.config)
        self.settler = Settler(self.tracker, self.monitor, unexcited_reach(self.config), start, self.target)

    def feed(self, u, y) -> None:
        if self.stop is not None and self.stop.is_set():
            raise Abandoned(self.path)
        checked = excitation_worker().submit(self.monitor.feed, u)  # beside the kernel: see
        try:                                                        # ``excitation_worker``
            with self.beside():
                self.tracker.feed(u, y)
        finally:
            wait([checked])  # the monitor's error only once the tracker's is not raised
        checked.result()
        self.samples += len(y)
        if self.samples >= min_samples(self.config):  # a shorter piece is one "gap" stretch
            self.settler.advance()

    def end_piece(self) -> None:
        self.pieces += 1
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


def stage1_of(paths: list[str], selectors: Selectors, config: Config, jobs: int = 1,
              arrays: bool = False, shas: list[str] | None = None
              ) -> list[tuple[LogData, list[Stretch]]]:
    """(LogData, stretches) of each path in order, stage 1 in ``jobs`` processes:
    streamed (``stream_stage1``), or with ``arrays`` read whole first (plots, annotations).
    ``shas``: the files' sha256 if known."""
    if arrays:
        logs = read_logs(paths, selectors)
        return list(zip(logs, map_stage1(stage1, logs, config, jobs)))
    items = [(p, selectors, sha) for p, sha in zip(paths, shas or [None] * len(paths))]
    return map_stage1(stream_stage1, items, config, jobs)


def scan_log(path: str, selectors: Selectors, sha256: str | None = None) -> LogData:
    """The LogData of ``path`` streamed without analysing it (e.g. a stored run's log)."""
    return stream_log(path, NullSink, sha256, **_read_args(selectors))[0]


def stream_stage1(item: tuple[str, Selectors, str | None], config: Config
                  ) -> tuple[LogData, list[Stretch]]:
    """Read the log ``item`` = (path, selectors, sha256 or None) block by block into stage 1
    (CSV: no per-sample arrays kept): (LogData, stretches)."""
    path, selectors, sha = item
    log, runner = stream_log(path, lambda: PieceStage1(config, str(path)), sha,
                             **_read_args(selectors))
    return log, runner.finish().stretches


def read_logs(paths: list[str], selectors: Selectors) -> list[LogData]:
    return [read_log(p, **_read_args(selectors)) for p in paths]


def _read_args(selectors: Selectors) -> dict:
    return dict(time_col=selectors.time, input_col=selectors.input, output_col=selectors.output,
                time_unit=selectors.time_unit, sample_time=selectors.sample_time)
