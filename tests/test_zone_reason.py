"""A transition zone that lasts longer than stage 1's bound is reported with a reason."""

import json

import numpy as np
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.logs import write_csv

from fdi_audit.config import load_config
from fdi_audit.sim import parse_schedule, simulate
from fdi_audit.stage1 import ZoneTracker
from fdi_audit.stage1.stretches import ZONE_BOUND_WINDOWS


def drifting_plant(amplitude=0.5, n=6000, seed=0):
    """u, y of an ARX(2, 2) plant whose a1 drifts by +-``amplitude`` with a 9 s period (0.02 s
    samples)."""
    rng = np.random.default_rng(seed)
    u = np.sign(rng.standard_normal(n))
    y = np.zeros(n)
    for k in range(2, n):
        a1 = 1.2 + amplitude * np.sin(2 * np.pi * k / 450)
        y[k] = a1 * y[k - 1] - 0.5 * y[k - 2] + 0.1 * u[k - 1] + 0.05 * u[k - 2] + 0.01 * rng.standard_normal()
    return u, y


def test_a_zone_that_cannot_end_gets_model_mismatch_and_a_short_one_none():
    """A plant that keeps changing (its gain drifts with a 9 s period, never stationary for a
    window) holds the zone open for the whole log: its reason is "model-mismatch". The
    paper's servo at 40 dB has short zones only, none with a reason."""
    u, y = drifting_plant()
    cfg = load_config()
    drifting = ZoneTracker(cfg).feed(u, y).finish()
    long = [s for s in drifting if s.kind == "transition" and s.end - s.start > ZONE_BOUND_WINDOWS * cfg.detection.window]
    assert long and all(s.reason == "model-mismatch" for s in long)
    assert all(s.reason is None for s in drifting if s not in long)
    r = simulate(parse_schedule("nominal:40,a:40"), seed=1, snr_db=40)
    assert all(s.reason is None for s in ZoneTracker(cfg).feed(r.u, r.y).finish())


def test_the_reason_is_in_the_json_and_the_table(tmp_path):
    u, y = drifting_plant()
    path = tmp_path / "drift.csv"
    write_csv(path, 0.02 * np.arange(len(y)), u, y)
    out = CliRunner().invoke(app, ["analyze", str(path), "--json", "--registry", str(tmp_path / "r.sqlite")])
    assert out.exit_code == 0, out.output
    segments = json.loads(out.stdout)["logs"][0]["segments"]
    assert all("reason" in s for s in segments)
    assert any(s["kind"] == "transition" and s["reason"] == "model-mismatch" for s in segments)
    table = CliRunner().invoke(app, ["analyze", str(path), "--registry", str(tmp_path / "r2.sqlite")])
    assert "no fit for over 10 windows" in table.output


def test_unexcited_pieces_of_a_long_zone_carry_no_reason():
    from fdi_audit.stage1.stretches import Stretch
    from fdi_audit.stage1.unexcited import mark_unexcited

    zone = Stretch("transition", 0, 6000, reason="model-mismatch")
    marked = mark_unexcited([zone], [(1000, 1500)], 300)
    assert [(s.kind, s.reason) for s in marked] == [
        ("transition", "model-mismatch"), ("unexcited", None), ("transition", "model-mismatch")]
