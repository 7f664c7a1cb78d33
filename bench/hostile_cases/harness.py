"""Run one hostile case as a subprocess of the installed ``fdi-audit`` and classify it.

A case is a command line, the files it needs and what it expects ("refuse", "accept" or
"either"). The harness gives every case its own directory and its own copy of the
registry, runs the command with a timeout and a memory watch (peak RSS: VmHWM polled
from /proc, as wait4's ru_maxrss counts the forking harness too), snapshots the registry before and after, and classifies the outcome:

- ``ok-refused``: exit != 0, stderr = warning lines then exactly one
  ``fdi-audit: error: ...`` line, registry unchanged;
- ``ok-usage``: exit 2 with Typer's usage box (the README's "usage error"), no traceback;
- ``ok-accepted``: exit 0, allowed by the case;
- failures (flags): hang, crash (killed by a signal), over-memory, traceback,
  internal-error, registry-changed (on failure, or by a read-only command),
  wrongly-accepted, wrongly-refused, check-failed, unclear-stderr, slow (over the case's
  CPU-time budget)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import sqlite3
import stat
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

def _bin_dir() -> Path:
    """Where the installed fdi-audit is: $FDI_HOSTILE_BIN, else beside this Python."""
    if os.environ.get("FDI_HOSTILE_BIN"):
        return Path(os.environ["FDI_HOSTILE_BIN"])
    here = Path(sys.executable).parent
    return here if (here / "fdi-audit").exists() else Path("/work/venv/bin")


VENV_BIN = _bin_dir()
FDI = VENV_BIN / "fdi-audit"
MEMORY_LIMIT_MB = 300          # the bound for decompression bombs
MEMORY_MARGIN_MB = 100         # other cases: at most this over a plain analyze's peak (Context.baseline_mb)
MEMORY_KILL_MB = 1024          # protect the machine: kill the case beyond this
DEFAULT_TIMEOUT_S = 30.0

#: failure flags in order of severity (the first present is the case's outcome)
FAILURES = ["hang", "crash", "over-memory", "traceback", "internal-error", "registry-changed",
            "wrongly-accepted", "wrongly-refused", "check-failed", "unclear-stderr", "slow"]
OK = ["ok-refused", "ok-usage", "ok-accepted"]

ERROR_LINE = re.compile(r"^fdi-audit: error: \S")
WARNING_LINE = re.compile(r"^fdi-audit: warning: ")


@dataclass
class Case:
    """One hostile input. ``argv`` follows ``fdi-audit``; str items are formatted with
    {IN} (shared inputs), {CASE} (this case's directory) and {REG} (its registry path);
    bytes items are passed as they are (invalid UTF-8). ``inputs``: shared files
    {name: maker(path)} made once; ``setup(case_dir, ctx)`` makes per-case files (it may
    return a callable run after the process ends, e.g. to stop a FIFO writer);
    ``registry``: "base" (a copy of the populated registry), "empty" (none yet) or
    "custom" (setup writes {REG}); ``readonly``: the command must never change the
    registry, even on success; ``check(result, ctx) -> problem or None``."""

    name: str
    area: str
    argv: list
    expect: str = "refuse"
    inputs: dict = field(default_factory=dict)
    setup: Callable | None = None
    registry: str = "base"
    readonly: bool = False
    timeout: float = DEFAULT_TIMEOUT_S
    cpu_budget: float | None = None
    memory_mb: float | None = None  # None: the context's limit (a plain analyze's peak + margin)
    check: Callable | None = None
    env: dict = field(default_factory=dict)
    steps: list = field(default_factory=list)  # argv run before (scenarios); must exit 0
    smoke: bool = False
    debug: bool = False  # run with --debug: a traceback is what was asked for
    note: str = ""

    @property
    def category(self) -> str:
        return self.name.split("/", 1)[0]

    @property
    def command(self) -> str:
        return self.name.rsplit("/", 1)[-1]


@dataclass
class Proc:
    argv: list
    exit: int | None
    stdout: str
    stderr: str
    wall_s: float
    cpu_s: float
    peak_mb: float
    timed_out: bool
    mem_killed: bool


@dataclass
class Result:
    case: Case
    proc: Proc
    outcome: str
    flags: list
    detail: str
    registry_before: dict | None = None
    registry_after: dict | None = None
    case_dir: Path | None = None

    def as_json(self) -> dict:
        c, p = self.case, self.proc
        return {"name": c.name, "area": c.area, "category": c.category, "command": c.command,
                "expect": c.expect, "outcome": self.outcome, "flags": self.flags,
                "detail": self.detail, "argv": [a if isinstance(a, str) else repr(a) for a in p.argv],
                "exit": p.exit, "stderr": p.stderr[-4000:], "stdout_tail": p.stdout[-400:],
                "wall_s": round(p.wall_s, 3), "cpu_s": round(p.cpu_s, 3),
                "peak_mb": round(p.peak_mb, 1), "note": c.note}


class Context:
    """Shared state of one suite run: the work directory, the shared inputs (made once,
    lazily, under a lock) and the base registry."""

    def __init__(self, root: Path, seed: int = 0):
        self.root = Path(root)
        self.inputs = self.root / "inputs"
        self.cases = self.root / "cases"
        self.inputs.mkdir(parents=True, exist_ok=True)
        self.cases.mkdir(parents=True, exist_ok=True)
        self.seed = seed
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self.base_registry: Path | None = None  # set by inputs.make_base
        self.baseline_mb: float | None = None   # peak RSS of a plain analyze (inputs.measure_baseline)

    @property
    def memory_limit_mb(self) -> float:
        return max(MEMORY_LIMIT_MB, (self.baseline_mb or 0) + MEMORY_MARGIN_MB)

    def ensure(self, name: str, maker: Callable[[Path], None]) -> Path:
        path = self.inputs / name
        with self._guard:
            lock = self._locks.setdefault(name, threading.Lock())
        with lock:
            if not path.exists() and not path.is_symlink():
                path.parent.mkdir(parents=True, exist_ok=True)
                maker(path)
        return path


def child_env(extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FDI_AUDIT_")}
    env["PATH"] = f"{VENV_BIN}:{env.get('PATH', '/usr/bin:/bin')}"
    env["COLUMNS"] = "200"
    env.pop("VIRTUAL_ENV", None)
    for k, v in (extra or {}).items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def _status_mb(pid: int, key: str) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0.0


def _children(pid: int) -> list[int]:
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def rss_mb(pid: int) -> tuple[float, float]:
    """(peak, now) in MB of the process: its own high-water mark VmHWM plus the resident
    size of its child processes (``--jobs``). Polled, because wait4's ru_maxrss also counts
    the image of the harness that forked it (Linux records the old mm's peak at exec)."""
    kids = sum(_status_mb(c, "VmRSS:") for c in _children(pid))
    return _status_mb(pid, "VmHWM:") + kids, _status_mb(pid, "VmRSS:") + kids


def run_process(argv: list, cwd: Path, env: dict, timeout: float, memory_kill_mb: float = MEMORY_KILL_MB) -> Proc:
    """Run ``argv`` in its own session with stdout/stderr to files; SIGKILL its process
    group at ``timeout`` or beyond ``memory_kill_mb``. Peak RSS polled (``rss_mb``), CPU
    time from wait4."""
    out_path, err_path = cwd / ".stdout", cwd / ".stderr"
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        t0 = time.monotonic()
        proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                stderr=err, start_new_session=True)
    timed_out = mem_killed = False
    status, usage, peak = 0, None, 0.0
    while True:
        high, now = rss_mb(proc.pid)  # before wait4: /proc of a zombie still answers
        peak = max(peak, high)
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        elapsed = time.monotonic() - t0
        if elapsed > timeout or now > memory_kill_mb:
            timed_out, mem_killed = elapsed > timeout, elapsed <= timeout
            kill_group(proc.pid)
            _, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(0.005 if elapsed < 1 else 0.02)
    wall = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    kill_group(proc.pid)  # strays left by the command (none expected)
    return Proc(argv, proc.returncode, out_path.read_bytes().decode("utf-8", "replace"),
                err_path.read_bytes().decode("utf-8", "replace"), wall,
                usage.ru_utime + usage.ru_stime, peak, timed_out, mem_killed)


def kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


# --- registry snapshots ---------------------------------------------------------------
def _digest(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def logical_dump(path: Path, volatile: tuple = ()) -> dict | None:
    """Schema and every row of every table of the SQLite file ``path`` (with its -wal),
    read from a copy so that the original is not touched; None if it is not readable
    SQLite. ``volatile``: column names left out (timestamps). Includes the journal mode
    of the header (another application's file switched to WAL counts as changed)."""
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "copy.sqlite"
        try:
            shutil.copyfile(path, copy)
            wal = Path(str(path) + "-wal")
            if wal.is_file():
                shutil.copyfile(wal, Path(str(copy) + "-wal"))
            header = copy.read_bytes()[:100]
        except OSError:
            return None
        con = sqlite3.connect(copy)
        try:
            master = con.execute("SELECT type, name, tbl_name, sql FROM sqlite_master "
                                 "ORDER BY type, name").fetchall()
            tables = {}
            for kind, name, _tbl, _sql in master:
                if kind != "table" or name.startswith("sqlite_"):
                    continue
                cur = con.execute(f'SELECT * FROM "{name}"')
                cols = [d[0] for d in cur.description]
                keep = [i for i, c in enumerate(cols) if c not in volatile]
                rows = sorted(repr(tuple(r[i] for i in keep)) for r in cur.fetchall())
                tables[name] = {"columns": [cols[i] for i in keep], "rows": rows}
            return {"wal_header": header[18:20] == b"\x02\x02", "master": [list(m) for m in master],
                    "tables": tables}
        except sqlite3.DatabaseError:
            return None
        finally:
            con.close()


def snapshot(path: Path) -> dict:
    p = Path(path)
    if p.is_symlink():
        return {"kind": "symlink", "target": os.readlink(p)}
    if not p.exists():
        return {"kind": "missing"}
    if p.is_dir():
        return {"kind": "dir", "entries": sorted(os.listdir(p))}
    if not p.is_file():
        return {"kind": "special"}
    wal = Path(str(p) + "-wal")
    has_wal = wal.is_file() and wal.stat().st_size > 0  # an empty -wal (and -shm) is no content
    return {"kind": "file", "sha": _digest(p), "wal": _digest(wal) if has_wal else None,
            "dump": logical_dump(p)}


def same_registry(before: dict, after: dict) -> bool:
    """Byte-identical (file and -wal), or logically identical (same schema and rows)."""
    if before["kind"] != after["kind"]:
        return False
    if before["kind"] != "file":
        return before == after
    if before["sha"] == after["sha"] and before["wal"] == after["wal"]:
        return True
    return before["dump"] is not None and before["dump"] == after["dump"]


def registry_change(before: dict, after: dict) -> str:
    if before["kind"] != after["kind"]:
        return f"registry {before['kind']} -> {after['kind']}"
    b, a = before.get("dump"), after.get("dump")
    if b is None or a is None:
        return "registry bytes changed"
    if b["wal_header"] != a["wal_header"]:
        return "registry switched to WAL"
    bt, at = set(b["tables"]), set(a["tables"])
    if bt != at:
        return f"tables {sorted(bt)} -> {sorted(at)}"
    diff = [t for t in at if a["tables"][t] != b["tables"][t]]
    return "rows changed in " + ", ".join(sorted(diff)) if diff else "schema changed"


# --- classification -------------------------------------------------------------------
def stderr_lines(text: str) -> list[str]:
    return [ln.rstrip() for ln in text.splitlines() if ln.strip()]


def is_usage_error(proc: Proc) -> bool:
    return proc.exit == 2 and ("Usage:" in proc.stderr or "Try '" in proc.stderr)


def classify(case: Case, proc: Proc, before: dict | None, after: dict | None,
             check_problem: str | None, memory_limit_mb: float = MEMORY_LIMIT_MB) -> tuple[str, list, str]:
    """(outcome, failure flags, detail) of a finished case."""
    flags, details = [], []
    lines = stderr_lines(proc.stderr)
    both = proc.stderr + proc.stdout
    if proc.timed_out:
        flags.append("hang")
        details.append(f"no exit after {case.timeout:g} s")
    if proc.exit is not None and proc.exit < 0 and not proc.timed_out and not proc.mem_killed:
        flags.append("crash")
        details.append(f"killed by signal {-proc.exit}")
    limit = case.memory_mb or memory_limit_mb
    if proc.peak_mb > limit or proc.mem_killed:
        flags.append("over-memory")
        details.append(f"peak RSS {proc.peak_mb:.0f} MB > {limit:.0f} MB")
    if "Traceback (most recent call last)" in both and not case.debug:
        flags.append("traceback")
    if "internal error" in proc.stderr:
        flags.append("internal-error")
        details.append(next((ln for ln in lines if "internal error" in ln), ""))
    failed = proc.exit != 0
    if before is not None and after is not None and (failed or case.readonly):
        if not same_registry(before, after):
            flags.append("registry-changed")
            details.append(("on failure: " if failed else "by a read-only command: ")
                           + registry_change(before, after))
    finished = not proc.timed_out and not proc.mem_killed and proc.exit is not None and proc.exit >= 0
    if finished and proc.exit == 0 and case.expect == "refuse":
        flags.append("wrongly-accepted")
    if finished and failed and case.expect == "accept":
        flags.append("wrongly-refused")
        details.append((lines or ["(no stderr)"])[-1])
    if check_problem:
        flags.append("check-failed")
        details.append(check_problem)
    usage = finished and is_usage_error(proc)
    if finished and failed and not usage and not case.debug:
        ok_shape = (lines and ERROR_LINE.match(lines[-1])
                    and all(WARNING_LINE.match(ln) for ln in lines[:-1]))
        if not ok_shape:
            flags.append("unclear-stderr")
            if "internal-error" not in flags:
                details.append("stderr: " + " | ".join(lines[:4])[:300] if lines else "empty stderr")
    elif finished and not failed:  # the tool's own lines: "fdi-audit: ..." and "wrote FILE"
        stray = [ln for ln in lines if not ln.startswith(("fdi-audit: ", "wrote "))]
        if stray:
            flags.append("unclear-stderr")
            details.append("stray stderr: " + " | ".join(stray[:3])[:300])
    if case.cpu_budget is not None and proc.cpu_s > case.cpu_budget and "hang" not in flags:
        flags.append("slow")
        details.append(f"{proc.cpu_s:.1f} s CPU > budget {case.cpu_budget:g} s")
    flags = [f for f in FAILURES if f in flags]
    if flags:
        outcome = flags[0]
    elif not failed:
        outcome = "ok-accepted"
    else:
        outcome = "ok-usage" if usage else "ok-refused"
    return outcome, flags, "; ".join(d for d in details if d)


# --- running --------------------------------------------------------------------------
def format_argv(argv: list, where: dict) -> list:
    out = [str(FDI)]
    for a in argv:
        out.append(a.format(**where) if isinstance(a, str) else a)
    return out


def prepare_registry(case: Case, ctx: Context, reg: Path) -> None:
    if case.registry == "base":
        shutil.copyfile(ctx.base_registry, reg)


def run_case(case: Case, ctx: Context, index: int) -> Result:
    """Make the case's files, run its steps and its command, classify."""
    case_dir = ctx.cases / f"{index:04d}"
    if case_dir.exists():
        unfreeze(case_dir)
        shutil.rmtree(case_dir)
    case_dir.mkdir(parents=True)
    for name, maker in case.inputs.items():
        ctx.ensure(name, maker)
    reg = case_dir / "reg.sqlite"
    prepare_registry(case, ctx, reg)
    where = {"IN": str(ctx.inputs), "CASE": str(case_dir), "REG": str(reg)}
    env = child_env({"FDI_AUDIT_REGISTRY": str(reg),
                     **{k: (v.format(**where) if isinstance(v, str) else v) for k, v in case.env.items()}})
    for step in case.steps:
        proc = run_process(format_argv(step, where), case_dir, env, max(case.timeout, 120))
        if proc.exit != 0:
            fake = Proc(proc.argv, proc.exit, proc.stdout, proc.stderr, proc.wall_s, proc.cpu_s,
                        proc.peak_mb, proc.timed_out, proc.mem_killed)
            return Result(case, fake, "setup-failed", ["setup-failed"],
                          f"step {' '.join(map(str, step))} exited {proc.exit}: "
                          + " | ".join(stderr_lines(proc.stderr)[-2:]), case_dir=case_dir)
    cleanup = case.setup(case_dir, ctx) if case.setup else None
    before = snapshot(reg)
    argv = format_argv(case.argv, where)
    try:
        proc = run_process(argv, case_dir, env, case.timeout)
    finally:
        if callable(cleanup):
            cleanup()
    after = snapshot(reg)
    problem = None
    if case.check is not None and not proc.timed_out:
        try:
            problem = case.check(proc, {"case_dir": case_dir, "reg": reg, "ctx": ctx})
        except Exception as err:  # a check that cannot read the output is a failed check
            problem = f"check raised {type(err).__name__}: {err}"
    outcome, flags, detail = classify(case, proc, before, after, problem, ctx.memory_limit_mb)
    unfreeze(case_dir)
    return Result(case, proc, outcome, flags, detail, before, after, case_dir)


def unfreeze(path: Path) -> None:
    """Undo ``chattr +i`` set by a read-only registry case, so the directory can be removed."""
    for p in Path(path).glob("*"):
        if p.is_file() and not p.is_symlink():
            subprocess.run(["chattr", "-i", str(p)], stderr=subprocess.DEVNULL, check=False)


def run_all(cases: list[Case], ctx: Context, jobs: int = 2,
            progress: Callable[[Result, int, int], None] | None = None,
            confirm_hangs: bool = True) -> list[Result]:
    """Run ``cases`` on ``jobs`` threads (each runs one subprocess at a time), then (if
    ``confirm_hangs``) run every hang again, to tell a hang from a machine too loaded to
    finish in time."""
    from concurrent.futures import ThreadPoolExecutor

    results: list[Result | None] = [None] * len(cases)
    done = [0]
    lock = threading.Lock()

    def one(i: int) -> None:
        res = run_case(cases[i], ctx, i)
        results[i] = res
        with lock:
            done[0] += 1
            if progress:
                progress(res, done[0], len(cases))

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(one, range(len(cases))))
    for i, res in enumerate(results):
        if confirm_hangs and res is not None and "hang" in res.flags:
            again = run_case(cases[i], ctx, i)
            if "hang" not in again.flags:
                again.detail = (again.detail + "; " if again.detail else "") + "hung once under load"
            results[i] = again
    return [r for r in results if r is not None]


# --- checks shared by the case modules ------------------------------------------------
DEVICES = {"full": (1, 7), "null": (1, 3), "zero": (1, 5), "urandom": (1, 9)}


def device_node(name: str, kind: str = "full") -> Callable:
    """A setup: a character device like /dev/<kind> at {CASE}/name. Never the system's
    own: a command that replaces its output file by a rename would destroy it (as root)."""
    major, minor = DEVICES[kind]

    def setup(case_dir: Path, ctx) -> None:
        os.mknod(case_dir / name, 0o666 | stat.S_IFCHR, os.makedev(major, minor))
    return setup


def device_link(name: str, kind: str) -> Callable:
    """A setup: {CASE}/name a symlink to a private /dev/<kind> node in the case directory
    (SQLite, for one, writes its journal beside the link's target)."""
    node = device_node(f"dev-{kind}", kind)

    def setup(case_dir: Path, ctx) -> None:
        node(case_dir, ctx)
        os.symlink(f"dev-{kind}", case_dir / name)
    return setup


def device_kept(name: str) -> Callable:
    """A check: the output path that was a character device still is one."""
    def check(proc: Proc, where) -> str | None:
        p = Path(where["case_dir"]) / name
        if not p.exists() and not p.is_symlink():
            return f"the character device {name} was deleted"
        if not stat.S_ISCHR(os.lstat(p).st_mode):
            return f"the character device {name} was replaced by a regular file (output written by rename)"
        return None
    return check



def json_stdout(proc: Proc):
    return json.loads(proc.stdout)


def check_json_if_ok(proc: Proc, _where) -> str | None:
    """An accepted ``--json`` run prints valid JSON."""
    if proc.exit != 0:
        return None
    try:
        json_stdout(proc)
    except ValueError as err:
        return f"--json output is not JSON ({err})"
    return None
