"""SIGKILL during analyze: each run is killed at a random moment (uniform over the whole
run, or just as the registry's write-ahead log grows, i.e. during the registry write),
then the registry must open, pass ``PRAGMA integrity_check`` and the consistency checks,
and hold either the state before the run or the state after a complete run."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .consistency import normalized_dump, problems
from .harness import FDI, child_env, kill_group, run_process


@dataclass
class Kill:
    index: int
    scenario: str      # "existing" (base registry + a new log) or "fresh" (no registry yet)
    mode: str          # "uniform" or "write"
    delay_s: float     # after the start (uniform) or after the WAL grew (write)
    killed: bool       # False: the run finished before the kill
    wal_grew: bool     # the registry's WAL had grown when the kill landed
    state: str         # "before", "after", "partial" or "unreadable"
    opens: bool        # `fdi-audit runs` works on it afterwards
    problems: list = field(default_factory=list)
    recovered: bool | None = None  # for some: analysing again gives the complete state

    @property
    def bad(self) -> bool:
        return self.state in ("partial", "unreadable") or bool(self.problems) or not self.opens \
            or self.recovered is False


def _wal(reg: Path) -> Path:
    return Path(str(reg) + "-wal")


def _wal_size(reg: Path) -> int:
    try:
        return _wal(reg).stat().st_size
    except OSError:
        return -1


class Scenario:
    """A registry before, the analyze command, and the registry after a complete run."""

    def __init__(self, name: str, root: Path, before: Path | None, argv_tail: list[str]):
        self.name, self.root, self.before, self.argv_tail = name, root, before, argv_tail
        self.root.mkdir(parents=True, exist_ok=True)
        self.before_dump = normalized_dump(before) if before else None
        if before is None:  # "before" is also a registry with the schema and nothing in it
            empty = self.fresh_registry(self.root / "empty.sqlite")
            run_process([str(FDI), "db", "upgrade", "--registry", str(empty)], self.root, child_env(), 120)
            self.empty_dump = normalized_dump(empty)
        ref = self.root / "reference.sqlite"
        reg = self.fresh_registry(ref)
        t0 = time.monotonic()
        proc = run_process(self.argv(reg), self.root, child_env(), 900, memory_kill_mb=float("inf"))
        self.duration = time.monotonic() - t0
        if proc.exit != 0:
            raise RuntimeError(f"reference run failed: {proc.stderr[-400:]}")
        self.after_dump = normalized_dump(reg)
        self.reference_problems = set(problems(reg))
        again = self.fresh_registry(self.root / "reference2.sqlite")
        run_process(self.argv(again), self.root, child_env(), 300)
        self.deterministic = normalized_dump(again) == self.after_dump

    def fresh_registry(self, reg: Path) -> Path:
        for p in (reg, _wal(reg), Path(str(reg) + "-shm")):
            p.unlink(missing_ok=True)
        if self.before is not None:
            shutil.copyfile(self.before, reg)
        return reg

    def argv(self, reg: Path) -> list[str]:
        return [str(FDI), "analyze", *self.argv_tail, "--registry", str(reg), "-q"]

    def state_of(self, reg: Path) -> str:
        dump = normalized_dump(reg)
        if isinstance(dump, dict) and dump.get("unreadable"):
            return "unreadable"
        if dump == self.after_dump:
            return "after"  # ({} above: a file with no tables yet, as the first open leaves it)
        if dump == self.before_dump or (self.before is None and dump in ({}, self.empty_dump)):
            return "before"
        if not self.deterministic and self.before is not None and dump is not None:
            return "after?"  # the complete state is not reproducible: judged by the checks only
        return "partial"


def kill_once(sc: Scenario, index: int, mode: str, rng: random.Random, recover: bool) -> Kill:
    reg = sc.fresh_registry(sc.root / f"kill-{index:03d}.sqlite")
    start_wal = _wal_size(reg)
    with open(os.devnull, "wb") as null:
        t0 = time.monotonic()
        proc = subprocess.Popen(sc.argv(reg), cwd=sc.root, env=child_env(), stdin=subprocess.DEVNULL,
                                stdout=null, stderr=null, start_new_session=True)
    killed, wal_grew = False, False
    if mode == "uniform":
        delay = rng.uniform(0.05, 1.1 * sc.duration)
        deadline = t0 + delay
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.002)
    else:  # the k-th growth of the WAL (the schema, then the run's pages and its commit), then a few ms
        delay = rng.uniform(0.0, 0.004)
        want = rng.choice([1, 2, 3, 4] if sc.before is None else [1, 2, 3])
        seen, last = 0, start_wal
        limit = t0 + 3 * sc.duration + 30
        while proc.poll() is None and time.monotonic() < limit:
            size = _wal_size(reg)
            if size != last and size > 0:
                seen, last = seen + 1, size
                if seen >= want:
                    break
            time.sleep(0.0003)
        time.sleep(delay)
    if proc.poll() is None:
        wal_grew = _wal_size(reg) > max(start_wal, 0)
        kill_group(proc.pid)
        killed = True
    proc.wait()
    found = [p for p in problems(reg) if p not in sc.reference_problems]
    state = sc.state_of(reg)
    opens = run_process([str(FDI), "runs", "--registry", str(reg)], sc.root, child_env(), 60).exit == 0
    kill = Kill(index, sc.name, mode, round(delay, 4), killed, wal_grew, state, opens, found)
    if kill.bad:  # kept for a look
        for p in (reg, _wal(reg)):
            if p.exists():
                shutil.copyfile(p, sc.root / ("bad-" + p.name))
    if recover and opens:
        run_process(sc.argv(reg), sc.root, child_env(), 300)
        kill.recovered = sc.state_of(reg) in ("after", "after?") and not problems(reg)
    for p in (reg, _wal(reg), Path(str(reg) + "-shm")):
        p.unlink(missing_ok=True)
    return kill


def run_kills(root: Path, base_registry: Path, new_log: Path, first_log: Path, kills: int = 60,
              fresh_share: float = 0.2, write_share: float = 0.35, seed: int = 0, progress=None) -> dict:
    """At least ``kills`` SIGKILLs of analyze that landed while it ran: a share on a fresh
    registry (no file yet), the rest on the base registry; a share aimed at the write."""
    rng = random.Random(seed)
    existing = Scenario("existing", root / "existing", base_registry, [str(new_log)])
    fresh = Scenario("fresh", root / "fresh", None, [str(first_log)])
    out: list[Kill] = []
    attempts = 0
    while sum(k.killed for k in out) < kills and attempts < 3 * kills:
        sc = fresh if rng.random() < fresh_share else existing
        mode = "write" if rng.random() < write_share else "uniform"
        k = kill_once(sc, attempts, mode, rng, recover=attempts % 10 == 0)
        out.append(k)
        attempts += 1
        if progress:
            progress(k, sum(x.killed for x in out), kills)
    killed = [k for k in out if k.killed]
    return {
        "kills": len(killed), "attempts": len(out),
        "finished_before_kill": len(out) - len(killed),
        "aimed_at_write": sum(k.mode == "write" for k in killed),
        "after_write_began": sum(k.wal_grew for k in killed),
        "states": {s: sum(k.state == s for k in killed) for s in ("before", "after", "after?", "partial", "unreadable")},
        "corrupt_or_partial": sum(k.bad for k in killed),
        "not_opening": sum(not k.opens for k in killed),
        "recovery_failures": sum(k.recovered is False for k in killed),
        "reference": {sc.name: {"duration_s": round(sc.duration, 2), "deterministic": sc.deterministic,
                                "own_problems": sorted(sc.reference_problems)} for sc in (existing, fresh)},
        "runs": [asdict(k) for k in out],
    }
