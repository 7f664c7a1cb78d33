"""The fast stage 2 decides as the frozen reference (tests/ddc_reference.py) does, with its
numbers equal to rounding: ddc's d x d linear algebra is its own (the _ddc extension:
Cholesky, LU and Jacobi), not numpy.linalg's LAPACK calls, so the last bits differ; the
reference's own covariance cap (numpy) is still matched bit for bit."""

from dataclasses import replace

import numpy as np
import pytest

from ddc_reference import ReferenceClusterer, cap_condition as reference_cap, reference_classify, reference_segments
from fdi_audit.stage2 import DecisionDirectedClusterer
from fdi_audit.stage2.ddc import cap_condition, cap_conditions
from fdi_audit.config import ClusteringConfig, load_config
from fdi_audit.stage1 import Pattern, Stretch
from fdi_audit.stage2 import classify, decide_patterns
from fdi_audit.sim import get_plant, parse_schedule, simulate

SERVO = "nominal:30,a:30,b:30,c:30,nominal:30,b:20,a:20"
MSD = "nominal:75,spring-loss:75,added-damping:75,payload:75,nominal:75,spring-loss:50"
# (plant, schedule, seed, snr) per log; cases with two logs go through one clusterer
CASES = {
    "servo-40": [("servo", SERVO, 1, 40)],
    "servo-30": [("servo", SERVO, 2, 30)],
    "msd-40": [("msd", MSD, 3, 40)],
    "msd-30": [("msd", MSD, 4, 30)],
    "servo-40-then-30": [("servo", SERVO, 5, 40), ("servo", "c:30,nominal:30,a:30,b:30", 6, 30)],
    "msd-30-then-40": [("msd", MSD, 7, 30), ("msd", "payload:75,nominal:75,added-damping:75", 8, 40)],
}


@pytest.fixture(scope="module")
def stage1():
    """Stage-1 stretches of every log of every case, computed once."""
    from fdi_audit.stage1 import run_stage1

    cfg = load_config()
    out = {}
    for name, logs in CASES.items():
        out[name] = []
        for plant, schedule, seed, snr in logs:
            p = get_plant(plant)
            r = simulate(parse_schedule(schedule, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                         base=p.params)
            out[name].append(run_stage1(r.u, r.y, cfg))
    out["synthetic"] = synthetic_logs(np.random.default_rng(15))  # a seed whose run has every path
    # long stretches with a wide spread: dozens of guard-zone patterns pending at once
    out["long"] = synthetic_logs(np.random.default_rng(1), n_logs=2, stretches=4, sizes=(150, 300),
                                 spreads=(1.2, 1.5))
    return out


def synthetic_logs(rng, n_logs=3, stretches=30, d=4, sizes=(3, 9), spreads=(0.5, 1.0, 2.0, 4.0)):
    """Logs of converged stretches (3-8 patterns) around a few centres, each stretch with
    its own spread (0.5-4 times its covariance's): many patterns land in the guard zone,
    found clusters that the stretch's others then unify, or meet clusters of other logs."""
    centres = rng.normal(size=(5, d))
    logs = []
    for _ in range(n_logs):
        log, k = [], 0
        for _ in range(stretches):
            log.append(Stretch("transition", k, k + 50))
            k += 50
            centre, scale = centres[rng.integers(len(centres))], 10.0 ** rng.uniform(-3, -1)
            spread = rng.choice(spreads)
            patterns = []
            for _ in range(rng.integers(*sizes)):
                A = rng.normal(size=(d, d))
                cov = scale ** 2 * (A @ A.T / d + 0.1 * np.eye(d))
                x = centre + spread * np.linalg.cholesky(cov) @ rng.normal(size=d)
                patterns.append(Pattern(k, k + 100, x, cov))
                k += 100
            log.append(Stretch("converged", patterns[0].start, k, patterns=patterns))
        logs.append(log)
    return logs


def same_bits(a, b) -> bool:
    """Equal bit for bit (stricter than np.array_equal: the sign of zero, NaN payloads)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


#: relative difference allowed between ddc's numbers and the reference's: rounding (measured
#: up to about 1e-12 on these logs: some hundred eps through the recursion of eq. 11)
RTOL = 1e-10


def close(a, b, rtol=RTOL) -> bool:
    """Equal to rounding, relative to the larger of b's elements (inf and NaN where b's are)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return False
    if not np.isfinite(b).all():
        return np.array_equal(a[~np.isfinite(b)], b[~np.isfinite(b)], equal_nan=True) and close(
            a[np.isfinite(b)], b[np.isfinite(b)], rtol)
    return a.size == 0 or bool(np.abs(a - b).max() <= rtol * np.abs(b).max())


def assert_same_clusterers(fast, ref):
    assert [c.id for c in fast.clusters] == [c.id for c in ref.clusters]
    for f, r in zip(fast.clusters, ref.clusters):
        assert f.count == r.count
        for attr in ("mean", "covariance", "r0"):
            assert close(getattr(f, attr), getattr(r, attr)), (f.id, attr)
    assert fast.founded == ref.founded and fast.next_id == ref.next_id
    assert fast.sources == ref.sources and fast.founded_by == ref.founded_by
    assert [p.key for p in fast.pending] == [p.key for p in ref.pending]
    for f, r in zip(fast.pending, ref.pending):
        assert same_bits(f.x, r.x) and same_bits(f.cov, r.cov)  # the patterns and their capped covariances


def assert_same_decisions(fast, ref):
    assert fast.keys() == ref.keys()
    for key in ref:
        f, r = fast[key], ref[key]
        assert (f.action, f.cluster) == (r.action, r.cluster), key
        assert close(f.distance, r.distance), (key, f.distance, r.distance)


@pytest.mark.slow
@pytest.mark.parametrize("config", [ClusteringConfig(), ClusteringConfig(r0=1e-4, floor=0.5),
                                    ClusteringConfig(max_condition=30.0)], ids=["default", "fixed-r0", "capped"])
@pytest.mark.parametrize("case", [*CASES, "synthetic", "long"])
def test_stage2_decides_as_the_reference(stage1, case, config):
    logs = stage1[case]
    fast, ref = DecisionDirectedClusterer(config, 4), ReferenceClusterer(config, 4)
    decided, expected = decide_patterns(logs, fast), reference_classify(logs, ref)[1]
    assert_same_decisions(decided, expected)
    assert_same_clusterers(fast, ref)
    assert sum(len(s.patterns) for log in logs for s in log) > 20


@pytest.mark.slow
@pytest.mark.parametrize("first,then", [("servo-40", "servo-30"), ("synthetic", "msd-30"), ("long", "synthetic")])
def test_clusters_and_guard_patterns_from_a_registry_then_another_log(stage1, first, then):
    """As registry.persist runs it: clusters (no sources here yet) and pending patterns of an
    earlier analysis, then a new log."""
    import ddc_reference
    from fdi_audit.stage2.ddc import PendingPattern

    config = ClusteringConfig()
    earlier = ReferenceClusterer(config, 4)
    reference_classify(stage1[first], earlier)
    fast = DecisionDirectedClusterer(config, 4, earlier.clusters, earlier.next_id)
    ref = ReferenceClusterer(config, 4, earlier.clusters, earlier.next_id)
    for p in earlier.pending:
        fast.pending.append(PendingPattern((-1, *p.key[1:]), p.x, p.cov, (-1, p.group[1])))
        ref.pending.append(ddc_reference.PendingPattern((-1, *p.key[1:]), p.x, p.cov, (-1, p.group[1])))
    assert_same_decisions(decide_patterns(stage1[then], fast), reference_classify(stage1[then], ref)[1])
    assert_same_clusterers(fast, ref)


@pytest.mark.slow
def test_many_pending_patterns_are_decided_in_batches(stage1, monkeypatch):
    """The comparisons above cover the batched re-decision only if it ran, with patterns
    leaving the guard zone inside a batch and rows that add the excess (patterns of a log
    the cluster has no member from: the registry case)."""
    from fdi_audit.stage2.ddc import PendingPattern

    batches = []
    original = DecisionDirectedClusterer.distances_each

    def counted(self, xs, covs, groups):
        q = original(self, xs, covs, groups)
        smallest = q.min(axis=1)
        excess = any(self.missing(g[0]).any() for g in dict.fromkeys(groups))
        batches.append((len(xs), int(((smallest < self.accept) | (smallest >= self.new)).sum()), excess))
        return q

    monkeypatch.setattr(DecisionDirectedClusterer, "distances_each", counted)
    decide_patterns(stage1["long"], DecisionDirectedClusterer(ClusteringConfig(), 4))
    assert len(batches) > 100 and max(n for n, _, _ in batches) >= 20
    assert any(left for _, left, _ in batches)
    earlier = ReferenceClusterer(ClusteringConfig(), 4)
    reference_classify(stage1["long"], earlier)
    fast = DecisionDirectedClusterer(ClusteringConfig(), 4, earlier.clusters, earlier.next_id)
    fast.pending = [PendingPattern((-1, *p.key[1:]), p.x, p.cov, (-1, p.group[1])) for p in earlier.pending]
    batches.clear()
    decide_patterns(stage1["synthetic"], fast)
    assert any(excess for *_, excess in batches)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_clusterer_goes_on_as_the_original(stage1, how):
    """analysis.analyse_log runs stage 2 on a deep copy of the classifier: the copy's clusters
    must still be the ones its joins update (their arrays are views of the stacked rows,
    which numpy's deepcopy copies apart), and the original must stay as it was."""
    import copy
    import pickle

    logs = stage1["synthetic"]
    original, ref = DecisionDirectedClusterer(ClusteringConfig(), 4), ReferenceClusterer(ClusteringConfig(), 4)
    decide_patterns(logs[:1], original), reference_classify(logs[:1], ref)
    before = [c.copy() for c in original.clusters]
    copied = copy.deepcopy(original) if how == "deepcopy" else pickle.loads(pickle.dumps(original))
    assert_same_decisions(decide_patterns(logs[1:], copied), reference_classify(logs[1:], ref)[1])
    assert_same_clusterers(copied, ref)
    for c in copied.clusters:
        i = copied.stack.row[c.id]
        assert same_bits(c.mean, copied.stack.means[i]) and same_bits(c.covariance, copied.stack.covariances[i])
    assert len(original.clusters) == len(before) < len(copied.clusters)
    assert all(same_bits(a.mean, b.mean) and a.count == b.count for a, b in zip(original.clusters, before))


def test_the_synthetic_logs_exercise_guards_unification_and_other_logs(stage1):
    """The comparisons above mean something only if the rare paths ran."""
    ref = ReferenceClusterer(ClusteringConfig(), 4)
    initial, final = reference_classify(stage1["synthetic"], ref)
    changed = [(initial[k].action, final[k].action) for k in initial if initial[k] != final[k]]
    assert ("guard", "join") in changed and ("guard", "new") in changed  # close_group / resolve
    assert ref.pending  # still undecided at the end
    assert ("new", "join") in changed  # unify_stretch
    assert any(len(logs) > 1 for logs in ref.sources.values())  # excess() for other logs


@pytest.mark.parametrize("case", ["servo-40-then-30", "msd-30", "synthetic"])
def test_classify_gives_the_reference_segments(stage1, case):
    logs = stage1[case]
    cfg = load_config()
    segments = classify(logs, DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))
    decided = reference_classify(logs, ReferenceClusterer(cfg.clustering, cfg.model.dim))[1]
    expected = [reference_segments(li, log, decided) for li, log in enumerate(logs)]
    assert [[replace(a, distance=None) for a in got] for got in segments] == \
        [[replace(b, distance=None) for b in want] for want in expected]
    assert all(close(float(a.distance or 0.0), float(b.distance or 0.0))
               for got, want in zip(segments, expected) for a, b in zip(got, want))


def random_covariances(rng, n, d=4):
    """n symmetric positive (semi)definite (d, d) matrices, condition numbers 1 .. 1e14."""
    Q = np.linalg.qr(rng.normal(size=(n, d, d)))[0]
    w = 10.0 ** rng.uniform(-14, 0, size=(n, d)) * 10.0 ** rng.uniform(-8, 2, size=(n, 1))
    A = (Q * w[:, None, :]) @ Q.transpose(0, 2, 1)
    return A + rng.normal(scale=1e-18, size=A.shape)  # not exactly symmetric, like P


@pytest.mark.parametrize("max_condition", [1.0, 30.0, 1e4, 1e12])
def test_stacked_cap_equals_the_reference_per_matrix(max_condition):
    covs = random_covariances(np.random.default_rng(int(max_condition)), 3000)
    capped = cap_conditions(covs, max_condition)
    changed = 0
    for cov, fast in zip(covs, capped):
        expected = reference_cap(cov, max_condition)
        assert same_bits(fast, expected)
        assert same_bits(cap_condition(cov, max_condition), expected)
        changed += expected is not cov
    assert 0 < changed or max_condition == 1e12


def test_a_singular_metric_raises_numpys_error_as_the_reference_does():
    """A singular R of eq. 8 ends in numpy's LinAlgError as in the reference, one pattern at
    a time and in the batched re-decision of many pending patterns alike. Cluster 2 (from a
    registry: no member from either log) has zero covariance, so its metric is only the
    excess of a pattern's covariance over its R0: none for the pending patterns (their
    covariance is R0), R0 for the new one (twice R0), which joins cluster 1."""
    import ddc_reference
    from fdi_audit.stage2 import ClusterState
    from fdi_audit.stage2.ddc import BATCH, PendingPattern

    cov = 1e-2 * np.eye(4)
    for make, pending in ((DecisionDirectedClusterer, PendingPattern), (ReferenceClusterer, ddc_reference.PendingPattern)):
        clusters = [ClusterState(1, np.zeros(4), cov.copy(), cov.copy(), 5),
                    ClusterState(2, np.full(4, 10.0), np.zeros((4, 4)), cov.copy(), 5)]
        c = make(ClusteringConfig(), 4, clusters)
        c.pending = [pending(i, np.full(4, 0.5), cov, ("old", 0)) for i in range(2 * BATCH)]
        with pytest.raises(np.linalg.LinAlgError):
            c.add(np.zeros(4), 2 * cov, key="x", group=("new", 0))
        assert c.clusters[0].count == 6  # it joined, then the re-decision raised
        c = make(ClusteringConfig(), 4, clusters)
        with pytest.raises(np.linalg.LinAlgError):
            c.add(np.full(4, 0.5), cov, group=("old", 0))


def test_excess_over_clusters_of_other_logs_equals_the_reference():
    """Q to clusters with no member from the pattern's log adds the excess of its covariance
    over each cluster's R0; equal to the reference's to rounding, also where the excess has
    zero eigenvalues (a cluster whose R0 is the pattern's covariance)."""
    from fdi_audit.stage2 import ClusterState

    rng = np.random.default_rng(8)
    covs = random_covariances(rng, 40) + 1e-3 * np.eye(4)
    clusters = [ClusterState(k + 1, rng.normal(size=4), covs[k] * rng.uniform(0.5, 2), covs[k + 20], 3)
                for k in range(9)]
    fast = DecisionDirectedClusterer(ClusteringConfig(), 4, clusters)
    ref = ReferenceClusterer(ClusteringConfig(), 4, clusters)
    fast.set_source(("log", 0)), ref.set_source(("log", 0))
    assert fast.missing("log").all()
    for i in range(20):
        x, cov = rng.normal(size=4), covs[20 + i % 12]  # some are a cluster's R0 exactly
        for c, r in zip(fast.clusters, ref.clusters):
            assert close(fast.distance(c, x, cov), ref.distance(r, x, cov))
        (a, q), (b, r) = fast.nearest(x, cov), ref.nearest(x, cov)
        assert a.id == b.id and close(q, r)


@pytest.mark.parametrize("low", [0.0, 0.5, 1.0])
def test_the_floor_equals_numpys_to_the_rounding_of_the_metric(low):
    """apply_floor (the extension's Cholesky and Jacobi) against the reference's LAPACK calls,
    d = 1..20, R0 condition numbers 1 .. 1e6: within 10 d eps cond(R0) of each other (a
    backward-stable computation of either kind), and exactly (M + M') / 2 when no eigenvalue
    is raised."""
    from ddc_reference import apply_floor as reference_floor
    from fdi_audit.stage2 import apply_floor

    rng = np.random.default_rng(int(10 * low) + 3)
    raised = 0
    for _ in range(500):
        d = int(rng.integers(1, 21))
        Q = np.linalg.qr(rng.normal(size=(d, d)))[0]
        w = 10.0 ** rng.uniform(-6, 0, size=d)
        r0 = (Q * w) @ Q.T
        B = rng.normal(size=(d, d))
        M = B @ B.T * 10.0 ** rng.uniform(-8, 1)
        got, want = apply_floor(M, r0, low), reference_floor(M, r0, low)
        assert close(got, want, 10 * d * np.finfo(float).eps * w.max() / w.min())
        assert same_bits(got, got.T)
        if same_bits(want, (M + M.T) / 2):
            assert same_bits(got, want)
        else:
            raised += 1
    assert raised > 100 or low == 0.0


def test_the_extension_checks_every_length_and_type():
    """A wrong array is a ValueError, never a read or write out of bounds."""
    from fdi_audit.stage2 import _ddc

    d, f = 3, np.zeros
    ok = (f((2, 3)), f((2, 3, 3)), f((4, 3)), f((4, 3, 3)), f((4, 3, 3)), f((2, 4), bool), f((2, 4)))
    assert _ddc.distances(d, *ok) == 8  # zero metrics: all singular
    for i, wrong in enumerate([f((2, 2)), f((2, 3, 2)), f((4, 2)), f((4, 3, 2)), f((3, 3, 3)), f((2, 3), bool),
                               f((2, 3))]):
        with pytest.raises(ValueError):
            _ddc.distances(d, *ok[:i], wrong, *ok[i + 1:])
    with pytest.raises(ValueError):
        _ddc.distances(d, *ok[:5], f((2, 4)), ok[6])  # a float mask
    with pytest.raises(ValueError):
        _ddc.distances(d, *ok[:6], f((2, 4), np.float32))
    with pytest.raises(ValueError):
        _ddc.distances(d, *ok[:6], f((2, 8))[:, ::2])  # not contiguous
    frozen = f((2, 4))
    frozen.flags.writeable = False
    with pytest.raises(ValueError):
        _ddc.distances(d, *ok[:6], frozen)
    with pytest.raises(ValueError):
        _ddc.distances(_ddc.MAXD + 1, *ok)
    eye = np.eye(3)
    rows = (f((4, 3)), np.repeat(eye[None], 4, axis=0), np.repeat(eye[None], 4, axis=0))
    assert _ddc.join(d, f(3), eye, 3, 1, 1.0, True, *rows) == 0
    for row in (-1, 4):
        with pytest.raises(ValueError):
            _ddc.join(d, f(3), eye, row, 1, 1.0, True, *rows)
    with pytest.raises(ValueError):
        _ddc.join(d, f(3), eye, 0, 1, 1.0, True, rows[0], rows[1], rows[2][:3])
    with pytest.raises(ValueError):
        _ddc.raise_in_metric(d, eye, np.eye(2), 1.0, f((3, 3)))
    assert _ddc.raise_in_metric(d, eye, -eye, 1.0, f((3, 3))) == 1  # not positive definite


