"""The continuous-time simulator: determinism, integration, each unmodelled effect, the
clock, random plants and faults, and the `simulate` options that expose them."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fdi_audit.errors import ConfigError, ScheduleError
from fdi_audit.sim.clock import sample_instants
from fdi_audit.sim.commands import KINDS, Command, Piecewise, make_command
from fdi_audit.sim.continuous import integrate
from fdi_audit.sim.faults import parse_schedule
from fdi_audit.sim.physical import RealMsdParams, RealServoParams
from fdi_audit.sim.random_plants import FACTORS, FAULTABLE, MIN_DISTANCE, distance
from fdi_audit.sim.realistic import REAL_PLANTS, random_setup, real_plant, simulate_realistic

IDEAL = RealServoParams(Tc=0.0, Vmax=1e9, counts=1e12)  # only the inductance is left


def run(schedule="nominal:10", plant="servo", base=None, **kw):
    p = real_plant(plant, base)
    return simulate_realistic(parse_schedule(schedule, p), base=p.params, sample_time=p.sample_time, **kw)


def step_command(level, at=0.0):
    return Command([(0.0, 1e9, "steps", Piecewise(np.array([0.0, at]), np.array([0.0, level])))])


def servo_response(params, level, seconds=3.0, rate=50, ts=0.02, x0=(0.0, 0.0, 0.0)):
    step = ts / rate
    t = np.arange(int(seconds / step) + 1) * step
    pos, x = integrate([(params, len(t))], step_command(level)(t), step, x0)
    return t, pos, x


def test_the_same_seed_gives_the_same_log_and_another_seed_another():
    kw = dict(schedule="nominal:10,c:10", snr_db=40, command="mixed", jitter=0.01, drop=0.01, seed=7)
    a, b = run(**kw), run(**kw)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y)
    assert json.dumps(a.truth) == json.dumps(b.truth)
    c = run(**{**kw, "seed": 8})
    assert not np.array_equal(a.u[:len(c.u)][:400], c.u[:400])


def test_the_integrator_matches_solve_ivp_on_the_linear_part():
    """No saturation or friction: the held-force error is the only difference left."""
    p = IDEAL
    A, B = p.open_loop()
    t, pos, _ = servo_response(p, 0.5)

    def f(_, x):
        v = p.K3 * (0.5 - x[0]) - p.K2 * x[1]
        return A @ x + B @ np.array([v, 0.0])

    ref = solve_ivp(f, (0, t[-1]), [0.0, 0.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-12, method="LSODA")
    assert np.max(np.abs(pos - ref.y[0])) < 1e-3 * 0.5


def test_the_internal_rate_is_fine_enough_that_a_finer_one_changes_little():
    coarse = run(seed=1, command="steps", internal_rate=20)
    fine = run(seed=1, command="steps", internal_rate=200)
    assert coarse.truth["simulator"]["internal_rate"] == 20
    assert np.max(np.abs(coarse.y - fine.y)) < 0.01 * np.std(fine.y)
    with pytest.raises(ConfigError, match=">= 20"):
        run(internal_rate=10)


def test_the_amplifier_saturates_so_a_large_step_is_slower_than_linear():
    small = dataclasses.replace(IDEAL, Vmax=0.3)
    _, limited, _ = servo_response(small, 1.0)
    _, free, _ = servo_response(IDEAL, 1.0)
    t = np.arange(len(free)) * 0.02 / 50
    k = np.searchsorted(t, 0.3)
    assert limited[k] < 0.7 * free[k]  # clipped drive: slower rise
    # a step small enough for no clipping is unchanged
    _, a, _ = servo_response(small, 0.05)
    _, b, _ = servo_response(IDEAL, 0.05)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_coulomb_friction_has_a_dead_zone_of_tc_ra_over_k3_km():
    p = RealServoParams(Tc=5e-4, Vmax=1e9, counts=1e12)
    dead = p.Tc * p.Ra / (p.K3 * p.Km)  # position error the friction holds against
    _, pos, _ = servo_response(p, 0.8 * dead)
    assert np.max(np.abs(pos)) < 1e-5 * dead  # never breaks away (the held force creeps ~1e-6)
    t, pos, _ = servo_response(p, 5 * dead, seconds=5.0)
    assert pos[-1] > 0.5 * dead
    assert abs(5 * dead - pos[-1]) <= 1.05 * dead  # stops inside the dead zone of the command
    last = t > 4.0
    assert np.ptp(pos[last]) < 1e-3 * dead  # stuck there (the held force creeps ~1e-4 dead per s)
    _, smooth, _ = servo_response(dataclasses.replace(p, Tc=0.0), 5 * dead, seconds=5.0)
    assert abs(smooth[-1] - 5 * dead) < 1e-3 * dead  # without it the servo reaches the command


def test_the_encoder_quantises_the_position():
    coarse = RealServoParams(counts=256.0)
    r = run(base=coarse, command="steps", seed=2)
    q = 2 * np.pi / 256
    np.testing.assert_allclose(r.y / q, np.round(r.y / q), atol=1e-9)
    assert len(np.unique(np.round(r.y / q))) > 10


def test_jitter_and_drops_have_the_asked_statistics():
    rng = np.random.default_rng(0)
    t, dropped = sample_instants(2000.0, 0.02, rng, jitter=0.01, drop=0.01)
    steps = np.diff(t) / 0.02
    single = steps[steps < 1.5]
    assert np.std(single - 1) == pytest.approx(0.01 * np.sqrt(2), rel=0.05)  # two jitters per step
    assert dropped / 100_000 == pytest.approx(0.01, rel=0.1)
    assert np.sum(steps > 1.5) == pytest.approx(dropped, rel=0.05)
    assert np.all(np.diff(t) > 0)


def test_command_changes_fall_between_logging_instants():
    r = run(schedule="nominal:60", command="steps", seed=3)
    blocks = make_command("steps", 60.0, np.random.default_rng(3), amplitude=0.447, sample_time=0.02)
    edges = blocks.blocks[0][3].edges[1:]
    frac = np.mod(edges / 0.02, 1.0)
    assert np.std(frac) > 0.2  # spread over the interval, not on the grid
    assert len(np.unique(r.u)) > 10


@pytest.mark.parametrize("kind", KINDS)
def test_every_command_kind_moves_the_plant(kind):
    r = run(schedule="nominal:60", command=kind, seed=4)
    assert np.std(r.u) > 0.1 and np.std(r.y) > 0.05
    assert r.truth["simulator"]["command"] == kind


def test_the_condition_of_every_logged_sample_follows_the_switch_times():
    r = run(schedule="nominal:10,c:10,nominal:10", jitter=0.02, drop=0.05, seed=5)
    switch = [10.0, 20.0]
    expected = (r.t >= switch[0]) & (r.t < switch[1])
    assert np.array_equal(r.condition == r.names.index("high-friction"), expected)
    seg = r.truth["segments"]
    assert [s["condition"] for s in seg] == ["nominal", "high-friction", "nominal"]
    assert seg[-1]["end"] == len(r.y) == r.truth["samples"]


@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_random_faults_change_one_faultable_parameter_by_a_factor_in_range(plant):
    ts = REAL_PLANTS[plant].sample_time
    for seed in range(5):
        base, schedule = random_setup(plant, seed, 10.0)
        assert [c.name for c in schedule][0] == "nominal" and schedule[3].name == "nominal"
        assert schedule[1] == schedule[5]
        faulty = []
        for c in {c.name: c for c in schedule[1:]}.values():
            if c.name == "nominal":
                continue
            ((key, value),) = c.overrides
            assert key in FAULTABLE[plant] and c.name.startswith(key + "*")
            factor = value / getattr(base, key)
            assert any(lo - 1e-9 <= factor <= hi + 1e-9 for lo, hi in FACTORS)
            assert float(c.name.partition("*")[2]) == pytest.approx(factor)
            faulty.append(base.with_overrides(dict(c.overrides)))
        plants = [base, *faulty]
        assert len(plants) == 4
        assert all(distance(a, b, ts) >= MIN_DISTANCE for i, a in enumerate(plants) for b in plants[i + 1:])


def test_random_plants_differ_by_seed_and_the_fault_syntax_parses_back():
    a, sa = random_setup("servo", 1, 10.0)
    b, _ = random_setup("servo", 2, 10.0)
    assert a != b
    again = parse_schedule(",".join(f"{c.name}:10" for c in sa), real_plant("servo", a))
    assert [dict(c.overrides) for c in again] == [dict(c.overrides) for c in sa]


def test_the_msd_has_a_force_limit_and_coulomb_friction():
    p = RealMsdParams(Fc=0.0, counts=1e12)
    free = run(plant="msd", base=p, command="steps", seed=6)
    limited = run(plant="msd", base=dataclasses.replace(p, Fmax=0.2), command="steps", seed=6)
    zeta = p.c / (2 * np.sqrt(p.k * p.m))
    overshoot = np.exp(-zeta * np.pi / np.sqrt(1 - zeta ** 2))
    bound = 0.2 / p.k * (1 + 2 * overshoot)  # a force step of at most 2 Fmax, from rest or swinging
    assert np.max(np.abs(limited.y)) <= 1.1 * bound < np.max(np.abs(free.y))
    stuck = RealMsdParams(Fc=10.0, counts=1e12)  # friction above any force it gets
    r = run(plant="msd", base=stuck, command="steps", seed=6)
    assert np.max(np.abs(r.y)) < 1e-6  # the held force creeps ~1e-7 m; free motion is ~1e-2 m


def test_bad_realistic_options_are_refused():
    with pytest.raises(ConfigError, match="--jitter"):
        run(jitter=0.5)
    with pytest.raises(ConfigError, match="--drop"):
        run(drop=-0.1)
    with pytest.raises(ConfigError, match="--command"):
        run(command="banana")
    with pytest.raises(ScheduleError, match="La=0"):
        run(schedule="La=0:10")


# ---- the `simulate` options --------------------------------------------------------------

def cli(*args):
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    return CliRunner().invoke(app, ["simulate", *map(str, args)])


def test_simulate_realistic_writes_a_jittered_log_with_its_truth(tmp_path):
    out = tmp_path / "r.csv"
    res = cli("--realistic", "--random-plant", "--seed", 3, "--snr", 40, "--command", "steps",
              "--jitter", 0.02, "--drop", 0.01, "-o", out)
    assert res.exit_code == 0, res.output
    truth = json.loads((tmp_path / "r.truth.json").read_text())
    sim = truth["simulator"]
    assert sim["command"] == "steps" and sim["jitter"] == 0.02 and sim["dropped"] > 0
    assert [s["condition"] for s in truth["segments"]][0] == "nominal" and len(truth["segments"]) == 6
    t = np.loadtxt(out, delimiter=",", skiprows=1)[:, 0]
    assert np.std(np.diff(t)[np.diff(t) < 0.03]) > 1e-4  # jittered stamps
    assert len(t) == truth["samples"]


@pytest.mark.parametrize("args,words", [
    (["--jitter", "0.01"], ["--jitter needs --realistic"]),
    (["--command", "steps"], ["--command needs --realistic"]),
    (["--random-plant"], ["--random-plant needs --realistic"]),
    (["--realistic", "--command", "zigzag"], ["--command 'zigzag'", "prbs"]),
    (["--realistic", "--jitter", "nan"], ["--jitter nan"]),
    (["--realistic", "--drop", "0.7"], ["--drop 0.7"]),
    (["--realistic", "--internal-rate", "5"], ["--internal-rate 5", ">= 20"]),
    (["--realistic", "--equation-noise", "0.1"], ["--equation-noise"]),
    (["--realistic", "--schedule", "nominal:5,Q*2:5"], ["unknown servo parameter 'Q'"]),
    (["--realistic", "--schedule", "J*x:5"], ["factor of J"]),
    (["--realistic", "--set", "Vmax=0"], ["Vmax=0", "> 0"]),
])
def test_bad_simulate_options_are_one_line_errors(tmp_path, args, words):
    out = tmp_path / "x.csv"
    res = cli(*args, "-o", out)
    assert res.exit_code == 1, res.output
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("fdi-audit: error: "), err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()
