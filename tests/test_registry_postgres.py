"""The registry on a real PostgreSQL server (the ``postgres_url`` fixture of conftest.py: a
fresh database per test): every command, the same clusters as SQLite, migrations, export
and import both ways, the write lock, foreign databases, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
from sqlalchemy import select, text
from sqlalchemy.engine import make_url

from postgres_server import PASSWORD_ROLE, admin_connection, free_port
from test_registry import kill_mid_write
from test_registry_hardening import ok, one_error_line, run
from fdi_audit.registry import Registry
from fdi_audit.registry import repository as repo
from fdi_audit.registry.models import Cluster, Counter

TIMES = ("created_at", "updated_at", "analysed_at")


def export(registry, path) -> dict:
    ok("export", path, "--registry", registry)
    return json.loads(path.read_text())


def without(data, keys):
    """``data`` (an export) with the given keys removed at every depth."""
    if isinstance(data, dict):
        return {k: without(v, keys) for k, v in data.items() if k not in keys}
    if isinstance(data, list):
        return [without(v, keys) for v in data]
    return data


def tables(url) -> dict[str, int]:
    """{table: rows} of the database at ``url`` (public schema)."""
    with admin_connection(url) as con:
        names = [r[0] for r in con.execute("select tablename from pg_tables where schemaname = 'public'")]
        return {n: con.execute(f'select count(*) from "{n}"').fetchone()[0] for n in sorted(names)}


def contents(url) -> dict:
    """Every row of every table of the database at ``url``, for before/after comparison."""
    with admin_connection(url) as con:
        names = [r[0] for r in con.execute("select tablename from pg_tables where schemaname = 'public'")]
        return {n: sorted(map(repr, con.execute(f'select * from "{n}"').fetchall())) for n in sorted(names)}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    ok("simulate", "-o", d / "first.csv", "--schedule", "nominal:30,high-friction:30", "--snr", 40, "--seed", 1)
    ok("simulate", "-o", d / "second.csv", "--schedule", "high-friction:30,nominal:30,no-speed-feedback:30",
       "--snr", 40, "--seed", 2)
    return d


@pytest.fixture(scope="module")
def filled(logs, tmp_path_factory):
    """A SQLite registry of first.csv and second.csv, labelled, with a forgotten cluster
    (an id gap), and its export."""
    d = tmp_path_factory.mktemp("filled")
    reg = d / "reg.sqlite"
    ok("analyze", logs / "first.csv", logs / "second.csv", "--registry", reg, "-q")
    ok("label", 1, "nominal", "--registry", reg)
    last = max(c["id"] for c in json.loads(ok("clusters", "--registry", reg, "--json").stdout)["clusters"])
    ok("forget", last, "--registry", reg)
    ok("export", d / "export.json", "--registry", reg)
    return reg, d / "export.json"


def test_analyze_into_postgres_gives_what_sqlite_gives_and_every_command_works(logs, filled, postgres_url, tmp_path):
    pg = postgres_url
    ok("db", "upgrade", "--registry", pg)
    assert "revision 0003" in ok("db", "current", "--registry", pg).stdout
    ok("analyze", logs / "first.csv", logs / "second.csv", "--registry", pg, "-q")
    ok("label", 1, "nominal", "--registry", pg)
    last = max(c["id"] for c in json.loads(ok("clusters", "--registry", pg, "--json").stdout)["clusters"])
    ok("forget", last, "--registry", pg)
    here, there = export(pg, tmp_path / "pg.json"), json.loads(filled[1].read_text())
    # the same clusters (ids, counts, means, covariances bit for bit), segments, runs, pending
    assert without(here, TIMES + ("uid",)) == without(there, TIMES + ("uid",))
    assert "nominal" in ok("show", 1, "--registry", pg).stdout
    assert "2 runs" in ok("runs", "--registry", pg).stdout
    ok("merge", 1, 2, "--registry", pg)
    ids = {c["id"] for c in json.loads(ok("clusters", "--registry", pg, "--json").stdout)["clusters"]}
    assert 2 not in ids and last not in ids
    # the log again: stored, not counted twice; new clusters never take a forgotten or merged id
    before = {c["id"]: c["count"] for c in json.loads(ok("clusters", "--registry", pg, "--json").stdout)["clusters"]}
    doc = json.loads(ok("analyze", logs / "first.csv", "--registry", pg, "--json").stdout)
    assert doc["logs"][0]["stored"]
    assert {c["id"]: c["count"] for c in json.loads(ok("clusters", "--registry", pg, "--json").stdout)[
        "clusters"]} == before
    with Registry(pg) as r, r.session() as s:
        assert repo.next_cluster_id(s) == last + 1


def test_plain_postgresql_url_means_psycopg(filled, postgres_url):
    plain = make_url(postgres_url).set(drivername="postgresql").render_as_string(hide_password=False)
    ok("import", filled[1], "--registry", plain)
    assert "nominal" in ok("clusters", "--registry", postgres_url).stdout


def test_export_sqlite_import_postgres_export_and_back_is_exact(filled, postgres_url, tmp_path):
    """Both ways: SQLite -> PostgreSQL -> SQLite, each export equal to the first, times
    included, although the server hands timestamps back in another time zone."""
    name = make_url(postgres_url).database
    with admin_connection(postgres_url) as con:
        con.execute(f"ALTER DATABASE \"{name}\" SET timezone TO 'America/New_York'")
    first = json.loads(filled[1].read_text())
    ok("import", filled[1], "--registry", postgres_url)
    assert export(postgres_url, tmp_path / "pg.json") == first
    back = tmp_path / "back.sqlite"
    ok("import", tmp_path / "pg.json", "--registry", back)
    assert export(back, tmp_path / "back.json") == first
    # importing again adds nothing (clusters recognised by uid, runs by sha256)
    ok("import", tmp_path / "back.json", "--registry", postgres_url)
    assert export(postgres_url, tmp_path / "pg2.json") == first


def test_upgrade_from_every_revision_and_models_match_migrations(postgres_server, postgres_url):
    from alembic import command
    from alembic.script import ScriptDirectory

    from fdi_audit.registry.db import alembic_config, head_revision

    revisions = [r.revision for r in ScriptDirectory.from_config(alembic_config()).walk_revisions()]
    assert "0001" in revisions
    base = make_url(postgres_url)
    for rev in revisions:
        name = f"{base.database}_{rev}"
        with admin_connection(postgres_server) as con:
            con.execute(f'CREATE DATABASE "{name}"')
        try:
            url = base.set(database=name).render_as_string(hide_password=False)
            with Registry(url, upgrade=False) as reg:
                reg.upgrade(rev)
                assert reg.current_revision() == rev
            assert f"{rev} -> {head_revision()}" in ok("db", "upgrade", "--registry", url).stdout
            with Registry(url) as reg, reg.engine.connect() as conn:
                command.check(alembic_config(conn))  # raises on any drift of models vs migrations
        finally:
            with admin_connection(postgres_server) as con:
                con.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_migration_from_0001_with_data_on_postgres(postgres_url):
    """0002 on a PostgreSQL registry of revision 0001 whose cluster 3 was forgotten: the
    counter skips it, the clusters get uids, the segments keep their clusters."""
    with Registry(postgres_url, upgrade=False) as old:
        old.upgrade("0001")
    eye = json.dumps([[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)])
    contribution = json.dumps({k: {"count": 1, "mean": [0, 0, 0, 0], "covariance": json.loads(eye)}
                               for k in ("1", "3")})
    with admin_connection(postgres_url) as con:
        con.execute("insert into systems values (1, 'default', 2, 2, 1, 0.02, '{}', '2026-01-01 00:00:00+00')")
        con.execute("insert into runs values (1, 1, 'a.csv', %s, 100, '2026-01-01 00:00:00+00', '{}', %s)",
                    ("a" * 64, contribution))
        for cid in (1, 2):
            con.execute("insert into clusters values (%s, 1, %s, %s, %s, 2, null, '2026-01-01 00:00:00+00', "
                        "'2026-01-01 00:00:00+00', 1, 1)", (cid, f"[{cid},0,0,0]", eye, eye))
        con.execute("insert into segments values (1, 1, 0, 'converged', 0, 100, 1, true, null, null, null, 2)")
    ok("db", "upgrade", "--registry", postgres_url)
    with Registry(postgres_url) as r, r.session() as s:
        assert repo.next_cluster_id(s) == 4
        clusters = repo.clusters_of(s, 1)
        assert [c.uid for c in clusters] == [repo.legacy_uid("default", c.id, c.created_at) for c in clusters]
    with admin_connection(postgres_url) as con:
        assert con.execute("select cluster_id from segments").fetchall() == [(1,)]


def test_the_write_lock_serialises_writers_even_at_a_repeatable_read_default(filled, postgres_url):
    """A second writer waits for the first's commit and then sees what it wrote, also when
    the server's default isolation is REPEATABLE READ (whose snapshot would predate it)."""
    name = make_url(postgres_url).database
    with admin_connection(postgres_url) as con:
        con.execute(f"ALTER DATABASE \"{name}\" SET default_transaction_isolation TO 'repeatable read'")
    ok("import", filled[1], "--registry", postgres_url)
    locked, seen, times = threading.Event(), {}, {}

    def first():
        with Registry(postgres_url) as reg:
            with reg.write() as s:
                repo.get_cluster(s, 1).label = "first"
                locked.set()
                time.sleep(0.5)
                times["committing"] = time.monotonic()

    def second():
        locked.wait(10)
        with Registry(postgres_url) as reg, reg.write() as s:
            times["locked"] = time.monotonic()
            seen["label"] = repo.get_cluster(s, 1).label
            repo.get_cluster(s, 1).label = seen["label"] + "+second"

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert times["locked"] > times["committing"] and seen["label"] == "first"
    assert "first+second" in ok("clusters", "--registry", postgres_url).stdout


def test_concurrent_upgrades_of_an_empty_database_migrate_it_once(postgres_url, tmp_path):
    """Processes that first use one empty database at once (let go together at the
    upgrade): one migrates, the others wait for it and then find the registry current."""
    go = tmp_path / "go"
    script = f"""
import pathlib, time
from fdi_audit.registry import Registry
reg = Registry({postgres_url!r}, upgrade=False)
while not pathlib.Path({str(go)!r}).exists():
    time.sleep(0.001)
reg.upgrade()
"""
    procs = [subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True) for _ in range(2)]
    time.sleep(0.3)
    go.write_text("")
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    assert "up to date" in ok("db", "current", "--registry", postgres_url).stdout


def test_cluster_ids_stay_within_32_bits(filled, postgres_url, tmp_path):
    """An export's cluster of id 2^31 - 1 takes a new id (the counter after it would not
    fit an INTEGER); a registry whose ids are all given refuses, untouched, in one line."""
    data = json.loads(filled[1].read_text())
    top = max(c["id"] for c in data["systems"][0]["clusters"])
    for c in data["systems"][0]["clusters"]:
        if c["id"] == top:
            c["id"] = repo.MAX_ID
    for r in data["systems"][0]["runs"]:
        r["contribution"] = {str(repo.MAX_ID if int(k) == top else k): v for k, v in r["contribution"].items()}
        for g in r["segments"]:
            g["cluster"] = repo.MAX_ID if g["cluster"] == top else g["cluster"]
    path = tmp_path / "big.json"
    path.write_text(json.dumps(data))
    moved = ok("import", path, "--registry", postgres_url).stdout
    assert f"{repo.MAX_ID}->{top}" in moved  # the next id this fresh registry gives
    with Registry(postgres_url) as reg, reg.write() as s:
        s.get(Counter, "cluster").value = repo.MAX_ID
    other = tmp_path / "other.json"
    for c in data["systems"][0]["clusters"]:
        c["uid"] = "f" * 31 + str(c["id"] % 10)  # unknown clusters: new ids wanted
    other.write_text(json.dumps(data))
    before = tables(postgres_url)
    line = one_error_line(run("import", other, "--registry", postgres_url))
    assert "every cluster id" in line and "new registry" in line
    assert tables(postgres_url) == before


def test_another_applications_database_is_refused_and_untouched(logs, filled, postgres_url, tmp_path):
    with admin_connection(postgres_url) as con:
        con.execute("create table users (id integer primary key, name text)")
        con.execute("insert into users values (1, 'ann')")
    commands = [["clusters"], ["show", "1"], ["label", "1", "x"], ["forget", "1"], ["merge", "1", "2"], ["runs"],
                ["export", tmp_path / "out.json"], ["import", filled[1]], ["db", "current"], ["db", "upgrade"],
                ["analyze", logs / "first.csv"]]
    for cmd in commands:
        line = one_error_line(run(*cmd, "--registry", postgres_url))
        assert "not an fdi-audit registry" in line and "users" in line, (cmd, line)
    assert tables(postgres_url) == {"users": 1}


def test_listing_an_empty_postgres_database_writes_nothing(postgres_url):
    assert "0 clusters" in ok("clusters", "--registry", postgres_url).stdout
    assert "none (empty)" in ok("db", "current", "--registry", postgres_url).stdout
    assert "there is no registry" in one_error_line(run("label", "1", "x", "--registry", postgres_url))
    assert tables(postgres_url) == {}


@pytest.fixture
def password_role(postgres_server):
    """(name, password) of a role that must log in with its password (tests/postgres_server.py)."""
    secret = "s3cret-Passw0rd"
    with admin_connection(postgres_server) as con:
        if not con.execute("select 1 from pg_roles where rolname = %s", (PASSWORD_ROLE,)).fetchone():
            con.execute(f"create role {PASSWORD_ROLE} login")
        con.execute(f"alter role {PASSWORD_ROLE} password '{secret}'")
    return PASSWORD_ROLE, secret


@pytest.fixture
def password_url(postgres_server, postgres_url, password_role):
    """(URL with the right password, the password) of the database, owned by ``password_role``."""
    role, secret = password_role
    with admin_connection(postgres_server) as con:
        con.execute(f'alter database "{make_url(postgres_url).database}" owner to {role}')
    return make_url(postgres_url).set(username=role, password=secret), secret


def test_a_wrong_password_is_one_line_that_never_shows_a_password(password_url):
    url, secret = password_url
    ok("db", "upgrade", "--registry", url.render_as_string(hide_password=False))
    wrong = url.set(password="wrong-" + secret).render_as_string(hide_password=False)
    res = run("clusters", "--registry", wrong)
    if res.exit_code == 0:
        pytest.skip("the server trusts this login (FDI_AUDIT_TEST_POSTGRES not started by tests/postgres_server.py)")
    line = one_error_line(res)
    assert "password" in line and "PGPASSWORD" in line and secret not in line and "***" in line


@pytest.mark.parametrize("problem", ["unreachable", "no database", "no role", "other driver", "other back end",
                                     "driver missing"])
def test_server_and_driver_problems_are_one_line(postgres_url, problem, monkeypatch):
    url = make_url(postgres_url)
    where = {"unreachable": url.set(port=free_port()), "no database": url.set(database="no_such_db"),
             "no role": url.set(username="no_such_role"), "other driver": url.set(drivername="postgresql+psycopg2"),
             "other back end": url.set(drivername="mysql"), "driver missing": url}[problem]
    expected = {"unreachable": "cannot reach the PostgreSQL server", "no database": "createdb no_such_db",
                "no role": "refused the login", "other driver": "psycopg 3 only", "other back end": "SQLite or PostgreSQL",
                "driver missing": "fdi-audit[postgres]"}[problem]
    with monkeypatch.context() as patch:  # (undone before the database is dropped)
        if problem == "driver missing":
            patch.setitem(sys.modules, "psycopg", None)
        for cmd in (["clusters"], ["db", "upgrade"]):
            line = one_error_line(run(*cmd, "--registry", where.render_as_string(hide_password=False)))
            assert expected in line, line


# ------------------------------------------------------------------ concurrent writers

def analyze_process(log, url):
    return subprocess.Popen([sys.executable, "-m", "fdi_audit", "analyze", str(log), "--registry", url, "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def more_logs(logs):
    for seed in (3, 4, 5, 6):
        ok("simulate", "-o", logs / f"more{seed}.csv", "--schedule", "nominal:20,high-friction:20,no-speed-feedback:20",
           "--snr", 40, "--seed", seed)
    return [logs / f"more{seed}.csv" for seed in (3, 4, 5, 6)]


@pytest.mark.slow
def test_concurrent_first_use_creates_the_registry_once(logs, postgres_url):
    procs = [analyze_process(logs / n, postgres_url) for n in ("first.csv", "second.csv")]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert "2 runs" in ok("runs", "--registry", postgres_url).stdout


@pytest.mark.slow
def test_concurrent_analyses_label_merge_forget_lose_nothing(logs, more_logs, postgres_url, tmp_path):
    """4 processes analyse disjoint logs into one registry while another labels, merges and
    forgets: every run is there, the clusters' counts are the patterns of the segments
    that name them (and the sum of the runs' contributions), ids are never given twice."""
    ok("analyze", logs / "first.csv", logs / "second.csv", "--registry", postgres_url, "-q")
    with Registry(postgres_url) as r, r.session() as s:
        first_ids = [c.id for c in s.scalars(select(Cluster).order_by(Cluster.id))]
        counter_before = repo.next_cluster_id(s)
    assert len(first_ids) >= 3
    keep, merged, forgotten = first_ids[:3]
    stop = tmp_path / "stop"
    editor = subprocess.Popen([sys.executable, "-c", f"""
import pathlib, time
from fdi_audit.registry import service
url, i = {postgres_url!r}, 0
while i < 30 or not pathlib.Path({str(stop)!r}).exists():  # labels until every analysis is in
    service.label_cluster(url, {keep}, f"label {{i}}")
    if i == 10:
        service.merge_clusters(url, {keep}, {merged})
    if i == 20:
        service.forget_cluster(url, {forgotten})
    i += 1
    time.sleep(0.02)
print(i - 1)
"""], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [analyze_process(log, postgres_url) for log in more_logs]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    stop.write_text("")
    last, err = editor.communicate(timeout=600)
    assert editor.returncode == 0, err
    with Registry(postgres_url) as r, r.session() as s:
        assert len(repo.run_summaries(s)) == 2 + len(more_logs)
        clusters = {c.id: c for c in s.scalars(select(Cluster))}
        assert clusters[keep].label == f"label {int(last)}"
        assert merged not in clusters and forgotten not in clusters
        assert all(cid >= counter_before for cid in set(clusters) - set(first_ids))
        assert repo.next_cluster_id(s) > max(clusters)
        patterns = dict(s.execute(text("select cluster_id, sum(patterns) from segments where kind = 'converged' "
                                       "and cluster_id is not null group by cluster_id")).all())
        contributed = {}
        for stored in s.scalars(select(repo.Run)):
            for k, part in stored.contribution.items():
                contributed[int(k)] = contributed.get(int(k), 0) + part["count"]
    assert set(patterns) <= set(clusters)
    assert {cid: c.count for cid, c in clusters.items()} == {cid: patterns.get(cid, 0) for cid in clusters}
    assert contributed == {cid: c.count for cid, c in clusters.items()}


@pytest.mark.slow
def test_a_writer_killed_in_the_middle_of_its_write_leaves_the_registry_and_its_lock(logs, postgres_url, tmp_path):
    ok("analyze", logs / "first.csv", "--registry", postgres_url, "-q")
    before = contents(postgres_url)
    kill_mid_write(logs / "second.csv", postgres_url, tmp_path / "in-write")  # holding the write lock
    assert contents(postgres_url) == before
    ok("label", 1, "after", "--registry", postgres_url)  # the server let the lock go with the connection
    ok("analyze", logs / "second.csv", "--registry", postgres_url, "-q")
    assert "2 runs" in ok("runs", "--registry", postgres_url).stdout


def test_a_user_without_the_right_to_create_tables_is_told_so(postgres_url, password_role):
    """PostgreSQL 15 lets only a database's owner create tables in its public schema."""
    role, secret = password_role
    url = make_url(postgres_url).set(username=role, password=secret).render_as_string(hide_password=False)
    line = one_error_line(run("db", "upgrade", "--registry", url))
    assert "lacks a right" in line and "createdb -O" in line and secret not in line
    assert tables(postgres_url) == {}


@pytest.mark.slow
def test_concurrent_analyses_equal_the_same_analyses_one_by_one(logs, more_logs, postgres_url, tmp_path):
    """Writers serialised by the lock: the registry 4 concurrent analyses build is the one
    the same analyses build one by one in their commit order (the run ids: taken inside the
    lock), cluster ids and every number included."""
    ok("analyze", logs / "first.csv", "--registry", postgres_url, "-q")
    procs = [analyze_process(log, postgres_url) for log in more_logs]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    concurrent = export(postgres_url, tmp_path / "concurrent.json")
    order = [r["path"] for r in sorted(concurrent["systems"][0]["runs"], key=lambda r: r["id"])]
    one_by_one = tmp_path / "one-by-one.sqlite"
    for path in order:
        ok("analyze", path, "--registry", one_by_one, "-q")
    assert without(export(one_by_one, tmp_path / "sequential.json"), TIMES + ("uid",)) == \
        without(concurrent, TIMES + ("uid",))


def test_a_server_that_drops_the_connection_mid_write_is_one_line_and_nothing_is_written(
        logs, postgres_url, monkeypatch):
    """The server ends the writer's session (as a restart or an administrator does) inside
    its write transaction: one line, and the registry is as before."""
    import fdi_audit.registry.persist as persist

    ok("analyze", logs / "first.csv", "--registry", postgres_url, "-q")
    before = contents(postgres_url)
    real, name = persist.contribution, make_url(postgres_url).database

    def cut(log):
        with admin_connection(postgres_url) as con:
            con.execute("select pg_terminate_backend(pid) from pg_stat_activity where datname = %s "
                        "and application_name = 'fdi-audit'", (name,))
        return real(log)

    monkeypatch.setattr(persist, "contribution", cut)
    line = one_error_line(run("analyze", logs / "second.csv", "--registry", postgres_url))
    assert "ended the connection" in line and "run the command again" in line, line
    assert contents(postgres_url) == before
