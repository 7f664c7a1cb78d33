"""Issue 19 on the command line: show, clusters --json, label --suggest, plot --figure
bode|step, and bad input (one stderr line, exit 1, registry untouched)."""

import json

import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app

runner = CliRunner()
NEW_KEYS = {"continuous", "no_continuous_model", "reference", "changes"}


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def strict_json(text: str):
    """JSON with no NaN or Infinity (which json.dumps would write for a non-finite figure)."""
    def refuse(name):
        raise AssertionError(f"{name} in the JSON output")
    return json.loads(text, parse_constant=refuse)


def one_clean_error(res, *words):
    err = res.stderr.strip()
    assert res.exit_code == 1, (res.exit_code, res.output)
    assert len(err.splitlines()) == 1 and err.startswith("fdi-audit: error: "), err
    assert "Traceback" not in res.output
    for w in words:
        assert w in err, (w, err)


@pytest.fixture(scope="module")
def registry(tmp_path_factory):
    """The paper's servo, nominal then high friction (F x5), analysed into a registry; the
    first cluster labelled nominal."""
    d = tmp_path_factory.mktemp("meaning")
    log, reg = d / "run.csv", d / "r.sqlite"
    assert run("simulate", "-o", log, "--schedule", "nominal:30,high-friction:30", "--snr", 40, "--seed", 5).exit_code == 0
    res = run("analyze", log, "--registry", reg, "-q")
    assert res.exit_code == 0, res.output
    assert run("label", 1, "nominal", "--registry", reg).exit_code == 0
    return reg


def fault_id(registry) -> int:
    rows = json.loads(run("clusters", "--registry", registry, "--json").stdout)["clusters"]
    assert len(rows) == 2, rows
    return next(r["id"] for r in rows if r["label"] is None)


def test_show_gives_the_continuous_model_and_the_changes(registry):
    res = run("show", fault_id(registry), "--registry", registry)
    assert res.exit_code == 0, res.output
    assert "continuous-time model" in res.stdout and "damping ratio" in res.stdout
    assert "against cluster 1: " in res.stdout and "DC gain x1" in res.stdout


def test_show_json_adds_keys_and_keeps_the_old(registry):
    cid = fault_id(registry)
    doc = strict_json(run("show", cid, "--registry", registry, "--json", "--plant", "servo").stdout)
    assert {"id", "mean", "covariance", "r0", "segments", "count", "label"} <= set(doc)
    assert NEW_KEYS | {"hint"} <= set(doc)
    figs = doc["continuous"]["figures"]
    assert {"natural_frequency", "damping_ratio", "dc_gain", "bandwidth", "rise_time", "overshoot",
            "settling_time"} <= set(figs)
    assert figs["dc_gain"]["low"] < figs["dc_gain"]["value"] < figs["dc_gain"]["high"]
    assert doc["reference"] == 1 and doc["changes"]["damping_ratio"]["significant"] is True
    top = doc["hint"]["ranking"][0]
    assert doc["hint"]["explained"] and "F" in top["group"]


def test_clusters_json_keeps_its_contract_and_adds_keys(registry):
    doc = strict_json(run("clusters", "--registry", registry, "--json").stdout)
    for row in doc["clusters"]:
        assert {"id", "system", "label", "count", "mean", "created_at", "updated_at", "first_seen",
                "last_seen"} <= set(row)
        assert NEW_KEYS <= set(row) and "hint" not in row
    ref = next(r for r in doc["clusters"] if r["label"] == "nominal")
    assert ref["changes"] is None and ref["reference"] == ref["id"]


def test_label_suggest_prints_the_hint_and_labels_nothing(registry):
    cid = fault_id(registry)
    res = run("label", cid, "--suggest", "--plant", "servo", "--registry", registry)
    assert res.exit_code == 0, res.output
    assert "bearing friction" in res.stdout and "F x" in res.stdout and "relative likelihood" in res.stdout
    res = run("label", cid, "--suggest", "--registry", registry)
    assert res.exit_code == 0 and "no physical parameter is claimed" in res.stdout
    assert fault_id(registry) == cid  # still unlabelled


@pytest.mark.parametrize("figure", ["step", pytest.param("bode", marks=pytest.mark.slow)])
def test_plot_figure_bode_and_step(registry, tmp_path, figure):
    out = tmp_path / f"{figure}.png"
    res = run("plot", 1, "--figure", figure, "-o", out, "--registry", registry, "-q")
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_is_one_line_and_exit_1(registry):
    before = run("clusters", "--registry", registry, "--json").stdout
    cid = fault_id(registry)
    one_clean_error(run("show", 99, "--registry", registry), "no cluster 99")
    one_clean_error(run("show", cid, "--against", 99, "--registry", registry), "--against 99")
    one_clean_error(run("show", cid, "--plant", "boiler", "--registry", registry), "unknown --plant")
    one_clean_error(run("label", 99, "--suggest", "--registry", registry), "no cluster 99")
    one_clean_error(run("label", cid, "--suggest", "TEXT", "--registry", registry), "--suggest")
    one_clean_error(run("label", 1, "--suggest", "--registry", registry), "reference itself")
    assert run("clusters", "--registry", registry, "--json").stdout == before


@pytest.mark.slow
def test_a_plant_that_does_not_match_the_structure_is_refused(tmp_path):
    log, reg = tmp_path / "run.csv", tmp_path / "r.sqlite"
    assert run("simulate", "-o", log, "--schedule", "nominal:40", "--snr", 40, "--seed", 1).exit_code == 0
    assert run("analyze", log, "--registry", reg, "--na", 3, "--nb", 2, "-q").exit_code == 0
    one_clean_error(run("show", 1, "--plant", "servo", "--registry", reg), "ARX(2, 2, 1)", "ARX(3, 2, 1)")
    one_clean_error(run("label", 1, "--suggest", "--plant", "msd", "--against", 1, "--registry", reg), "ARX(3, 2, 1)")
