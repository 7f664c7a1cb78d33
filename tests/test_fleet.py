"""The fleet audit (``fdi_audit.fleet``, ``fdi-audit audit``): stage 1 as tasks, stage 2 and
the registry on the client in start-time order; the registry ends as a sequential analyze
of the same logs in that order leaves it, whatever the executor, the batching or the
interruptions. Real SQLite files, a real PostgreSQL server, real CSV and MCAP logs, a real Dask
LocalCluster."""

import json
import os
import signal

import numpy as np
import pytest
from typer.testing import CliRunner

from fdi_audit import analyze, audit
from fdi_audit.cli import app
from fdi_audit.errors import LogReadError
from fdi_audit.fleet import discover
from fdi_audit.fleet.tasks import probe
from fdi_audit.analysis import Selectors
from fdi_audit.logs.data import file_sha256
from fdi_audit.logs.writers import write_csv, write_mcap
from fdi_audit.registry import Registry
from fdi_audit.registry.repository import export_data
from fdi_audit.sim import parse_schedule, simulate

runner = CliRunner()
DAY = 86_400.0
#: (file, schedule, seed, start day): the paths' order is not the start times' order
FLEET = [("a/run1.csv", "nominal:30,high-friction:30", 1, 3),
         ("a/run2.mcap", "high-friction:30,nominal:30", 2, 0),
         ("b/run1.csv", "nominal:40", 3, 5),
         ("b/run2.mcap", "nominal:20,no-speed-feedback:30", 4, 1),
         ("c/run1.csv", "no-speed-feedback:30,nominal:30", 5, 4),
         ("c/run2.csv", "nominal:30,high-friction:20,nominal:20", 6, 2)]


def write_fleet(folder, fleet=FLEET):
    for name, schedule, seed, day in fleet:
        sim = simulate(parse_schedule(schedule), seed=seed, snr_db=40)
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        (write_mcap if path.suffix == ".mcap" else write_csv)(path, 1.78e9 + day * DAY + sim.t, sim.u, sim.y)
    return folder


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return write_fleet(tmp_path_factory.mktemp("fleet"))


def in_start_order(folder, fleet=FLEET):
    return [str(folder / name) for name, *_ in sorted(fleet, key=lambda f: f[3])]


def comparable(url):
    """The registry's export without times and uids (which differ between equal registries)."""
    with Registry(str(url), read_only=True) as reg, reg.session() as s:
        data = export_data(s)

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if k not in {"created_at", "updated_at", "analysed_at", "uid"}}
        return [clean(v) for v in x] if isinstance(x, list) else x

    return clean(data["systems"])


@pytest.fixture(scope="module")
def sequential(fleet, tmp_path_factory):
    """The reference: one analyze of the fleet's logs in start-time order."""
    url = tmp_path_factory.mktemp("seq") / "seq.sqlite"
    analyze(in_start_order(fleet), registry=str(url))
    return comparable(url)


def test_discover_folders_globs_and_links(fleet, tmp_path):
    (tmp_path / "notes.txt").write_text("not a log in a folder")
    os.symlink(fleet / "a" / "run1.csv", tmp_path / "same.csv")
    found = discover([fleet, str(fleet / "a" / "*.csv"), tmp_path])
    assert found == sorted(str(fleet / name) for name, *_ in FLEET)  # the link is the same file
    with pytest.raises(LogReadError, match="not found"):
        discover([tmp_path / "missing.csv"])
    with pytest.raises(LogReadError, match="holds no log"):
        discover([str(tmp_path / "*.mcap")])


def test_probe_gives_the_sha256_and_start_time_the_reader_gives(fleet):
    from fdi_audit.logs import read_log

    for name, *_, day in FLEET:
        path = str(fleet / name)
        got, log = probe(path, Selectors()), read_log(path)
        assert got.sha256 == file_sha256(path) == log.sha256
        assert got.start == pytest.approx(log.t0, abs=1e-6) and got.start == pytest.approx(1.78e9 + day * DAY)


@pytest.mark.parametrize("batch", [1, 2, 64])
def test_in_process_audit_equals_the_sequential_analyze(fleet, sequential, tmp_path, batch):
    url = tmp_path / "audit.sqlite"
    seen = []
    result = audit([fleet], registry=str(url), batch=batch, progress=seen.append)
    assert [o.path for o in result.logs] == in_start_order(fleet)
    assert all(o.status == "analysed" and o.run_id for o in result.logs)
    assert comparable(url) == sequential
    stage1 = [p for p in seen if p.phase == "stage1"]
    assert [p.done for p in stage1] == list(range(1, len(FLEET) + 1)) and stage1[-1].remaining == 0
    assert stage1[-1].committed == len(FLEET) - (len(FLEET) % batch or batch)  # the last write follows
    assert stage1[-1].samples == sum(o.samples for o in result.logs) > 0


def test_local_cluster_audit_equals_the_sequential_analyze(fleet, sequential, any_registry):
    """2 workers into SQLite or a PostgreSQL server, against the sequential SQLite run."""
    url = any_registry
    result = audit([fleet], registry=str(url), scheduler="local", workers=2, batch=2)
    assert result.workers == 2
    assert [o.path for o in result.logs] == in_start_order(fleet)
    assert comparable(url) == sequential


def test_a_bad_log_is_reported_and_the_rest_goes_on(fleet, sequential, tmp_path):
    bad = tmp_path / "logs"
    bad.mkdir()
    for name, *_ in FLEET:
        (bad / name.replace("/", "-")).write_bytes((fleet / name).read_bytes())
    (bad / "nan.csv").write_text("t,u,y\n0,1,2\n0.02,1,nan\n0.04,1,3\n")
    (bad / "noise.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(2000))
    (bad / "fast.csv").write_text("t,u,y\n" + "".join(f"{1.78e9 + k * 0.01!r},{np.sin(k)},{np.cos(k)}\n"
                                                       for k in range(3000)))
    url = tmp_path / "audit.sqlite"
    res = runner.invoke(app, ["audit", str(bad), "--registry", str(url), "--json"])
    assert res.exit_code == 1
    summary = json.loads(res.stdout.splitlines()[-1])
    failed = {os.path.basename(o["path"]): o["reason"] for o in summary["logs"] if o["status"] == "failed"}
    assert set(failed) == {"nan.csv", "noise.mcap", "fast.csv"}
    assert "nan" in failed["nan.csv"].lower() and "sample time" in failed["fast.csv"]
    assert all("\n" not in r for r in failed.values())
    assert summary["analysed"] == len(FLEET) and summary["failed"] == 3
    errors = [line for line in res.stderr.splitlines() if line]
    assert len(errors) == 3 and all(line.startswith("fdi-audit: failed: ") for line in errors)
    assert "Traceback" not in res.output
    with Registry(str(url), read_only=True) as reg, reg.session() as s:
        paths = [r["path"] for sys_ in export_data(s)["systems"] for r in sys_["runs"]]
    assert not any(p.endswith(("nan.csv", "noise.mcap", "fast.csv")) for p in paths)
    assert len(paths) == len(FLEET)


def test_an_interrupted_audit_resumes_to_the_same_registry(fleet, sequential, tmp_path):
    url = tmp_path / "audit.sqlite"

    def stop_after_the_first_write(p):
        if p.phase == "stage1" and p.committed >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        audit([fleet], registry=str(url), batch=2, progress=stop_after_the_first_write)
    with Registry(str(url), read_only=True) as reg, reg.session() as s:
        assert len(export_data(s)["systems"][0]["runs"]) == 2  # whole writes only
    result = audit([fleet], registry=str(url), batch=2)
    statuses = {o.path: o.status for o in result.logs}
    assert sorted(statuses.values()) == ["analysed"] * 4 + ["stored"] * 2
    assert [p for p in in_start_order(fleet) if statuses[p] == "stored"] == in_start_order(fleet)[:2]
    assert comparable(url) == sequential


def test_cli_progress_lines_and_summary(fleet, tmp_path):
    url = tmp_path / "audit.sqlite"
    res = runner.invoke(app, ["audit", str(fleet), "--registry", str(url), "--json"])
    assert res.exit_code == 0, res.output
    lines = [json.loads(line) for line in res.stdout.splitlines()]
    assert [x["event"] for x in lines] == ["progress"] * (2 * len(FLEET)) + ["summary"]
    assert [x["phase"] for x in lines[:-1]] == ["probe"] * len(FLEET) + ["stage1"] * len(FLEET)
    assert lines[-2]["remaining"] == 0 and lines[-2]["samples_per_s"] > 0
    assert lines[-1]["analysed"] == len(FLEET) and len(lines[-1]["clusters"]) >= 2
    again = runner.invoke(app, ["audit", str(fleet), "--registry", str(url)])
    assert again.exit_code == 0 and f"{len(FLEET)} stored before" in again.stdout


@pytest.mark.parametrize("args, message", [
    (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
    (["--workers", "2"], "--workers 2 needs a cluster"),
])
def test_scheduler_errors_are_one_line(fleet, tmp_path, monkeypatch, args, message):
    from fdi_audit.fleet import executors

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT", 1)  # refused at once, but Dask retries until then
    url = tmp_path / "audit.sqlite"
    res = runner.invoke(app, ["audit", str(fleet), "--registry", str(url), *args])
    assert res.exit_code == 1
    assert res.stderr.startswith("fdi-audit: error: ") and message in res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.output
    assert not url.exists() or comparable(url) == []


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_the_registry_is_the_same(fleet, sequential, tmp_path):
    from distributed import Client, LocalCluster

    url = tmp_path / "audit.sqlite"
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_one(p):
            if p.phase == "stage1" and not killed:
                killed.append(pids[0])
                os.kill(pids[0], signal.SIGKILL)

        result = audit([fleet], registry=str(url), scheduler=cluster.scheduler_address, batch=2,
                       progress=kill_one)
    assert killed and not result.failed
    assert comparable(url) == sequential



def test_a_closed_stdout_stops_the_audit_quietly(fleet, tmp_path):
    """`fdi-audit audit ... --json | head -1`: no traceback, no error line, exit 141; what
    was committed stays (a run again resumes)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "fdi_audit", "audit", str(fleet), "--registry",
                             str(tmp_path / "r.sqlite"), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert json.loads(first)["event"] == "progress" and err == ""


def test_a_task_that_raises_is_that_logs_failure(fleet, tmp_path, monkeypatch):
    """Not bad input but a fault (here an exception no reader raises): retried, then
    reported as the log's failure with its one line; the other logs are stored."""
    from fdi_audit.fleet import executors

    def faulty(path, selectors, config):
        if path.endswith("run2.mcap"):
            raise ZeroDivisionError("a fault")
        return stage1_task(path, selectors, config)

    import sys

    from fdi_audit.fleet.tasks import stage1_task

    monkeypatch.setattr(sys.modules["fdi_audit.fleet.audit"], "stage1_task", faulty)
    for scheduler in (None, "local"):
        result = audit([fleet], registry=str(tmp_path / f"{scheduler}.sqlite"), scheduler=scheduler,
                       workers=None if scheduler is None else 1)
        failed = {os.path.basename(os.path.dirname(o.path)) + "/" + os.path.basename(o.path): o.reason
                  for o in result.failed}
        assert set(failed) == {"a/run2.mcap", "b/run2.mcap"}
        assert all("ZeroDivisionError: a fault" in r and "--debug" in r for r in failed.values())
        assert len([o for o in result.logs if o.status == "analysed"]) == len(FLEET) - 2
    assert executors.RETRIES >= 1


def test_a_log_stored_with_other_selectors_is_refused_not_analysed_again(fleet, tmp_path):
    url = str(tmp_path / "r.sqlite")
    one = str(fleet / "a" / "run1.csv")
    analyze(one, registry=url, sample_time=0.02)  # rows taken as uniformly spaced
    result = audit([fleet], registry=url)
    refused = [o for o in result.logs if o.path == one]
    assert len(refused) == 1 and refused[0].status == "failed" and "--sample-time" in refused[0].reason
    assert sum(o.status == "analysed" for o in result.logs) == len(FLEET) - 1


def test_resume_asks_for_the_stored_contents_in_chunks(fleet, tmp_path, monkeypatch):
    """A fleet larger than one IN (...) may hold (SQLite: 32 766 bound values): here the
    chunk made 2 so that 6 logs need 3 queries, and every stored log is still found."""
    from fdi_audit.registry import repository

    url = str(tmp_path / "r.sqlite")
    audit([fleet], registry=url)
    monkeypatch.setattr(repository, "IN_CHUNK", 2)
    again = audit([fleet], registry=url)
    assert [o.status for o in again.logs] == ["stored"] * len(FLEET)


def test_workers_with_another_fdi_audit_are_refused(fleet, tmp_path, monkeypatch):
    """The workers' code_digest differs from the client's (here: made of the process id,
    as two installs' would differ): one line, nothing written."""
    from fdi_audit.errors import SchedulerError
    from fdi_audit.fleet import tasks

    monkeypatch.setattr(tasks, "code_digest", lambda: f"pid {os.getpid()}")
    url = tmp_path / "r.sqlite"
    with pytest.raises(SchedulerError, match="run another fdi-audit than this client"):
        audit([fleet], registry=str(url), scheduler="local", workers=1)
    assert comparable(url) == []
