"""What an analysis returns: per log its stretches and segments, and the clusters."""

from __future__ import annotations

from dataclasses import dataclass, field

from fdi_audit.analysis.structure import ModelChoice
from fdi_audit.config import Config
from fdi_audit.logs import LogData
from fdi_audit.offline import ZoneSamples
from fdi_audit.stage1 import Stretch, Trace
from fdi_audit.stage2 import ClusterState, Segment


@dataclass
class LogResult:
    """``run_id``: the registry run (None without a registry); ``stored``: True when the
    log had been analysed before and its stored run is reported instead; ``trace``: stage 1's
    per-sample history (``stage1.Trace``, log indices) when it was asked for; ``zones``: the
    samples stage 1 kept around its transition zones for the two-sided analysis (None when
    causal)."""

    log: LogData
    stretches: list[Stretch]
    segments: list[Segment] = field(default_factory=list)
    run_id: int | None = None
    stored: bool = False
    trace: Trace | None = None
    zones: ZoneSamples | None = None


@dataclass
class AnalysisResult:
    """``config``: the one every log was analysed with, its [model] settled; ``model``: how
    that structure was got (``analysis.structure.ModelChoice``)."""

    logs: list[LogResult]
    clusters: list[ClusterState]
    new_clusters: set[int]
    config: Config
    registry: str | None = None
    system: str | None = None
    model: ModelChoice | None = None

    def has_new_or_unlabelled(self) -> bool:
        """True if any converged segment is in a cluster new in this run or without a label."""
        labels = {c.id: c.label for c in self.clusters}
        return any(s.kind == "converged" and (s.cluster in self.new_clusters or not labels.get(s.cluster))
                   for r in self.logs for s in r.segments)
