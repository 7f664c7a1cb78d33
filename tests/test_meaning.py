"""fdi_audit.meaning: d2c against scipy's c2d, interval coverage, the diagnosis hint."""

import numpy as np
import pytest
from scipy.signal import cont2discrete
from scipy.stats import binom

from fdi_audit.meaning import Mean, NoZohEquivalent, Structure, describe, known_plant, suggest, to_continuous
from fdi_audit.meaning.curves import curves
from fdi_audit.meaning.figures import figures, mode_pattern
from fdi_audit.sim.discrete import true_arx
from fdi_audit.sim.msd import MassSpringDamperParams
from fdi_audit.sim.servo import ServoParams

#: known continuous systems: numerator, denominator (highest power first), sample time [s]
SYSTEMS = [
    ([3 * 6.3 ** 2], [1, 2 * 0.2 * 6.3, 6.3 ** 2], 0.05),  # lightly damped pair, DC gain 3
    ([31.0], [1, 12.9, 31.0], 0.02),  # the paper's servo: overdamped, two real poles
    ([-2.0 * 4.0], [1, 4.0], 0.1),  # first order, negative gain
    ([50.0], np.polymul([1, 5.0], [1, 2 * 0.5 * 3.0, 9.0]), 0.02),  # a real pole and a pair
]


def theta_of(num, den, ts, delay=0):
    """ARX theta [a..., b...] (paper signs) of scipy's ZOH discretisation of num / den."""
    b, a, _ = cont2discrete((num, den), ts, method="zoh")
    b = np.ravel(b)
    n = len(a) - 1
    return np.concatenate([-np.asarray(a[1:]) / a[0], b[1:] / a[0]]), n


@pytest.mark.parametrize("num, den, ts", SYSTEMS)
def test_d2c_inverts_scipys_zoh(num, den, ts):
    theta, n = theta_of(num, den, ts)
    for nk in (1, 3):
        model = to_continuous(theta, Structure(n, n, nk, ts))
        assert model.valid[0]
        assert np.sort_complex(model.poles[0]) == pytest.approx(np.sort_complex(np.roots(den)), rel=1e-8, abs=1e-8)
        assert model.dc_gain()[0] == pytest.approx(num[-1] / den[-1], rel=1e-9)
        assert model.delay == pytest.approx((nk - 1) * ts)
        # the modal form's response is the system's own
        w = np.array([0.3, 3.0, 10.0])
        expected = np.polyval(num, 1j * w) / np.polyval(den, 1j * w) * np.exp(-1j * w * (nk - 1) * ts)
        assert model.response(w)[0] == pytest.approx(expected, rel=1e-7)


def test_damping_and_natural_frequency_of_a_pair_are_exact():
    for wn, zeta in ((6.3, 0.2), (5.57, 1.16), (2.0, 0.7)):
        theta, n = theta_of([wn ** 2], [1, 2 * zeta * wn, wn ** 2], 0.02)
        model = to_continuous(theta, Structure(2, 2, 1, 0.02))
        f = figures(model, mode_pattern(model.poles[0]))
        assert f["natural_frequency"][0] == pytest.approx(wn, rel=1e-8)
        assert f["damping_ratio"][0] == pytest.approx(zeta, rel=1e-8)
        assert f["dc_gain"][0] == pytest.approx(1.0, rel=1e-9)


def test_step_figures_of_a_second_order_system():
    wn, zeta = 6.3, 0.2
    theta, _ = theta_of([wn ** 2], [1, 2 * zeta * wn, wn ** 2], 0.05)
    f = figures(to_continuous(theta, Structure(2, 2, 1, 0.05)), "p")
    assert f["overshoot"][0] == pytest.approx(100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)), rel=1e-4)
    # 2 % settling of the envelope: about 4 / (zeta wn) (the oscillation decides the exact time)
    assert 0.7 * 4 / (zeta * wn) < f["settling_time"][0] < 1.1 * 4 / (zeta * wn)
    assert 0 < f["rise_time"][0] < np.pi / (wn * np.sqrt(1 - zeta ** 2))


def test_bandwidth_of_a_first_order_lag_is_its_corner():
    theta, _ = theta_of([4.0], [1, 4.0], 0.01)
    f = figures(to_continuous(theta, Structure(1, 1, 1, 0.01)), "r")
    assert f["bandwidth"][0] == pytest.approx(4.0, rel=1e-3)
    assert f["time_constant"][0] == pytest.approx(0.25, rel=1e-8)


def test_no_zoh_equivalent_is_reported_not_invented():
    s = Structure(1, 1, 1, 0.1)
    model = to_continuous(np.array([[-0.5, 1.0], [0.0, 1.0], [1.0, 1.0]]), s)
    assert not model.valid.any()
    assert "negative real axis" in model.why[0]
    assert "z = 0" in model.why[1]
    assert "integrator" in model.why[2]
    # na < nb: a pole at z = 0
    assert "z = 0" in to_continuous(np.array([0.5, 1.0, 0.3]), Structure(1, 2, 1, 0.1)).why[0]
    with pytest.raises(NoZohEquivalent):
        to_continuous(np.array([0.5, 1.0]), Structure(1, 1, 0, 0.1))
    d = describe(1, [-0.5, 1.0], np.eye(2) * 1e-6, 10, s)
    assert d.why is not None and d.as_dict()["continuous"] is None


def test_fast_plant_theta_is_the_simulators():
    rng = np.random.default_rng(3)
    for name, base in (("servo", ServoParams()), ("msd", MassSpringDamperParams())):
        plant = known_plant(name)
        for _ in range(5):
            p = base.with_overrides({k: getattr(base, k) * rng.uniform(0.5, 2) for k in plant.free})
            assert plant.theta(p, 0.03) == pytest.approx(true_arx(p, 0.03)["theta"], rel=1e-9, abs=1e-14)


def coverage(trials: int, draws: int):
    """The 95 % intervals of a simulated cluster's figures cover the true figures in about
    95 % of ``trials`` clusters (the percentiles of ``draws`` draws): each cluster mean drawn from N(theta_true, R / n) (its model), seeds
    fixed; the accepted range is the binomial's central 99.9 %, not tuned."""
    wn, zeta, ts = 6.3, 0.3, 0.05
    truth_theta, _ = theta_of([2 * wn ** 2], [1, 2 * zeta * wn, wn ** 2], ts)
    s = Structure(2, 2, 1, ts)
    truth = {k: v[0] for k, v in figures(to_continuous(truth_theta, s), "p").items()}
    R = np.diag((0.02 * np.abs(truth_theta)) ** 2) + 1e-7
    R[0, 1] = R[1, 0] = -0.5 * np.sqrt(R[0, 0] * R[1, 1])
    count = 20
    rng = np.random.default_rng(2024)
    hits = {k: 0 for k in ("natural_frequency", "damping_ratio", "dc_gain", "bandwidth", "overshoot")}
    for i in range(trials):
        mean = rng.multivariate_normal(truth_theta, R / count)
        d = describe(i, mean, R, count, s, draws=draws, seed=i)
        for k in hits:
            f = d.figures[k]
            hits[k] += f.low <= truth[k] <= f.high
    lo, hi = binom.ppf(0.0005, trials, 0.95), binom.ppf(0.9995, trials, 0.95)
    for k, h in hits.items():
        assert lo <= h <= hi, (k, h, lo, hi)


def test_intervals_cover_the_truth_at_their_rate():
    coverage(60, 100)


@pytest.mark.slow
def test_intervals_cover_the_truth_at_their_rate_many():
    coverage(400, 400)


def test_ratios_against_the_reference_mark_significance():
    from fdi_audit.meaning import compare

    s = Structure(2, 2, 1, 0.05)
    a, _ = theta_of([36.0], [1, 2 * 0.2 * 6.0, 36.0], 0.05)
    b, _ = theta_of([36.0], [1, 2 * 0.4 * 6.0, 36.0], 0.05)  # damping x2, same wn and gain
    R = np.diag((1e-3 * np.abs(a)) ** 2)
    changes = compare(describe(2, b, R, 50, s), describe(1, a, R, 50, s))
    assert changes["damping_ratio"].value == pytest.approx(2.0, rel=1e-6) and changes["damping_ratio"].significant
    assert changes["natural_frequency"].low < 1 < changes["natural_frequency"].high
    assert not changes["dc_gain"].significant


def test_hint_recovers_a_known_change_from_exact_means():
    """Noise-free cluster means of the servo (Ra x0.6) and the msd (k x0.7, m x1.8): the hint
    names the parameter (or its group, for the servo's Ra ~ Kt) and covers the factor."""
    cases = [("servo", ServoParams(), "Ra", 0.6, 0.02, {"Ra", "Kt"}), ("msd", MassSpringDamperParams(), "k", 0.7, 0.05, {"k"}),
             ("msd", MassSpringDamperParams(), "m", 1.8, 0.05, {"m"})]
    for name, p, key, factor, ts, group in cases:
        plant = known_plant(name)
        t0 = plant.theta(p, ts)
        t1 = plant.theta(p.with_overrides({key: getattr(p, key) * factor}), ts)
        cov = np.diag((1e-3 * np.abs(t0) + 1e-6) ** 2)
        h = suggest(plant, Mean(1, t0, cov), Mean(2, t1, cov), Structure(2, 2, 1, ts))
        top = h.ranking[0]
        assert h.explained and set(top.group) == group
        mine = next(c for c in (top.members or [top]) if c.params == (key,))
        assert mine.factors[0] == pytest.approx(factor, rel=1e-3)
        assert mine.intervals[0][0] < factor < mine.intervals[0][1]


def test_hint_claims_nothing_when_no_parameter_explains_it():
    plant = known_plant("msd")
    p = MassSpringDamperParams()
    t0 = plant.theta(p, 0.05)
    t1 = t0 + np.array([0.0, 0.0, 2e-3, -1e-3])  # a numerator change no m, c, k alone makes
    cov = np.diag((1e-5 + 1e-4 * np.abs(t0)) ** 2)
    h = suggest(plant, Mean(1, t0, cov), Mean(2, t1, cov), Structure(2, 2, 1, 0.05))
    assert not h.explained


def test_plant_that_does_not_match_the_structure_is_refused():
    from fdi_audit.errors import ConfigError

    with pytest.raises(ConfigError, match="ARX"):
        known_plant("servo").check(Structure(3, 2, 1, 0.02))
    with pytest.raises(ConfigError, match="unknown --plant"):
        known_plant("boiler")


def test_curves_share_grids_and_skip_models_without_equivalent():
    s = Structure(2, 2, 1, 0.05)
    a, _ = theta_of([36.0], [1, 2.4, 36.0], 0.05)
    c = curves([1, 2], [a, np.array([-0.5, 0.0, 1.0, 0.0])], s)
    assert c.ids == [1] and 2 in c.skipped
    assert c.step.shape == (1, len(c.t)) and c.magnitude.shape == (1, len(c.w))
    assert c.step[0, -1] == pytest.approx(1.0, rel=1e-3)
    assert c.w[-1] == pytest.approx(np.pi / 0.05)


def analysed_clusters(tmp_path, plant: str, schedule: str, seed: int):
    """Simulate ``schedule`` at 40 dB, analyse the log through the library API; the
    clusters of the first and the last condition."""
    import fdi_audit
    from fdi_audit.logs import write_log
    from fdi_audit.sim import get_plant, parse_schedule, simulate
    from fdi_audit.sim.scoring import match_clusters

    p = get_plant(plant)
    r = simulate(parse_schedule(schedule, p), seed=seed, snr_db=40, sample_time=p.sample_time, base=p.params)
    path = tmp_path / f"{plant}.csv"
    write_log(path, r.t, r.u, r.y)
    result = fdi_audit.analyze(path)
    matched = match_clusters(result.logs[0].segments, r.condition, r.names)
    by_id = {c.id: c for c in result.clusters}
    nominal, fault = by_id[matched[r.names[0]]], by_id[matched[r.names[-1]]]
    return p, result.logs[0].log.sample_time, nominal, fault


@pytest.mark.parametrize("plant, schedule, key, factor, group", [
    pytest.param("servo", "nominal:30,J*2.5:30", "J", 2.5, {"J"}, marks=pytest.mark.slow),  # ~10 s: 7 parameters
    pytest.param("servo", "nominal:30,K3*0.5:30", "K3", 0.5, {"K3"}, marks=pytest.mark.slow),
    ("msd", "nominal:90,payload:90", "m", 1.4, {"m"}),
    ("msd", "nominal:90,spring-loss:90", "k", 0.75, {"k"}),
])
def test_hint_recovers_a_single_change_from_a_simulated_log(tmp_path, plant, schedule, key, factor, group):
    p, ts, nominal, fault = analysed_clusters(tmp_path, plant, schedule, seed=7)
    h = suggest(known_plant(plant), Mean.of(nominal.id, nominal.mean, nominal.covariance, nominal.count),
                Mean.of(fault.id, fault.mean, fault.covariance, fault.count), Structure(2, 2, 1, ts))
    top = h.ranking[0]
    assert h.explained and set(top.group) == group, h.as_dict()["ranking"][:2]
    lo, hi = top.intervals[0]
    assert lo < factor < hi
