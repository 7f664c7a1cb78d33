"""Persistent-excitation check: the monitor on constructed and simulated inputs, the marking
of unexcited spans in stage 1, and a held input end to end through `fdi-audit analyze`."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
from scipy.stats import chi2
from typer.testing import CliRunner

from fdi_audit.cli import app
from fdi_audit.config import load_config
from fdi_audit.stage1.excitation import MIN_INFORMATION, ExcitationMonitor, information, unexcited_spans
from fdi_audit.stage1 import Pattern, Stretch, run_stage1
from fdi_audit.sim.scoring import score
from fdi_audit.sim import get_plant, parse_schedule, simulate
from fdi_audit.stage1.unexcited import mark_unexcited

ORDER, N = 4, 150  # the default model (na = nb = 2) and window
runner = CliRunner()


def simulated(plant: str, schedule: str, seed: int = 0, snr: float = 40):
    p = get_plant(plant)
    return simulate(parse_schedule(schedule, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                    base=p.params)


def windows_inside(truth, kind: str):
    """Indices of the monitor windows whose lag vectors (ORDER - 1 samples before each
    window, too) lie wholly inside the truth segments of input ``kind``."""
    return {j for s in truth["segments"] if s["input"].startswith(kind)
            for j in range(-(-(s["start"] + ORDER - 1) // N), s["end"] // N)}


# --- the monitor ----------------------------------------------------------------------

@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(cuts=st.lists(st.integers(1, 3999), max_size=12), seed=st.integers(0, 1000))
def test_blocks_of_any_size_give_the_same_result_as_one_call(cuts, seed):
    r = simulated("servo", "nominal:20,nominal@hold:10,nominal:20,nominal@sine=3:10,nominal:20", seed)
    u = r.u[:4000]
    whole = ExcitationMonitor(ORDER, N).feed(u)
    blocked = ExcitationMonitor(ORDER, N)
    edges = [0, *sorted(set(cuts)), len(u)]
    for a, b in zip(edges, edges[1:]):
        blocked.feed(u[a:b])
    assert blocked.information == whole.information  # bit for bit
    assert blocked.spans() == whole.spans() == unexcited_spans(u, ORDER, N)
    assert len(whole.information) == len(u) // N


def test_information_counts_white_samples_and_ignores_units_and_offset():
    rng = np.random.default_rng(1)
    u = rng.normal(size=2000)
    # a white input: every direction about as informative as the average, m samples' worth
    assert 0.8 * len(u) < information(u, ORDER) <= len(u)
    assert information(3.0 + 1e3 * u, ORDER) == pytest.approx(information(u, ORDER), rel=1e-6)


@pytest.mark.parametrize("u", [np.full(N, 0.7), np.linspace(-1, 3, N),
                               np.sin(2 * np.pi * np.arange(N) / 400), np.sin(np.arange(N) * 1.3)],
                         ids=["constant", "ramp", "slow sine", "fast sine"])
def test_rank_deficient_inputs_carry_no_information(u):
    """Constant and ramp lag vectors span one direction after centring, a sinusoid two: a
    4-parameter model is not identifiable from any of them."""
    assert information(u, ORDER) < 1e-9 * len(u)


@pytest.mark.parametrize("plant,seconds", [("servo", 20), ("msd", 60)])
@pytest.mark.parametrize("held", ["hold", "sine=10", "sine=40"])
def test_held_input_and_single_sinusoid_are_flagged_on_both_plants(plant, seconds, held):
    r = simulated(plant, f"nominal:{seconds},nominal@{held}:{seconds},nominal:{seconds}")
    flags = ExcitationMonitor(ORDER, N).feed(r.u).flags
    inside, prbs = windows_inside(r.truth, held.partition("=")[0]), windows_inside(r.truth, "prbs")
    assert inside and prbs
    assert all(flags[j] for j in inside)
    assert not any(flags[j] for j in prbs)


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["servo", "msd"])
@pytest.mark.parametrize("snr", [50, 40, 30, 20])
def test_prbs_logs_are_never_flagged(plant, snr):
    for seed in range(40):
        r = simulated(plant, "nominal:60" if plant == "servo" else "nominal:150", seed, snr)
        assert not any(ExcitationMonitor(ORDER, N).feed(r.u).flags), seed


@pytest.mark.parametrize("plant", ["servo", "msd"])
def test_stage1_marks_nothing_on_prbs_logs(plant):
    for seed, snr in ((1, 50), (2, 20)):
        r = simulated(plant, "nominal:40,c:40" if plant == "servo" else "nominal:100,payload:100", seed, snr)
        assert "unexcited" not in {s.kind for s in run_stage1(r.u, r.y, load_config())}


# --- marking the spans in the stretches -----------------------------------------------

def tile(start):
    return Pattern(start, start + N, np.zeros(ORDER), np.eye(ORDER))


def test_marking_splits_stretches_drops_overlapping_tiles_and_clears_unexcited_detections():
    stretches = [Stretch("transition", 0, 600),
                 Stretch("converged", 600, 1500, patterns=[tile(s) for s in range(600, 1350, 150)]),
                 Stretch("transition", 1500, 2300, detected_at=1700, test="trace"),
                 Stretch("converged", 2300, 3400, patterns=[tile(s) for s in range(2300, 3250, 150)]),
                 Stretch("transition", 3400, 4000, detected_at=3500, test="parameter")]
    spans = [(1350, 1950), (2700, 2850)]
    out = mark_unexcited(stretches, spans, reach=2 * N)
    assert out[0].start == 0 and out[-1].end == 4000
    assert all(a.end == b.start for a, b in zip(out, out[1:]))
    assert [(s.kind, s.start, s.end) for s in out] == [
        ("transition", 0, 600), ("converged", 600, 1350), ("unexcited", 1350, 1950),
        ("transition", 1950, 2300), ("converged", 2300, 2700), ("unexcited", 2700, 2850),
        ("converged", 2850, 3400), ("transition", 3400, 4000)]
    for s in out:
        assert all(s.start <= p.start and p.end <= s.end for p in s.patterns)
        assert not any(a < p.end and p.start < b for p in s.patterns for a, b in spans)
    assert [p.start for p in out[4].patterns] == [2300, 2450]  # the tile 2600-2750 overlaps
    assert (out[3].detected_at, out[3].test) == (None, "unexcited")  # fired inside the span
    assert (out[7].detected_at, out[7].test) == (3500, "parameter")  # fired on excited windows
    assert all(not s.patterns for s in out if s.kind == "unexcited")


def test_a_converged_part_without_a_whole_tile_joins_the_unexcited_span():
    stretches = [Stretch("transition", 0, 600),
                 Stretch("converged", 600, 1200, patterns=[tile(600), tile(750), tile(900)])]
    out = mark_unexcited(stretches, [(1050, 1150)], reach=2 * N)
    assert [(s.kind, s.start, s.end) for s in out] == [
        ("transition", 0, 600), ("converged", 600, 1050), ("unexcited", 1050, 1200)]


# --- scoring ----------------------------------------------------------------------------

def test_a_change_inside_unexcited_input_is_neither_missed_nor_false():
    condition = np.repeat([0, 1], [1000, 1000])
    segments = [SimpleNamespace(kind="converged", start=0, end=900, cluster=1, detected_at=None, test=None),
                SimpleNamespace(kind="unexcited", start=900, end=1200, cluster=None, detected_at=None, test=None),
                SimpleNamespace(kind="transition", start=1200, end=1400, cluster=None, detected_at=None,
                                test="unexcited"),
                SimpleNamespace(kind="converged", start=1400, end=2000, cluster=2, detected_at=None, test=None)]
    s = score(segments, condition, ["nominal", "fault"], 0.02)
    assert s.delays == [] and s.unexcited_changes == 1 and s.false_transitions == 0
    assert s.one_cluster_per_condition and s.distinct_clusters


# --- the simulator's schedule syntax ----------------------------------------------------

def test_schedule_input_syntax_and_its_errors():
    items = parse_schedule("nominal:5,c@hold:2,nominal@sine=4:3")
    assert [(c.name, c.input) for c in items] == [("nominal", "prbs"), ("high-friction", "hold"),
                                                  ("nominal", "sine=4")]
    r = simulate(items, seed=0)
    hold = r.u[250:350]
    assert np.all(hold == r.u[249])
    res = runner.invoke(app, ["simulate", "-o", "x.csv", "--schedule", "nominal@hld:3"])
    assert res.exit_code == 1
    line, = res.stderr.strip().splitlines()
    assert "prbs, hold or sine=PERIOD" in line and "Traceback" not in res.output


# --- end to end -------------------------------------------------------------------------

def analyze_json(tmp_path, schedule, plant, name, *extra):
    log = tmp_path / f"{name}.csv"
    res = runner.invoke(app, ["simulate", "-o", str(log), "--schedule", schedule, "--plant", plant,
                              "--snr", "40", "--seed", "3"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["analyze", str(log), "--json", "--registry", str(tmp_path / f"{name}.sqlite"),
                              *map(str, extra)])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), json.loads((tmp_path / f"{name}.truth.json").read_text())


def converged_clusters(doc):
    out = [s["cluster"] for s in doc["logs"][0]["segments"] if s["kind"] == "converged"]
    return [c for i, c in enumerate(out) if i == 0 or out[i - 1] != c]


@pytest.mark.slow
@pytest.mark.parametrize("plant,seconds,fault", [("servo", 30, "high-friction"), ("msd", 90, "payload")])
def test_a_held_input_is_reported_unexcited_and_changes_no_cluster(tmp_path, plant, seconds, fault):
    hold = seconds // 3
    schedule = f"nominal:{seconds},nominal@hold:{hold},nominal:{seconds},{fault}:{seconds}"
    doc, truth = analyze_json(tmp_path, schedule, plant, "held", "--annotate", tmp_path / "held.mcap")
    streamed, _ = analyze_json(tmp_path, schedule, plant, "streamed")  # no --annotate: the streaming path
    assert streamed["logs"][0]["segments"] == doc["logs"][0]["segments"]
    plain, _ = analyze_json(tmp_path, schedule.replace("@hold", ""), plant, "plain")

    segments = doc["logs"][0]["segments"]
    assert segments[0]["start"] == 0 and segments[-1]["end"] == truth["samples"]
    assert all(a["end"] == b["start"] for a, b in zip(segments, segments[1:]))
    (h0, h1), = [(s["start"], s["end"]) for s in truth["segments"] if s["input"] == "hold"]
    unexcited = [s for s in segments if s["kind"] == "unexcited"]
    assert len(unexcited) == 1 and not any(s["kind"] == "unexcited" for s in plain["logs"][0]["segments"])
    u = unexcited[0]
    assert abs(u["start"] - h0) <= N and abs(u["end"] - h1) <= N
    assert u["cluster"] is None and u["patterns"] == 0
    # no cluster from the hold, and the conditions' clusters are those of the log without it
    assert converged_clusters(doc) == converged_clusters(plain) == [1, 2]
    accept = chi2.isf(load_config().clustering.accept_alpha, ORDER)
    for c, c0 in zip(doc["clusters"], plain["clusters"], strict=True):
        diff = np.subtract(c["mean"], c0["mean"])
        assert diff @ np.linalg.solve(c0["covariance"], diff) < accept
    # the fault is still detected, and nothing next to the hold is called one
    fault_start = truth["segments"][3]["start"]
    fired = [s["detected_at"] for s in segments if s["detected_at"] is not None]
    assert len(fired) == 1 and fault_start <= fired[0] < fault_start + 5 / truth["sample_time"]

    with open(tmp_path / "held.mcap", "rb") as f:
        messages = [json.loads(m.data) for _, _, m in
                    make_reader(f).iter_messages(topics=["/fdi_audit/events", "/fdi_audit/zone"])]
    assert any("unexcited input" in m.get("message", "") for m in messages)
    assert "unexcited" in {m.get("state") for m in messages}
    res = runner.invoke(app, ["runs", "--json", "--registry", str(tmp_path / "held.sqlite")])
    (run,) = json.loads(res.stdout)["runs"]
    assert run["unexcited_s"] == pytest.approx((u["end"] - u["start"]) * truth["sample_time"])


def test_calibrate_reports_the_unexcited_span(tmp_path):
    log = tmp_path / "held.csv"
    assert runner.invoke(app, ["simulate", "-o", str(log), "--schedule", "nominal:20,nominal@hold:10,nominal:20"]).exit_code == 0
    res = runner.invoke(app, ["calibrate", str(log), "--json"])
    assert res.exit_code == 0, res.output
    e = json.loads(res.stdout)["excitation"]
    assert e["threshold"] == MIN_INFORMATION and e["worst_information"] < 1e-9
    (a, b), = e["unexcited_s"]
    assert 20 <= a <= 20 + N * 0.02 and 30 - N * 0.02 <= b <= 30
    res = runner.invoke(app, ["calibrate", str(log)])
    assert "unexcited windows 3 of" in res.stdout
