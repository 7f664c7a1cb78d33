"""Per-sample data for plots and annotations: one log's trace, segments and clusters.

An analysis asked for a trace (``analysis.analyse_log(trace_every=...)``) records it in its
one stage-1 pass (``view_of``); ``log_view`` runs stage 1 with a trace for a run loaded from
the registry (deterministic, so the stretches equal the ones the analysis classified) and
joins it with the run's segments and clusters."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fdi_audit.config import Config
from fdi_audit.logs.timeline import seconds_of
from fdi_audit.stage1 import (Stretch, ZoneTracker, default_every, excitation_monitor, finish_stage1, min_samples,
                              traced_stage1)
from fdi_audit.stage1.tracker import f_thresholds
from fdi_audit.stage2 import ClusterState, Segment


@dataclass
class LogView:
    """Everything the figures and the annotated MCAP need for one log.

    ``k`` (m,) sample indices of the trace; ``t`` (m,) seconds since the first sample;
    ``log_t`` (n,) the log's own sample times (gaps kept);
    ``theta`` (m, d); ``energy`` (m,) window sum of squared a-priori residuals;
    ``statistic`` (m,) parameter-test F (nan when the window is not full); ``converged``
    (m,) bool. ``segments`` / ``stretches`` in sample indices; ``clusters`` the analysis'
    clusters; ``energy_threshold`` aT when absolute (None when scaled from the data);
    ``statistic_threshold`` the parameter test's F threshold; ``names`` parameter names."""

    path: str
    sample_time: float
    samples: int
    k: np.ndarray
    t: np.ndarray
    log_t: np.ndarray
    theta: np.ndarray
    energy: np.ndarray
    statistic: np.ndarray
    converged: np.ndarray
    segments: list[Segment]
    stretches: list[Stretch]
    clusters: list[ClusterState]
    names: list[str]
    energy_threshold: float | None = None
    statistic_threshold: float | None = None
    new_clusters: set[int] = field(default_factory=set)

    def seconds(self, k):
        """Seconds since the first sample of sample index k (``LogData.seconds``)."""
        return seconds_of(self.log_t.__getitem__, len(self.log_t), self.sample_time, k)

    @property
    def labels(self) -> dict[int, str | None]:
        return {c.id: c.label for c in self.clusters}

    def decision(self) -> np.ndarray:
        """Cluster id at each trace sample, shape (m,), float with nan outside clusters."""
        out = np.full(len(self.k), np.nan)
        for s in self.segments:
            if s.kind == "converged" and s.cluster is not None:
                out[(self.k >= s.start) & (self.k < s.end)] = s.cluster
        return out

    def kind_at(self) -> list[str]:
        """Segment kind at each trace sample ("transition" | "converged" | "guard" | "unexcited")."""
        kinds = np.array(["transition"] * len(self.k), dtype=object)
        for s in self.segments:
            kinds[(self.k >= s.start) & (self.k < s.end)] = s.kind
        return list(kinds)

    def pattern_clusters(self) -> list[tuple[np.ndarray, int | None]]:
        """(theta (d,), cluster id or None) of every committed pattern, in order."""
        out = []
        for st in self.stretches:
            for p in st.patterns:
                seg = next((s for s in self.segments if s.start <= p.start and p.end <= s.end), None)
                out.append((p.theta, seg.cluster if seg and seg.kind == "converged" else None))
        return out


def parameter_names(config: Config) -> list[str]:
    m = config.model
    return [f"a{i + 1}" for i in range(m.na)] + [f"b{i + 1}" for i in range(m.nb)]


def traced(u: np.ndarray, y: np.ndarray, config: Config, every: int,
           progress: Callable[[int, int], None] | None = None, block: int = 2000):
    """``traced_stage1`` with an optional ``progress(done, total)`` callback per block."""
    if progress is None:
        return traced_stage1(u, y, config, every)
    n = len(y)
    if n < min_samples(config):
        return traced_stage1(u, y, config, every)  # raises stage 1's own error
    tracker, monitor = ZoneTracker(config, every), excitation_monitor(config)
    for i in range(0, n, block):
        tracker.feed(u[i:i + block], y[i:i + block])
        monitor.feed(u[i:i + block])
        progress(min(i + block, n), n)
    return finish_stage1(tracker, monitor, config), tracker.trace


def log_view(log, segments: list[Segment], clusters: list[ClusterState], config: Config,
             every: int | None = None, new_clusters: set[int] | None = None,
             progress: Callable[[int, int], None] | None = None) -> LogView:
    """Trace ``log`` (a LogData) and join it with its ``segments`` and the ``clusters``."""
    every = every or default_every(len(log.y))
    stretches, trace = traced(log.u, log.y, config, every, progress)
    return build_view(log, trace, stretches, segments, clusters, config, new_clusters)


def view_of(log, trace, stretches, segments, result) -> LogView:
    """The view of one log of an analysis ``result`` from its ``trace`` (``LogResult.trace``)."""
    return build_view(log, trace, stretches, segments, result.clusters, result.config, result.new_clusters)


def build_view(log, trace, stretches, segments, clusters, config, new_clusters) -> LogView:
    """Join a stage-1 ``trace`` and ``stretches`` of ``log`` with its classification."""
    a = trace.arrays()
    d = config.detection
    stat_threshold = f_thresholds(d, config.model.dim)[0] if "parameter" in d.tests else None
    energy_threshold = d.energy_threshold if "energy" in d.tests else None
    return LogView(log.path, log.sample_time, len(log.y), a["k"], log.seconds(a["k"]), log.t,
                   a["theta"].reshape(len(a["k"]), config.model.dim), a["energy"], a["statistic"],
                   a["converged"].astype(bool), segments, stretches, clusters, parameter_names(config),
                   energy_threshold, stat_threshold, set(new_clusters or ()))


def views_of(result, every: int | None = None, progress=None) -> list[LogView]:
    """One LogView per log of an ``AnalysisResult`` (stored runs are traced again too)."""
    return [log_view(r.log, r.segments, result.clusters, result.config, every,
                     result.new_clusters, progress) for r in result.logs]


def analyze_traced(paths: list[str], config: Config, selectors=None, every: int | None = None):
    """``analysis.analyze`` (no registry) keeping the trace of its one stage-1 pass per log:
    (AnalysisResult, [LogView per log])."""
    from fdi_audit.analysis import Selectors, analyze

    result = analyze(paths, config, selectors or Selectors(), arrays=True, trace_every=every)
    return result, [view_of(r.log, r.trace, r.stretches, r.segments, result) for r in result.logs]
