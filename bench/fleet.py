"""A fleet audit on this machine (issue 18; run by hand).

    python bench/fleet.py                          # 2 000 logs of 60 s, 1 and 2 local workers
    python bench/fleet.py --logs 10000             # the large fleet
    python bench/fleet.py --registry postgresql+psycopg://fdi@127.0.0.1:5432/{name}
    python bench/fleet.py --kill-worker 20         # SIGKILL one worker 20 s into the 2-worker audit
    python bench/fleet.py --logs 4 --robots 4 --seconds 3600 --costs   # per-log costs of one-hour logs

The fleet: ``--robots`` servos drawn at random (``sim.random_plants``), each with two faults
drawn as a change of a random physical parameter; each log is one robot's recording of
``--seconds`` s on some day (``sim.realistic``: continuous time, Coulomb friction,
saturation, an encoder, an operational command, 1 % clock jitter and 0.1 % dropped
samples): nominal throughout, or (one log in three) nominal then one of its faults from a
random instant. Logs start at their day's wall-clock time; half of the
robots record MCAP (JSON), half CSV. Generated once into ``--dir`` (kept).

Then: a sequential ``analyze`` of every log in the audit's order (start time, then path)
into a SQLite registry (the reference), and ``fdi-audit audit --scheduler local`` with 1
and 2 workers, each in a subprocess into a fresh registry (SQLite, or ``--registry``, whose
``{name}`` is replaced by a fresh database name on the same server). Each audited registry
is compared with the reference (clusters, counts, means and covariances within 1e-12,
runs and segments exactly). Reported: logs/s of each audit overall (wall time of the command,
the cluster's start and the probes included) and from its first log analysed to its last
(the rate a long audit runs at: the speed-up of 2 workers over 1 is of this rate),
samples/s, and the peak RSS of the client and of the largest worker (psutil, sampled every
0.1 s).

``--costs`` measures instead, in this process, the CPU time of each part of a log's audit
(min of 3): its probe and its stage 1 (on a worker), its write (on the client, in one
transaction with the others), and estimates from them the hours an audit of 10 000 such
logs takes on N workers: the workers' share divided by N, or the client's part, which
does not divide, whichever is longer."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from fdi_audit.registry import Registry
from fdi_audit.registry.repository import export_data
from fdi_audit.sim.faults import Condition
from fdi_audit.sim.random_plants import draw_faults, draw_plant
from fdi_audit.sim.realistic import simulate_realistic

SAMPLE_TIME = 0.02
DAY = 86_400.0
EPOCH = 1_780_000_000.0  # 2026-05-28, the first day of the fleet [s since 1970]
TOLERANCE = 1e-12


def generate(folder: Path, logs: int, robots: int, seconds: float, seed: int) -> list[Path]:
    """Write the fleet into ``folder`` (skipped if it holds it already); the log paths."""
    from fdi_audit.logs.writers import write_csv, write_mcap

    folder.mkdir(parents=True, exist_ok=True)
    done = folder / "fleet.json"
    spec = {"logs": logs, "robots": robots, "seconds": seconds, "seed": seed}
    paths = [folder / f"robot{k % robots:03d}" / f"day{k // robots:04d}.{'mcap' if k % robots % 2 else 'csv'}"
             for k in range(logs)]
    if done.exists() and json.loads(done.read_text()) == spec:
        return paths
    rng = np.random.default_rng([seed, 18])
    fleet = []
    for _ in range(robots):
        base = draw_plant("servo", rng, SAMPLE_TIME)
        fleet.append((base, draw_faults("servo", base, rng, SAMPLE_TIME, count=2)))
    for k, path in enumerate(paths):
        base, faults = fleet[k % robots]
        if rng.random() < 1 / 3:
            at = float(rng.uniform(0.3, 0.7) * seconds)
            fault = faults[rng.integers(len(faults))]
            schedule = [Condition("nominal", (), at), Condition(fault.name, fault.overrides, seconds - at)]
        else:
            schedule = [Condition("nominal", (), seconds)]
        sim = simulate_realistic(schedule, seed=int(rng.integers(2**31)), sample_time=SAMPLE_TIME, snr_db=40,
                                 jitter=0.01, drop=0.001, base=base)
        start = EPOCH + (k // robots) * DAY + float(rng.uniform(0, 8 * 3600))
        path.parent.mkdir(exist_ok=True)
        (write_mcap if path.suffix == ".mcap" else write_csv)(path, start + sim.t, sim.u, sim.y)
        if k % 200 == 199:
            print(f"  generated {k + 1}/{logs}", file=sys.stderr)
    done.write_text(json.dumps(spec))
    return paths


def comparable(data: dict) -> list:
    """An export without what differs between equal registries: times and cluster uids."""
    drop = {"created_at", "updated_at", "analysed_at", "uid"}

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if k not in drop}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    return clean(data["systems"])


def differences(a, b, where: str = "") -> list[str]:
    """Where ``a`` and ``b`` differ (floats by more than TOLERANCE, relative)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a.keys() ^ b.keys())}"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} against {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if abs(a - b) <= TOLERANCE * max(1.0, abs(a), abs(b)) else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def exported(url: str) -> dict:
    with Registry(url, read_only=True) as reg, reg.session() as s:
        return export_data(s)


class PeakMemory:
    """Peak RSS [bytes] of a process (the client) and of the largest of its descendants
    (the nannies' workers), sampled every 0.1 s in a thread."""

    def __init__(self, pid: int):
        import psutil

        self.process, self.client, self.worker = psutil.Process(pid), 0, 0
        self.running = True
        self.thread = threading.Thread(target=self.sample, daemon=True)
        self.thread.start()

    def sample(self) -> None:
        import psutil

        while self.running:
            try:
                self.client = max(self.client, self.process.memory_info().rss)
                for child in self.process.children(recursive=True):
                    self.worker = max(self.worker, child.memory_info().rss)
            except psutil.Error:
                pass
            time.sleep(0.1)

    def stop(self) -> None:
        self.running = False
        self.thread.join()


def run_audit(folder: Path, registry: str, workers: int, kill_after: float | None = None) -> dict:
    """``fdi-audit audit FOLDER --scheduler local --workers N --json`` in a subprocess: its
    summary, wall time, peak memory and, with ``kill_after``, the pid killed."""
    import psutil

    cmd = [sys.executable, "-m", "fdi_audit", "audit", str(folder), "--scheduler", "local", "--workers",
           str(workers), "--registry", registry, "--json"]
    began = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = PeakMemory(proc.pid)
    killed = None
    if kill_after is not None:
        time.sleep(kill_after)
        workers_now = [c for c in psutil.Process(proc.pid).children(recursive=True)  # the nannies' processes
                       if "spawn_main" in " ".join(c.cmdline()) and "resource_tracker" not in " ".join(c.cmdline())]
        if workers_now:
            killed = workers_now[0].pid
            os.kill(killed, signal.SIGKILL)
    out, err = proc.communicate()
    wall = time.perf_counter() - began
    peak.stop()
    lines = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    summary = next((x for x in lines if x.get("event") == "summary"), None)
    if summary is None:
        raise SystemExit(f"the audit failed (exit {proc.returncode}): {err.strip()[-2000:]}")
    stage1 = [x for x in lines if x.get("phase") == "stage1"]
    steady = ((len(stage1) - 1) / (stage1[-1]["elapsed"] - stage1[0]["elapsed"])
              if len(stage1) > 1 and stage1[-1]["elapsed"] > stage1[0]["elapsed"] else float("nan"))
    return {"summary": summary, "wall": wall, "client_rss": peak.client, "worker_rss": peak.worker,
            "killed": killed, "steady": steady, "exit": proc.returncode}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=2000)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=100_000)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "fdi-fleet")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--registry", default=None,
                    help="URL of the audited registries, {name} replaced by a fresh database name "
                         "(PostgreSQL: the database is created); default: SQLite files in --dir")
    ap.add_argument("--kill-worker", type=float, default=None, metavar="SECONDS",
                    help="SIGKILL one worker this long into the audit with the most workers")
    ap.add_argument("--costs", action="store_true", help="measure the per-log costs instead (see above)")
    args = ap.parse_args(argv)

    t = time.perf_counter()
    paths = generate(args.dir / f"logs-{args.logs}", args.logs, args.robots, args.seconds, args.seed)
    print(f"fleet: {len(paths)} logs of {args.seconds:g} s from {args.robots} random servos in "
          f"{args.dir / f'logs-{args.logs}'} ({time.perf_counter() - t:.0f} s)")

    from fdi_audit import analyze
    from fdi_audit.analysis import Selectors
    from fdi_audit.fleet.tasks import probe  # the start times, as the audit orders by them

    if args.costs:
        return print_costs([str(p) for p in paths])

    reference = args.dir / f"reference-{args.logs}.sqlite"
    if not reference.exists():
        t = time.perf_counter()
        starts = {str(p): probe(str(p), Selectors()).start for p in paths}
        order = sorted(starts, key=lambda p: (starts[p], p))
        partial = reference.with_suffix(".partial")
        partial.unlink(missing_ok=True)
        analyze(order, registry=str(partial))
        partial.rename(reference)
        print(f"reference: a sequential analyze of the {len(order)} logs in start-time order into "
              f"{reference} ({time.perf_counter() - t:.0f} s)")
    want = comparable(exported(str(reference)))

    rates = {}
    for workers in args.workers:
        name = f"fleet_{args.logs}_{workers}w_{os.getpid()}"
        url = (args.registry.format(name=name) if args.registry else str(args.dir / f"{name}.sqlite"))
        if args.registry and url.startswith("postgresql"):
            create_database(url)
        kill = args.kill_worker if workers == max(args.workers) else None
        r = run_audit(args.dir / f"logs-{args.logs}", url, workers, kill)
        s = r["summary"]
        diff = differences(want, comparable(exported(url)))
        rates[workers] = r["steady"]
        print(f"{workers} worker(s): {s['analysed']} analysed, {s['failed']} failed, {s['stored']} stored before "
              f"in {r['wall']:.1f} s wall ({s['elapsed']:.1f} s in the audit): {s['analysed'] / r['wall']:.1f} logs/s "
              f"overall, {r['steady']:.1f} logs/s from the first log analysed to the last, "
              f"{s['samples'] / s['elapsed'] / 1e6:.2f} M samples/s; peak RSS client {r['client_rss'] / 2**20:.0f} MB, "
              f"largest worker {r['worker_rss'] / 2**20:.0f} MB"
              + (f"; killed worker pid {r['killed']}" if r["killed"] else "")
              + f"; registry {'EQUAL to' if not diff else 'DIFFERS from'} the sequential run"
              + ("" if not diff else f" ({len(diff)} differences, first: {diff[:3]})"))
    if 1 in rates and len(rates) > 1:
        most = max(rates)
        print(f"speed-up of {most} workers over 1 (logs/s from the first log analysed to the last): "
              f"{rates[most] / rates[1]:.2f}x")


def cpu(fn, repeat: int = 3) -> tuple[float, object]:
    """(least CPU seconds of ``repeat`` calls of ``fn``, its result)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def print_costs(paths: list[str]) -> None:
    from fdi_audit import Config
    from fdi_audit.analysis import Selectors
    from fdi_audit.fleet.tasks import probe, stage1_task
    from fdi_audit.registry.persist import store

    cfg, sel = Config(), Selectors()
    probes, stage1s, results = [], [], []
    for p in paths:
        probes.append(cpu(lambda: probe(p, sel))[0])
        t, r = cpu(lambda: stage1_task(p, sel, cfg))
        stage1s.append(t)
        results.append(r)
        print(f"{Path(p).name}: {len(r.log)} samples, probe {probes[-1] * 1e3:.0f} ms, stage 1 {t:.3f} s "
              f"({len(r.log) / t / 1e6:.2f} M samples/s)")
    with tempfile.TemporaryDirectory() as d:
        fresh = [Registry(str(Path(d) / f"costs{i}.sqlite")) for i in range(3)]  # created before the clock
        writes = cpu(lambda: store(fresh.pop(), "default", cfg, sel, results))[0] / len(results)
    worker, client = float(np.mean(probes) + np.mean(stage1s)), writes
    print(f"per log: {worker:.3f} s on a worker, {client:.3f} s on the client (SQLite, {len(results)} logs a "
          f"transaction)")
    for n in (1, 2, 8, 32):
        hours = max(10_000 * worker / n, 10_000 * client) / 3600
        print(f"10 000 such logs on {n:2d} workers: {hours:.2f} h "
              f"({'the client' if 10_000 * client > 10_000 * worker / n else 'the workers'} bound)")


def create_database(url: str) -> None:
    """CREATE DATABASE for the PostgreSQL ``url`` (through its server's postgres database)."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    u = make_url(url)
    engine = create_engine(u.set(database="postgres"), isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{u.database}"'))
    engine.dispose()


if __name__ == "__main__":
    main()
