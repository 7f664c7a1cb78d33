"""Model structure from data: ``stage1.structure`` on plants of known structure, the head
read, ``analyze --model auto`` (with and without a registry) and ``calibrate``'s proposal."""

import json

import numpy as np
import pytest
from scipy.signal import lfilter
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.logs import write_log
from fdi_audit.sim import ServoParams, true_arx
from fdi_audit.sim.prbs import prbs
from fdi_audit.stage1.structure import StructureError, choose_structure, simulation_error

runner = CliRunner()
SERVO = true_arx(ServoParams(), 0.02)["theta"]


def plant(name):
    """(true (na, nb, nk), A, B) of a discrete plant, B with the dead time as leading zeros."""
    a2, b2 = np.concatenate([[1.0], -np.array(SERVO[:2])]), np.concatenate([[0.0], SERVO[2:]])
    a3 = np.real(np.poly([0.9, 0.7 + 0.4j, 0.7 - 0.4j]))
    return {"first": ((1, 1, 1), np.array([1.0, -0.9]), np.array([0.0, 0.1])),
            "servo": ((2, 2, 1), a2, b2),
            "third": ((3, 2, 1), a3, np.array([0.0, 1.0, 0.6]) * a3.sum() / 1.6),
            "delay": ((2, 2, 3), a2, np.concatenate([[0.0, 0.0], b2]))}[name]


def log_of(a, b, seed, snr=40.0, n=1200):
    """PRBS u and y = B/A u + white sensor noise at ``snr`` dB."""
    rng = np.random.default_rng(seed)
    u = prbs(n, rng)
    clean = lfilter(b, a, u)
    return u, clean + rng.normal(0.0, np.std(clean) / 10 ** (snr / 20), n)


@pytest.mark.parametrize("name", ["first", "servo", "third", "delay"])
def test_the_true_structure_is_recovered_under_sensor_noise(name):
    true, a, b = plant(name)
    got = [choose_structure(*log_of(a, b, seed)) for seed in range(11, 16)]
    assert sum((c.na, c.nb, c.nk) == true for c in got) >= 4, [(c.na, c.nb, c.nk) for c in got]


def test_a_noise_free_record_gets_the_smallest_exact_structure():
    for name in ("servo", "delay"):
        true, a, b = plant(name)
        u, _ = log_of(a, b, 8)
        c = choose_structure(u, lfilter(b, a, u))
        assert (c.na, c.nb, c.nk) == true


def test_the_table_holds_every_candidate_best_score_first_and_the_choice_is_its_head():
    _, a, b = plant("servo")
    c = choose_structure(*log_of(a, b, 21))
    scores = [t.score for t in c.table]
    assert len(c.table) == 80 and scores == sorted(scores)
    assert (c.table[0].na, c.table[0].nb, c.table[0].nk) == (c.na, c.nb, c.nk)
    doc = c.as_dict(0.02)
    assert doc["stretch"] == {"start": 0, "end": 1200, "t_start": 0.0, "t_end": 24.0}
    json.dumps(doc)  # JSON-ready


def test_the_simulation_error_of_the_true_model_from_any_initial_state_is_zero():
    _, a, b = plant("third")
    rng = np.random.default_rng(3)
    u = rng.normal(size=400)
    y = lfilter(b, a, u, zi=rng.normal(size=3) * 5)[0]  # not at rest at the start
    theta = np.concatenate([-a[1:], b[1:]])
    assert np.max(np.abs(simulation_error(theta, 3, 2, 1, u, y))) < 1e-9 * np.max(np.abs(y))
    assert np.max(np.abs(simulation_error(theta * 1.01, 3, 2, 1, u, y))) > 1e-3 * np.max(np.abs(y))


def test_a_held_or_short_stretch_is_refused_with_the_remedy():
    _, a, b = plant("servo")
    u, y = log_of(a, b, 4)
    u[600:] = u[599]  # the second half held: nothing to fit on it
    with pytest.raises(StructureError, match="does not excite .*--na, --nb, --nk"):
        choose_structure(u, y)
    with pytest.raises(StructureError, match="150 samples, too few"):
        choose_structure(u[:150], y[:150])


def test_an_input_that_excites_few_directions_restricts_the_grid():
    _, a, b = plant("first")
    n = np.arange(1200)
    u = np.sin(2 * np.pi * n / 11) + np.sin(2 * np.pi * n / 5)  # two sinusoids: order 4
    y = lfilter(b, a, u) + np.random.default_rng(5).normal(0, 0.01, 1200)
    c = choose_structure(u, y)
    assert c.max_dim == 4 and max(t.na + t.nb for t in c.table) == 4
    assert (c.na, c.nb, c.nk) == (1, 1, 1)


def test_a_realistic_servo_gets_a_low_order_structure():
    """Armature inductance, saturation, Coulomb friction, an encoder and a real clock: no
    exact ARX; a second-order structure with at most one extra pole or zero is what the
    physics has (the paper's ARX(2, 2, 1) is one). 3 of 4 plants (docs/accuracy.md
    section 4: na = 2 in 17 of 25 report plants, na = 4 in 5)."""
    from fdi_audit.sim.realistic import random_setup, simulate_realistic

    got = []
    for seed in range(1, 5):
        base, schedule = random_setup("servo", seed, 40.0)
        r = simulate_realistic(schedule[:1], seed=seed, snr_db=40, command="prbs", base=base)  # nominal, 40 s
        c = choose_structure(r.u[:1200], r.y[:1200])
        got.append((c.na, c.nb, c.nk))
    assert sum(na in (2, 3) and na + nb <= 5 and nk <= 1 for na, nb, nk in got) >= 3, got


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def delayed(tmp_path_factory):
    """Two logs of the servo with nk = 3 (ARX(2, 2, 3)), 40 dB, a change at 30 s in the first."""
    d = tmp_path_factory.mktemp("delayed")
    _, a, b = plant("delay")
    a_fault = np.concatenate([[1.0], -np.array(true_arx(ServoParams(F=0.005), 0.02)["theta"][:2])])
    for name, seed, fault in (("a.csv", 31, True), ("b.csv", 32, False)):
        u, _ = log_of(a, b, seed, n=3000)
        y = np.concatenate([lfilter(b, a, u[:1500]), lfilter(b, a_fault if fault else a, u)[1500:]])
        y = y + np.random.default_rng(seed + 1).normal(0, np.std(y) / 100, len(y))
        write_log(d / name, np.arange(3000) * 0.02, u, y)
    return d


def test_analyze_model_auto_chooses_from_the_first_log_and_reports_it(delayed):
    res = run("analyze", delayed / "a.csv", delayed / "b.csv", "--model", "auto", "--json", "--registry", "sqlite://")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert (doc["model"]["na"], doc["model"]["nb"], doc["model"]["nk"]) == (2, 2, 3)
    assert doc["model"]["source"] == "data" and doc["model"]["path"].endswith("a.csv")
    assert doc["model"]["choice"]["stretch"]["end"] == 1200
    assert doc["config"]["model"] == {"na": 2, "nb": 2, "nk": 3, "auto": True}
    assert all(len(c["mean"]) == 4 for c in doc["clusters"])
    res = run("analyze", delayed / "a.csv", "--model", "auto", "--registry", "sqlite://")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("model: ARX(2, 2, 3) chosen from the first 1200 samples (24 s) of ")


def test_a_registry_system_stores_the_chosen_structure_and_keeps_it(delayed, tmp_path):
    reg = tmp_path / "reg.sqlite"
    res = run("analyze", delayed / "a.csv", "--model", "auto", "--registry", reg, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["model"]["source"] == "data"
    res = run("analyze", delayed / "b.csv", "--model", "auto", "--registry", reg, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["model"]["source"] == "system" and (doc["model"]["na"], doc["model"]["nk"]) == (2, 3)
    res = run("analyze", delayed / "b.csv", "--model", "auto", "--registry", reg)
    assert "model: ARX(2, 2, 3) of system 'default' in the registry" in res.stdout
    res = run("analyze", delayed / "b.csv", "--registry", reg)  # the configured ARX(2, 2, 1)
    assert res.exit_code == 1 and "uses na=2 nb=2 nk=3" in res.stderr


def test_model_auto_on_a_held_head_is_one_line_and_leaves_the_registry_alone(tmp_path):
    _, a, b = plant("servo")
    u, y = log_of(a, b, 7, n=3000)
    u[:1200] = 0.3
    y = lfilter(b, a, u)
    write_log(tmp_path / "held.csv", np.arange(3000) * 0.02, u, y)
    reg = tmp_path / "reg.sqlite"
    res = run("analyze", tmp_path / "held.csv", "--model", "auto", "--registry", reg)
    assert res.exit_code == 1
    assert res.stderr.count("\n") == 1 and "does not excite the head of" in res.stderr
    assert not reg.exists() or run("runs", "--registry", reg, "--json").stdout.count('"id"') == 0
    res = run("calibrate", tmp_path / "held.csv")
    assert res.exit_code == 0 and "warning: the input does not excite" in res.stderr
    assert "model: ARX(2, 2, 1) as configured (not chosen" in res.stdout


def test_model_auto_and_a_fixed_order_are_refused_together(delayed):
    res = run("analyze", delayed / "a.csv", "--model", "auto", "--na", 3)
    assert res.exit_code == 1 and "--na fix the model structure and --model auto chooses it" in res.stderr
    res = run("analyze", delayed / "a.csv", "--model", "best")
    assert res.exit_code == 1 and "unknown --model 'best'" in res.stderr


def test_calibrate_proposes_the_structure_and_write_pins_it(delayed, tmp_path):
    toml = tmp_path / "fdi.toml"
    res = run("calibrate", delayed / "b.csv", "--write", toml)
    assert res.exit_code == 0, res.output
    assert "model: ARX(2, 2, 3) proposed from samples 0..1200 (0-24 s)" in res.stdout
    text = toml.read_text()
    assert "na = 2\nnb = 2\nnk = 3\nauto = false" in text
    res = run("calibrate", delayed / "b.csv", "--json")
    doc = json.loads(res.stdout)
    assert doc["model"]["source"] == "data" and len(doc["theta"]) == 4
    res = run("calibrate", delayed / "b.csv", "--model", "fixed", "--json")
    assert json.loads(res.stdout)["model"]["source"] == "configured"
    res = run("analyze", delayed / "b.csv", "--config", toml, "--json", "--registry", "sqlite://")
    assert res.exit_code == 0 and json.loads(res.stdout)["config"]["model"]["nk"] == 3
