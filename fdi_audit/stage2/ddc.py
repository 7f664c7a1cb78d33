"""Decision-directed clustering (Young & Calvert 1974; paper eq. 8-13).

The d x d linear algebra (eq. 8's distances with the excess metric, eq. 11's join with the
covariance floor) is the C extension ``_ddc`` (_ddc.c): per pattern, numpy.linalg's call
overhead on 4 x 4 matrices was most of stage 2's time. The clusters' means, covariances and
R0s are rows of three stacked arrays (``StackedClusters``) that the extension reads and joins
update in place; each ``ClusterState``'s arrays are views of its rows."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Hashable

import numpy as np

import fdi_audit.stage2._ddc as K
from fdi_audit.config import ClusteringConfig
from fdi_audit.errors import refuse_stale_build
from fdi_audit.stage1.quantiles import chi2_isf
from fdi_audit.stage2.state import ClusterState


#: pending patterns from which ``first_to_leave`` decides them in one batch
BATCH = 8


refuse_stale_build(K, "_ddc.c")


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
    belong to the clusterer: change them only through its methods (their arrays are views of
    its ``stack``, which joins update in place)."""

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
        self.stack = StackedClusters(self.clusters, dim)
        self.pending_stack: tuple | None = None  # see ``stacked_pending``

    def __setstate__(self, state: dict) -> None:
        """After copy.deepcopy (``Classifier.fork`` copies the clusterer) or unpickling: the
        clusters' arrays came apart from the stack's rows (numpy copies each array on its
        own), so the stack is made again from them and they become its views again."""
        self.__dict__.update(state)
        self.stack = StackedClusters(self.clusters, self.dim)
        self.pending_stack = None

    def set_source(self, group: Hashable) -> None:
        if group is not self.group:
            self.group = group
            self.source = group[0] if isinstance(group, tuple) else group

    def missing(self, source: Hashable) -> np.ndarray:
        """(K,) bool: the clusters without a member from ``source`` yet, whose metric for its
        patterns adds the excess of the pattern's covariance over R0 (eq. 8, ``distances``)."""
        mask = self.stack.missing.get(source)
        if mask is None:
            mask = np.array([source not in self.sources.get(c.id, ()) for c in self.clusters], bool)
            self.stack.missing[source] = mask
        return mask

    def distances(self, xs: np.ndarray, covs: np.ndarray, missing: np.ndarray, rows: slice = slice(None),
                  strict: bool = True) -> np.ndarray:
        """Eq. 8: Q (P, K) of each pattern xs[p] (d,), covs[p] (d, d) to each cluster of the
        stacked ``rows``: Q = (x - m)' R^-1 (x - m) with R the cluster's covariance, plus
        where missing[p, k] (P, K) the part of the pattern's covariance that exceeds the
        cluster's R0 measured in R0's metric (another log may be noisier). Where R is
        singular or R0 is not positive definite: numpy's LinAlgError if ``strict`` (as
        numpy.linalg's solve or cholesky raised), else NaN."""
        s = self.stack
        q = np.empty(missing.shape)
        if K.distances(self.dim, xs, covs, s.means[rows], s.covariances[rows], s.r0s[rows], missing, q) and strict:
            raise np.linalg.LinAlgError("a metric of eq. 8 is singular or a cluster's R0 is not positive definite")
        return q

    def distance(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray) -> float:
        """Eq. 8 to one cluster."""
        i = self.stack.row[cluster.id]
        return float(self.distances(x, cov, self.missing(self.source)[None, i:i + 1], slice(i, i + 1))[0, 0])

    def nearest(self, x: np.ndarray, cov: np.ndarray) -> tuple[ClusterState | None, float]:
        """Eq. 9: the cluster with the smallest Q, and that Q (None, inf with no clusters or
        no finite Q)."""
        if not self.clusters:
            return None, np.inf
        return self.smallest(self.distances(x, cov, self.missing(self.source)[None])[0].tolist())

    def stacked_pending(self, rest: list[PendingPattern]) -> tuple[np.ndarray, np.ndarray]:
        """xs (P, d) and covs (P, d, d) of ``rest``, kept while the same patterns wait (the
        pending list mostly stays as it was from one re-decision to the next)."""
        kept = self.pending_stack  # (the patterns themselves, so that none is freed and replaced)
        if kept is None or len(kept[0]) != len(rest) or any(a is not b for a, b in zip(kept[0], rest)):
            kept = self.pending_stack = (rest, np.array([p.x for p in rest]), np.array([p.cov for p in rest]))
        return kept[1], kept[2]

    def distances_each(self, xs: np.ndarray, covs: np.ndarray, groups: list) -> np.ndarray:
        """Q (P, K) of each pattern xs[i] (d,), covs[i] (d, d) of group groups[i] to every
        cluster, the clusters as they are, in one call. Rows of patterns whose metric fails
        hold NaN (``nearest`` raises numpy's LinAlgError for them, if they get there)."""
        sources = [g[0] if isinstance(g, tuple) else g for g in groups]
        first = self.missing(sources[0])
        if all(s == sources[0] for s in sources):
            missing = np.repeat(first[None], len(xs), axis=0)
        else:
            missing = np.array([self.missing(s) for s in sources])
        return self.distances(xs, covs, missing, strict=False)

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
        return self.add_all([x], [cov], [key], group)[0]

    def add_all(self, xs: list[np.ndarray], covs: list[np.ndarray], keys: list[Hashable],
                group: Hashable = None) -> list[Decision]:
        """``add`` of each pattern in order (x (d,), cov (d, d)); the covariances are capped
        together in one batched eigendecomposition."""
        if not xs:
            return []
        capped = list(cap_conditions(np.array(covs, float), self.config.max_condition))
        return [self.add_capped(x, cov, key, group)
                for x, cov, key in zip(np.array(xs, float), capped, keys)]

    def add_capped(self, x: np.ndarray, cov: np.ndarray, key: Hashable, group: Hashable) -> Decision:
        """``add`` of a pattern whose covariance is already capped (``cap_condition``)."""
        self.set_source(group)
        nearest, q = self.nearest(x, cov)
        decision = self.judge(nearest, q)
        if decision.action == "guard":
            self.pending.append(PendingPattern(key, x, cov, group))
            return decision
        if decision.action == "join":
            self.join(nearest, x, cov)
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

    def join(self, cluster: ClusterState, x: np.ndarray, cov: np.ndarray) -> None:
        """Eq. 11 with the old n and m (R0 following the members' mean covariance unless the
        config fixes it), then the covariance floor: in place, in the cluster's stacked rows."""
        s = self.stack
        if K.join(self.dim, x, cov, s.row[cluster.id], cluster.count, self.config.floor, self.config.r0 is None,
                  s.means, s.covariances, s.r0s):
            raise np.linalg.LinAlgError(f"cluster {cluster.id}: its R0 is not positive definite")
        cluster.count += 1
        members = self.sources.setdefault(cluster.id, set())
        if self.source not in members:
            members.add(self.source)
            s.missing.clear()

    def found(self, x: np.ndarray, cov: np.ndarray) -> ClusterState:
        """Eq. 12: a new cluster {m = x, R = R0, n = 1}."""
        r0 = self.config.r0 * np.eye(self.dim) if self.config.r0 is not None else cov
        cluster = ClusterState(self.next_id, x, r0, r0, 1)
        self.next_id += 1
        self.clusters.append(cluster)
        self.stack = StackedClusters(self.clusters, self.dim)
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
            self.founded.discard(cluster_id)
            self.sources.pop(cluster_id, None)
            del self.founded_by[cluster_id]
            if cluster_id == self.next_id - 1:
                self.next_id -= 1
        self.stack = StackedClusters(self.clusters, self.dim)


class StackedClusters:
    """The clusters' means (K, d), covariances (K, d, d) and R0s (K, d, d) as rows of three
    arrays, which the extension reads and ``join`` updates in place; each cluster's arrays
    become views of its rows. Made anew when clusters come or go. ``missing``: per source,
    ``DecisionDirectedClusterer.missing`` (kept by the clusterer)."""

    def __init__(self, clusters: list[ClusterState], dim: int):
        self.row = {c.id: i for i, c in enumerate(clusters)}
        self.means = np.array([c.mean for c in clusters], float).reshape(len(clusters), dim)
        self.covariances = np.array([c.covariance for c in clusters], float).reshape(len(clusters), dim, dim)
        self.r0s = np.array([c.r0 for c in clusters], float).reshape(len(clusters), dim, dim)
        for i, c in enumerate(clusters):
            c.mean, c.covariance, c.r0 = self.means[i], self.covariances[i], self.r0s[i]
        self.missing: dict[Hashable, np.ndarray] = {}


def apply_floor(R: np.ndarray, r0: np.ndarray, floor: float) -> np.ndarray:
    """Raise the eigenvalues of R, measured in the metric of r0, to at least ``floor``.

    R, r0: (d, d) symmetric positive definite (numpy's LinAlgError if r0 is not). Returns a
    symmetric (d, d) matrix: (R + R') / 2 if no eigenvalue is below ``floor``."""
    R, r0 = np.ascontiguousarray(R, float), np.ascontiguousarray(r0, float)
    out = np.empty(R.shape)
    if K.raise_in_metric(len(R), R, r0, floor, out):
        raise np.linalg.LinAlgError("apply_floor: r0 is not positive definite")
    return out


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
