"""Instrumental-variable estimators: consistency under sensor noise, noise-model choice."""

import numpy as np
import pytest

from fdi_audit.config import Config, EstimatorConfig
from oracle.estimation.kernels import iv_step, rls_step
from fdi_audit.stage1.refine import noise_structure, refine_iv
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.stage1 import run_stage1
from fdi_audit.sim import parse_schedule, simulate

NOMINAL = np.array(simulate(parse_schedule("nominal:1")).truth["conditions"]["nominal"]["arx"]["theta"])


def test_iv_step_with_the_regressor_as_instrument_is_rls():
    rng = np.random.default_rng(0)
    theta, P = np.zeros(3), 100.0 * np.eye(3)
    t2, P2 = theta.copy(), P.copy()
    for _ in range(50):
        phi, y = rng.normal(size=3), rng.normal()
        theta, P, e1 = rls_step(theta, P, phi, y, 0.99)
        t2, P2, e2 = iv_step(t2, P2, phi, phi, y, 0.99)
        assert e1 == pytest.approx(e2)
    np.testing.assert_allclose(theta, t2, rtol=1e-9)
    np.testing.assert_allclose(P, P2, rtol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_batch_refined_iv_is_consistent_where_least_squares_is_biased(seed):
    r = simulate(parse_schedule("nominal:20"), seed=seed, snr_db=30)
    u, y = r.u[100:700], r.y[100:700]
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    ls = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    sriv, _ = refine_iv(u, y, ls, 2, 2, 1, prefilter=True)
    assert abs(ls[0] - NOMINAL[0]) > 0.1  # sensor noise biases least squares
    np.testing.assert_allclose(sriv, NOMINAL, atol=0.02)
    np.testing.assert_allclose(sriv[2:], NOMINAL[2:], atol=0.002)


@pytest.mark.parametrize("seed", range(4))
def test_noise_structure_tells_sensor_noise_from_equation_error(seed):
    def record(**noise):
        r = simulate(parse_schedule("nominal:20"), seed=seed, **noise)
        return r.u[100:700], r.y[100:700]

    for snr in (50, 30, 20):
        assert noise_structure(*record(snr_db=snr), 2, 2, 1) == "output-error"
    for std in (0.002, 0.01):
        assert noise_structure(*record(equation_noise_std=std), 2, 2, 1) == "equation-error"


@pytest.mark.slow
def test_hausman_statistic_is_chi_square_under_equation_error_and_large_under_sensor_noise():
    """LS against input-lag IV: chi-square with na = 2 degrees of freedom (the output lags
    are the only regressors not instrumented by themselves) when LS is consistent (50 logs),
    beyond the 1e-3 quantile when sensor noise biases LS, at 20 dB where the lag-1 test can
    miss."""
    from scipy.stats import chi2

    from fdi_audit.stage1.refine import hausman_statistic

    def statistic(**noise):
        r = simulate(parse_schedule("nominal:20"), seed=noise.pop("seed"), **noise)
        Phi, Y, first = regressor_matrix(r.u[100:700], r.y[100:700], 2, 2, 1)
        Z, _, _ = regressor_matrix(r.u[100:700], r.u[100:700], 0, 4, 1)
        return hausman_statistic(Phi[-len(Z):], Z, Y[-len(Z):])

    h0 = [statistic(seed=s, equation_noise_std=0.005) for s in range(50)]
    assert 1.0 < np.mean(h0) < 3.5 and max(h0) < chi2.isf(1e-4, 2)
    assert all(statistic(seed=s, snr_db=20) > chi2.isf(1e-3, 2) for s in range(10))


@pytest.mark.parametrize("name", ["sriv", "auto"])
def test_pipeline_patterns_are_unbiased_and_their_covariance_is_honest(name):
    """At 30 dB the window estimates centre on the true parameters, and their spread
    matches their own covariance (mean squared Mahalanobis distance ~ dim)."""
    cfg = Config(estimator=EstimatorConfig(name=name))
    patterns = []
    for seed in range(3):
        r = simulate(parse_schedule("nominal:90"), seed=seed, snr_db=30)
        patterns += [p for s in run_stage1(r.u, r.y, cfg) for p in s.patterns]
    X = np.array([p.theta for p in patterns])
    assert len(X) > 20
    np.testing.assert_allclose(X.mean(0)[:2], NOMINAL[:2], atol=0.005)
    np.testing.assert_allclose(X.mean(0)[2:], NOMINAL[2:], atol=0.0005)
    q = [(p.theta - NOMINAL) @ np.linalg.solve(p.cov, p.theta - NOMINAL) for p in patterns]
    assert 2.0 < np.mean(q) < 8.0


def test_rls_patterns_are_biased_under_the_same_noise():
    cfg = Config(estimator=EstimatorConfig(name="rls"))
    r = simulate(parse_schedule("nominal:90"), seed=0, snr_db=30)
    X = np.array([p.theta for s in run_stage1(r.u, r.y, cfg) for p in s.patterns])
    assert abs(X.mean(0)[0] - NOMINAL[0]) > 0.1


@pytest.mark.parametrize("na, nb, nk", [(2, 2, 1), (0, 1, 0), (3, 1, 2), (1, 3, 0), (5, 5, 3), (0, 3, 1)])
def test_lfilter_gives_scipys_doubles(na, nb, nk):
    """refine.lfilter (the stage-1 extension's, so that an analysis need not import
    scipy.signal) equals scipy.signal.lfilter bit for bit, strided input included."""
    from scipy.signal import lfilter as scipy_lfilter

    from fdi_audit.stage1.refine import lfilter

    rng = np.random.default_rng(na * 100 + nb * 10 + nk)
    for _ in range(20):
        a = np.concatenate([[1.0], rng.normal(scale=0.4, size=na)])
        b = np.concatenate([np.zeros(nk), rng.normal(size=nb)])
        x = rng.normal(size=(int(rng.integers(1, 700)), 2))[:, 1]
        assert np.array_equal(lfilter(b, a, x), scipy_lfilter(b, a, x))
    with pytest.raises(ValueError, match="a\\[0\\] = 1"):
        lfilter([1.0], [2.0, 1.0], np.ones(3))


def test_an_analysis_imports_neither_scipy_signal_nor_scipy_stats(tmp_path):
    """SRIV's refinements filter with the extension's lfilter: an analysis of a noisy log
    (auto picks SRIV) leaves out scipy.signal's 0.8 s and 50 MB."""
    import subprocess
    import sys

    from fdi_audit.logs import write_csv

    r = simulate(parse_schedule("nominal:20,a:20"), seed=2, snr_db=30)
    write_csv(tmp_path / "log.csv", r.t, r.u, r.y)
    code = ("import sys\nfrom fdi_audit import analyze, load_config\n"
            f"result = analyze([{str(tmp_path / 'log.csv')!r}], load_config())\n"
            "assert any(s.kind == 'converged' for s in result.logs[0].segments)\n"
            "print(sorted(m for m in sys.modules if m in ('scipy.signal', 'scipy.stats')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_refinement_from_an_unstable_start_does_not_blow_up():
    """A running estimate mid-transition may have an unstable A (|a1| ~ 200 was seen): its
    roots are reflected into the unit circle before filtering, so no overflow and a stable,
    refined model (it raised 'overflow encountered in matmul' and refined nothing)."""
    import warnings

    from fdi_audit.stage1.regressor import is_stable, stabilised

    r = simulate(parse_schedule("nominal:20"), seed=4, snr_db=30)
    u, y = r.u[-600:], r.y[-600:]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wild, _ = refine_iv(u, y, np.array([-200.0, 5.0, 0.01, 0.01]), 2, 2, 1, prefilter=True)
        theta, histories = refine_iv(u, y, np.array([1.9, -0.8, 0.005, 0.005]), 2, 2, 1, prefilter=True)
    assert is_stable(wild[:2])
    assert histories and is_stable(theta[:2])
    good, _ = refine_iv(u, y, np.array([1.7, -0.75, 0.005, 0.005]), 2, 2, 1, prefilter=True)
    assert np.allclose(theta, good, rtol=0.05)
    for a in ([1.9, -0.8], [-200.0, 5.0], [1.0]):
        assert is_stable(stabilised(np.array(a)))
    stable = np.array([1.5, -0.6])
    assert stabilised(stable) is stable


def test_a_wild_estimate_is_far_from_the_auxiliary_model_without_a_warning():
    import warnings

    from fdi_audit.stage1.instruments import mahalanobis2

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mahalanobis2(np.array([1e200, -1e200]), np.diag([1e-200, 1e-200])) == np.inf
        assert mahalanobis2(np.array([np.inf, 0.0]), np.eye(2)) == np.inf
    assert mahalanobis2(np.zeros(2), np.zeros((2, 2))) == 0.0
    assert mahalanobis2(np.array([1.0, 0.0]), np.diag([4.0, 1.0])) == 0.25
