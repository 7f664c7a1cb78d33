"""`fdi-audit inspect` and how reading problems reach the user through `analyze`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from fdi_audit.analysis import analyze
from fdi_audit.cli import app
from fdi_audit.config import load_config
from fdi_audit.logs import write_csv
from fdi_audit.sim import parse_schedule, simulate

from test_logs_mcap import write_ros2

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_inspect_ros2_text_and_json(tmp_path):
    s = simulate(parse_schedule("nominal:4"), seed=0)
    p = write_ros2(tmp_path / "bag.mcap", s.t, s.u, s.y)
    res = run("inspect", p)
    assert res.exit_code == 0, res.output
    assert "/joint_states:position[name=servo]" in res.stdout and "/cmd:data" in res.stdout
    assert "50 Hz" in res.stdout and "sensor_msgs/msg/JointState" in res.stdout
    doc = json.loads(run("inspect", p, "--json").stdout)
    assert {c["topic"] for c in doc["channels"]} == {"/cmd", "/joint_states"}
    assert all(c["messages"] == len(s.t) for c in doc["channels"])
    c = tmp_path / "run.csv"
    write_csv(c, s.t, s.u, s.y)
    assert "t*, u*, y*" in run("inspect", c).stdout
    res = run("inspect", tmp_path / "missing.mcap")
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1
    assert "Example" in run("inspect", "--help").stdout


@pytest.mark.slow
def test_analyze_ros2_with_selectors_and_warnings(tmp_path):
    s = simulate(parse_schedule("nominal:30,high-friction:30"), seed=2, snr_db=40)
    p = write_ros2(tmp_path / "bag.mcap", s.t, s.u, s.y)
    sel = ("--input", "/cmd:data", "--output", "/joint_states:position[name=servo]")
    res = run("analyze", p, *sel, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["logs"][0]["samples"] == len(s.t) and res.stderr == ""
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    res = run("analyze", cut, *sel, "--json")
    assert res.exit_code == 0, res.output
    assert "warning" in res.stderr and "truncated" in res.stderr
    json.loads(res.stdout)
    res = run("analyze", p, "--input", "/cmd:data", "--output", "/joint_states:pos")
    assert res.exit_code == 1 and "position[name=servo]" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_gap_pieces_no_segment_spans_the_gap(tmp_path):
    s = simulate(parse_schedule("nominal:30,high-friction:30"), seed=4, snr_db=40)
    keep = np.ones(len(s.t), bool)
    keep[1400:1450] = False  # 1 s of missing rows
    p = tmp_path / "gap.csv"
    write_csv(p, s.t[keep], s.u[keep], s.y[keep])
    res = run("analyze", p, "--json")
    assert res.exit_code == 0, res.output
    assert "gap" in res.stderr
    # per-piece stage 1 (analysis.stage1); the registry path must call it too
    result = analyze([str(p)], load_config())
    assert result.logs[0].log.pieces == [(0, 1400), (1400, int(keep.sum()))]
    segs = result.logs[0].segments
    assert segs[0].start == 0 and segs[-1].end == int(keep.sum())
    assert all(a.end == b.start for a, b in zip(segs, segs[1:]))
    assert any(seg.start == 1400 for seg in segs)  # stage 1 restarts at the piece
    assert not any(seg.start < 1400 < seg.end for seg in segs)
    assert {seg.cluster for seg in segs if seg.kind == "converged"} == {1, 2}
