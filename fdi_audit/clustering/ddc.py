"""Decision-directed clustering (Young & Calvert 1974; paper eq. 8-13).

numpy.linalg and numpy expressions only, computed as the frozen tests/ddc_reference.py
computes them (a batched numpy.linalg call makes the same LAPACK call per matrix as one by
one), so the bits are the reference's; tests/test_clustering_fast.py holds them to it. Per
pattern the cost is numpy's per-call overhead, not the 4x4 arithmetic: hence the stacked
search over clusters (``nearest``) and the R0 factors planned ahead (``next_r0``)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Hashable

import numpy as np
from fdi_audit.stage1.quantiles import chi2_isf

from fdi_audit.clustering.state import ClusterState
from fdi_audit.config import ClusteringConfig


#: pending patterns from which ``first_to_leave`` decides them in one batch
BATCH = 8
#: patterns of an ``add_all`` batch after a joining one whose R0 is factored ahead (``next_r0``)
AHEAD = 16


@dataclass(frozen=True, slots=True)  # a long stretch keeps one per pattern until it closes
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


class DecisionDirectedClusterer:
    """Unsupervised classifier of converged parameter estimates.

    ``clusters`` may start from a registry; ids of new clusters continue after ``next_id``.
    ``add(x, cov, key, group)`` decides one pattern (x: (d,) estimate, cov: (d, d) its own
    covariance). ``close_group(group)`` decides that group's guard-zone patterns. Decisions
    of earlier patterns that later get decided are collected in ``resolved``. The clusters
    belong to the clusterer: change them only through its methods (it keeps them stacked)."""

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
        self.factors: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # id -> (r0, L, L^-1)
        self.planned: dict[int, list[tuple]] = {}  # id -> the next joins' R0s, factored (``next_r0``)
        self.stack: StackedClusters | None = None  # built by ``nearest``, dropped when clusters come or go
        self.pending_stack: tuple | None = None  # see ``stacked_pending``

    def set_source(self, group: Hashable) -> None:
        if group is not self.group:
            self.group = group
            self.source = group[0] if isinstance(group, tuple) else group

    def metric(self, cluster: ClusterState, cov: np.ndarray) -> np.ndarray:
        """R of eq. 8 for a pattern with own covariance ``cov`` (d, d): the cluster's
        covariance; for a pattern from a log the cluster has no member of yet, plus the part
        of ``cov`` that exceeds the members' (another log may be noisier)."""
        if self.source in self.sources.get(cluster.id, ()):
            return cluster.covariance
        return cluster.covariance + excess(cov, cluster.r0, self.factors_of(cluster))

    def factors_of(self, cluster: ClusterState) -> tuple[np.ndarray, np.ndarray]:
        """``factor(cluster.r0)``, kept until the cluster's r0 is replaced."""
        kept = self.factors.get(cluster.id)
        if kept is None or kept[0] is not cluster.r0:
            kept = (cluster.r0, *factor(cluster.r0))
            self.factors[cluster.id] = kept
        return kept[1:]

    def distance(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray) -> float:
        """Eq. 8: Q = (x - m)' R^-1 (x - m) with R = ``metric(cluster, cov)``."""
        diff = x - cluster.mean
        return float(diff @ np.linalg.solve(self.metric(cluster, cov), diff))

    def nearest(self, x: np.ndarray, cov: np.ndarray) -> tuple[ClusterState | None, float]:
        """Eq. 9: the cluster with the smallest Q, and that Q (None, inf with no clusters or
        no finite Q). One batched solve and one batched dot over all clusters (the same
        LAPACK and BLAS calls per cluster as ``distance``)."""
        if not self.clusters:
            return None, np.inf
        stack = self.stacked()
        metrics = self.with_excess(stack.covariances, cov, copy=True)
        diffs = x - stack.means
        return self.smallest((diffs[:, None, :] @ np.linalg.solve(metrics, diffs[..., None])).ravel().tolist())

    def stacked_pending(self, rest: list[PendingPattern]) -> tuple[np.ndarray, np.ndarray]:
        """xs (P, d) and covs (P, d, d) of ``rest``, kept while the same patterns wait (the
        pending list mostly stays as it was from one re-decision to the next)."""
        kept = self.pending_stack  # (the patterns themselves, so that none is freed and replaced)
        if kept is None or len(kept[0]) != len(rest) or any(a is not b for a, b in zip(kept[0], rest)):
            kept = self.pending_stack = (rest, np.array([p.x for p in rest]), np.array([p.cov for p in rest]))
        return kept[1], kept[2]

    def distances_each(self, xs: np.ndarray, covs: np.ndarray, groups: list) -> np.ndarray:
        """Q (P, K) of each pattern xs[i] (d,), covs[i] (d, d) of group groups[i] to every
        cluster, the clusters as they are, in one batched solve and dot (per pattern and
        cluster the same LAPACK and BLAS calls as ``nearest``). Rows of patterns whose solve
        fails are NaN (``nearest`` raises numpy's LinAlgError for them, if they get there)."""
        stack = self.stacked()
        diffs = xs[:, None, :] - stack.means  # (P, K, d)
        metrics = np.repeat(stack.covariances[None], len(xs), axis=0)
        for group in dict.fromkeys(groups):
            self.set_source(group)
            if self.missing_rows():
                for i in (i for i, g in enumerate(groups) if g == group):
                    self.with_excess(metrics[i], covs[i], copy=False)
        try:
            return (diffs[..., None, :] @ np.linalg.solve(metrics, diffs[..., None])).reshape(len(xs), -1)
        except np.linalg.LinAlgError:  # rare: find the rows that fail
            return np.array([self.solved_or_nan(d, m) for d, m in zip(diffs, metrics)])

    @staticmethod
    def solved_or_nan(diffs: np.ndarray, metrics: np.ndarray) -> np.ndarray:
        """Q (K,) of diffs (K, d) through metrics (K, d, d), or NaN if a solve fails."""
        try:
            return (diffs[:, None, :] @ np.linalg.solve(metrics, diffs[..., None])).ravel()
        except np.linalg.LinAlgError:
            return np.full(len(diffs), np.nan)

    def stacked(self) -> StackedClusters:
        if self.stack is None:
            self.stack = StackedClusters(self.clusters)
        return self.stack

    def missing_rows(self) -> list[int]:
        """The stacked rows of the clusters without a member from the current source."""
        missing = self.stack.missing.get(self.source)
        if missing is None:
            missing = [i for i, c in enumerate(self.clusters) if self.source not in self.sources.get(c.id, ())]
            self.stack.missing[self.source] = missing
        return missing

    def with_excess(self, metrics: np.ndarray, cov: np.ndarray, copy: bool) -> np.ndarray:
        """The clusters' covariances ``metrics`` (K, d, d) with ``metric``'s excess of
        ``cov`` added in the ``missing_rows`` (in a copy if ``copy`` and there are any)."""
        missing = self.missing_rows()
        if not missing:
            return metrics
        if copy:
            metrics = metrics.copy()
        metrics[missing] += self.excesses(missing, cov)
        return metrics

    def excesses(self, rows: list[int], cov: np.ndarray) -> np.ndarray:
        """``excess`` of ``cov`` (d, d) over the R0 of each cluster in the stacked ``rows``
        (n, d, d), by stacked products and one stacked eigh: the same BLAS and LAPACK calls
        per matrix as one by one. Where an eigenvalue is zero, np.maximum's choice between
        -0.0 and 0.0 may differ between a stack and a vector, so those are made one by one."""
        r0, L, Linv = self.stacked_factors(rows)
        W = Linv @ (cov - r0) @ Linv.transpose(0, 2, 1)
        w, V = np.linalg.eigh((W + W.transpose(0, 2, 1)) / 2)
        out = L @ ((V * np.maximum(w, 0.0)[:, None, :]) @ V.transpose(0, 2, 1)) @ L.transpose(0, 2, 1)
        for i in np.flatnonzero((w == 0).any(axis=1)).tolist():
            out[i] = excess(cov, r0[i], (L[i], Linv[i]))
        return out

    def stacked_factors(self, rows: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """R0, L and L^-1 (n, d, d) of the clusters in the stacked ``rows`` (``factors_of``),
        kept while their R0s stay."""
        clusters = [self.clusters[i] for i in rows]
        kept = self.stack.factors.get(tuple(rows))
        if kept is None or any(c.r0 is not r for c, r in zip(clusters, kept[0])):
            factors = [self.factors_of(c) for c in clusters]
            kept = ([c.r0 for c in clusters], np.array([c.r0 for c in clusters]),
                    np.array([f[0] for f in factors]), np.array([f[1] for f in factors]))
            self.stack.factors[tuple(rows)] = kept
        return kept[1:]

    def smallest(self, q: list[float]) -> tuple[ClusterState | None, float]:
        """The cluster with the smallest of the distances ``q`` (one per cluster) and that
        distance (a NaN never wins)."""
        finite = q
        total = sum(q)
        if total != total:
            finite = [np.inf if v != v else v for v in q]
        j = finite.index(min(finite))
        return (self.clusters[j], q[j]) if q[j] < np.inf else (None, np.inf)

    def decide(self, x: np.ndarray, cov: np.ndarray) -> Decision:
        """Eq. 10, 12, 13 without changing any cluster."""
        return self.judge(*self.nearest(x, cov))

    def judge(self, cluster: ClusterState | None, q: float) -> Decision:
        """Eq. 10, 12, 13 for the nearest ``cluster`` (None if there is none) at distance q."""
        if cluster is None or q >= self.new:
            return Decision("new", None, q)
        if q < self.accept:
            return Decision("join", cluster.id, q)
        return Decision("guard", cluster.id, q)

    def add(self, x: np.ndarray, cov: np.ndarray, key: Hashable = None,
            group: Hashable = None) -> Decision:
        return self.add_capped(x, cap_condition(cov, self.config.max_condition), key, group)

    def add_all(self, xs: list[np.ndarray], covs: list[np.ndarray], keys: list[Hashable],
                group: Hashable = None) -> list[Decision]:
        """``add`` of each pattern in order (x (d,), cov (d, d)); the covariances are capped
        together in one batched eigendecomposition."""
        if not xs:
            return []
        capped = list(cap_conditions(np.array(covs), self.config.max_condition))
        return [self.add_capped(x, cov, key, group, capped[i + 1:i + 1 + AHEAD])
                for i, (x, cov, key) in enumerate(zip(xs, capped, keys))]

    def add_capped(self, x: np.ndarray, cov: np.ndarray, key: Hashable, group: Hashable,
                   ahead: list[np.ndarray] = ()) -> Decision:
        """``add`` of a pattern whose covariance is already capped (``cap_condition``);
        ``ahead``: the capped covariances of the patterns that come next (see ``next_r0``)."""
        self.set_source(group)
        nearest, q = self.nearest(x, cov)
        decision = self.judge(nearest, q)
        if decision.action == "guard":
            self.pending.append(PendingPattern(key, x, cov, group))
            return decision
        if decision.action == "join":
            self.join(nearest, x, cov, ahead)
        else:
            decision = self.apply(decision, x, cov)
        if self.pending:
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

    def join(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray, ahead: list[np.ndarray] = ()) -> None:
        """Eq. 11 with the old n and m, then the covariance floor (``ahead``: see ``next_r0``)."""
        n = cluster.count
        diff = x - cluster.mean
        R = cluster.covariance + (n / (n + 1) * (diff[:, None] * diff) - cluster.covariance) / (n + 1)
        cluster.mean = cluster.mean + diff / (n + 1)
        cluster.count = n + 1
        if self.config.r0 is None:  # the floor follows the members' own mean covariance
            cluster.r0 = self.next_r0(cluster, cov, ahead)
        cluster.covariance = apply_floor(R, cluster.r0, self.config.floor, self.factors_of(cluster))
        members = self.sources.setdefault(cluster.id, set())
        if self.stack is not None:
            self.stack.update(cluster)
            if self.source not in members:
                self.stack.missing.clear()
        members.add(self.source)

    def next_r0(self, cluster: ClusterState, cov: np.ndarray, ahead: list[np.ndarray]) -> np.ndarray:
        """R0 + (cov - R0) / n of eq. 11 for a ``cluster`` that now has n members, and its
        ``factor`` kept for ``factors_of``. The floor needs that factor at every join, so the
        R0s that joins of the next patterns (covariances ``ahead``, in order) would give are
        factored in the same batched call (the same LAPACK calls per matrix); a join of the
        pattern planned next (the same cov after the same R0) takes its R0 from there."""
        planned = self.planned.pop(cluster.id, None)
        if planned and planned[0][0] is cluster.r0 and planned[0][1] is cov:
            r0, L, Linv = planned[0][2:]
            self.factors[cluster.id] = (r0, L, Linv)
            if len(planned) > 1:
                self.planned[cluster.id] = planned[1:]
            return r0
        r0s = [cluster.r0 + (cov - cluster.r0) / cluster.count]
        if ahead:
            for n, later in enumerate(ahead, cluster.count + 1):
                r0s.append(r0s[-1] + (later - r0s[-1]) / n)
            try:
                L = np.linalg.cholesky(np.array(r0s))
                Linv = np.linalg.inv(L)
            except np.linalg.LinAlgError:  # one is not positive definite: ``factors_of`` says which
                return r0s[0]
            self.factors[cluster.id] = (r0s[0], L[0], Linv[0])
            self.planned[cluster.id] = [(r0s[i], ahead[i], r0s[i + 1], L[i + 1], Linv[i + 1])
                                        for i in range(len(ahead))]
        return r0s[0]

    def found(self, x: np.ndarray, cov: np.ndarray) -> ClusterState:
        """Eq. 12: a new cluster {m = x, R = R0, n = 1}."""
        r0 = self.config.r0 * np.eye(self.dim) if self.config.r0 is not None else cov.copy()
        cluster = ClusterState(self.next_id, x.copy(), r0.copy(), r0, 1)
        self.next_id += 1
        self.clusters.append(cluster)
        self.stack = None
        self.founded.add(cluster.id)
        self.founded_by[cluster.id] = self.group
        self.sources[cluster.id] = {self.source}
        return cluster

    def resolve_pending(self) -> None:
        """Re-decide guard-zone patterns after the clusters changed; keep the undecided.
        A pass decides the pending patterns in order, the clusters changing after each one
        that leaves the guard zone (``first_to_leave``)."""
        changed = True
        while changed and self.pending:
            changed = False
            last = self.pending[-1].group  # the source deciding one by one leaves set
            i = 0
            while (found := self.first_to_leave(self.pending[i:])) is not None:
                k, decision = found
                p = self.pending.pop(i + k)
                self.set_source(p.group)
                self.resolved[p.key] = self.apply(decision, p.x, p.cov)
                changed = True
                i += k
            self.set_source(last)

    def first_to_leave(self, rest: list[PendingPattern]) -> tuple[int, Decision] | None:
        """The first of the pending patterns ``rest`` that leaves the guard zone with the
        clusters as they are, and its decision (None if none does). Many (a long stretch's
        guard patterns, re-decided after every pattern) are decided in one batch."""
        if len(rest) < BATCH or not self.clusters:
            for k, p in enumerate(rest):
                self.set_source(p.group)
                decision = self.decide(p.x, p.cov)
                if decision.action != "guard":
                    return k, decision
            return None
        q = self.distances_each(*self.stacked_pending(rest), [p.group for p in rest])
        smallest = q.min(axis=1)  # NaN where a solve failed: decided one by one below
        for k in np.flatnonzero(~((smallest >= self.accept) & (smallest < self.new))).tolist():
            p = rest[k]
            self.set_source(p.group)
            if smallest[k] == smallest[k]:
                decision = self.judge(*self.smallest(q[k].tolist()))
            else:  # a NaN: ``decide`` raises if a solve failed, else gives the same
                decision = self.decide(p.x, p.cov)
            if decision.action != "guard":
                return k, decision
        return None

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
            self.stack = None
            self.founded.discard(cluster_id)
            self.sources.pop(cluster_id, None)
            self.factors.pop(cluster_id, None)
            self.planned.pop(cluster_id, None)
            del self.founded_by[cluster_id]
            if cluster_id == self.next_id - 1:
                self.next_id -= 1

class StackedClusters:
    """The clusters' means (K, d) and covariances (K, d, d) as rows of two arrays, for the
    batched search of ``nearest``. ``missing``: per source, the rows of clusters that have no
    member from it yet; ``factors``: see ``DecisionDirectedClusterer.stacked_factors`` (both
    kept by the clusterer)."""

    def __init__(self, clusters: list[ClusterState]):
        self.row = {c.id: i for i, c in enumerate(clusters)}
        self.means = np.array([c.mean for c in clusters])
        self.covariances = np.array([c.covariance for c in clusters])
        self.missing: dict[Hashable, list[int]] = {}
        self.factors: dict[tuple, tuple] = {}  # rows -> their R0s, stacked with L and L^-1

    def update(self, cluster: ClusterState) -> None:
        """Copy a changed cluster's mean and covariance into its rows."""
        i = self.row[cluster.id]
        self.means[i] = cluster.mean
        self.covariances[i] = cluster.covariance


def factor(r0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L, L^-1) for the Cholesky factor L L' = r0 of a (d, d) symmetric positive definite r0."""
    L = np.linalg.cholesky(r0)
    return L, np.linalg.inv(L)


def eig_in_metric(M: np.ndarray, Linv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues w (d,) and vectors V (d, d) of the symmetric (d, d) M measured in the
    metric r0 = L L' (``Linv`` = L^-1)."""
    W = np.dot(Linv, M) @ Linv.T  # np.dot: see ``raised``
    return np.linalg.eigh((W + W.T) / 2)


def raised(w: np.ndarray, V: np.ndarray, L: np.ndarray, low: float) -> np.ndarray:
    """M with its eigenvalues ``eig_in_metric`` (w, V) raised to at least ``low``."""
    scaled = V * np.maximum(w, low)
    # np.dot(A, B) makes the same cblas_dgemm call as A @ B, with less overhead (but not
    # for a transposed B)
    return np.dot(L, scaled @ V.T) @ L.T


def excess(cov: np.ndarray, r0: np.ndarray, factors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The part of ``cov`` that exceeds ``r0`` (both (d, d) symmetric positive definite):
    cov - r0 with its negative eigenvalues, measured in the metric of r0, set to zero.
    ``factors``: ``factor(r0)`` if known."""
    L, Linv = factors or factor(r0)
    return raised(*eig_in_metric(cov - r0, Linv), L, 0.0)


def apply_floor(R: np.ndarray, r0: np.ndarray, floor: float,
                factors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Raise the eigenvalues of R, measured in the metric of r0, to at least ``floor``.

    R, r0: (d, d) symmetric positive definite; ``factors``: ``factor(r0)`` if known.
    Returns a symmetric (d, d) matrix."""
    L, Linv = factors or factor(r0)
    w, V = eig_in_metric(R, Linv)
    return (R + R.T) / 2 if w.min() >= floor else raised(w, V, L, floor)


def cap_condition(cov: np.ndarray, max_condition: float) -> np.ndarray:
    """Raise the eigenvalues of the symmetric (d, d) ``cov`` to at least its largest over
    ``max_condition``: a direction claimed to be known far better than the others (such as
    the static gain under prefiltered IV) is not trusted beyond that ratio."""
    return cap_conditions(cov[None], max_condition)[0]


def cap_conditions(covs: np.ndarray, max_condition: float) -> np.ndarray:
    """``cap_condition`` of each of covs (n, d, d) by one stacked eigh (the same LAPACK
    call per matrix): (n, d, d)."""
    w, V = np.linalg.eigh((covs + covs.transpose(0, 2, 1)) / 2)
    low = w.max(axis=1) / max_condition
    todo = np.flatnonzero(~(w.min(axis=1) >= low))  # ~(>=): a NaN is capped, as before
    if not len(todo):
        return covs
    Vs = V[todo]
    if (low[todo] > 0).all():
        scaled = Vs * np.maximum(w[todo], low[todo, None])[:, None, :]
    else:  # a zero bound: np.maximum's own choice between -0.0 and 0.0
        scaled = np.array([V[i] * np.maximum(w[i], low[i]) for i in todo])
    capped = covs.copy()
    capped[todo] = scaled @ Vs.transpose(0, 2, 1)  # the same gemm per matrix as one by one
    return capped
