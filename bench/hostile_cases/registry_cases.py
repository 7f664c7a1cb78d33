"""Hostile registries (text file, truncated SQLite, overwritten pages, another
application's SQLite file, read-only file, directory, symlink loop, ...) under every
command that opens the registry."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

import numpy as np

from .harness import Case, device_link

AREA = "registry"

READ = {  # command -> argv (read-only: the registry must never change)
    "clusters": ["clusters"],
    "show": ["show", "1"],
    "runs": ["runs", "--json"],
    "export": ["export", "{CASE}/e.json"],
    "db-current": ["db", "current"],
    "plot": ["plot", "1", "-o", "{CASE}/p.png"],
    "report": ["report", "1", "--html", "{CASE}/r.html"],
}
WRITE = {
    "label": ["label", "1", "hostile"],
    "label-clear": ["label", "1", "--clear"],
    "forget": ["forget", "2"],
    "merge": ["merge", "1", "2"],
    "import": ["import", "{IN}/export.json"],
    "analyze": ["analyze", "{IN}/third.csv", "-q"],
    "db-upgrade": ["db", "upgrade"],
}
NEEDS_RUN_OR_CLUSTER = {"show", "plot", "report", "label", "label-clear", "forget", "merge"}


def base_bytes(ctx) -> bytes:
    return Path(ctx.base_registry).read_bytes()


def write_bytes(fn):
    def setup(case_dir, ctx):
        (case_dir / "reg.sqlite").write_bytes(fn(base_bytes(ctx), np.random.default_rng(ctx.seed)))
    return setup


def overwritten(start, stop, random=False):
    def fn(data, rng):
        b = bytearray(data)
        stop_ = min(stop, len(b))
        b[start:stop_] = rng.integers(0, 256, stop_ - start, dtype=np.uint8).tobytes() if random \
            else b"\0" * (stop_ - start)
        return bytes(b)
    return fn


def sql_on_base(*statements):
    def setup(case_dir, ctx):
        reg = case_dir / "reg.sqlite"
        shutil.copyfile(ctx.base_registry, reg)
        con = sqlite3.connect(reg)
        for s in statements:
            con.execute(s)
        con.commit()
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.close()
        for side in ("-wal", "-shm"):
            Path(str(reg) + side).unlink(missing_ok=True)
    return setup


def other_app(*statements):
    def setup(case_dir, ctx):
        con = sqlite3.connect(case_dir / "reg.sqlite")
        for s in statements:
            con.execute(s)
        con.commit()
        con.close()
    return setup


def immutable(case_dir, ctx):
    reg = case_dir / "reg.sqlite"
    shutil.copyfile(ctx.base_registry, reg)
    subprocess.run(["chattr", "+i", str(reg)], check=True)


def copy_base(case_dir, ctx):
    shutil.copyfile(ctx.base_registry, case_dir / "reg.sqlite")


def directory(case_dir, ctx):
    (case_dir / "reg.sqlite").mkdir()


def symlink_loop(case_dir, ctx):
    os.symlink("reg2.sqlite", case_dir / "reg.sqlite")
    os.symlink("reg.sqlite", case_dir / "reg2.sqlite")


symlink_dev_zero = device_link("reg.sqlite", "zero")


def fifo(case_dir, ctx):
    os.mkfifo(case_dir / "reg.sqlite")


def empty_file(case_dir, ctx):
    (case_dir / "reg.sqlite").write_bytes(b"")


def garbage_wal(case_dir, ctx):
    copy_base(case_dir, ctx)
    Path(str(case_dir / "reg.sqlite") + "-wal").write_bytes(
        np.random.default_rng(ctx.seed).integers(0, 256, 65536, dtype=np.uint8).tobytes())


# name -> (setup, env, expectation(command) -> expect, commands or None for all, smoke commands)
BROKEN = "broken"


def _broken(cmd):
    return "refuse"


def _either(cmd):
    return "either"


def _readonly(cmd):
    if cmd in ("import", "db-upgrade"):  # nothing to write: the registry's own export, a current schema
        return "either"
    return "accept" if cmd in READ else "refuse"


def _other_app(cmd):
    return "either" if cmd in READ else "refuse"


def _fresh(cmd):
    if cmd in NEEDS_RUN_OR_CLUSTER:
        return "refuse"
    return "either" if cmd == "export" else "accept"  # "no registry yet" is a fair answer to export


def _missing_dir_url(cmd):
    # read-only commands list a registry that does not exist yet as empty (as for a missing file)
    return "either" if cmd in READ else "refuse"


def _bad_rows(cmd):
    return "refuse" if cmd in ("analyze", "merge") else "either"


FEW = ["clusters", "label", "analyze", "db-upgrade", "db-current"]
MID = ["clusters", "show", "runs", "label", "merge", "import", "analyze", "db-upgrade"]
CORE = ["clusters", "show", "runs", "export", "db-current", "label", "label-clear", "forget", "merge", "import",
        "analyze", "db-upgrade"]
ALL = CORE + ["plot", "report"]

VARIANTS = {
    "text-file": (write_bytes(lambda d, r: b"this is not a database\n" * 200), {}, _broken, ALL, {"clusters"}),
    "truncated-100B": (write_bytes(lambda d, r: d[:100]), {}, _broken, MID, set()),
    "truncated-half": (write_bytes(lambda d, r: d[:len(d) // 2]), {}, _broken, MID, set()),
    "truncated-page+10": (write_bytes(lambda d, r: d[:4106]), {}, _broken, MID, set()),
    "zero-page-2": (write_bytes(overwritten(4096, 8192)), {}, _either, MID, set()),
    "random-page-3": (write_bytes(overwritten(8192, 12288, random=True)), {}, _either, MID, set()),
    "zero-last-pages": (write_bytes(lambda d, r: d[:-8192] + b"\0" * 8192), {}, _either, MID, set()),
    "header-garbage": (write_bytes(overwritten(16, 100, random=True)), {}, _broken, MID, set()),
    "other-app": (other_app("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT)",
                            "INSERT INTO users (name) VALUES ('alice')"), {}, _other_app, ALL, {"clusters", "db-upgrade"}),
    "other-app-clusters-table": (other_app("CREATE TABLE clusters (name TEXT, members INTEGER)",
                                           "INSERT INTO clusters VALUES ('web', 3)"), {}, _other_app, MID, set()),
    "readonly-immutable": (immutable, {}, _readonly, ALL, {"runs"}),
    "readonly-uri": (copy_base, {"FDI_AUDIT_REGISTRY": "sqlite:///file:{REG}?mode=ro&uri=true"}, _readonly, CORE,
                     set()),
    "directory": (directory, {}, _broken, MID, set()),
    "symlink-loop": (symlink_loop, {}, _broken, MID, set()),
    "symlink-dev-zero": (symlink_dev_zero, {}, _broken, FEW, set()),
    "fifo": (fifo, {}, _broken, FEW, set()),
    "missing-directory": (None, {"FDI_AUDIT_REGISTRY": "{CASE}/nope/reg.sqlite"}, _broken, FEW, set()),
    "empty-file": (empty_file, {}, _fresh, ALL, set()),
    "missing-file": (None, {}, _fresh, CORE, set()),
    "newer-revision": (sql_on_base("UPDATE alembic_version SET version_num = '9999'"), {}, _broken, MID, set()),
    "no-alembic-stamp": (sql_on_base("DROP TABLE alembic_version"), {}, _either, MID, set()),
    "garbage-json-mean": (sql_on_base("UPDATE clusters SET mean = '\"abc\"' WHERE id = 1"), {}, _bad_rows, CORE,
                          {"analyze"}),
    "wrong-length-mean": (sql_on_base("UPDATE clusters SET mean = '[1.0]' WHERE id = 2"), {}, _bad_rows, MID, set()),
    "nan-covariance": (sql_on_base("UPDATE clusters SET covariance = '[[NaN]]' WHERE id = 1"), {}, _bad_rows, MID,
                       set()),
    "garbage-wal": (garbage_wal, {}, _either, MID, set()),
    "url-unknown-dialect": (None, {"FDI_AUDIT_REGISTRY": "nosuch://x/y"}, _broken, FEW, set()),
    "url-postgres-unreachable": (None, {"FDI_AUDIT_REGISTRY": "postgresql://u:p@127.0.0.1:1/x"}, _broken, FEW, set()),
    "url-sqlite-missing-dir": (None, {"FDI_AUDIT_REGISTRY": "sqlite:////nonexistent-dir/x.db"}, _missing_dir_url, FEW,
                               set()),
    "url-garbage": (None, {"FDI_AUDIT_REGISTRY": "sqlite://:::/\x01"}, _broken, FEW, set()),
}


def cases(ctx, inp) -> list[Case]:
    out = []
    for name, (setup, env, expect_of, commands, smoke) in VARIANTS.items():
        for cmd in commands:
            argv = READ.get(cmd) or WRITE[cmd]
            timeout = 150 if cmd in ("plot", "report") else (60 if cmd == "analyze" else 30)
            out.append(Case(f"registry/{name}/{cmd}", AREA, list(argv), expect_of(cmd),
                            setup=setup, registry="empty" if setup is None else "custom",
                            readonly=cmd in READ, env=dict(env), timeout=timeout, smoke=cmd in smoke))
    # the flag instead of the environment variable, on two of them
    for name in ("text-file", "symlink-loop"):
        setup, _env, expect_of, _c, _s = VARIANTS[name]
        out.append(Case(f"registry/{name}+flag/clusters", AREA, ["clusters", "--registry", "{REG}"], "refuse",
                        setup=setup, registry="custom", readonly=True, env={"FDI_AUDIT_REGISTRY": None}))
    return out
