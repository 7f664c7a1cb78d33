"""Issue 14, hardening of the registry: cluster ids never reused (defect 1), import checked
(3) and idempotent (4), damaged files (5), other applications' databases (6), argument edge
cases (11), exact export round trip (15), read-only registries (16), stored results that
match how they were analysed (19). Real SQLite files, the CLI in process."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sqlite3
import stat
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fdi_audit.cli import app

runner = CliRunner()


def run(*args, **kwargs):
    return runner.invoke(app, [a if isinstance(a, bytes) else str(a) for a in args], **kwargs)


def ok(*args):
    res = run(*args)
    assert res.exit_code == 0, res.output
    return res


def one_error_line(res) -> str:
    """The single ``fdi-audit: error:`` line of a failed run (no traceback, no internal error)."""
    assert res.exit_code not in (0, None), res.output
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("fdi-audit: error: "), lines[0]
    assert "internal error" not in lines[0] and "Traceback" not in res.output
    return lines[0]


def dump(path) -> str:
    """The registry's whole content as SQL text, for before/after comparison."""
    con = sqlite3.connect(path)
    try:
        return "\n".join(con.iterdump())
    finally:
        con.close()


def digest(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def clusters(reg) -> dict[int, dict]:
    return {c["id"]: c for c in json.loads(ok("clusters", "--registry", reg, "--json").stdout)["clusters"]}


def analyze_json(*args) -> dict:
    return json.loads(ok("analyze", *args, "--json").stdout)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    ok("simulate", "-o", d / "x.csv", "--schedule", "nominal:20,c:20", "--snr", 40, "--seed", 1)
    ok("simulate", "-o", d / "second.csv", "--schedule", "high-friction:30,nominal:30,no-speed-feedback:30",
       "--snr", 40, "--seed", 2)
    ok("simulate", "-o", d / "b.csv", "--schedule", "nominal:20,b:20", "--snr", 40, "--seed", 6)
    return d


@pytest.fixture
def reg(tmp_path):
    return tmp_path / "reg.sqlite"


@pytest.fixture(scope="module")
def filled(logs, tmp_path_factory):
    """A registry holding x.csv and second.csv (clusters 1, 2, 3), and its export."""
    d = tmp_path_factory.mktemp("filled")
    ok("analyze", logs / "x.csv", logs / "second.csv", "--registry", d / "reg.sqlite", "-q")
    ok("export", d / "export.json", "--registry", d / "reg.sqlite")
    return d / "reg.sqlite", d / "export.json"


def copy_of(filled, tmp_path) -> Path:
    target = tmp_path / "copy.sqlite"
    shutil.copy(filled[0], target)
    return target


# ------------------------------------------------------------------ defect 1

def test_defect_1_forgotten_cluster_id_is_never_reused_and_force_keeps_other_logs_cluster(logs, filled, tmp_path):
    """Defect 1: after `forget 3`, a new fault took id 3 again, and `analyze --force` of the
    log that had founded the old 3 subtracted its stored contribution from the new one:
    b.csv's fault segment lost its cluster, silently."""
    reg = copy_of(filled, tmp_path)
    assert sorted(clusters(reg)) == [1, 2, 3]
    ok("forget", 3, "--registry", reg)
    doc = analyze_json(logs / "b.csv", "--registry", reg)
    fault = [s for s in doc["logs"][0]["segments"] if s["kind"] == "converged"][-1]
    assert fault["new_cluster"] and fault["cluster"] == 4  # never the forgotten 3
    before = clusters(reg)[4]
    ok("analyze", logs / "second.csv", "--registry", reg, "--force", "-q")
    after = clusters(reg)
    assert after[4]["count"] == before["count"] and after[4]["mean"] == before["mean"]
    shown = json.loads(ok("show", 4, "--registry", reg, "--json").stdout)
    assert any(s["path"] == str(logs / "b.csv") for s in shown["segments"])


def test_defect_1_forget_and_merge_leave_no_stored_contribution_to_a_gone_cluster(filled, tmp_path):
    """Defect 1: a run's contribution to a forgotten cluster is dropped; one to a merged-away
    cluster moves to the cluster it was merged into."""
    reg = copy_of(filled, tmp_path)
    ok("forget", 3, "--registry", reg)
    ok("merge", 1, 2, "--registry", reg)
    con = sqlite3.connect(reg)
    keys = {k for (c,) in con.execute("select contribution from runs") for k in json.loads(c)}
    counter = con.execute("select value from counters where name = 'cluster'").fetchone()[0]
    con.close()
    assert keys == {"1"} and counter == 4


def test_defect_1_migration_from_0001_skips_ids_the_registry_gave(tmp_path):
    """Defect 1: a registry of revision 0001 whose cluster 3 was forgotten (only a run's
    contribution still names it) gives 4 next, after the upgrade; segments keep their
    clusters (no table is rebuilt) and every cluster gets a uid."""
    from fdi_audit.registry import Registry
    from fdi_audit.registry import repository as repo

    path = tmp_path / "old.sqlite"
    old = Registry(str(path), upgrade=False)
    old.upgrade("0001")
    old.close()
    con = sqlite3.connect(path)
    eye = json.dumps([[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)])
    con.executescript(f"""
        insert into systems values (1, 'default', 2, 2, 1, 0.02, '{{}}', '2026-01-01 00:00:00.000000');
        insert into runs values (1, 1, 'a.csv', '{'a' * 64}', 100, '2026-01-01 00:00:00.000000', '{{}}',
                                 '{{"1": {{"count": 1, "mean": [0,0,0,0], "covariance": {eye}}},
                                   "3": {{"count": 1, "mean": [0,0,0,0], "covariance": {eye}}}}}');
        insert into clusters values (1, 1, '[0,0,0,0]', '{eye}', '{eye}', 2, 'nominal',
                                     '2026-01-01 00:00:00.000000', '2026-01-01 00:00:00.000000', 1, 1);
        insert into clusters values (2, 1, '[1,0,0,0]', '{eye}', '{eye}', 2, null,
                                     '2026-01-01 00:00:01.000000', '2026-01-01 00:00:01.000000', 1, 1);
        insert into segments values (1, 1, 0, 'converged', 0, 100, 1, 1, null, null, null, 2);
    """)
    con.commit()
    con.close()
    with Registry(str(path)) as r, r.session() as s:
        assert repo.next_cluster_id(s) == 4
        uids = [c.uid for c in repo.clusters_of(s, 1)]
    assert len(set(uids)) == 2 and all(len(u) == 32 for u in uids)
    con = sqlite3.connect(path)
    assert con.execute("select cluster_id from segments").fetchall() == [(1,)]
    con.close()


# ------------------------------------------------------------------ defect 3

def mutate(export: dict, change: str) -> dict:
    s = export["systems"][0]
    c, r = s["clusters"][0], s["runs"][0]
    seg = r["segments"][0]
    changes = {
        "mean abc": lambda: c.__setitem__("mean", "abc"),
        "mean too short": lambda: c.__setitem__("mean", c["mean"][:-1]),
        "covariance not square": lambda: c.__setitem__("covariance", [row[:-1] for row in c["covariance"]]),
        "covariance not symmetric": lambda: c["covariance"][0].__setitem__(1, 1.0),
        "negative count": lambda: c.__setitem__("count", -3),
        "segment start zero": lambda: seg.__setitem__("start", "zero"),
        "segment past the log": lambda: seg.__setitem__("end", r["samples"] + 1),
        "segment of no cluster": lambda: seg.__setitem__("cluster", 999),
        "sample_time 0": lambda: s.__setitem__("sample_time", 0),
        "sample_time -1": lambda: s.__setitem__("sample_time", -1),
        "name a list": lambda: s.__setitem__("name", ["default"]),
        "path a list": lambda: r.__setitem__("path", ["x.csv"]),
        "runs an object": lambda: s.__setitem__("runs", {}),
        "sha256 null": lambda: r.__setitem__("sha256", None),
        "count a bool": lambda: c.__setitem__("count", True),
        "count huge": lambda: c.__setitem__("count", 10**30),
        "label too long": lambda: c.__setitem__("label", "x" * 100_000),
        "label a surrogate": lambda: c.__setitem__("label", "\udcff"),
        "time not ISO": lambda: c.__setitem__("created_at", "yesterday"),
        "config not a config": lambda: r.__setitem__("config", {"detection": {"window": "long"}}),
        "unknown key": lambda: c.__setitem__("colour", "red"),
        "duplicate cluster id": lambda: s["clusters"].append(dict(s["clusters"][1], id=c["id"])),
    }
    changes[change]()
    return export


@pytest.mark.parametrize("change", [
    "mean abc", "mean too short", "covariance not square", "covariance not symmetric", "negative count",
    "segment start zero", "segment past the log", "segment of no cluster", "sample_time 0", "sample_time -1",
    "name a list", "path a list", "runs an object", "sha256 null", "count a bool", "count huge",
    "label too long", "label a surrogate", "time not ISO", "config not a config", "unknown key",
    "duplicate cluster id"])
def test_defect_3_import_refuses_a_malformed_export_and_writes_nothing(filled, tmp_path, change):
    """Defect 3: import accepted exports that broke later commands, or failed with an
    internal error; now each is refused in one line naming the place, the registry unchanged."""
    reg = copy_of(filled, tmp_path)
    before = dump(reg)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutate(json.loads(filled[1].read_text()), change)))
    line = one_error_line(run("import", bad, "--registry", reg))
    assert "systems[0]" in line and "export" in line
    assert dump(reg) == before


@pytest.mark.parametrize("text", ["[" * 100_000, '{"schema": "fdi-audit/registry-1", "systems": [NaN]}', "",
                                  "\xff\xfe{"])
def test_defect_3_import_refuses_what_is_not_an_export(filled, tmp_path, text):
    """Defect 3: 100 000 '[' gave RecursionError; NaN, empty or undecodable files too are refused."""
    reg = copy_of(filled, tmp_path)
    before = dump(reg)
    bad = tmp_path / "bad.json"
    bad.write_bytes(text.encode("latin-1"))
    one_error_line(run("import", bad, "--registry", reg))
    assert dump(reg) == before


def test_defect_3_import_refuses_nan_means(filled, tmp_path):
    """Defect 3: NaN means were accepted (Python's json reads the NaN literal)."""
    reg = copy_of(filled, tmp_path)
    before = dump(reg)
    data = json.loads(filled[1].read_text())
    data["systems"][0]["clusters"][0]["mean"] = [float("nan")] * 4
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert "finite" in one_error_line(run("import", bad, "--registry", reg))
    assert dump(reg) == before


def test_defect_3_import_refuses_a_fifo_and_an_oversized_file(filled, tmp_path, monkeypatch):
    """Defect 3: the size read is bounded, and a FIFO is refused instead of blocking."""
    import signal

    import fdi_audit.registry.service as service

    def hung(*_):
        raise TimeoutError("import blocked on a FIFO")

    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    try:
        res = run("import", fifo, "--registry", tmp_path / "r.sqlite")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert "regular file" in one_error_line(res)
    monkeypatch.setattr(service, "MAX_IMPORT_BYTES", 1000)
    assert "larger than" in one_error_line(run("import", filled[1], "--registry", tmp_path / "r.sqlite"))
    assert not (tmp_path / "r.sqlite").exists()


# ------------------------------------------------------------------ defects 4, 15

def test_defect_4_importing_an_export_twice_adds_nothing_the_second_time(filled, tmp_path):
    """Defect 4: re-importing the same export added every cluster again."""
    reg = tmp_path / "target.sqlite"
    ok("import", filled[1], "--registry", reg)
    once = dump(reg)
    res = ok("import", filled[1], "--registry", reg)
    assert "imported 0 clusters" in res.stdout
    assert dump(reg) == once


def test_defect_4_importing_a_newer_export_pools_the_new_runs_into_known_clusters(logs, filled, tmp_path):
    """Defect 4: clusters are recognised by their uid; the patterns new runs added to them
    are pooled in, so the copy counts what the source counts."""
    source = copy_of(filled, tmp_path)
    target = tmp_path / "target.sqlite"
    ok("import", filled[1], "--registry", target)
    ok("analyze", logs / "b.csv", "--registry", source, "-q")
    newer = tmp_path / "newer.json"
    ok("export", newer, "--registry", source)
    ok("import", newer, "--registry", target)
    want = {k: (c["count"], c["label"]) for k, c in clusters(source).items()}
    assert {k: (c["count"], c["label"]) for k, c in clusters(target).items()} == want
    for k, c in clusters(source).items():
        assert clusters(target)[k]["mean"] == pytest.approx(c["mean"], rel=1e-12)


def test_defect_15_export_import_export_is_exact(filled, tmp_path):
    """Defect 15: the system's created_at became the import time. Cluster ids, uids,
    labels and times survive too (here with a gap: cluster 2 forgotten)."""
    reg = copy_of(filled, tmp_path)
    ok("label", 1, "nominal", "--registry", reg)
    ok("forget", 2, "--registry", reg)
    first, second = tmp_path / "first.json", tmp_path / "second.json"
    ok("export", first, "--registry", reg)
    ok("import", first, "--registry", tmp_path / "copy2.sqlite")
    ok("export", second, "--registry", tmp_path / "copy2.sqlite")
    assert json.loads(second.read_text()) == json.loads(first.read_text())


# ------------------------------------------------------------------ defect 5

def damaged(kind: str, source: Path, target: Path) -> Path:
    raw = source.read_bytes()
    if kind == "text":
        target.write_text("id,name\n1,not a database\n")
    elif kind == "truncated":
        target.write_bytes(raw[: len(raw) // 2])
    elif kind == "overwritten pages":  # page 1 (the schema) intact, the rest garbage
        target.write_bytes(raw[:4096] + bytes((i * 37 + 11) % 251 for i in range(len(raw) - 4096)))
    return target


COMMANDS = [["clusters"], ["show", "1"], ["label", "1", "x"], ["forget", "1"], ["merge", "1", "2"], ["runs"],
            ["export", "{tmp}/out.json"], ["import", "{export}"], ["db", "current"], ["db", "upgrade"],
            ["analyze", "{logs}/x.csv"], ["report", "1", "--html", "{tmp}/r.html"]]


@pytest.mark.parametrize("kind", ["text", "truncated", "overwritten pages"])
def test_defect_5_a_damaged_registry_gives_one_clear_line_for_every_command(logs, filled, tmp_path, kind):
    """Defect 5: a registry that is not SQLite or is damaged gave `internal error:
    DatabaseError`. Each command names the file, says what to do, and leaves it as it was."""
    reg = damaged(kind, filled[0], tmp_path / "bad.sqlite")
    before = digest(reg)
    for cmd in COMMANDS:
        args = [a.format(tmp=tmp_path, export=filled[1], logs=logs) for a in cmd]
        line = one_error_line(run(*args, "--registry", reg))
        assert str(reg) in line, (cmd, line)
        assert ("damaged" in line or "not an SQLite" in line) and "--registry" in line, (cmd, line)
        assert digest(reg) == before, cmd


# ------------------------------------------------------------------ defect 6

@pytest.fixture
def foreign(tmp_path) -> Path:
    path = tmp_path / "other.sqlite"
    con = sqlite3.connect(path)
    con.executescript("create table users (id integer primary key, name text); insert into users values (1, 'ann');")
    con.close()
    return path


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if c[0] != "report"] + [["import", "{export}"]])
def test_defect_6_another_applications_database_is_never_written(logs, filled, tmp_path, foreign, cmd):
    """Defect 6: `clusters --registry other.sqlite` wrote our schema into a database with a
    `users` table. Every command now refuses it and leaves it byte for byte."""
    before = digest(foreign)
    args = [a.format(tmp=tmp_path, export=filled[1], logs=logs) for a in cmd]
    line = one_error_line(run(*args, "--registry", foreign))
    assert "not an fdi-audit registry" in line and "users" in line
    assert digest(foreign) == before
    assert set(os.listdir(tmp_path)) - {"out.json"} == {"other.sqlite"}


def test_defect_6_read_only_commands_never_create_a_registry(tmp_path):
    """Defect 6: a listing on a missing registry created the file (with our schema)."""
    reg = tmp_path / "missing.sqlite"
    assert "0 clusters" in ok("clusters", "--registry", reg).stdout
    assert json.loads(ok("runs", "--registry", reg, "--json").stdout)["runs"] == []
    assert "none" in ok("db", "current", "--registry", reg).stdout
    for cmd in (["show", "1"], ["export", tmp_path / "out.json"], ["label", "1", "x"], ["forget", "1"],
                ["merge", "1", "2"], ["report", "1", "--html", tmp_path / "r.html"]):
        assert "no registry" in one_error_line(run(*cmd, "--registry", reg)), cmd
    assert os.listdir(tmp_path) == []


def test_defect_6_an_empty_file_becomes_a_registry(logs, tmp_path):
    reg = tmp_path / "empty.sqlite"
    reg.write_bytes(b"")
    assert "0 clusters" in ok("clusters", "--registry", reg).stdout
    assert reg.read_bytes() == b""
    ok("analyze", logs / "x.csv", "--registry", reg, "-q")
    assert clusters(reg)


# ------------------------------------------------------------------ defect 11

def test_defect_11_argument_edge_cases(filled, tmp_path):
    """Defect 11: a 23-digit id gave OverflowError, an undecodable label UnicodeEncodeError,
    a symlink loop as registry RuntimeError; a 100 kB label was stored past its 500."""
    reg = copy_of(filled, tmp_path)
    before = dump(reg)
    assert "no cluster" in one_error_line(run("label", "99999999999999999999999", "x", "--registry", reg))
    assert "no cluster" in one_error_line(run("show", "99999999999999999999999", "--registry", reg))
    assert "no run" in one_error_line(run("report", "99999999999999999999999", "--html", tmp_path / "r.html",
                                          "--registry", reg))
    assert "UTF-8" in one_error_line(run("label", 1, "fric\udcfftion", "--registry", reg))
    assert "500" in one_error_line(run("label", 1, "x" * 100_000, "--registry", reg))
    assert dump(reg) == before
    loop = tmp_path / "loop.sqlite"
    loop.symlink_to(loop)
    for cmd in (["clusters"], ["label", "1", "x"], ["db", "upgrade"]):
        assert "symbolic link" in one_error_line(run(*cmd, "--registry", loop)), cmd
    ok("label", 1, "y" * 500, "--registry", reg)


def test_defect_11_undecodable_names_in_analyze(logs, tmp_path):
    """Defect 11: a --system name or log path that cannot be stored is refused before stage 1."""
    reg = tmp_path / "r.sqlite"
    assert "200" in one_error_line(run("analyze", logs / "x.csv", "--system", "s" * 201, "--registry", reg))
    assert "UTF-8" in one_error_line(run("analyze", logs / "x.csv", "--system", "s\udcff", "--registry", reg))


# ------------------------------------------------------------------ defect 16

def ro_url(path: Path) -> str:
    return f"sqlite:///file:{path}?mode=ro&uri=true"


def test_defect_16_listing_through_a_read_only_url(logs, filled, tmp_path):
    """Defect 16: every connection switched to WAL, so `?mode=ro` could not even be listed."""
    reg = copy_of(filled, tmp_path)
    before = dump(reg)
    url = ro_url(reg)
    assert sorted(c["id"] for c in json.loads(ok("clusters", "--registry", url, "--json").stdout)["clusters"]) \
        == [1, 2, 3]
    ok("runs", "--registry", url)
    ok("show", 1, "--registry", url)
    ok("export", tmp_path / "out.json", "--registry", url)
    ok("db", "current", "--registry", url)
    assert "read" in one_error_line(run("label", 1, "x", "--registry", url))
    assert "read" in one_error_line(run("analyze", logs / "b.csv", "--registry", url))
    assert dump(reg) == before


def nobody():
    import pwd

    if os.geteuid() != 0 or not hasattr(os, "fork"):
        pytest.skip("needs root to run a child as another user")
    try:
        return pwd.getpwnam("nobody")
    except KeyError:
        pytest.skip("no user nobody")


def as_user(user, fn) -> dict:
    """``fn()``'s dict result, computed in a forked child running as ``user``."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        code = 1
        try:
            os.close(read)
            os.setgroups([])
            os.setgid(user.pw_gid)
            os.setuid(user.pw_uid)
            os.write(write, json.dumps(fn()).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as f:
        out = f.read()
    _, status = os.waitpid(pid, 0)
    assert status == 0 and out, out
    return json.loads(out)


def test_defect_16_a_0444_registry_of_another_user_can_be_listed(filled):
    """Defect 16: another user's 0444 registry in a directory we cannot write (so SQLite
    cannot create the WAL's -shm file) could not be listed; as root this would prove
    nothing, so the listing runs in a child as `nobody`."""
    user = nobody()
    d = Path(tempfile.mkdtemp(prefix="fdi-ro-"))
    try:
        reg = d / "reg.sqlite"
        shutil.copy(filled[0], reg)
        reg.chmod(0o444)
        d.chmod(0o555)

        def listing():
            assert not os.access(d, os.W_OK)
            res = run("clusters", "--registry", reg, "--json")
            shown = run("show", "2", "--registry", reg, "--json")
            label = run("label", "2", "x", "--registry", reg)
            return {"code": res.exit_code, "out": res.stdout, "err": res.stderr, "show": shown.exit_code,
                    "label": label.exit_code, "label_err": label.stderr}

        out = as_user(user, listing)
        assert out["code"] == 0, out["err"]
        assert sorted(c["id"] for c in json.loads(out["out"])["clusters"]) == [1, 2, 3]
        assert out["show"] == 0 and out["label"] == 1 and out["label_err"].startswith("fdi-audit: error:")
        assert sorted(os.listdir(d)) == ["reg.sqlite"]
    finally:
        d.chmod(0o755)
        shutil.rmtree(d)


# ------------------------------------------------------------------ defect 19

def test_defect_19_stored_result_is_marked_and_other_options_are_refused(logs, reg):
    """Defect 19: a log already in the registry returned its stored result whatever
    --input/--output/the config, and the JSON did not say it was stored."""
    first = analyze_json(logs / "x.csv", "--registry", reg)
    assert first["logs"][0]["stored"] is False
    again = analyze_json(logs / "x.csv", "--registry", reg)
    assert again["logs"][0]["stored"] is True
    before = dump(reg)
    line = one_error_line(run("analyze", logs / "x.csv", "--input", "y", "--output", "u", "--registry", reg))
    assert "--input 'u' (now 'y')" in line and "--force" in line
    line = one_error_line(run("analyze", logs / "x.csv", "--window", 100, "--registry", reg, "--json"))
    assert "detection.window 150 (now 100)" in line
    assert dump(reg) == before
    forced = analyze_json(logs / "x.csv", "--window", 100, "--registry", reg, "--force")
    assert forced["logs"][0]["stored"] is False
    assert analyze_json(logs / "x.csv", "--window", 100, "--registry", reg)["logs"][0]["stored"] is True


@pytest.mark.parametrize("stored", ['"abc"', '["abc", 1, 2, 3]', '[1, 2, NaN, 4]', 'not json', '{"a": 1}',
                                    '[1, 2, 3]'])
def test_a_cluster_array_changed_by_hand_is_one_clear_error(tmp_path, stored):
    """A valid SQLite registry whose cluster mean was overwritten outside fdi-audit gave
    'internal error: ValueError: could not convert string to float' (bench/hostile.py,
    registry/garbage-json-mean). Every command that reads it now says the registry holds a
    value fdi-audit did not write, and the file is left as it was."""
    import sqlite3

    from typer.testing import CliRunner

    from fdi_audit.cli import app
    from fdi_audit.logs import write_csv
    from fdi_audit.sim import get_plant, parse_schedule, simulate

    servo = get_plant("servo")
    sim = simulate(parse_schedule("nominal:30", servo), seed=3, sample_time=servo.sample_time, snr_db=40)
    log = tmp_path / "run.csv"
    write_csv(log, sim.t, sim.u, sim.y)
    reg = tmp_path / "r.sqlite"
    runner = CliRunner()
    assert runner.invoke(app, ["analyze", str(log), "--registry", str(reg), "-q"]).exit_code == 0
    with sqlite3.connect(reg) as db:
        db.execute("UPDATE clusters SET mean = ?", (stored,))
    before = reg.read_bytes()
    commands = [["clusters"], ["show", "1"], ["export", str(tmp_path / "e.json")], ["analyze", str(log), "--force", "-q"]]
    if stored == "[1, 2, 3]":  # valid numbers, wrong shape: what compares a log with it notices
        other = tmp_path / "other.csv"
        sim = simulate(parse_schedule("nominal:30", servo), seed=4, sample_time=servo.sample_time, snr_db=40)
        write_csv(other, sim.t, sim.u, sim.y)
        commands = [["analyze", str(other), "-q"]]
    for args in commands:
        result = runner.invoke(app, [*args, "--registry", str(reg)])
        assert result.exit_code == 1, (args, result.output)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fdi-audit: error: registry "), (args, result.stderr)
        assert "did not write" in lines[0] and "internal error" not in lines[0]
    assert reg.read_bytes() == before


def test_a_registry_url_with_a_bad_port_is_one_clear_error(monkeypatch):
    """sqlite://:::/ made SQLAlchemy's URL parser raise ValueError (int of the port):
    'internal error' for every command (bench/hostile.py registry/url-garbage)."""
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    monkeypatch.setenv("FDI_AUDIT_REGISTRY", "sqlite://:::/x")
    result = CliRunner().invoke(app, ["clusters"])
    assert result.exit_code == 1 and result.stderr.startswith("fdi-audit: error: registry URL")
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "url-missing-dir"])
def test_a_registry_that_is_no_regular_file_is_refused_at_once(tmp_path, kind):
    """A FIFO as the registry hung `clusters` and `db current` (sqlite blocks opening it), a
    link to /dev/zero and a sqlite:/// URL into a missing folder were listed as 0 clusters
    (bench/hostile.py registry/fifo, symlink-dev-zero, url-sqlite-missing-dir)."""
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    if kind == "fifo":
        where = tmp_path / "reg"
        os.mkfifo(where)
    elif kind == "dev-zero":
        where = tmp_path / "reg.sqlite"
        where.symlink_to("/dev/zero")
    else:
        where = f"sqlite:///{tmp_path / 'missing' / 'reg.sqlite'}"
    for args in (["clusters"], ["db", "current"], ["label", "1", "x"]):
        result = CliRunner().invoke(app, [*args, "--registry", str(where)])
        assert result.exit_code == 1, (args, result.output)
        assert result.stderr.startswith("fdi-audit: error: ") and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "missing").exists()


@pytest.mark.parametrize("args", [["label", "1", "x"], ["label", "1", "--clear"], ["forget", "1"], ["merge", "1", "2"]])
def test_label_forget_merge_leave_an_empty_file_empty(tmp_path, args):
    """On a 0-byte registry file label/forget/merge created the schema, then said there is
    no such cluster: the failed command had written the file (bench/hostile.py
    registry/empty-file). They now say there is no registry yet and write nothing."""
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    reg = tmp_path / "empty.sqlite"
    reg.write_bytes(b"")
    result = CliRunner().invoke(app, [*args, "--registry", str(reg)])
    assert result.exit_code == 1 and "no registry" in result.stderr, result.output
    assert reg.read_bytes() == b"" and sorted(p.name for p in tmp_path.iterdir()) == ["empty.sqlite"]


def test_export_onto_a_device_node_is_refused_and_leaves_it_a_device(tmp_path):
    """`export /dev/null` as root renamed the temporary file over the device node, replacing
    it with a regular file (bench/hostile.py args/output-dev-null, output-dev-full)."""
    from typer.testing import CliRunner

    from fdi_audit.cli import app

    if os.geteuid() != 0:
        pytest.skip("making a device node needs root")
    node = tmp_path / "null.json"
    os.mknod(node, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    reg = tmp_path / "r.sqlite"
    runner = CliRunner()
    assert runner.invoke(app, ["db", "upgrade", "--registry", str(reg)]).exit_code == 0
    result = runner.invoke(app, ["export", str(node), "--registry", str(reg)])
    assert result.exit_code == 1 and "not a regular file" in result.stderr, result.output
    assert stat.S_ISCHR(node.stat().st_mode)
