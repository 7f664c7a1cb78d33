"""The window estimate's honest covariance (``[detection] spread = "tiles"``): kappa, how far
consecutive disjoint window estimates really spread against their formula covariance, scales
the parameter test's thresholds."""

import numpy as np
import pytest

from fdi_audit.config import PRESETS, ConfigError, load_config
from fdi_audit.sim import parse_schedule, simulate
from fdi_audit.sim.realistic import random_setup, simulate_realistic
import fdi_audit.stage1._stage1 as K
from fdi_audit.stage1 import ZoneTracker
from test_zone_reason import drifting_plant


def tracker_after(u, y, cfg):
    return ZoneTracker(cfg).feed(u, y)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_kappa_near_one_where_the_model_is_exact(seed):
    """An exact ARX(2, 2) plant with white equation error (least squares is then exact and its
    formula honest): kappa, an upper confidence bound of the median spread over its chi-square
    median, stays near 1."""
    r = simulate(parse_schedule("nominal:120"), seed=seed, equation_noise_std=0.002)
    cfg = load_config().with_overrides("estimator", name="rls")
    tracker = tracker_after(r.u, r.y, cfg)
    assert tracker.istate[K.QCOUNT] >= 30
    assert 1.0 <= tracker.kappa < 1.8


def test_kappa_one_with_the_formula_and_in_the_paper_preset():
    r = simulate(parse_schedule("nominal:60"), seed=1, snr_db=40)
    cfg = load_config().with_overrides("detection", spread="formula")
    assert tracker_after(r.u, r.y, cfg).kappa == 1.0
    assert PRESETS["paper"].detection.spread == "formula"
    assert PRESETS["default"].detection.spread == "tiles"


def test_kappa_measures_a_spread_the_formula_misses():
    """On a continuous-time plant with Coulomb friction, saturation, inductance and an
    encoder, SRIV's window estimates spread several times wider than their formula says (dev
    seeds 0-5: kappa 8-30 at the end of the log; RLS's formula errs the other way, and its
    kappa stays at 1): kappa must see it."""
    base, schedule = random_setup("servo", 3, 120.0)
    r = simulate_realistic(schedule[:1], seed=3, snr_db=40, command="prbs", base=base)
    sriv = tracker_after(r.u, r.y, load_config().with_overrides("estimator", name="sriv"))
    rls = tracker_after(r.u, r.y, load_config().with_overrides("estimator", name="rls"))
    assert sriv.kappa > 2.0
    assert rls.kappa < sriv.kappa / 2


def test_patterns_carry_the_formula_covariance():
    """Patterns keep the formula's lambda (Phi' Phi)^-1 of their window (least squares,
    recomputed here from the log): stage 2 learns each cluster's real spread from its
    patterns, and patterns widened by kappa merged distinct conditions more often (dev seeds
    0-19 of bench/realistic.py, 40 dB: isolation accuracy 83 % against 86 % on the servo, 77
    against 89 % on the msd)."""
    from fdi_audit.stage1.regressor import regressor_matrix

    u, y = drifting_plant(0.02)  # a1 wanders a little: kappa >> 1
    tracker = tracker_after(u, y, load_config().with_overrides("estimator", name="rls"))
    patterns = [p for s in tracker.finish() for p in s.patterns]
    assert len(patterns) > 5 and tracker.kappa > 2
    Phi, Y, first = regressor_matrix(u, y, 2, 2, 1)
    for p in patterns:
        A, b = Phi[p.start - first:p.end - first], Y[p.start - first:p.end - first]
        theta = np.linalg.solve(A.T @ A, A.T @ b)
        np.testing.assert_allclose(p.theta, theta, rtol=1e-6)
        e = b - A @ theta
        np.testing.assert_allclose(p.cov, e @ e / (len(b) - 4) * np.linalg.inv(A.T @ A), rtol=1e-5)


def test_unknown_spread_is_a_config_error():
    with pytest.raises(ConfigError, match="spread"):
        load_config().with_overrides("detection", spread="bootstrap")
