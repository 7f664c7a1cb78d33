"""Window statistics and the residual tests (paper eq. 4-7) plus the parameter test."""

import numpy as np

from oracle.detection import MovingWindow
from oracle.detection import tests as t


def test_moving_window_sums_equal_batch_over_a_long_stream():
    rng = np.random.default_rng(0)
    w = MovingWindow(50, 3)
    phis, ys = rng.normal(size=(1234, 3)), rng.normal(size=1234)
    for phi, y in zip(phis, ys):
        w.update(phi, y, y)
    np.testing.assert_allclose(w.R, phis[-50:].T @ phis[-50:], rtol=1e-10)
    np.testing.assert_allclose(w.r, phis[-50:].T @ ys[-50:], rtol=1e-10)
    np.testing.assert_array_equal(w.residuals(), ys[-50:])
    fit = w.fit()
    np.testing.assert_allclose(fit.theta, np.linalg.lstsq(phis[-50:], ys[-50:], rcond=None)[0], rtol=1e-8)
    rss = np.sum((ys[-50:] - phis[-50:] @ fit.theta) ** 2)
    np.testing.assert_allclose(fit.noise_var, rss / 47, rtol=1e-8)
    np.testing.assert_allclose(fit.cov, fit.noise_var * np.linalg.inv(phis[-50:].T @ phis[-50:]), rtol=1e-8)


def test_window_iv_fit_equals_batch_instrumental_variables():
    rng = np.random.default_rng(4)
    w = MovingWindow(80, 2)
    phis, zs, ys = rng.normal(size=(300, 2)), rng.normal(size=(300, 2)), rng.normal(size=300)
    for phi, z, y in zip(phis, zs, ys):
        w.update(phi, y, 0.0, z)
    P, Z, Y = phis[-80:], zs[-80:], ys[-80:]
    fit = w.fit()
    theta = np.linalg.solve(Z.T @ P, Z.T @ Y)
    np.testing.assert_allclose(fit.theta, theta, rtol=1e-8)
    lam = np.sum((Y - P @ theta) ** 2) / 78
    A = np.linalg.inv(Z.T @ P)
    np.testing.assert_allclose(fit.cov, lam * A @ Z.T @ Z @ A.T, rtol=1e-7)


def test_whiteness_rejects_white_noise_at_its_nominal_rate_and_correlated_noise_always():
    """Each lag is tested at 95 %: one lag rejects ~5 % of white windows, ten lags
    (independent-ish) ~1 - 0.95^10 = 40 %; AR(1) with pole 0.8 is always rejected."""
    rng = np.random.default_rng(1)
    white = rng.normal(size=(1000, 100))
    one_lag = np.mean([not t.whiteness(w, 1) for w in white])
    ten_lags = np.mean([not t.whiteness(w, 10) for w in white])
    assert 0.03 < one_lag < 0.08
    assert 0.3 < ten_lags < 0.5
    ar = np.zeros(100)
    for k in range(1, 100):
        ar[k] = 0.8 * ar[k - 1] + rng.normal()
    assert not t.whiteness(ar, 10)


def test_zero_mean_energy_and_trace():
    rng = np.random.default_rng(2)
    e = rng.normal(size=100)
    assert t.zero_mean(e)
    assert not t.zero_mean(e + 1.0)
    assert t.energy(0.01 * e, 0.02) and not t.energy(e, 0.02)
    assert t.trace(np.eye(4), 4.1) and not t.trace(np.eye(4), 3.9)


def test_parameter_statistic_is_the_drop_in_residual_sum_of_squares():
    rng = np.random.default_rng(3)
    Phi = rng.normal(size=(100, 4))
    y = Phi @ [1.0, -0.5, 0.2, 0.1] + 0.1 * rng.normal(size=100)
    theta_w = np.linalg.lstsq(Phi, y, rcond=None)[0]
    theta = theta_w + [0.05, 0.0, -0.02, 0.01]
    drop = np.sum((y - Phi @ theta) ** 2) - np.sum((y - Phi @ theta_w) ** 2)
    R = Phi.T @ Phi
    F = t.parameter_statistic(theta, theta_w, 0.5, R, R)
    np.testing.assert_allclose(F, drop / (4 * 0.5), rtol=1e-9)


def test_parameter_statistic_uses_the_iv_covariance():
    """With instruments, the statistic is the Mahalanobis distance in the window estimate's
    covariance noise_var Rzp^-1 Rzz Rzp^-T, over d; inf without noise or with singular Z'Z."""
    rng = np.random.default_rng(4)
    Phi, Z = rng.normal(size=(2, 200, 4))
    Z = Z + Phi
    Rzp, Rzz = Z.T @ Phi, Z.T @ Z
    A = np.linalg.inv(Rzp)
    cov = 0.3 * A @ Rzz @ A.T
    diff = np.array([0.1, -0.2, 0.05, 0.0])
    np.testing.assert_allclose(t.parameter_statistic(diff, np.zeros(4), 0.3, Rzp, Rzz),
                               diff @ np.linalg.solve(cov, diff) / 4, rtol=1e-9)
    assert t.parameter_statistic(diff, np.zeros(4), 0.0, Rzp, Rzz) == np.inf
    assert t.parameter_statistic(diff, np.zeros(4), 0.3, Rzp, np.zeros((4, 4))) == np.inf
