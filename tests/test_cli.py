"""The command line, through typer's CliRunner and as a real process."""

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    for name in ("run.csv", "run.mcap"):
        res = run("simulate", "-o", d / name, "--schedule", "nominal:30,high-friction:30,nominal:20",
                  "--snr", 40, "--seed", 5)
        assert res.exit_code == 0, res.output
    return d


def check_contract(doc, samples):
    assert doc["schema"] == "fdi-audit/analysis-1"
    ids = {c["id"] for c in doc["clusters"]}
    for log in doc["logs"]:
        segs = log["segments"]
        assert log["samples"] == samples
        assert segs[0]["start"] == 0 and segs[-1]["end"] == samples
        for a, b in zip(segs, segs[1:]):
            assert a["end"] == b["start"]
        for s in segs:
            assert s["kind"] in ("transition", "converged", "guard")
            assert s["t_start"] == pytest.approx(s["start"] * log["sample_time"])
            if s["kind"] == "converged":
                assert s["cluster"] in ids
    for c in doc["clusters"]:
        d = len(c["mean"])
        assert len(c["covariance"]) == d and all(len(r) == d for r in c["covariance"])


def test_simulate_writes_log_and_ground_truth(logs):
    truth = json.loads((logs / "run.truth.json").read_text())
    assert truth["schema"] == "fdi-audit/truth-1"
    assert [s["condition"] for s in truth["segments"]] == ["nominal", "high-friction", "nominal"]
    assert (logs / "run.csv").read_text().splitlines()[0] == "t,u,y"


@pytest.mark.parametrize("name", ["run.csv", "run.mcap"])
def test_analyze_json_contract_and_recognition(logs, name):
    res = run("analyze", logs / name, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    check_contract(doc, 4000)
    clusters = [s["cluster"] for s in doc["logs"][0]["segments"] if s["kind"] == "converged"]
    assert clusters[0] == 1 and clusters[-1] == 1 and 2 in clusters
    assert len(doc["clusters"]) == 2


def test_csv_and_mcap_give_the_same_analysis(logs, tmp_path):
    a = json.loads(run("analyze", logs / "run.csv", "--json", "--registry", tmp_path / "a.sqlite").stdout)
    b = json.loads(run("analyze", logs / "run.mcap", "--json", "--registry", tmp_path / "b.sqlite").stdout)
    for sa, sb in zip(a["logs"][0]["segments"], b["logs"][0]["segments"], strict=True):
        assert {k: v for k, v in sa.items() if not k.startswith("t_")} == \
            {k: v for k, v in sb.items() if not k.startswith("t_")}
        assert sa["t_start"] == pytest.approx(sb["t_start"]) and sa["t_end"] == pytest.approx(sb["t_end"])


def test_several_logs_share_clusters_in_order(logs):
    doc = json.loads(run("analyze", logs / "run.csv", logs / "run.mcap", "--json").stdout)
    second = [s for s in doc["logs"][1]["segments"] if s["kind"] == "converged"]
    assert not any(s["new_cluster"] for s in second)
    assert len(doc["clusters"]) == 2


def test_human_summary_and_flags_override_config(logs, tmp_path):
    res = run("analyze", logs / "run.csv")
    assert res.exit_code == 0 and "NEW cluster" in res.stdout and "transition" in res.stdout
    cfg = tmp_path / "fdi.toml"
    cfg.write_text("[detection]\nwindow = 120\n")
    # another config on a log the registry has: --force (without, it is refused: issue 14 defect 19)
    doc = json.loads(run("analyze", logs / "run.csv", "--config", cfg, "--json", "--force").stdout)
    assert doc["config"]["detection"]["window"] == 120
    doc = json.loads(run("analyze", logs / "run.csv", "--config", cfg, "--window", 160, "--json", "--force").stdout)
    assert doc["config"]["detection"]["window"] == 160


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def good_rows(n=400):
    return "".join(f"{k * 0.02},{(-1) ** (k // 5)},{0.001 * k}\n" for k in range(n))


@pytest.mark.parametrize("content,words", [
    ("t,cmd,y\n" + good_rows(), ["'u'", "cmd"]),
    ("t,u,y\n0,1,2\n0.02,abc,3\n" + good_rows(), ["abc"]),
    ("t,u,y\n0,1,nan\n" + good_rows(), ["NaN"]),
    ("t,u,y\n0,1,2\n0.02,1,2\n0.02,1,2\n", ["repeats", "strictly increase"]),
    ("t,u,y\n0,1,2\n0.04,1,2\n0.02,1,2\n", ["strictly increase"]),
    ("t,u,y\n" + good_rows(50), ["samples", "window"]),
    ("", ["empty"]),
])
def test_bad_input_is_one_line_exit_1_no_traceback(tmp_path, content, words):
    res = run("analyze", write(tmp_path, "bad.csv", content))
    assert res.exit_code == 1
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.output
    for w in words:
        assert w.lower() in err.lower(), err


def test_missing_file_and_bad_config_values(tmp_path):
    res = run("analyze", tmp_path / "nope.csv")
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1
    log = write(tmp_path, "ok.csv", "t,u,y\n" + good_rows())
    res = run("analyze", log, "--tests", "energy,bogus")
    assert res.exit_code == 1 and "bogus" in res.stderr


def test_usage_errors_exit_2():
    assert run("analyze").exit_code == 2
    assert run("simulate", "-o", "x.csv", "--seed", "notanumber").exit_code == 2


def test_bad_schedule_is_a_clean_error(tmp_path):
    res = run("simulate", "-o", tmp_path / "x.csv", "--schedule", "warp:10")
    assert res.exit_code == 1 and "unknown servo condition" in res.stderr


def test_python_dash_m_runs_the_cli_with_its_exit_codes(tmp_path):
    """``main`` ends the process itself (os._exit, past pyarrow's teardown): the codes and
    the output are still the app's."""
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "fdi_audit", *map(str, args)], capture_output=True, text=True)

    out = cli("--help")
    assert out.returncode == 0 and "analyze" in out.stdout
    out = cli("analyze", tmp_path / "missing.csv", "--registry", tmp_path / "r.sqlite")
    assert out.returncode == 1 and out.stderr.startswith("fdi-audit: error:") and "missing.csv" in out.stderr
    assert cli("analyze", "--no-such-option").returncode == 2


def test_a_noise_free_log_gets_one_clear_error_not_a_crash(tmp_path):
    log, reg = tmp_path / "clean.csv", tmp_path / "reg.sqlite"
    assert run("simulate", "-o", log).exit_code == 0  # the paper's schedule, no --snr
    paper = run("analyze", log, "--preset", "paper", "--registry", reg)
    assert paper.exit_code == 1 and "Traceback" not in paper.output
    assert "noise-free log" in paper.stderr and "--snr" in paper.stderr and len(paper.stderr.splitlines()) == 1
    default = run("analyze", log, "--json", "--registry", reg)  # the IV refresh met a zero covariance
    assert default.exit_code == 0, default.stderr
    assert json.loads(default.stdout)["logs"][0]["segments"][0]["kind"] == "transition"
