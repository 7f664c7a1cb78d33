"""The library API (``from fdi_audit import analyze, read_log, Config``): the same analysis
as the CLI, clusters that persist in a registry, and names that load on first use."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import fdi_audit
from fdi_audit import Config, analyze, read_log
from fdi_audit.cli import app
from fdi_audit.errors import SelectorError
from fdi_audit.logs import write_log
from fdi_audit.report.json_report import analysis_to_json
from fdi_audit.sim import parse_schedule, simulate


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two servo logs (CSV and MCAP, other seeds): nominal, high friction, nominal."""
    folder = tmp_path_factory.mktemp("api")
    out = []
    for seed, name in ((11, "first.csv"), (12, "second.mcap")):
        r = simulate(parse_schedule("nominal:30,c:30,nominal:30"), seed=seed, snr_db=40)
        write_log(folder / name, r.t, r.u, r.y)
        out.append(folder / name)
    return out


def test_every_public_name_loads():
    for name in fdi_audit.__all__:
        assert getattr(fdi_audit, name) is not None
    with pytest.raises(AttributeError):
        fdi_audit.not_a_name  # noqa: B018


def test_analyze_gives_what_the_cli_prints(logs, tmp_path):
    result = analyze(logs[0])
    assert [s.kind for s in result.logs[0].segments if s.kind == "converged"] and len(result.clusters) >= 2
    res = CliRunner().invoke(app, ["analyze", str(logs[0]), "--json", "--registry", str(tmp_path / "r.sqlite")])
    assert res.exit_code == 0, res.output
    cli = json.loads(res.stdout)
    mine = analysis_to_json(result)
    assert mine["logs"][0]["segments"] == cli["logs"][0]["segments"]
    assert [c["mean"] for c in mine["clusters"]] == [c["mean"] for c in cli["clusters"]]


def test_clusters_persist_in_a_registry_and_are_recognised(logs, tmp_path):
    registry = str(tmp_path / "reg.sqlite")
    first = analyze(logs[0], registry=registry, system="bench")
    second = analyze(logs[1], registry=registry, system="bench", input="u", output="y")
    known = {c.id for c in first.clusters}
    used = {s.cluster for s in second.logs[0].segments if s.kind == "converged"}
    assert used and used <= known and not second.new_clusters
    again = analyze(logs[0], registry=registry, system="bench")
    def rows(result):
        return [(s.kind, s.start, s.end, s.cluster) for s in result.logs[0].segments]

    assert again.logs[0].stored and rows(again) == rows(first)


def test_keep_samples_and_read_log_give_the_arrays(logs):
    kept = analyze(logs[0], Config(), keep_samples=True).logs[0].log
    log = read_log(logs[0])
    assert np.array_equal(kept.y, log.y) and np.array_equal(kept.u, log.u) and len(log) == 4500


def test_bad_selectors_are_refused_before_reading(logs):
    with pytest.raises(SelectorError, match="both pick"):
        analyze(logs[0], input="y", output="y")


def test_importing_the_package_loads_no_numeric_library():
    code = ("import sys, fdi_audit; bad = [m for m in ('numpy', 'scipy', 'sqlalchemy') if m in sys.modules]; "
            "assert not bad, bad")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
