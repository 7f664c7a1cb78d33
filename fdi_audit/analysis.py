"""Analyse logs end to end: read, stage 1 per log, stage 2 over all logs in order.

This is the application layer the CLI calls; the numeric work is in ``pipeline``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fdi_audit.clustering import ClusterState, DecisionDirectedClusterer
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError
from fdi_audit.logs import LogData, feed_log, read_log, stream_log
from fdi_audit.logs.stream_align import NullSink
from fdi_audit.pipeline import (Segment, Stretch, check_samples, classify, excitation_monitor, finish_stage1,
                                make_tracker, map_stage1)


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
    """Read every log and run stage 1 on it (in ``jobs`` processes), then cluster all
    patterns in the order the logs were given (so bad input fails before anything is
    learned). Streamed, the logs keep no per-sample arrays unless ``arrays`` (``stage1_of``)."""
    for path in paths:
        if progress:
            progress(path)
    results = [LogResult(log, s) for log, s in stage1_of(paths, selectors, config, jobs, arrays)]
    clusterer = DecisionDirectedClusterer(config.clustering, config.model.dim, clusters)
    for result, segments in zip(results, classify([r.stretches for r in results], clusterer)):
        result.segments = segments
    return AnalysisResult(results, clusterer.clusters, clusterer.founded, config)


def stage1(log: LogData, config: Config) -> list[Stretch]:
    """Stage 1 on each gap-free piece of ``log`` (``LogData.pieces``), see ``PieceStage1``."""
    return feed_log(log, PieceStage1(config, log.path)).finish()


class PieceStage1:
    """Stage 1 on each gap-free piece of a log, fed block by block (a sink of
    ``logs.stream_align``): the estimator and the detector start afresh in every piece, so
    nothing is estimated across a gap and no stretch spans one. Stretch and pattern indices
    are shifted to log indices. A piece too short for the detector is one transition
    stretch (test "gap"); a log with no piece long enough fails like a short log."""

    def __init__(self, config: Config, path: str):
        self.config, self.path = config, path
        self.stretches: list[Stretch] = []
        self.short: LogDataError | None = None
        self.pieces = self.analysed = 0
        self.lookback = 2 * config.detection.window  # see ``referenced``

    def referenced(self, lo: int, hi: int) -> list[int]:
        """Log sample indices in [lo, hi] (lo at most ``lookback`` before the samples fed
        so far) that a segment may start or end at: stretch starts, detections and every
        tile boundary of a converged stretch (start + m N; the tiles a block made start at
        most N samples before it). A superset; stretch ends are the next one's starts."""
        a, n = self.start, self.config.detection.window
        out: list[int] = []
        stretches = self.tracker.stretches
        for i in range(len(stretches) - 1, -1, -1):
            s = stretches[i]
            end = hi - a if i == len(stretches) - 1 else s.end
            if end < lo - a:
                break
            out += [s.start] if s.detected_at is None else [s.start, s.detected_at]
            if s.kind == "converged":
                out.extend(range(s.start + max(-((s.start + a - lo) // n), 0) * n, end + 1, n))
        return [k + a for k in out]

    def start_piece(self, start: int) -> None:
        self.start, self.samples = start, 0
        self.tracker = make_tracker(self.config)
        self.monitor = excitation_monitor(self.config)

    def feed(self, u, y) -> None:
        self.tracker.feed(u, y)
        self.monitor.feed(u)
        self.samples += len(y)

    def end_piece(self) -> None:
        a, b = self.start, self.start + self.samples
        self.pieces += 1
        try:
            check_samples(self.samples, self.config)
        except LogDataError as e:  # too short for two windows
            self.short = e
            self.stretches.append(Stretch("transition", a, b, None, "gap"))
            return
        for s in finish_stage1(self.tracker, self.monitor, self.config):
            s.start, s.end = s.start + a, s.end + a
            s.detected_at = None if s.detected_at is None else s.detected_at + a
            for p in s.patterns:
                p.start, p.end = p.start + a, p.end + a
            self.stretches.append(s)
        self.analysed += 1

    def finish(self) -> list[Stretch]:
        if self.short is not None and self.pieces == 1:
            raise self.short
        if not self.analysed:
            raise LogDataError(f"{self.path}: every piece between its gaps is too short: "
                               f"{self.short}")
        return self.stretches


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


def scan_log(path: str, selectors: Selectors, indices=(), sha256: str | None = None) -> LogData:
    """The LogData of ``path`` streamed without analysing it (e.g. a stored run's log);
    ``indices``: the sample indices whose seconds will be asked for (segment boundaries)."""
    return stream_log(path, lambda: KeepTimes(indices), sha256, **_read_args(selectors))[0]


class KeepTimes(NullSink):
    """A sink that drops the samples and asks for the times of ``indices`` only."""

    lookback = 0

    def __init__(self, indices):
        self.indices = np.unique(np.asarray(indices, dtype=np.int64))

    def referenced(self, lo: int, hi: int) -> np.ndarray:
        return self.indices[(self.indices >= lo) & (self.indices <= hi)]


def stream_stage1(item: tuple[str, Selectors, str | None], config: Config
                  ) -> tuple[LogData, list[Stretch]]:
    """Read the log ``item`` = (path, selectors, sha256 or None) block by block into stage 1
    (CSV: no per-sample arrays kept): (LogData, stretches)."""
    path, selectors, sha = item
    log, runner = stream_log(path, lambda: PieceStage1(config, str(path)), sha,
                             **_read_args(selectors))
    return log, runner.finish()


def read_logs(paths: list[str], selectors: Selectors) -> list[LogData]:
    return [read_log(p, **_read_args(selectors)) for p in paths]


def _read_args(selectors: Selectors) -> dict:
    return dict(time_col=selectors.time, input_col=selectors.input, output_col=selectors.output,
                time_unit=selectors.time_unit, sample_time=selectors.sample_time)
