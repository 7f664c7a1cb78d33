"""Decision-directed clustering, eq. 8-13."""

import numpy as np
import pytest
from scipy.stats import chi2

from fdi_audit.stage2 import DecisionDirectedClusterer, apply_floor
from fdi_audit.config import ClusteringConfig


def clusterer(**kw):
    return DecisionDirectedClusterer(ClusteringConfig(**kw), 2)


def test_first_pattern_founds_cluster_one_and_far_patterns_found_new_ones():
    c = clusterer()
    cov = 0.01 * np.eye(2)
    assert c.add(np.zeros(2), cov).cluster == 1
    assert c.add(np.array([0.01, 0.0]), cov).action == "join"
    d = c.add(np.array([5.0, 5.0]), cov)
    assert (d.action, d.cluster) == ("new", 2)
    assert c.founded == {1, 2}


def test_join_update_is_eq_11_running_mean_and_covariance():
    c = clusterer(floor=1e-9, accept=1e9, new=2e9)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(50, 2))
    r0 = np.eye(2)
    c.add(xs[0], r0)
    for x in xs[1:]:
        c.add(x, r0)
    k = c.clusters[0]
    n = len(xs)
    assert k.count == n
    np.testing.assert_allclose(k.mean, xs.mean(0), rtol=1e-10)
    # eq. 11 is a running biased covariance in which R0 counts as the first pattern
    expected = (r0 + sum(np.outer(x - xs[:i].mean(0), x - xs[:i].mean(0)) * i / (i + 1)
                         for i, x in enumerate(xs[1:], 1))) / n
    np.testing.assert_allclose(k.covariance, expected, rtol=1e-8)


def test_default_thresholds_come_from_chi_square():
    c = clusterer()
    assert c.accept == pytest.approx(chi2.isf(1e-3, 2))
    assert c.new == pytest.approx(chi2.isf(1e-15, 2))


def test_guard_zone_pattern_is_kept_and_decided_when_its_segment_ends():
    c = clusterer(accept=4.0, new=100.0, floor=1.0)
    cov = np.eye(2)
    c.add(np.zeros(2), cov, key="a", group=1)
    d = c.add(np.array([3.0, 0.0]), cov, key="b", group=2)  # Q = 9: guard zone
    assert d.action == "guard" and c.pending
    c.close_group(2)
    assert not c.pending
    assert c.resolved["b"].action == "new"  # pooled mean still outside A: a new cluster


def test_guard_pattern_joins_the_cluster_its_segment_joined():
    c = clusterer(accept=4.0, new=100.0, floor=1.0)
    cov = np.eye(2)
    c.add(np.zeros(2), cov, key="a", group=1)
    c.add(np.array([0.5, 0.0]), cov, key="b", group=2)
    assert c.add(np.array([2.5, 0.0]), cov, key="c", group=2).action == "guard"
    c.close_group(2, {1})
    assert c.resolved["c"] .cluster == 1 and c.clusters[0].count == 3


def test_floor_bounds_the_covariance_from_below():
    r0 = np.diag([4.0, 1.0])
    tiny = 1e-6 * np.eye(2)
    floored = apply_floor(tiny, r0, 0.5)
    assert np.all(np.linalg.eigvalsh(floored - 0.5 * r0) > -1e-12)
    big = 10 * np.eye(2)
    np.testing.assert_allclose(apply_floor(big, r0, 0.5), big)


def test_only_the_segment_that_founds_a_cluster_is_marked_new():
    """One long converged stretch whose patterns go 1, 2, 1: the return to cluster 1 is not
    new (it was founded in the first segment of the same stretch)."""
    from fdi_audit.stage1 import Pattern, Stretch
    from fdi_audit.stage2 import classify

    cov = 1e-4 * np.eye(2)
    xs = [np.zeros(2)] * 3 + [np.ones(2)] * 3 + [np.zeros(2)] * 3
    stretch = Stretch("converged", 0, 90, patterns=[Pattern(10 * i, 10 * i + 10, x, cov) for i, x in enumerate(xs)])
    segments = classify([[stretch]], clusterer(floor=1.0))[0]
    assert [(s.cluster, s.new_cluster) for s in segments] == [(1, True), (2, True), (1, False)]


def test_a_one_pattern_cluster_founded_inside_a_stretch_of_another_joins_it():
    """A stretch is one condition: a stray tile that founded its own cluster while two other
    tiles of the stretch are in one cluster joins that cluster; genuine new clusters stay."""
    c = clusterer()
    cov = 0.01 * np.eye(2)
    xs = [np.zeros(2), np.array([1.5, 0.0]), np.array([0.02, 0.0])]
    ds = [c.add(x, cov, key=("s", i), group="s") for i, x in enumerate(xs)]
    assert [d.cluster for d in ds] == [1, 2, 1]
    c.unify_stretch("s", [(("s", i), x, cov, d.cluster) for i, (x, d) in enumerate(zip(xs, ds))])
    assert [cl.id for cl in c.clusters] == [1] and c.founded == {1}
    assert c.resolved[("s", 1)].cluster == 1 and c.clusters[0].count == 3
    assert c.add(np.array([5.0, 5.0]), cov).cluster == 2  # the freed id is used again

    c = clusterer()  # a cluster of an earlier stretch stays; the stretch's own joins it
    d0 = c.add(xs[0], cov, key=0, group="t0")
    ds = [c.add(x, cov, key=i, group="t") for i, x in enumerate([xs[1], xs[1] + 0.01, xs[2]], 1)]
    assert [d.cluster for d in ds] == [2, 2, 1]
    c.unify_stretch("t", [(i, x, cov, d.cluster) for i, (x, d) in enumerate(zip([xs[1], xs[1] + 0.01, xs[2]], ds), 1)])
    assert [cl.id for cl in c.clusters] == [1] and c.clusters[0].count == 4 and d0.cluster == 1

    c = clusterer()  # two existing clusters joined: ambiguous, nothing changes
    c.add(xs[0], cov, group="a"), c.add(xs[1], cov, group="b")
    ds = [c.add(x, cov, key=i, group="t") for i, x in enumerate([xs[0], xs[1], np.array([9.0, 9.0])])]
    c.unify_stretch("t", [(i, x, cov, d.cluster) for i, (x, d) in
                          enumerate(zip([xs[0], xs[1], np.array([9.0, 9.0])], ds))])
    assert len(c.clusters) == 3


def test_servo_stray_tile_no_longer_splits_a_condition():
    """bench/accuracy.py seed 246 at 40 dB: the second tile of the no-speed-feedback stretch
    used to found a cluster of its own (Q = 198 from a one-tile cluster)."""
    from fdi_audit.config import load_config
    from fdi_audit.stage1 import run_stage1
    from fdi_audit.stage2 import classify
    from fdi_audit.sim.scoring import score
    from fdi_audit.sim import parse_schedule, simulate

    order = ["nominal", "low-armature-resistance", "high-friction", "nominal", "no-speed-feedback",
             "low-armature-resistance"]
    r = simulate(parse_schedule(",".join(f"{c}:30" for c in order)), seed=246, snr_db=40)
    cfg = load_config()
    segments = classify([run_stage1(r.u, r.y, cfg)], DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))[0]
    s = score(segments, r.condition, r.names, 0.02)
    assert s.one_cluster_per_condition and s.distinct_clusters, s.mapping


def test_nearest_is_the_smallest_distance_bit_for_bit():
    """The batched solve over clusters gives each cluster's Q exactly as ``distance``."""
    rng = np.random.default_rng(5)
    c = DecisionDirectedClusterer(ClusteringConfig(), 4)
    for i in range(6):
        A = rng.normal(size=(4, 4))
        c.add(rng.normal(size=4) * 10, 0.01 * (A @ A.T + np.eye(4)), group=("log", i))
    c.set_source(("other log", 0))  # clusters from another log: their metric adds the excess
    for _ in range(20):
        x, A = rng.normal(size=4) * 10, rng.normal(size=(4, 4))
        cov = 0.02 * (A @ A.T + np.eye(4))
        cluster, q = c.nearest(x, cov)
        qs = [c.distance(k, x, cov) for k in c.clusters]
        assert q == min(qs) and cluster is c.clusters[int(np.argmin(qs))]
