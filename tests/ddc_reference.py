"""Frozen copy of stage 2 as it was before the speed-up (fdi_audit/clustering/ddc.py, and
pipeline.classify and segments_of at commit b204917): the oracle that tests/test_clustering_fast.py holds
the fast code to (its decisions exactly, its numbers to rounding since ddc's linear algebra is
the _ddc extension's). Readable and slow on purpose; do not optimise."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Hashable

import numpy as np
from fdi_audit.stage1.quantiles import chi2_isf

from fdi_audit.stage2 import ClusterState
from fdi_audit.stage2 import Segment
from fdi_audit.config import ClusteringConfig


@dataclass(frozen=True)
class Decision:
    """What happened to one pattern: "join" cluster, "new" (founded cluster) or "guard"
    (kept aside, cluster = the nearest). ``distance``: Q of eq. 8 to the nearest cluster."""

    action: str
    cluster: int | None
    distance: float


@dataclass
class PendingPattern:
    """A guard-zone pattern waiting for a decision. x: (d,), cov: (d, d)."""

    key: Hashable
    x: np.ndarray
    cov: np.ndarray
    group: Hashable


class ReferenceClusterer:
    """Unsupervised classifier of converged parameter estimates.

    ``clusters`` may start from a registry; ids of new clusters continue after ``next_id``.
    ``add(x, cov, key, group)`` decides one pattern (x: (d,) estimate, cov: (d, d) its own
    covariance). ``close_group(group)`` decides that group's guard-zone patterns. Decisions
    of earlier patterns that later get decided are collected in ``resolved``."""

    def __init__(self, config: ClusteringConfig, dim: int,
                 clusters: list[ClusterState] | None = None, next_id: int | None = None):
        self.config = config
        self.dim = dim
        self.clusters = [c.copy() for c in clusters or []]
        self.next_id = next_id or max((c.id for c in self.clusters), default=0) + 1
        self.accept = config.accept if config.accept is not None else chi2_isf(config.accept_alpha, dim)
        self.new = config.new if config.new is not None else chi2_isf(config.new_alpha, dim)
        self.new = max(self.new, self.accept)
        self.pending: list[PendingPattern] = []
        self.resolved: dict[Hashable, Decision] = {}
        self.founded: set[int] = set()
        self.sources: dict[int, set] = {}  # cluster id -> logs its members came from here
        self.source: Hashable = None  # the log of the pattern being decided
        self.group: Hashable = None  # the stretch of the pattern being decided
        self.founded_by: dict[int, Hashable] = {}  # cluster id -> the stretch that founded it here

    def set_source(self, group: Hashable) -> None:
        self.group = group
        self.source = group[0] if isinstance(group, tuple) else group

    def metric(self, cluster: ClusterState, cov: np.ndarray) -> np.ndarray:
        """R of eq. 8 for a pattern with own covariance ``cov`` (d, d): the cluster's
        covariance; for a pattern from a log the cluster has no member of yet, plus the part
        of ``cov`` that exceeds the members' (another log may be noisier)."""
        if self.source in self.sources.get(cluster.id, ()):
            return cluster.covariance
        return cluster.covariance + excess(cov, cluster.r0)

    def distance(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray) -> float:
        """Eq. 8: Q = (x - m)' R^-1 (x - m) with R = ``metric(cluster, cov)``."""
        diff = x - cluster.mean
        return float(diff @ np.linalg.solve(self.metric(cluster, cov), diff))

    def nearest(self, x: np.ndarray, cov: np.ndarray) -> tuple[ClusterState | None, float]:
        """Eq. 9: the cluster with the smallest Q, and that Q (None, inf with no clusters or
        no finite Q). One batched solve over all clusters (the same LAPACK call per matrix
        as ``distance``)."""
        if not self.clusters:
            return None, np.inf
        diffs = x - np.array([c.mean for c in self.clusters])
        sol = np.linalg.solve(np.array([self.metric(c, cov) for c in self.clusters]), diffs[..., None])
        q = np.array([d @ s[:, 0] for d, s in zip(diffs, sol)])
        j = int(np.argmin(np.where(np.isnan(q), np.inf, q)))
        return (self.clusters[j], float(q[j])) if q[j] < np.inf else (None, np.inf)

    def decide(self, x: np.ndarray, cov: np.ndarray) -> Decision:
        """Eq. 10, 12, 13 without changing any cluster."""
        cluster, q = self.nearest(x, cov)
        if cluster is None or q >= self.new:
            return Decision("new", None, q)
        if q < self.accept:
            return Decision("join", cluster.id, q)
        return Decision("guard", cluster.id, q)

    def add(self, x: np.ndarray, cov: np.ndarray, key: Hashable = None,
            group: Hashable = None) -> Decision:
        cov = cap_condition(cov, self.config.max_condition)
        self.set_source(group)
        decision = self.decide(x, cov)
        if decision.action == "guard":
            self.pending.append(PendingPattern(key, x, cov, group))
            return decision
        decision = self.apply(decision, x, cov)
        self.resolve_pending()
        return decision

    def apply(self, decision: Decision, x: np.ndarray, cov: np.ndarray) -> Decision:
        if decision.action == "join":
            self.join(self.by_id(decision.cluster), x, cov)
            return decision
        cluster = self.found(x, cov)
        return Decision("new", cluster.id, decision.distance)

    def by_id(self, cluster_id: int) -> ClusterState:
        return next(c for c in self.clusters if c.id == cluster_id)

    def join(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray) -> None:
        """Eq. 11 with the old n and m, then the covariance floor."""
        n = cluster.count
        diff = x - cluster.mean
        cluster.covariance = cluster.covariance + (n / (n + 1) * np.outer(diff, diff) - cluster.covariance) / (n + 1)
        cluster.mean = cluster.mean + diff / (n + 1)
        cluster.count = n + 1
        if self.config.r0 is None:  # the floor follows the members' own mean covariance
            cluster.r0 = cluster.r0 + (cov - cluster.r0) / (n + 1)
        cluster.covariance = apply_floor(cluster.covariance, cluster.r0, self.config.floor)
        self.sources.setdefault(cluster.id, set()).add(self.source)

    def found(self, x: np.ndarray, cov: np.ndarray) -> ClusterState:
        """Eq. 12: a new cluster {m = x, R = R0, n = 1}."""
        r0 = self.config.r0 * np.eye(self.dim) if self.config.r0 is not None else cov.copy()
        cluster = ClusterState(self.next_id, x.copy(), r0.copy(), r0, 1)
        self.next_id += 1
        self.clusters.append(cluster)
        self.founded.add(cluster.id)
        self.founded_by[cluster.id] = self.group
        self.sources[cluster.id] = {self.source}
        return cluster

    def resolve_pending(self) -> None:
        """Re-decide guard-zone patterns after the clusters changed; keep the undecided."""
        changed = True
        while changed and self.pending:
            changed = False
            for p in list(self.pending):
                self.set_source(p.group)
                decision = self.decide(p.x, p.cov)
                if decision.action != "guard":
                    self.pending.remove(p)
                    self.resolved[p.key] = self.apply(decision, p.x, p.cov)
                    changed = True

    def close_group(self, group: Hashable, segment_clusters: set[int] = frozenset()) -> None:
        """Decide the guard-zone patterns of a finished segment together: their pooled mean
        joins the nearest cluster if it falls inside A or is a cluster other patterns of the
        same segment joined (``segment_clusters``); otherwise they found one new cluster."""
        members = [p for p in self.pending if p.group == group]
        if not members:
            return
        self.pending = [p for p in self.pending if p.group != group]
        self.set_source(group)
        pooled = np.mean([p.x for p in members], axis=0)
        cluster, q = self.nearest(pooled, np.mean([p.cov for p in members], axis=0))
        if cluster is not None and (q < self.accept or cluster.id in segment_clusters):
            for p in members:
                self.join(cluster, p.x, p.cov)
                self.resolved[p.key] = Decision("join", cluster.id, self.distance(cluster, p.x, p.cov))
        else:
            first = self.found(members[0].x, members[0].cov)
            self.resolved[members[0].key] = Decision("new", first.id, q)
            for p in members[1:]:
                self.join(first, p.x, p.cov)
                self.resolved[p.key] = Decision("join", first.id, self.distance(first, p.x, p.cov))
        self.resolve_pending()

    def close_stretch(self, group: Hashable,
                      members: list[tuple[Hashable, np.ndarray, np.ndarray, Decision]]) -> None:
        """The end of a converged stretch: its guard-zone patterns are decided
        (``close_group``), then clusters it founded for its own patterns join its cluster
        (``unify_stretch``). members: (key, x (d,), cov (d, d), decision) of its patterns."""
        self.close_group(group, {d.cluster for *_, d in members if d.action != "guard"})
        final = [(key, x, cov, self.resolved.get(key, d)) for key, x, cov, d in members]
        self.unify_stretch(group, [(key, x, cov, d.cluster) for key, x, cov, d in final if d.action != "guard"])

    def unify_stretch(self, group: Hashable, members: list[tuple[Hashable, np.ndarray, np.ndarray, int]]) -> None:
        """One converged stretch is one condition (the detector found no change inside it).
        Clusters this stretch founded that hold only its own patterns (e.g. a tile beyond B
        of a young cluster whose R is still about one tile's own covariance, or of a cluster
        learned from a less noisy log) join the stretch's cluster: the one existing cluster
        other patterns of the stretch joined, or else the first cluster the stretch founded.
        With patterns in two existing clusters the stretch is ambiguous and nothing changes.
        members: (key, x (d,), cov (d, d), cluster id) of the stretch's decided patterns."""
        counts = Counter(cluster for *_, cluster in members)
        local = [c for c in dict.fromkeys(cluster for *_, cluster in members)
                 if self.founded_by.get(c) == group and self.by_id(c).count == counts[c]]
        existing = [c for c in counts if c not in local]
        if len(existing) > 1 or len(counts) < 2:
            return
        anchor = existing[0] if existing else local[0]
        target = self.by_id(anchor)
        self.set_source(group)
        for key, x, cov, cluster_id in members:
            if cluster_id in local and cluster_id != anchor:
                cov = cap_condition(cov, self.config.max_condition)
                self.resolved[key] = Decision("join", anchor, self.distance(target, x, cov))
                self.join(target, x, cov)
        for cluster_id in sorted(set(local) - {anchor}, reverse=True):
            self.clusters.remove(self.by_id(cluster_id))
            self.founded.discard(cluster_id)
            self.sources.pop(cluster_id, None)
            del self.founded_by[cluster_id]
            if cluster_id == self.next_id - 1:
                self.next_id -= 1

def raise_in_metric(M: np.ndarray, r0: np.ndarray, low: float) -> tuple[np.ndarray, np.ndarray]:
    """The eigenvalues of the symmetric (d, d) M measured in the metric of r0 (symmetric
    positive definite), and M with those eigenvalues raised to at least ``low``."""
    L = np.linalg.cholesky(r0)
    Linv = np.linalg.inv(L)
    W = Linv @ M @ Linv.T
    w, V = np.linalg.eigh((W + W.T) / 2)
    return w, L @ ((V * np.maximum(w, low)) @ V.T) @ L.T


def excess(cov: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """The part of ``cov`` that exceeds ``r0`` (both (d, d) symmetric positive definite):
    cov - r0 with its negative eigenvalues, measured in the metric of r0, set to zero."""
    return raise_in_metric(cov - r0, r0, 0.0)[1]


def apply_floor(R: np.ndarray, r0: np.ndarray, floor: float) -> np.ndarray:
    """Raise the eigenvalues of R, measured in the metric of r0, to at least ``floor``.

    R, r0: (d, d) symmetric positive definite. Returns a symmetric (d, d) matrix."""
    w, raised = raise_in_metric(R, r0, floor)
    return (R + R.T) / 2 if w.min() >= floor else raised


def cap_condition(cov: np.ndarray, max_condition: float) -> np.ndarray:
    """Raise the eigenvalues of the symmetric (d, d) ``cov`` to at least its largest over
    ``max_condition``: a direction claimed to be known far better than the others (such as
    the static gain under prefiltered IV) is not trusted beyond that ratio."""
    w, V = np.linalg.eigh((cov + cov.T) / 2)
    low = w.max() / max_condition
    if w.min() >= low:
        return cov
    return (V * np.maximum(w, low)) @ V.T


def reference_classify(logs, clusterer):
    """pipeline.classify as it was, without segments: every pattern's Decision when it was
    added, and its final Decision (after guard zones and stretches were closed)."""
    decided = {}
    for li, stretches in enumerate(logs):
        for si, stretch in enumerate(stretches):
            for pi, p in enumerate(stretch.patterns):
                key = (li, si, pi)
                decided[key] = clusterer.add(p.theta, p.cov, key=key, group=(li, si))
            if stretch.kind == "converged" and si < len(stretches) - 1:
                clusterer.close_stretch((li, si), [((li, si, pi), p.theta, p.cov, decided[(li, si, pi)])
                                                   for pi, p in enumerate(stretch.patterns)])
    return dict(decided), {**decided, **clusterer.resolved}


def reference_segments(li, stretches, decided):
    """pipeline.segments_of as it was, with classify's founded_at, for one log."""
    founded_at = {}
    for key in sorted(decided):
        if decided[key].action == "new":
            founded_at.setdefault(decided[key].cluster, key)
    segments = []
    for si, s in enumerate(stretches):
        if s.kind != "converged":
            segments.append(Segment(s.kind, s.start, s.end, detected_at=s.detected_at, test=s.test))
            continue
        for pi, p in enumerate(s.patterns):
            d = decided[(li, si, pi)]
            kind = "guard" if d.action == "guard" else "converged"
            cluster = None if kind == "guard" else d.cluster
            new = cluster is not None and founded_at.get(cluster) == (li, si, pi)
            start = s.start if pi == 0 else p.start
            prev = segments[-1] if segments else None
            if prev and prev.kind == kind and prev.cluster == cluster and prev.start >= s.start:
                prev.end = p.end
                prev.patterns += 1
                prev.distance = max(prev.distance, d.distance)
                prev.new_cluster = prev.new_cluster or new
            else:
                segments.append(Segment(kind, start, p.end, cluster, new, d.distance, patterns=1))
        segments[-1].end = s.end
    return segments
