"""The persistent registry: the new-user workflow, no double counting, --force, atomicity,
concurrency, systems, commands. Real SQLite files in tmp_path; the tests taking
``any_registry`` run on a PostgreSQL database too (conftest.py)."""

import json
import sqlite3
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app

runner = CliRunner()


def run(*args, env=None):
    return runner.invoke(app, [str(a) for a in args], env=env)


def ok(*args):
    res = run(*args)
    assert res.exit_code == 0, res.output
    return res


def dump(path):
    """The registry's whole content as SQL text (order-stable), for byte-for-byte comparison."""
    con = sqlite3.connect(path)
    try:
        return "\n".join(con.iterdump())
    finally:
        con.close()


def converged(doc, log=0):
    return [s for s in doc["logs"][log]["segments"] if s["kind"] == "converged"]


def analyze_json(*args):
    return json.loads(ok("analyze", *args, "--json").stdout)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    ok("simulate", "-o", d / "first.csv", "--schedule", "nominal:30,high-friction:30", "--snr", 40, "--seed", 1)
    ok("simulate", "-o", d / "second.csv", "--schedule", "high-friction:30,nominal:30,no-speed-feedback:30",
       "--snr", 40, "--seed", 2)
    ok("simulate", "-o", d / "third.csv", "--schedule", "nominal:30,high-friction:30", "--snr", 40, "--seed", 3)
    ok("simulate", "-o", d / "fourth.csv", "--schedule", "high-friction:30,nominal:30", "--snr", 40, "--seed", 4)
    (d / "bad.csv").write_text("t,u,y\n0,1,2\n0.02,1,nan\n0.04,oops,3\n")
    ok("simulate", "-o", d / "fast.csv", "--schedule", "nominal:30", "--snr", 40, "--seed", 5,
       "--sample-time", 0.01)
    return d


@pytest.fixture
def reg(tmp_path):
    return tmp_path / "reg.sqlite"


def test_new_user_workflow(logs, any_registry):
    doc = analyze_json(logs / "first.csv", "--registry", any_registry)
    first = converged(doc)
    assert [s["new_cluster"] for s in first] == [True, True]
    nominal, friction = first[0]["cluster"], first[-1]["cluster"]
    assert nominal != friction
    ok("label", friction, "high friction", "--registry", any_registry)
    ok("label", nominal, "nominal", "--registry", any_registry)

    res = run("analyze", logs / "second.csv", "--registry", any_registry, "--json", "--fail-on-new")
    assert res.exit_code == 3  # no-speed-feedback is new
    doc = json.loads(res.stdout)
    second = converged(doc)
    assert [s["cluster"] for s in second[:2]] == [friction, nominal]
    assert [s["label"] for s in second[:2]] == ["high friction", "nominal"]
    assert [s["new_cluster"] for s in second] == [False, False, True]
    assert second[2]["cluster"] not in (friction, nominal) and second[2]["label"] is None
    new = [c["id"] for c in doc["clusters"] if c["new"]]
    assert new == [second[2]["cluster"]]

    # once everything is labelled, --fail-on-new passes
    ok("label", second[2]["cluster"], "no speed feedback", "--registry", any_registry)
    assert run("analyze", logs / "second.csv", "--registry", any_registry, "--fail-on-new").exit_code == 0

    listing = json.loads(ok("clusters", "--registry", any_registry, "--json").stdout)
    assert {c["label"] for c in listing["clusters"]} == {"nominal", "high friction", "no speed feedback"}
    shown = json.loads(ok("show", friction, "--registry", any_registry, "--json").stdout)
    assert {s["path"] for s in shown["segments"]} == {str(logs / "first.csv"), str(logs / "second.csv")}
    assert len(shown["covariance"]) == 4
    assert str(any_registry) in ok("analyze", logs / "first.csv", "--registry", any_registry).stdout


def counts(reg):
    return {c["id"]: c["count"] for c in json.loads(ok("clusters", "--registry", reg, "--json").stdout)["clusters"]}


def runs(reg):
    return json.loads(ok("runs", "--registry", reg, "--json").stdout)["runs"]


def test_same_log_twice_is_not_double_counted(logs, reg):
    a = analyze_json(logs / "first.csv", "--registry", reg)
    before = counts(reg)
    b = analyze_json(logs / "first.csv", "--registry", reg)
    assert counts(reg) == before and len(runs(reg)) == 1
    strip = lambda doc: [{k: v for k, v in s.items() if k != "new_cluster"} for s in doc["logs"][0]["segments"]]
    assert strip(a) == strip(b)
    assert "already analysed" in ok("analyze", logs / "first.csv", "--registry", reg).stdout
    # the same file twice in one call counts once, too
    ok("analyze", logs / "third.csv", logs / "third.csv", "--registry", reg)
    assert len(runs(reg)) == 2


def test_force_replaces_the_run(logs, any_registry):
    ok("analyze", logs / "first.csv", "--registry", any_registry)
    before, (run_before,) = counts(any_registry), runs(any_registry)
    ok("analyze", logs / "first.csv", "--registry", any_registry, "--force")
    (run_after,) = runs(any_registry)
    # its clusters held only its patterns: emptied, deleted, founded again under new ids (never reused)
    assert sorted(counts(any_registry).values()) == sorted(before.values())
    assert run_after["analysed_at"] > run_before["analysed_at"] and run_after["sha256"] == run_before["sha256"]


def test_bad_second_log_leaves_registry_untouched(logs, reg):
    ok("analyze", logs / "first.csv", "--registry", reg)
    before = dump(reg)
    res = run("analyze", logs / "third.csv", logs / "bad.csv", "--registry", reg)
    assert res.exit_code == 1 and "error" in res.stderr
    assert dump(reg) == before


def test_exception_in_the_write_leaves_registry_untouched(logs, reg, monkeypatch):
    ok("analyze", logs / "first.csv", "--registry", reg)
    before = dump(reg)
    import fdi_audit.registry.persist as persist

    def boom(result):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(persist, "contribution", boom)
    res = run("analyze", logs / "third.csv", "--registry", reg)
    assert res.exit_code == 1 and "injected failure" in res.stderr
    assert dump(reg) == before


def kill_mid_write(log, registry: str, marker) -> None:
    """Run `fdi-audit analyze LOG --registry REGISTRY` in a process that stops inside its
    write transaction (its run row flushed, ``marker`` written) and SIGKILL it there."""
    script = f"""
import sys, time, pathlib
import fdi_audit.registry.persist as persist
real = persist.contribution
def slow(result):
    out = real(result)
    pathlib.Path({str(marker)!r}).write_text("x")
    time.sleep(60)
    return out
persist.contribution = slow
from fdi_audit.cli import main
sys.argv = ["fdi-audit", "analyze", {str(log)!r}, "--registry", {registry!r}]
main()
"""
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 120
        while not marker.exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow
def test_sigkill_in_the_middle_of_a_write(logs, reg, tmp_path):
    ok("analyze", logs / "first.csv", "--registry", reg)
    before = dump(reg)
    kill_mid_write(logs / "third.csv", str(reg), tmp_path / "in-write")
    assert dump(reg) == before
    ok("analyze", logs / "third.csv", "--registry", reg)
    assert len(runs(reg)) == 2


@pytest.mark.slow
def test_concurrent_analyses_all_succeed_and_counts_add_up(logs, reg):
    ok("db", "upgrade", "--registry", reg)
    names = ["first.csv", "second.csv", "third.csv", "fourth.csv"]
    procs = [subprocess.Popen([sys.executable, "-m", "fdi_audit", "analyze", str(logs / n), "--registry", str(reg)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for n in names]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "locked" not in err
    assert len(runs(reg)) == 4
    con = sqlite3.connect(reg)
    patterns = con.execute("select sum(patterns) from segments where kind = 'converged'").fetchone()[0]
    con.close()
    assert sum(counts(reg).values()) == patterns


@pytest.mark.slow
def test_concurrent_first_use_creates_the_registry_once(logs, reg):
    procs = [subprocess.Popen([sys.executable, "-m", "fdi_audit", "analyze", str(logs / n), "--registry", str(reg)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for n in ("first.csv", "third.csv")]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    assert len(runs(reg)) == 2


def test_systems_are_separate_and_mismatches_refused(logs, reg):
    ok("analyze", logs / "first.csv", "--registry", reg)
    res = run("analyze", logs / "fast.csv", "--registry", reg)
    assert res.exit_code == 1 and "--system" in res.stderr and "sample time" in res.stderr
    res = run("analyze", logs / "third.csv", "--registry", reg, "--na", 3)
    assert res.exit_code == 1 and "--system" in res.stderr
    before = counts(reg)
    doc = analyze_json(logs / "fast.csv", "--registry", reg, "--system", "fast-bench")
    assert all(s["new_cluster"] for s in converged(doc)[:1])
    assert {c["id"] for c in doc["clusters"]}.isdisjoint(before)  # never compared across systems
    assert {k: v for k, v in counts(reg).items() if k in before} == before


def test_registry_location_env_and_default(logs, tmp_path, monkeypatch):
    env_reg = tmp_path / "env.sqlite"
    res = run("analyze", logs / "first.csv", env={"FDI_AUDIT_REGISTRY": str(env_reg)})
    assert res.exit_code == 0, res.output
    assert env_reg.exists() and str(env_reg) in res.stdout
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FDI_AUDIT_REGISTRY", raising=False)
    res = run("clusters", env={"FDI_AUDIT_REGISTRY": None})
    assert res.exit_code == 0, res.output
    assert str(tmp_path / "fdi-registry.sqlite") in res.stdout
    assert not (tmp_path / "fdi-registry.sqlite").exists()  # a listing never creates a registry
    url = f"sqlite:///{tmp_path / 'url.sqlite'}"
    ok("db", "upgrade", "--registry", url)
    from fdi_audit.registry.db import HEAD_REVISION

    assert f"revision {HEAD_REVISION}" in ok("db", "current", "--registry", url).stdout


def test_label_clear_forget_merge(logs, any_registry):
    import numpy as np

    ok("analyze", logs / "first.csv", logs / "second.csv", "--registry", any_registry)
    rows = json.loads(ok("clusters", "--registry", any_registry, "--json").stdout)["clusters"]
    a, b = rows[0]["id"], rows[1]["id"]
    ok("label", a, "nominal", "--registry", any_registry)
    ok("label", a, "--clear", "--registry", any_registry)
    assert json.loads(ok("show", a, "--registry", any_registry, "--json").stdout)["label"] is None
    assert run("label", a, "--registry", any_registry).exit_code == 1
    sa = json.loads(ok("show", a, "--registry", any_registry, "--json").stdout)
    sb = json.loads(ok("show", b, "--registry", any_registry, "--json").stdout)
    ok("merge", a, b, "--registry", any_registry)
    merged = json.loads(ok("show", a, "--registry", any_registry, "--json").stdout)
    n1, n2 = sa["count"], sb["count"]
    m1, m2 = np.array(sa["mean"]), np.array(sb["mean"])
    m = (n1 * m1 + n2 * m2) / (n1 + n2)
    R = (n1 * np.array(sa["covariance"]) + n2 * np.array(sb["covariance"])) / (n1 + n2) \
        + n1 * n2 / (n1 + n2) ** 2 * np.outer(m1 - m2, m1 - m2)
    assert merged["count"] == n1 + n2
    np.testing.assert_allclose(merged["mean"], m)
    np.testing.assert_allclose(merged["covariance"], R, atol=1e-15)
    assert len(merged["segments"]) == len(sa["segments"]) + len(sb["segments"])
    res = run("show", b, "--registry", any_registry)
    assert res.exit_code == 1 and "no cluster" in res.stderr
    ok("forget", a, "--registry", any_registry)
    assert a not in counts(any_registry)
    assert run("forget", a, "--registry", any_registry).exit_code == 1
    assert run("merge", rows[2]["id"], rows[2]["id"], "--registry", any_registry).exit_code == 1


def test_merge_matches_pooling_the_patterns():
    import numpy as np

    from fdi_audit.registry.stats import batch, pool, remove

    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 3))
    n, m, R = batch(list(X))
    n1, m1, R1 = batch(list(X[:12]))
    n2, m2, R2 = batch(list(X[12:]))
    pn, pm, pR = pool(n1, m1, R1, n2, m2, R2)
    assert pn == n
    np.testing.assert_allclose(pm, m)
    np.testing.assert_allclose(pR, R, atol=1e-12)
    rn, rm, rR = remove(n, m, R, n2, m2, R2)
    assert rn == n1
    np.testing.assert_allclose(rm, m1)
    np.testing.assert_allclose(rR, R1, atol=1e-12)
    assert remove(n, m, R, n, m, R) is None


def test_export_import_roundtrip(logs, tmp_path, reg):
    ok("analyze", logs / "first.csv", "--registry", reg)
    ok("label", 1, "nominal", "--registry", reg)
    out = tmp_path / "reg.json"
    ok("export", out, "--registry", reg)
    other = tmp_path / "other.sqlite"
    ok("import", out, "--registry", other)
    assert counts(other) == counts(reg)
    labels = {c["label"] for c in json.loads(ok("clusters", "--registry", other, "--json").stdout)["clusters"]}
    assert "nominal" in labels
    # the imported registry knows the run: the same log is not counted again
    ok("analyze", logs / "first.csv", "--registry", other)
    assert counts(other) == counts(reg) and len(runs(other)) == 1
    # labels carried over are recognised in new logs
    doc = analyze_json(logs / "fourth.csv", "--registry", other)
    assert "nominal" in [s["label"] for s in converged(doc)]
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    res = run("import", bad, "--registry", other)
    assert res.exit_code == 1 and "export" in res.stderr


def test_bad_registry_location_is_one_line(tmp_path):
    res = run("clusters", "--registry", tmp_path / "missing-dir" / "r.sqlite")
    assert res.exit_code == 1 and res.stderr.count("\n") == 1 and "directory" in res.stderr


def test_pending_guard_pattern_is_decided_in_a_later_run(logs, any_registry):
    """A guard-zone pattern kept aside by one run is stored and re-decided by the next."""
    from sqlalchemy import select

    from fdi_audit.registry import Registry
    from fdi_audit.registry.models import Cluster, PendingPatternRow, System

    ok("analyze", logs / "first.csv", "--registry", any_registry)
    with Registry(str(any_registry)) as r, r.write() as s:
        system = s.scalars(select(System)).one()
        c = s.scalars(select(Cluster).order_by(Cluster.id)).first()
        s.add(PendingPatternRow(system_id=system.id, x=c.mean, cov=c.r0))  # Q = 0 to cluster c
        target = c.id
    before = counts(any_registry)
    doc = analyze_json(logs / "third.csv", "--registry", any_registry)
    with Registry(str(any_registry)) as r, r.session() as s:
        assert s.scalars(select(PendingPatternRow)).all() == []
    this_run = {}
    for seg in converged(doc):
        this_run[seg["cluster"]] = this_run.get(seg["cluster"], 0) + seg["patterns"]
    after = counts(any_registry)
    assert after[target] == before[target] + this_run.get(target, 0) + 1


def test_no_sqlite_specific_sql_outside_the_dialect_guard():
    from pathlib import Path

    import fdi_audit.registry as registry

    for path in Path(registry.__file__).parent.glob("*.py"):
        text = path.read_text().upper()
        if path.name != "db.py":
            assert "PRAGMA" not in text and "BEGIN IMMEDIATE" not in text, path


def twin_with_a_real_clock(clean, out, seed=0, drop=0.003, jitter=0.01, rate_error=0.0):
    """``clean``'s samples with ``drop`` of them lost, the timestamps jittered by ``jitter``
    sample times (std) and the clock ``rate_error`` fast."""
    import numpy as np

    from fdi_audit.logs import read_log, write_csv

    log = read_log(str(clean))
    rng = np.random.default_rng(seed)
    keep = rng.random(len(log.y)) > drop
    t = log.t * (1 + rate_error) + rng.normal(scale=jitter * log.sample_time, size=len(log.y))
    write_csv(out, t[keep], log.u[keep], log.y[keep])
    return out


def test_a_real_clock_keeps_the_rigs_sample_time_and_system(logs, reg, tmp_path):
    """Dropped samples no longer lengthen the sample time (a step of two periods counts as two)
    and the system check allows the rig's own clock (1 %), but not another rate."""
    ok("analyze", logs / "first.csv", "--registry", reg)
    dropped = twin_with_a_real_clock(logs / "first.csv", tmp_path / "dropped.csv", jitter=0.0)
    doc = analyze_json(dropped, "--registry", reg)
    assert doc["logs"][0]["sample_time"] == 0.02  # the mean step alone: 0.02006
    drifting = twin_with_a_real_clock(logs / "first.csv", tmp_path / "drift.csv", drop=0.0, jitter=0.0,
                                      rate_error=0.005)
    assert analyze_json(drifting, "--registry", reg)["logs"][0]["sample_time"] == pytest.approx(0.0201)
    other = twin_with_a_real_clock(logs / "first.csv", tmp_path / "other.csv", drop=0.0, jitter=0.0,
                                   rate_error=0.05)
    res = run("analyze", other, "--registry", reg)
    assert res.exit_code == 1 and "sample time 0.021 s differs from system 'default' (0.02 s)" in res.stderr


def test_a_jittered_twin_with_dropped_samples_is_recognised_in_the_clean_ones_system(logs, reg, tmp_path):
    """1 % timestamp jitter and 0.3 % dropped samples (issue 16): the samples are used as
    recorded with each drop filled in, not resampled, so the twin converges where its clean
    twin did and is recognised in its clusters, none new."""
    clean = analyze_json(logs / "first.csv", "--registry", reg)
    twin = twin_with_a_real_clock(logs / "first.csv", tmp_path / "twin.csv", seed=1)
    res = run("analyze", twin, "--registry", reg, "--json")
    assert res.exit_code in (0, 3), res.stderr
    doc = json.loads(res.stdout)
    assert "dropped sample(s) filled in" in res.stderr
    known = {c["id"] for c in clean["clusters"]}
    assert converged(doc) and all(s["cluster"] in known and not s["new_cluster"] for s in converged(doc))
    assert {s["cluster"] for s in converged(doc)} == {s["cluster"] for s in converged(clean)}
