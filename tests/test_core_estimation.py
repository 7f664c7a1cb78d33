"""Estimators: contract tests over all of them, and RLS against batch least squares."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from oracle.estimation import ESTIMATORS, RLS, make_estimator
from oracle.estimation.kernels import rls_step
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.errors import ConfigError


def arx_data(n=400, seed=0, noise=0.01):
    rng = np.random.default_rng(seed)
    u = rng.choice([-1.0, 1.0], n)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + 0.5 * u[t - 1] + 0.2 * u[t - 2] + noise * rng.normal()
    return u, y


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_update_returns_self_and_does_not_mutate_input(name):
    est = make_estimator(name, 4, p0=1000.0, forgetting=1.0, na=2)
    phi = np.array([0.1, -0.2, 1.0, -1.0])
    before = phi.copy()
    assert est.update(phi, 0.3) is est
    assert np.array_equal(phi, before)
    assert est.theta.shape == (4,) and est.P.shape == (4, 4)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_estimators_are_deterministic(name):
    u, y = arx_data()
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    runs = []
    for _ in range(2):
        est = make_estimator(name, 4, p0=1000.0, forgetting=1.0, na=2)
        for phi, yk in zip(Phi, Y):
            est.update(phi, yk)
        runs.append(est.theta.copy())
    assert np.array_equal(runs[0], runs[1])


def test_unknown_estimator_is_a_config_error():
    with pytest.raises(ConfigError, match="choose from"):
        make_estimator("magic", 4)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(20, 300), p0=st.sampled_from([1e2, 1e4, 1e6]))
def test_rls_equals_regularised_batch_least_squares(seed, n, p0):
    """RLS from theta = 0, P = p0 I is exactly ridge LS with prior I/p0; for large p0 it is
    numpy.linalg.lstsq."""
    u, y = arx_data(n, seed)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    est = RLS(4, p0=p0)
    for phi, yk in zip(Phi, Y):
        est.update(phi, yk)
    ridge = np.linalg.solve(Phi.T @ Phi + np.eye(4) / p0, Phi.T @ Y)
    np.testing.assert_allclose(est.theta, ridge, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(est.P, np.linalg.inv(Phi.T @ Phi + np.eye(4) / p0), rtol=1e-5, atol=1e-10)
    if p0 == 1e6:
        lstsq = np.linalg.lstsq(Phi, Y, rcond=None)[0]
        np.testing.assert_allclose(est.theta, lstsq, rtol=1e-4, atol=1e-6)


def test_forgetting_equals_exponentially_weighted_least_squares():
    u, y = arx_data(300, 3)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    lam, p0 = 0.97, 1e8
    est = RLS(4, p0=p0, forgetting=lam)
    for phi, yk in zip(Phi, Y):
        est.update(phi, yk)
    w = lam ** np.arange(len(Y) - 1, -1, -1)
    A = (Phi * w[:, None]).T @ Phi + np.eye(4) * lam ** len(Y) / p0
    np.testing.assert_allclose(est.theta, np.linalg.solve(A, (Phi * w[:, None]).T @ Y), rtol=1e-6)


@pytest.mark.slow
def test_p_stays_symmetric_over_a_long_run():
    u, y = arx_data(20_000, 5)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    theta, P = np.zeros(4), 1000.0 * np.eye(4)
    for phi, yk in zip(Phi, Y):
        theta, P, _ = rls_step(theta, P, phi, yk)
    assert np.array_equal(P, P.T) or np.max(np.abs(P - P.T)) < 1e-18
    np.testing.assert_allclose(theta, [1.5, -0.7, 0.5, 0.2], atol=2e-3)


def test_covariance_reset_keeps_theta_and_wakes_up():
    est = RLS(4, p0=50.0)
    u, y = arx_data(200)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    for phi, yk in zip(Phi, Y):
        est.update(phi, yk)
    theta = est.theta.copy()
    assert np.trace(est.P) < 1.0
    est.reset_covariance()
    assert np.array_equal(est.theta, theta)
    assert np.array_equal(est.P, 50.0 * np.eye(4))


def test_regressor_matrix_layout_and_dead_time():
    u = np.arange(10.0)
    y = 100 + np.arange(10.0)
    Phi, Y, first = regressor_matrix(u, y, na=2, nb=2, nk=3)
    assert first == 4
    assert list(Phi[0]) == [y[3], y[2], u[1], u[0]]
    assert Y[0] == y[4]


def test_kalman_tracker_with_zero_process_noise_equals_rls():
    """The filterpy tracker is the oracle: with q = 0 it is RLS (Joseph form vs ours)."""
    from oracle.estimation import KalmanTracker

    u, y = arx_data(500, 7)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    rls, kf = RLS(4, p0=100.0), KalmanTracker(4, p0=100.0)
    for phi, yk in zip(Phi, Y):
        rls.update(phi, yk)
        kf.update(phi, yk)
        assert kf.eps == pytest.approx(rls.eps, rel=1e-6, abs=1e-9)
    np.testing.assert_allclose(kf.theta, rls.theta, rtol=1e-7)
    np.testing.assert_allclose(kf.P, rls.P, rtol=1e-5, atol=1e-12)


def test_kalman_tracker_follows_a_drifting_parameter_that_rls_averages():
    from oracle.estimation import KalmanTracker

    rng = np.random.default_rng(3)
    n = 4000
    gain = np.linspace(0.5, 1.5, n)  # b1 drifts
    u = rng.choice([-1.0, 1.0], n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.5 * y[t - 1] + gain[t] * u[t - 1] + 0.01 * rng.normal()
    rls, kf = RLS(2), KalmanTracker(2, process_noise=1e-3)  # q in units of the noise variance
    for t in range(1, n):
        phi = np.array([y[t - 1], u[t - 1]])
        rls.update(phi, y[t])
        kf.update(phi, y[t])
    assert abs(kf.theta[1] - 1.5) < 0.05 < abs(rls.theta[1] - 1.5)
