"""Stage-1 speed, side by side in one run (by hand, never in the tests):

    python bench/speed.py [--samples 1000000 10000000] [--peers 20000]

- stage 1 (the C extension fdi_audit.stage1._stage1; default and paper presets; on the first
  --samples size also the rls, els, sriv and kalman estimators and the default preset with
  the plots' trace) on simulated logs of --samples samples, CPU time, min of 3;
- filterpy (KalmanFilter stepped per sample), padasip and statsmodels RecursiveLS if
  installed (skipped otherwise), on --peers samples;
- peak RSS (ru_maxrss) of a child process that runs stage 1 on the largest log;
- with --end-to-end N: a CSV of N samples (the same tiled log, t = k 0.02 s, floats in
  repr form), numpy.loadtxt on it, reading it alone (the streamed reader into a sink that
  drops the samples), and `fdi-audit analyze FILE --json` as a subprocess with a fresh
  --registry (default and paper preset; and two logs): wall time and peak
  RSS of the child (/usr/bin/time -v: the largest process of the tree).

The logs: the servo simulator's four conditions (nominal, a, b, c; 40 dB SNR), 80 000
samples, tiled to the requested length (every tile boundary is another change)."""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

def make_log(samples: int) -> tuple[np.ndarray, np.ndarray]:
    from fdi_audit.sim import parse_schedule, simulate

    r = simulate(parse_schedule("nominal:400,a:400,b:400,c:400"), seed=1, snr_db=40)
    return np.resize(r.u, samples), np.resize(r.y, samples)  # tiled, one allocation each


def rate(fn, samples: int, repeat: int = 1) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return samples / best


def bench_stage1(u, y, preset: str, repeat: int = 3, estimator: str | None = None, trace: bool = False) -> tuple:
    """(what, samples, samples/s) of stage 1 on (u, y) (the preset's estimator
    or ``estimator``; with the plots' trace when ``trace``): the CPU time of this process,
    min of ``repeat`` (fairer than wall time on a loaded machine)."""
    from fdi_audit.config import load_config
    from fdi_audit.stage1 import ZoneTracker, default_every

    cfg = load_config(preset=preset)
    if estimator:
        cfg = cfg.with_overrides("estimator", name=estimator)
    every = default_every(len(u)) if trace else 0
    best = np.inf
    for _ in range(repeat):
        t = time.process_time()
        ZoneTracker(cfg, every).feed(u, y).finish()
        best = min(best, time.process_time() - t)
    what = f"stage 1, {preset} preset" + (f", {estimator}" if estimator else "") + (", traced" if trace else "")
    return what, len(u), len(u) / best


def bench_filterpy(u, y) -> float | None:
    try:
        from filterpy.kalman import KalmanFilter
    except ImportError:
        return None
    from fdi_audit.stage1.regressor import regressor_matrix

    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)

    def run():
        kf = KalmanFilter(dim_x=4, dim_z=1)
        kf.P *= 1000.0
        kf.R = np.eye(1)
        for phi, yk in zip(Phi, Y):
            kf.predict()
            kf.update(np.array([[yk]]), H=phi.reshape(1, -1))
    return rate(run, len(Y))


def bench_padasip(u, y) -> float | None:
    try:
        import padasip as pa
    except ImportError:
        return None
    from fdi_audit.stage1.regressor import regressor_matrix

    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    return rate(lambda: pa.filters.FilterRLS(4, mu=1.0, w="zeros").run(Y, Phi), len(Y))


def bench_statsmodels(u, y) -> float | None:
    try:
        from statsmodels.regression.recursive_ls import RecursiveLS
    except ImportError:
        return None
    from fdi_audit.stage1.regressor import regressor_matrix

    Phi, Y, _ = regressor_matrix(u, y, 2, 2, 1)
    return rate(lambda: RecursiveLS(Y, Phi).fit(), len(Y))


def child_rss(samples: int, preset: str) -> dict:
    """Run stage 1 on a fresh log in this process; report rate and peak RSS."""
    from fdi_audit.config import load_config
    from fdi_audit.stage1 import run_stage1

    u, y = make_log(samples)
    cfg = load_config(preset=preset)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    sps = rate(lambda: run_stage1(u, y, cfg), samples)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"samples": samples, "preset": preset, "samples_per_s": sps,
            "peak_rss_mb": peak / 1024, "rss_before_stage1_mb": before / 1024,
            "input_arrays_mb": (u.nbytes + y.nbytes) / 2**20}


def write_big_csv(path: str, samples: int) -> None:
    """The tiled simulated log as a CSV with header t,u,y (``logs.write_csv``'s format)."""
    u, y = make_log(samples)
    step = 1_000_000
    with open(path, "w") as f:
        f.write("t,u,y\n")
        for a in range(0, samples, step):
            t = (np.arange(a, min(a + step, samples)) * 0.02).tolist()
            f.writelines(f"{tk!r},{uk!r},{yk!r}\n" for tk, uk, yk in
                         zip(t, u[a:a + step].tolist(), y[a:a + step].tolist()))


def timed_child(argv: list[str]) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MB of the largest process, stdout) of ``argv``."""
    t = time.perf_counter()
    out = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True)
    wall = time.perf_counter() - t
    if out.returncode:
        raise RuntimeError(f"{argv} failed: {out.stderr[-2000:]}")
    rss = next(int(line.split()[-1]) for line in out.stderr.splitlines()
               if "Maximum resident set size" in line)
    return wall, rss / 1024, out.stdout


def read_only(path: str) -> None:
    """Stream ``path`` through the CSV reader into a sink that drops the samples."""
    from fdi_audit.logs.reader import stream_csv
    from fdi_audit.logs.align import NullSink

    stream_csv(path, NullSink)


def stages(path: str, preset: str) -> None:
    """Print the seconds of: streamed read + stage 1 alone, stage 2 alone on its stretches,
    and both together as ``analyze`` runs them (stage 2 in a thread beside stage 1), JSON."""
    from fdi_audit.analysis import PieceStage1, analyze
    from fdi_audit.stage2 import DecisionDirectedClusterer
    from fdi_audit.config import load_config
    from fdi_audit.logs import stream_log
    from fdi_audit.stage2 import classify

    cfg = load_config(preset=preset)
    t = time.perf_counter()
    stretches = stream_log(path, lambda: PieceStage1(cfg, path))[1].finish().stretches
    t1 = time.perf_counter()
    classify([stretches], DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))
    t2 = time.perf_counter()
    del stretches
    analyze([path], cfg)
    t3 = time.perf_counter()
    print(json.dumps({"stage1": t1 - t, "stage2": t2 - t1, "together": t3 - t2}))


def bench_end_to_end(samples: int, repeat: int = 3) -> None:
    """End-to-end analyze of a CSV of ``samples`` samples against numpy.loadtxt reading it,
    alternating the two ``repeat`` times (this machine's speed drifts by 10-20 %)."""
    here = os.path.dirname(os.path.abspath(__file__))
    cli = [sys.executable, "-m", "fdi_audit"]
    with tempfile.TemporaryDirectory() as tmp:
        paths = [os.path.join(tmp, f"log{i}.csv") for i in (1, 2)]
        write_big_csv(paths[0], samples)
        with open(paths[0], "rb") as src, open(paths[1], "wb") as dst:  # same samples,
            src.readline()                                             # another sha256
            dst.write(b"t,u,y \n")
            shutil.copyfileobj(src, dst)
        size = os.path.getsize(paths[0]) / 2**20
        loadtxt = [sys.executable, "-c", "import sys, numpy; numpy.loadtxt(sys.argv[1], "
                   "delimiter=',', skiprows=1)", paths[0]]
        runs: dict[str, list[tuple[float, float]]] = {}
        for i in range(repeat):
            runs.setdefault("numpy.loadtxt (read only)", []).append(timed_child(loadtxt)[:2])
            for preset in ("paper", "default"):
                reg = os.path.join(tmp, f"{preset}{i}.sqlite")  # a new registry each time
                wall, rss, out = timed_child([*cli, "analyze", paths[0], "--json", "--registry", reg,
                                              "--preset", preset])
                segments = len(json.loads(out)["logs"][0]["segments"])
                runs.setdefault(f"fdi-audit analyze --json, {preset} preset ({segments} segments)",
                                []).append((wall, rss))
        reader = [sys.executable, "-c", f"import sys; sys.path.insert(0, {here!r}); "
                  "import speed; speed.read_only(sys.argv[1])", paths[0]]
        runs["fdi-audit CSV reader (read only, streamed)"] = [timed_child(reader)[:2]]
        for preset in ("paper", "default"):
            info = json.loads(timed_child([sys.executable, "-c", f"import sys; sys.path.insert(0, "
                                           f"{here!r}); import speed; speed.stages(sys.argv[1], "
                                           f"{preset!r})", paths[0]])[2])
            runs[f"  in-process, {preset}: read + stage 1 alone"] = [(info["stage1"], None)]
            runs[f"  in-process, {preset}: stage 2 alone"] = [(info["stage2"], None)]
            runs[f"  in-process, {preset}: both, stage 2 beside stage 1"] = [(info["together"], None)]
        runs["fdi-audit analyze 2 logs, paper preset"] = [
            timed_child([*cli, "analyze", *paths, "--json", "--registry", os.path.join(tmp, "two.sqlite"),
                         "--preset", "paper"])[:2]]
    print(f"end to end, CSV of {samples} samples ({size:.0f} MB), {os.cpu_count()} CPUs; "
          f"median (min-max) of {repeat} alternating runs where there are several")
    print(f"{'what':62s} {'seconds':>18s} {'peak RSS MB':>12s}")
    for name, results in runs.items():
        walls = sorted(w for w, _ in results)
        rss = max((r for _, r in results if r is not None), default=None)
        spread = f" ({walls[0]:.2f}-{walls[-1]:.2f})" if len(walls) > 1 else ""
        print(f"{name:62s} {float(np.median(walls)):6.2f}{spread:>12s} "
              f"{'' if rss is None else f'{rss:12.0f}':>12s}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[1_000_000, 10_000_000])
    ap.add_argument("--peers", type=int, default=20_000, help="samples for the per-sample peers (filterpy, ...)")
    ap.add_argument("--end-to-end", type=int, metavar="SAMPLES",
                    help="only the end-to-end CSV analyze against numpy.loadtxt, on SAMPLES")
    ap.add_argument("--child", nargs=2, metavar=("SAMPLES", "PRESET"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child_rss(int(args.child[0]), args.child[1])))
        return
    if args.end_to_end:
        bench_end_to_end(args.end_to_end)
        return
    rows = []
    small_u, small_y = make_log(args.peers)
    for name, fn in (("filterpy KalmanFilter per sample", bench_filterpy), ("padasip FilterRLS", bench_padasip),
                     ("statsmodels RecursiveLS.filter", bench_statsmodels)):
        r = fn(small_u, small_y)
        rows.append((name, args.peers, r))
    for n in args.samples:
        u, y = make_log(n)
        for preset in ("default", "paper"):
            rows.append(bench_stage1(u, y, preset))
        if n == args.samples[0]:  # the other estimators and the plots' trace, on the first size
            rows += [bench_stage1(u, y, "default", estimator=e) for e in ("rls", "els", "sriv", "kalman")]
            rows.append(bench_stage1(u, y, "default", trace=True))
        del u, y
    print(f"{'what':55s} {'samples':>10s} {'samples/s':>12s}")
    for name, n, r in rows:
        print(f"{name:55s} {n:>10d} {'' if r is None else f'{r:12,.0f}':>12s}")
    biggest = max(args.samples)
    for preset in ("paper", "default"):
        out = subprocess.run([sys.executable, __file__, "--child", str(biggest), preset],
                             capture_output=True, text=True, check=True)
        info = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"child process, stage 1, {preset} preset, {biggest} samples: "
              f"{info['samples_per_s']:,.0f} samples/s, peak RSS {info['peak_rss_mb']:.0f} MB "
              f"(of which the u, y arrays {info['input_arrays_mb']:.0f} MB; "
              f"{info['rss_before_stage1_mb']:.0f} MB before stage 1)")


if __name__ == "__main__":
    main()
