"""The servo simulator: physics, discretisation, faults, PRBS, ground truth."""

import numpy as np
import pytest

from fdi_audit.errors import ScheduleError
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.sim import ServoParams, parse_schedule, simulate, true_arx
from fdi_audit.sim.servo import state_space
from fdi_audit.sim import PLANTS, MassSpringDamperParams


def test_nominal_servo_has_the_designed_closed_loop_poles():
    A, _, _ = state_space(ServoParams())
    poles = np.sort(np.linalg.eigvals(A).real)
    np.testing.assert_allclose(poles, [-9.7, -3.2], atol=0.1)
    assert np.all(np.abs(np.linalg.eigvals(A).imag) < 1e-12)  # no overshoot


def test_noise_free_data_satisfies_the_true_arx_of_each_condition_exactly():
    r = simulate(parse_schedule("nominal:10,a:10,b:10,c:10"), seed=1)
    Phi, Y, first = regressor_matrix(r.u, r.y, 2, 2, 1)
    for name in r.names:
        theta = np.array(r.truth["conditions"][name]["arx"]["theta"])
        idx = np.flatnonzero(r.condition == r.names.index(name))
        idx = idx[(idx >= first + 2) & np.isin(idx - 2, idx)] - first  # skip the switch samples
        np.testing.assert_allclose(Phi[idx] @ theta, Y[idx], atol=1e-12)


def test_faults_change_the_physics_and_the_shaft_does_not_jump():
    r = simulate(parse_schedule("nominal:5,high-friction:5"), seed=0)
    k = 250
    steps = np.abs(np.diff(r.y))
    assert steps[k - 1] <= 3 * np.max(steps[:k - 1])
    nominal = r.truth["conditions"]["nominal"]
    friction = r.truth["conditions"]["high-friction"]
    assert friction["params"]["F"] == 0.005 and nominal["params"]["F"] == 0.001
    assert nominal["arx"]["theta"] != friction["arx"]["theta"]


def test_prbs_has_variance_0_2_about_the_operating_point():
    r = simulate(parse_schedule("nominal:200"), seed=4, operating_point=1.5)
    assert set(np.round(np.unique(r.u) - 1.5, 6)) == {-round(np.sqrt(0.2), 6), round(np.sqrt(0.2), 6)}
    assert abs(np.var(r.u) - 0.2) < 0.01


def test_snr_sets_the_measurement_noise_and_seed_makes_it_reproducible():
    a = simulate(parse_schedule("nominal:60"), seed=3, snr_db=40)
    b = simulate(parse_schedule("nominal:60"), seed=3, snr_db=40)
    clean = simulate(parse_schedule("nominal:60"), seed=3)
    assert np.array_equal(a.y, b.y)
    noise = a.y - clean.y
    assert 20 * np.log10(np.std(clean.y) / np.std(noise)) == pytest.approx(40, abs=0.3)


def test_equation_noise_is_white_in_the_arx_equation():
    r = simulate(parse_schedule("nominal:100"), seed=2, equation_noise_std=0.01)
    Phi, Y, _ = regressor_matrix(r.u, r.y, 2, 2, 1)
    e = Y - Phi @ np.array(r.truth["conditions"]["nominal"]["arx"]["theta"])
    assert np.std(e) == pytest.approx(0.01, rel=0.05)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.05


def test_armature_inductance_gives_a_third_order_plant():
    p = ServoParams(La=0.01)
    assert len(true_arx(p, 0.02)["theta"]) == 6


def test_schedule_syntax_aliases_and_overrides():
    s = parse_schedule("nominal:30,c:10,F=0.003+J=6e-4:5")
    assert [c.name for c in s] == ["nominal", "high-friction", "F=0.003+J=0.0006"]
    assert dict(s[2].overrides) == {"F": 0.003, "J": 6e-4}
    for bad, word in [("nominal", "CONDITION:SECONDS"), ("bogus:3", "unknown servo condition"),
                      ("Q=1:3", "unknown servo parameter"), ("c:-1", "positive"), ("c:x", "not a number")]:
        with pytest.raises(ScheduleError, match=word):
            parse_schedule(bad)


def test_the_second_plant_is_a_lightly_damped_mass_spring_damper_with_its_own_faults():
    msd = PLANTS["msd"]
    A, _, _ = MassSpringDamperParams().state_space()
    poles = np.linalg.eigvals(A)
    assert np.all(poles.real < 0) and np.all(np.abs(poles.imag) > 5)  # oscillatory, ~1 Hz
    r = simulate(parse_schedule("nominal:10,spring-loss:10,payload:10", msd), seed=0,
                 sample_time=0.05, base=msd.params)
    Phi, Y, first = regressor_matrix(r.u, r.y, 2, 2, 1)
    for name in r.names:
        theta = np.array(r.truth["conditions"][name]["arx"]["theta"])
        idx = np.flatnonzero(r.condition == r.names.index(name))
        idx = idx[(idx >= first + 2) & np.isin(idx - 2, idx)] - first
        np.testing.assert_allclose(Phi[idx] @ theta, Y[idx], atol=1e-12)
    with pytest.raises(ScheduleError, match="unknown msd condition"):
        parse_schedule("high-friction:3", msd)
