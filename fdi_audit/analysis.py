"""Analyse logs end to end: read, stage 1 per log, stage 2 over all logs in order.

This is the application layer the CLI calls; the numeric work is in ``pipeline``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from fdi_audit.clustering import ClusterState, DecisionDirectedClusterer
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError
from fdi_audit.logs import LogData, read_log
from fdi_audit.pipeline import Segment, Stretch, classify, map_stage1, run_stage1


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
            progress: Callable[[str], None] | None = None, jobs: int = 1) -> AnalysisResult:
    """Read every log first (so bad input fails before anything is learned), run stage 1 on
    each (in ``jobs`` processes), then cluster all patterns in the order the logs were given."""
    logs = read_logs(paths, selectors)
    for log in logs:
        if progress:
            progress(log.path)
    results = [LogResult(log, s) for log, s in zip(logs, map_stage1(stage1, logs, config, jobs))]
    clusterer = DecisionDirectedClusterer(config.clustering, config.model.dim, clusters)
    for result, segments in zip(results, classify([r.stretches for r in results], clusterer)):
        result.segments = segments
    return AnalysisResult(results, clusterer.clusters, clusterer.founded, config)


def stage1(log: LogData, config: Config) -> list[Stretch]:
    """Stage 1 on each gap-free piece of ``log`` (``LogData.pieces``): the estimator and the
    detector start afresh in every piece, so nothing is estimated across a gap and no
    stretch spans one. Stretch and pattern indices are shifted to log indices. A piece too
    short for the detector is one transition stretch (test "gap"); a log with no piece long
    enough fails like a short log."""
    if len(log.pieces) <= 1:
        return run_stage1(log.u, log.y, config)
    out: list[Stretch] = []
    short: LogDataError | None = None
    analysed = 0
    for a, b in log.pieces:
        try:
            stretches = run_stage1(log.u[a:b], log.y[a:b], config)
        except LogDataError as e:  # too short for two windows
            short = e
            out.append(Stretch("transition", a, b, None, "gap"))
            continue
        for s in stretches:
            s.start, s.end = s.start + a, s.end + a
            s.detected_at = None if s.detected_at is None else s.detected_at + a
            for p in s.patterns:
                p.start, p.end = p.start + a, p.end + a
        out.extend(stretches)
        analysed += 1
    if not analysed:
        raise LogDataError(f"{log.path}: every piece between its gaps is too short: {short}")
    return out


def read_logs(paths: list[str], selectors: Selectors) -> list[LogData]:
    return [read_log(p, time_col=selectors.time, input_col=selectors.input,
                     output_col=selectors.output, time_unit=selectors.time_unit,
                     sample_time=selectors.sample_time) for p in paths]
