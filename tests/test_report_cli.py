"""The seeing-it commands end to end: analyze --plot/--annotate/--quiet, plot, report, help."""

import json
import struct

import numpy as np
import pytest
import typer
from mcap.reader import make_reader
from typer.testing import CliRunner

from fdi_audit.cli import app

pytest.importorskip("matplotlib")
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def ok(*args):
    res = run(*args)
    assert res.exit_code == 0, res.output
    return res


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("seeing") / "short.mcap"
    ok("simulate", "-o", path, "--schedule", "nominal:20,high-friction:20", "--snr", 40, "--seed", 3)
    return path


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


@pytest.mark.slow
def test_progress_callback_gives_the_same_stretches(log):
    from fdi_audit.config import load_config
    from fdi_audit.logs import read_log
    from fdi_audit.stage1 import traced_stage1
    from fdi_audit.report.trace import traced

    data, cfg = read_log(log), load_config(None, "default")
    calls = []
    a, ta = traced(data.u, data.y, cfg, 3, lambda done, total: calls.append((done, total)), block=500)
    b, tb = traced_stage1(data.u, data.y, cfg, 3)
    assert [(s.kind, s.start, s.end) for s in a] == [(s.kind, s.start, s.end) for s in b]
    assert np.array_equal(ta.arrays()["theta"], tb.arrays()["theta"])
    assert calls[-1] == (len(data.y), len(data.y)) and len(calls) == -(-len(data.y) // 500)


@pytest.mark.slow
def test_one_traced_pass_equals_the_analysis(log):
    from fdi_audit.analysis import analyze
    from fdi_audit.config import load_config
    from fdi_audit.report.trace import analyze_traced, views_of

    cfg = load_config(None, "default")
    plain = analyze([str(log)], cfg)
    traced_result, views = analyze_traced([str(log)], cfg)
    assert traced_result.logs[0].segments == plain.logs[0].segments
    assert [c.id for c in traced_result.clusters] == [c.id for c in plain.clusters]
    again = views_of(plain)[0]
    assert np.array_equal(again.theta, views[0].theta) and np.array_equal(again.k, views[0].k)


@pytest.mark.slow
def test_analyze_plot_annotate_then_plot_and_report_the_run(log, tmp_path):
    png, mcap_out = tmp_path / "a.png", tmp_path / "a.mcap"
    res = ok("analyze", log, "--plot", png, "--annotate", mcap_out)
    assert "\x1b[" not in res.stdout and "from [s]" in res.stdout and "NEW cluster" in res.stdout
    assert "first seen" in res.stdout  # the registry's clusters table
    assert f"wrote {png}" in res.stderr and f"wrote {mcap_out}" in res.stderr
    assert png_size(png) == (1400, 1000)
    with open(mcap_out, "rb") as f:
        topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
    assert {"/servo", "/fdi_audit/events", "/fdi_audit/decision"} <= topics

    runs = json.loads(ok("runs", "--json").stdout)["runs"]
    run_id = runs[-1]["id"]
    fig = tmp_path / "fig3.png"
    ok("plot", run_id, "--figure", "residuals", "-o", fig, "--quiet")
    assert png_size(fig) == (1000, 500)
    page = tmp_path / "r.html"
    res = ok("report", run_id, "--html", page)
    text = page.read_text()
    assert "data:image/png;base64," in text and str(log) in text and f"wrote {page}" in res.stderr


@pytest.mark.slow
def test_quiet_prints_nothing_and_json_stays_clean(log, tmp_path):
    res = ok("analyze", log, "--quiet")
    assert res.stdout == "" and res.stderr == ""
    res = ok("analyze", log, "--json", "--force", "--plot", tmp_path / "x.png")
    assert json.loads(res.stdout)["schema"] == "fdi-audit/analysis-1"


@pytest.mark.slow
def test_plot_a_log_file_and_bad_options(log, tmp_path):
    out = tmp_path / "e.png"
    ok("plot", log, "--figure", "ellipses", "--pair", "a1,b1", "-o", out, "--preset", "paper")
    assert png_size(out) == (600, 500)
    res = run("plot", log, "--pair", "a1,zz", "-o", out)
    assert res.exit_code == 1 and "--pair" in res.stderr and "Traceback" not in res.output
    res = run("plot", 999, "-o", out)
    assert res.exit_code == 1 and "fdi-audit runs" in res.stderr
    res = run("analyze", log, "--annotate", log)
    assert res.exit_code == 1 and "overwrite" in res.stderr


def commands(group, prefix=()):
    for name, cmd in group.commands.items():
        if getattr(cmd, "commands", None):
            yield from commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,)


def test_every_command_help_has_an_example():
    names = list(commands(typer.main.get_command(app)))
    assert ("plot",) in names and ("report",) in names and ("db", "upgrade") in names
    for cmd in names:
        res = run(*cmd, "--help")
        assert res.exit_code == 0 and "Example" in res.stdout, cmd
