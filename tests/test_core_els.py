"""Extended least squares: consistent on ARMAX data where RLS is biased, RLS at nc = 0, the
ARX-space window regression the tracker sees, and `analyze --estimator els` end to end."""

import json

import numpy as np
import pytest
from scipy.signal import lfilter
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.config import Config, EstimatorConfig, load_config
from fdi_audit.errors import ConfigError
from oracle.estimation import ELS, RLS, make_estimator
from fdi_audit.stage1.regressor import is_stable
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.stage1 import ZoneTracker

A, B, C = np.array([1.5, -0.7]), np.array([1.0, 0.5]), np.array([0.7, 0.2])
TRUE = np.concatenate([A, B, C])


def armax_data(n, seed, c=C, sigma=0.5):
    """A(q) y = B(q) u + C(q) e (paper signs: A = 1 - a1 q^-1 - ..., C = 1 + c1 q^-1 + ...),
    PRBS-like u, white e of std sigma; nk = 1."""
    rng = np.random.default_rng(seed)
    u = rng.choice([-1.0, 1.0], n)
    e = rng.normal(0.0, sigma, n)
    den = np.concatenate([[1.0], -A])
    y = lfilter(np.concatenate([[0.0], B]), den, u) + lfilter(np.concatenate([[1.0], c]), den, e)
    return u, y


def run(est, u, y, nb=2):
    Phi, Y, _ = regressor_matrix(u, y, 2, nb, 1)
    eps, phi_w, y_w = [], [], []
    for phi, yk in zip(Phi, Y):
        est.update(phi, yk)
        eps.append(est.eps)
        phi_w.append(est.phi_w)
        y_w.append(est.y_w)
    return np.array(eps), np.array(phi_w), np.array(y_w)


def batch_els(u, y, nc=2, iterations=10):
    """Reference: batch ELS, least squares of y on [phi, e(t-1..t-nc)] with e = (y - phi'[a, b])
    / C(q) of the previous iterate, from the least-squares residuals."""
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    theta = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    e = Y - Phi @ theta
    for _ in range(iterations):
        lagged = np.column_stack([np.concatenate([np.zeros(i), e[:-i]]) for i in range(1, nc + 1)])
        theta = np.linalg.lstsq(np.hstack([Phi, lagged]), Y, rcond=None)[0]
        assert is_stable(-theta[4:])
        e = lfilter([1.0], np.concatenate([[1.0], theta[4:]]), Y - Phi @ theta[:4])
    return theta


def test_the_test_noise_model_meets_the_els_convergence_condition():
    """ELS converges when 1/C(z) - 1/2 is strictly positive real (Ljung 1977); the tests'
    C(q) = 1 + 0.7 q^-1 + 0.2 q^-2 does, so a failure below is the estimator's, not the data's."""
    z = np.exp(-1j * np.linspace(0, np.pi, 2001))
    assert np.min(np.real(1 / (1 + C[0] * z + C[1] * z ** 2))) > 0.5


@pytest.mark.slow
def test_els_converges_to_the_true_armax_parameters_where_rls_is_biased():
    """Monte Carlo over 8 seeds of 10000 samples. The standard errors are the spread over
    the seeds: lambda P_ext is not ELS's covariance (its regressors hold estimated
    residuals; the spread of a1 is about 2.5 times that). ELS's mean is within 4 standard
    errors of the truth and every run agrees with batch ELS; RLS's bias is more than 5
    times the spread of a single ELS run."""
    errors, rls_errors, to_batch = [], [], []
    for seed in range(8):
        u, y = armax_data(10_000, seed)
        els, rls = ELS(4, na=2), RLS(4)
        eps, _, _ = run(els, u, y)
        run(rls, u, y)
        assert np.var(eps[1000:]) == pytest.approx(0.25, rel=0.1)  # the innovations: white e
        errors.append(els.theta_ext - TRUE)
        rls_errors.append(rls.theta - TRUE[:4])
        to_batch.append(els.theta_ext - batch_els(u, y))
    errors, rls_errors, to_batch = map(np.array, (errors, rls_errors, to_batch))
    spread = errors.std(axis=0, ddof=1)
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * spread / np.sqrt(len(errors)))
    assert np.all(np.abs(to_batch) < 3 * spread)
    assert np.max(np.abs(rls_errors.mean(axis=0)[:2]) / spread[:2]) > 5


@pytest.mark.parametrize("seed", range(3))
def test_the_window_regression_is_consistent_in_the_arx_parameters(seed):
    """The tracker's windows fit y_w on phi_w (= z = phi): least squares on that regression
    recovers [a, b], least squares on the raw (phi, y) does not."""
    u, y = armax_data(8000, seed)
    els = ELS(4, na=2)
    _, phi_w, y_w = run(els, u, y)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    assert np.array_equal(phi_w, Phi) and np.array_equal(els.z, els.phi_w)
    window = np.linalg.lstsq(phi_w[2000:], y_w[2000:], rcond=None)[0]
    raw = np.linalg.lstsq(Phi[2000:], Y[2000:], rcond=None)[0]
    resid = y_w[2000:] - phi_w[2000:] @ window
    se = np.sqrt(np.var(resid) * np.diag(np.linalg.inv(phi_w[2000:].T @ phi_w[2000:])))
    assert np.all(np.abs(window - TRUE[:4]) < 4.5 * se)
    assert np.max(np.abs(raw - TRUE[:4]) / se) > 10


@pytest.mark.parametrize("forgetting", [1.0, 0.99])
def test_els_with_no_noise_model_is_rls_exactly(forgetting):
    u, y = armax_data(800, 1)
    els, rls = ELS(4, na=2, nc=0, forgetting=forgetting, p0=100.0), RLS(4, forgetting=forgetting, p0=100.0)
    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    for k, (phi, yk) in enumerate(zip(Phi, Y)):
        els.update(phi, yk)
        rls.update(phi, yk)
        assert els.eps == rls.eps and els.y_w == yk
        assert np.array_equal(els.theta, rls.theta) and np.array_equal(els.P, rls.P)
        if k == 400:
            els.reset_covariance()
            rls.reset_covariance()


def test_els_exposes_the_arx_block_and_resets_the_whole_covariance():
    u, y = armax_data(1000, 2)
    est = make_estimator("els", 4, p0=50.0, na=2)
    assert est.nc == 2  # default nc = na
    run(est, u, y)
    assert est.theta.shape == (4,) and est.P.shape == (4, 4) and est.c.shape == (2,)
    np.testing.assert_array_equal(est.theta, est.theta_ext[:4])
    np.testing.assert_array_equal(est.P, est.P_ext[:4, :4])
    theta, residuals = est.theta_ext.copy(), est.residuals.copy()
    assert est.reset_covariance() is est
    assert np.array_equal(est.theta_ext, theta) and np.array_equal(est.residuals, residuals)
    assert np.array_equal(est.P_ext, 50.0 * np.eye(6))


def test_nc_is_a_validated_config_field(tmp_path):
    # stage 1 keeps the last nc a-posteriori residuals of the ELS regressor
    assert len(ZoneTracker(Config(estimator=EstimatorConfig(name="els"))).resid) == 2
    assert len(ZoneTracker(Config(estimator=EstimatorConfig(name="els", nc=1))).resid) == 1
    for bad in (-1, 11, 1.5, True):
        with pytest.raises(ConfigError, match="nc"):
            EstimatorConfig(name="els", nc=bad)
    path = tmp_path / "fdi.toml"
    path.write_text('[estimator]\nname = "els"\nnc = 3\n')
    assert load_config(path).estimator == EstimatorConfig(name="els", nc=3)


def analyze_json(runner, log, registry, *extra):
    res = runner.invoke(app, ["analyze", str(log), "--json", "--registry", str(registry), *extra])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)["logs"][0]["segments"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_analyze_with_els_finds_the_fault_and_the_recurrence_like_the_default(tmp_path, seed):
    """Servo at 40 dB (sensor noise: ARMAX with C = A): nominal, no speed feedback,
    nominal. Both estimators detect both changes within 3 s, find two clusters and
    recognise the returning nominal (els seed 4: one of its tiles in the guard zone; seed 3:
    one false alarm at the end, at the parameter test's level of 1e-4). Causal: the zones
    as stage 1 found them."""
    runner = CliRunner()
    log = tmp_path / "run.csv"
    res = runner.invoke(app, ["simulate", "-o", str(log), "--seed", str(seed), "--snr", "40",
                              "--schedule", "nominal:30,no-speed-feedback:30,nominal:30"])
    assert res.exit_code == 0, res.output
    for name, extra in (("default", []), ("els", ["--estimator", "els"])):
        # a pattern in the guard zone (A <= Q < B) is part of its converged stretch
        segments = [s for s in analyze_json(runner, log, tmp_path / f"{name}.sqlite", "--causal", *extra)
                    if s["kind"] != "guard"]
        kinds = [k for i, k in enumerate(s["kind"] for s in segments) if i == 0 or segments[i - 1]["kind"] != k]
        clusters = [s["cluster"] for s in segments if s["kind"] == "converged"]
        clusters = [c for i, c in enumerate(clusters) if i == 0 or clusters[i - 1] != c]
        detections = [s["t_detected"] for s in segments if s.get("t_detected") is not None]
        false = [t for t in detections if not (30 <= t < 33 or 60 <= t < 63)]
        assert kinds[:6] == ["transition", "converged"] * 3, extra
        assert clusters == [1, 2, 1], extra
        assert [t for t in detections if t not in false] == detections[:2] and len(detections) - len(false) == 2, extra
        # els at the 1e-4 level: one false alarm on seed 3 (at 89 s), the default none
        assert len(false) <= (1 if extra else 0), (extra, false)
        assert segments[-1]["end"] == 4500


@pytest.mark.slow
def test_calibrate_can_pin_els_and_analyze_accepts_the_written_config(tmp_path):
    runner = CliRunner()
    log, cfg = tmp_path / "run.csv", tmp_path / "fdi.toml"
    assert runner.invoke(app, ["simulate", "-o", str(log), "--schedule", "nominal:40", "--snr", "40"]).exit_code == 0
    res = runner.invoke(app, ["calibrate", str(log), "--estimator", "els", "--write", str(cfg)])
    assert res.exit_code == 0, res.output
    assert "configured estimator els" in res.stdout
    assert load_config(cfg).estimator.name == "els"
    res = runner.invoke(app, ["analyze", str(log), "--config", str(cfg), "--json",
                              "--registry", str(tmp_path / "r.sqlite")])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["config"]["estimator"]["name"] == "els"
    pinned = tmp_path / "els.toml"
    pinned.write_text('[estimator]\nname = "els"\nnc = 1\n')
    res = runner.invoke(app, ["calibrate", str(log), "--config", str(pinned), "--write", str(cfg)])
    assert res.exit_code == 0, res.output
    assert load_config(cfg).estimator == EstimatorConfig(name="els", nc=1)


def test_a_bad_nc_or_estimator_is_one_line_and_exit_1(tmp_path):
    runner = CliRunner()
    log, cfg = tmp_path / "run.csv", tmp_path / "fdi.toml"
    assert runner.invoke(app, ["simulate", "-o", str(log), "--schedule", "nominal:20"]).exit_code == 0
    cfg.write_text('[estimator]\nname = "els"\nnc = -2\n')
    for args in (["analyze", str(log), "--config", str(cfg), "--registry", str(tmp_path / "r.sqlite")],
                 ["calibrate", str(log), "--estimator", "elz"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 1
        assert "Traceback" not in res.output and len(res.stderr.strip().splitlines()) == 1
