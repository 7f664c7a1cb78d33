"""Seeing it: plots, annotated MCAP, terminal tables and the HTML page, from sample_logs/."""

import hashlib
import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fdi_audit.config import load_config
from fdi_audit.report.trace import analyze_traced

pytest.importorskip("matplotlib")

SAMPLES = Path(__file__).resolve().parent.parent / "sample_logs"


@pytest.fixture(scope="module")
def paper():
    """(AnalysisResult, LogView) of sample_logs/paper.csv, default config."""
    result, views = analyze_traced([str(SAMPLES / "paper.csv")], load_config(None, "default"))
    return result, views[0]


@pytest.fixture(scope="module")
def servo():
    """(AnalysisResult, LogView) of sample_logs/servo-40db.mcap, paper config (absolute aT)."""
    result, views = analyze_traced([str(SAMPLES / "servo-40db.mcap")], load_config(None, "paper"), every=5)
    return result, views[0]


# --- plots ----------------------------------------------------------------------------
def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_view_matches_the_analysis(paper):
    result, view = paper
    assert view.samples == 7500 and view.theta.shape == (len(view.k), 4)
    assert view.names == ["a1", "a2", "b1", "b2"]
    decision = view.decision()
    assert set(np.unique(decision[~np.isnan(decision)])) == {1, 2, 3, 4}
    assert view.statistic_threshold > 1 and view.energy_threshold is None


def test_residual_figure_has_energy_and_decision_axes(servo, tmp_path):
    from fdi_audit.report import plots

    _, view = servo
    fig = plots.residual_figure(view)
    top, bottom = fig.axes
    assert top.get_yscale() == "log" and "sum of squares" in top.get_ylabel()
    assert any(line.get_ydata()[0] == pytest.approx(0.01) for line in top.get_lines()), "aT line"
    assert "class" in bottom.get_ylabel() and bottom.get_xlabel() == "time [s]"
    zones = [s for s in view.segments if s.kind == "transition"]
    assert len(bottom.patches) == len(zones) >= 1  # shaded transition zones
    path = plots.save(fig, tmp_path / "fig3.png")
    data = path.read_bytes()
    assert png_size(data) == (1000, 500) and len(data) > 20_000


def test_parameter_and_ellipse_figures(paper):
    from fdi_audit.report import plots

    _, view = paper
    ax, = plots.parameter_figure(view).axes
    assert len(ax.get_lines()) == 4  # one trajectory per parameter
    changes = [c for c in ax.collections if c.get_label().startswith("change point")]
    assert len(changes) == 1 and len(changes[0].get_segments()) == sum(s.change_at is not None for s in view.segments) > 0
    assert len(ax.collections) == 4 * sum(s.kind == "converged" for s in view.segments) + 1  # mean lines
    ax, = plots.ellipse_figure(view, (0, 1)).axes
    ellipses = [p for p in ax.patches if type(p).__name__ == "Ellipse"]
    assert len(ellipses) == len(view.clusters) == 4
    for e, c in zip(ellipses, view.clusters):
        assert e.center == pytest.approx(tuple(c.mean[:2]))
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("a1", "a2")


def test_overview_png(paper, tmp_path):
    from fdi_audit.report import plots

    _, view = paper
    fig = plots.overview_figure(view)
    assert len(fig.axes) == 5
    data = plots.png_bytes(fig, dpi=50)
    assert png_size(data) == (700, 500) and len(data) > 20_000


# --- annotated MCAP -------------------------------------------------------------------
def records(path, topics=None):
    with open(path, "rb") as f:
        reader = make_reader(f)
        msgs = [(ch.topic, ch.message_encoding, dict(ch.metadata),
                 None if sc is None else (sc.name, sc.encoding, sc.data),
                 m.log_time, m.publish_time, m.sequence, m.data)
                for sc, ch, m in reader.iter_messages(topics=topics, log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return msgs, meta


TYPES = {"integer": int, "number": (int, float), "string": str, "boolean": bool, "null": type(None),
         "object": dict}


def check(value, schema):
    """Minimal jsonschema check (type, properties, required, const/oneOf, min/max)."""
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    if jsonschema is not None:
        jsonschema.validate(value, schema)
    if "oneOf" in schema:
        assert sum(value == s["const"] for s in schema["oneOf"]) == 1, value
    if "type" in schema:
        kinds = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        ok = any(isinstance(value, TYPES[k]) and not (k in ("integer", "number") and isinstance(value, bool))
                 for k in kinds)
        assert ok, (value, schema)
    if "minimum" in schema:
        assert value >= schema["minimum"]
    if "maximum" in schema:
        assert value <= schema["maximum"]
    for key in schema.get("required", []):
        assert key in value
    for key, sub in schema.get("properties", {}).items():
        if key in value:
            check(value[key], sub)


@pytest.mark.slow
def test_annotated_mcap_keeps_the_input_and_adds_channels(servo, tmp_path):
    from fdi_audit.report.annotate import FOXGLOVE_LOG_SCHEMA, TOPICS, annotate

    result, view = servo
    src = SAMPLES / "servo-40db.mcap"
    out = annotate(view, result.logs[0].log, tmp_path / "annotated.mcap", result.config.as_dict())
    original, _ = records(src)
    copied, meta = records(out, topics=["/servo"])
    assert copied == original  # schema, channel, times, sequence and data bytes
    added, _ = records(out, topics=list(TOPICS))
    by_topic = {}
    for topic, enc, _, (name, sch_enc, sch), log_time, *_, data in added:
        assert enc == "json" and sch_enc == "jsonschema"
        msg = json.loads(data)
        check(msg, json.loads(sch))
        by_topic.setdefault(topic, []).append((log_time, name, msg))
    for topic in TOPICS[:4]:
        assert len(by_topic[topic]) == len(view.k)
    decisions = {m["cluster"] for _, _, m in by_topic["/fdi_audit/decision"]}
    assert decisions == {-1} | {c.id for c in view.clusters}
    logs = by_topic["/fdi_audit/events"]
    assert len(logs) == len(view.segments)
    for log_time, name, msg in logs:
        assert name == "foxglove.Log"
        check(msg, FOXGLOVE_LOG_SCHEMA)
        assert set(msg) == {"timestamp", "level", "message", "name", "file", "line"}
        assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == log_time
    assert any(m["level"] == 3 and "transition" in m["message"] for _, _, m in logs)
    assert meta["fdi_audit.source"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert json.loads(meta["fdi_audit.config"]["json"]) == result.config.as_dict()
    assert meta["fdi_audit"]["version"]


def test_annotated_csv_holds_u_and_y(paper, tmp_path):
    from fdi_audit.report.annotate import annotate

    result, view = paper
    log = result.logs[0].log
    out = annotate(view, log, tmp_path / "paper.mcap", result.config.as_dict())
    signals, _ = records(out, topics=["/fdi_audit/signals"])
    assert len(signals) == len(log.y)
    u = np.array([json.loads(m[-1])["u"] for m in signals])
    y = np.array([json.loads(m[-1])["y"] for m in signals])
    assert np.array_equal(u, log.u) and np.array_equal(y, log.y)
    assert [m[4] for m in signals[:3]] == [0, 20_000_000, 40_000_000]


def test_annotate_refuses_to_overwrite_its_input(servo):
    from fdi_audit.errors import LogWriteError
    from fdi_audit.report.annotate import annotate

    result, view = servo
    with pytest.raises(LogWriteError, match="overwrite"):
        annotate(view, result.logs[0].log, SAMPLES / "servo-40db.mcap", {})


# --- terminal and HTML ----------------------------------------------------------------
def test_tables_are_plain_when_piped(paper):
    from fdi_audit.report.tables import console, print_summary

    buf = io.StringIO()
    print_summary(paper[0], console(buf))
    text = buf.getvalue()
    assert "\x1b[" not in text and "from [s]" in text and "parameter test fired" in text
    assert text.count("converged") == 5 and "clusters (4, new in this run: 4)" in text


def test_tables_have_colour_on_a_tty(paper):
    from fdi_audit.report.tables import console, print_summary

    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    print_summary(paper[0], console(buf))
    assert "\x1b[" in buf.getvalue()
    quiet = Tty()
    print_summary(paper[0], console(quiet, quiet=True))
    assert quiet.getvalue() == ""


def test_html_page_is_self_contained(servo):
    from fdi_audit.report.html import page

    result, view = servo
    doc = page([view], result.config.as_dict())
    # the overview, then the clusters' step and Bode figures (issue 19)
    assert doc.startswith("<!doctype html>") and doc.count("data:image/png;base64,") == 3
    assert "http://" not in doc and "https://" not in doc
    assert "transition" in doc and "<h2>Clusters</h2>" in doc
    assert "<h2>Clusters as continuous-time models</h2>" in doc and "damping ratio" in doc


def test_output_names_and_pairs():
    from fdi_audit.errors import ConfigError
    from fdi_audit.report.outputs import parse_pair, per_log

    names = ["a1", "a2", "b1", "b2"]
    assert parse_pair(None, names) == (0, 1)
    assert parse_pair("a1,b2", names) == (0, 3) and parse_pair("2,1", names) == (2, 1)
    for bad in ("a1", "a1,a1", "a1,c3", "0,9"):
        with pytest.raises(ConfigError, match="--pair"):
            parse_pair(bad, names)
    assert per_log(Path("out/x.png"), "logs/run.csv", False) == Path("out/x.png")
    assert per_log(Path("out/x.png"), "logs/run.csv", True) == Path("out/x.run.png")
