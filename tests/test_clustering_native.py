"""numpy's LAPACK and BLAS called from numba (``clustering.native``) give numpy's bits."""

import numpy as np
import pytest

from fdi_audit.clustering import ddc, fused, lapack, native
from fdi_audit.config import ClusteringConfig


def spd(rng, n, d=4, scale=(-9, 1)):
    """n symmetric positive definite (d, d) matrices over many magnitudes, some near singular."""
    A = rng.standard_normal((n, d, d)) * 10.0 ** rng.uniform(*scale, (n, 1, 1))
    return A @ A.transpose(0, 2, 1) + np.eye(d) * 10.0 ** rng.uniform(-16, -6, (n, 1, 1))


def test_the_routines_are_bound_where_numpy_runs_on_its_openblas_wheel():
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    wheel = blas["name"] == "scipy-openblas" and "USE64BITINT" in blas.get("openblas configuration", "")
    assert native.AVAILABLE == wheel  # else every other test here checks the numpy fallback only


pytestmark = pytest.mark.skipif(not native.AVAILABLE, reason="numpy's LAPACK is not the OpenBLAS wheel's")


@pytest.mark.parametrize("d", [2, 4, 6])
def test_factor_equals_cholesky_then_inv(d):
    for r0 in spd(np.random.default_rng(d), 500, d):
        L, Linv = native.factor(r0)
        expected = lapack.cholesky(r0)
        assert np.array_equal(L, expected) and np.array_equal(Linv, lapack.inv(expected))


@pytest.mark.parametrize("floor", [1.0, 1e-3, 30.0])
def test_floored_equals_apply_floor_through_numpy(floor):
    rng = np.random.default_rng(int(floor * 1000))
    raised = 0
    for r0, R in zip(spd(rng, 400), spd(rng, 400, scale=(-10, 0))):
        L, Linv = ddc.factor(r0)
        w, V = ddc.eig_in_metric(R, Linv)
        below = not fused.all_at_least(w, floor)
        expected = ddc.raised(w, V, L, floor) if below else fused.symmetric(R)
        assert np.array_equal(native.floored(R, L, Linv, floor), expected)
        raised += below
    assert 0 < raised < 400  # both branches ran


def test_distances_equal_the_batched_solve_and_dot_including_failures():
    rng = np.random.default_rng(5)
    for k in range(600):
        K = 1 + k % 9
        x = rng.standard_normal(4) * 10.0 ** rng.uniform(-3, 1)
        means = rng.standard_normal((K, 4))
        metrics = spd(rng, K)
        if k % 25 == 0:
            metrics[k % K] = 0.0  # singular: numpy's gufunc gives NaN there
        diffs = x - means
        with np.errstate(invalid="ignore"):
            expected = (diffs[:, None, :] @ lapack.solve(metrics, diffs[..., None], check=False)).ravel()
        assert np.array_equal(native.distances(x, means, metrics), expected, equal_nan=True)


def test_a_lapack_failure_goes_back_to_numpy_which_raises():
    not_definite = np.diag([1.0, -1.0, 1.0, 1.0])
    assert native.factor(not_definite) is None
    with pytest.raises(np.linalg.LinAlgError), np.errstate(invalid="ignore"):
        ddc.factor(not_definite)


def test_without_the_routines_stage_2_takes_numpy_with_the_same_bits(monkeypatch):
    rng = np.random.default_rng(9)
    r0s, Rs, xs = spd(rng, 200), spd(rng, 200, scale=(-10, 0)), rng.standard_normal((200, 4))
    assert not native.usable(np.asfortranarray(Rs[0])) and not native.usable(Rs[0].astype(np.float32))

    def run():
        clusterer = ddc.DecisionDirectedClusterer(ClusteringConfig(), 4)
        out = [clusterer.add(x, R) for x, R in zip(xs, Rs)]
        return out, [(c.mean, c.covariance, ddc.apply_floor(c.covariance, r0, 1.0))
                     for c, r0 in zip(clusterer.clusters, r0s)]

    fast = run()
    monkeypatch.setattr(native, "AVAILABLE", False)
    slow = run()
    assert fast[0] == slow[0]
    assert all(all(np.array_equal(a, b) for a, b in zip(f, s)) for f, s in zip(fast[1], slow[1]))
