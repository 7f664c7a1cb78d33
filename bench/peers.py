"""fdi-audit against peer methods on the same simulated logs (run by hand, never in the tests).

    pip install ruptures river statsmodels scikit-learn
    python bench/peers.py --seeds 20 --snr 50 40 30 20 --plants servo msd [--jobs 2]

Every log follows bench/accuracy.py's schedule: nominal, two shuffled faults, nominal, the
third fault, the first fault again (30 s each; the shuffle is seeded exactly as there), on the
servo (0.02 s) and on the mass-spring-damper (0.05 s).

Detection. Each method yields alarm samples. A change counts as detected by the first alarm
in [change, change + 10 s) (offline change-point methods: [change - 2 s, change + 10 s), and
their delay is |estimated change - true change|, a localisation error, since they see the
whole log). Alarms outside those windows are false alarms, per hour of steady operation
(log time minus the first 5 s of start-up, which is ignored for every method, minus the
detection windows). Methods:

- fdi-audit: the default pipeline (run_stage1 + classify); alarms = transition segments'
  ``detected_at``.
- residual peers run on the a-priori residuals eps of ONE plain RLS (ARX 2/2/1, P = 1000 I,
  never reset) over the whole log, i.e. the naive single-model residual:
  * ruptures Pelt "l2" on eps^2 from 5 s on (a change of residual variance is a change of
    the mean of eps^2; pen = 3 log(n) var(eps^2); jump 10). Pelt "rbf" on eps was tried and
    dropped: ruptures' rbf cost is O(L^2) per segment, over 10 min for one 9000-sample log;
  * river ADWIN and PageHinkley (mode "up") streamed over eps^2 / s0, s0 = mean eps^2 over
    t in [2 s, 5 s) (fed from 5 s on; library defaults otherwise);
- regression peers, directly on y:
  * ruptures Binseg "linear" on y regressed on the ARX regressor phi (the offline ARX
    change-point model) and Binseg "ar" (order 2) on y alone; pen = 3 log(n) sigma^2 with
    sigma^2 the median over disjoint 150-sample windows of the window-LS residual variance;
  * statsmodels RecursiveLS on the ARX regression: alarms where the CUSUM of squares leaves
    its 5 % significance bounds (each entry into the outside region).
- baselines: always-alarm (every sample) and never-alarm.
Every penalty / threshold is one formula used on all logs, never tuned per log.

Isolation (accuracy after the best one-to-one cluster-to-condition matching,
scipy.optimize.linear_sum_assignment):
- k-means (scikit-learn, k = the true number of conditions, an oracle advantage; 10 inits,
  seed 0) on standardised least-squares ARX estimates of disjoint 150-sample windows, windows
  straddling a true change dropped; scored per window.
- fdi-audit: its converged segments, scored per sample; "coverage" is the share of all
  samples it classified (transition and guard samples are not classified).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from collections import defaultdict
import multiprocessing
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import accuracy  # noqa: E402  (bench/accuracy.py: the schedule and its fault list)

from fdi_audit.config import load_config  # noqa: E402
from fdi_audit.stage1.regressor import regressor_matrix  # noqa: E402
from fdi_audit.sim.scoring import assignment  # noqa: E402
from fdi_audit.sim import PLANTS  # noqa: E402

DETECT_WINDOW = 10.0  # s after a change in which the first alarm counts as its detection
OFFLINE_LEAD = 2.0  # s before a change an offline change point may lie
WARMUP = 5.0  # s of start-up ignored for every method
ISO_WINDOW = 150  # samples per k-means window
NA, NB, NK = 2, 2, 1

OFFLINE = {"ruptures Pelt l2 (eps^2)", "ruptures Binseg linear (ARX)", "ruptures Binseg ar(2) (y)"}
METHODS = ["fdi-audit (default)", "ruptures Pelt l2 (eps^2)", "ruptures Binseg linear (ARX)",
           "ruptures Binseg ar(2) (y)", "river ADWIN (eps^2)", "river PageHinkley (eps^2)",
           "statsmodels RecursiveLS CUSUM-sq", "always-alarm", "never-alarm"]


# ---------------------------------------------------------------- the logs

def make_log(seed: int, snr: float, plant: str):
    """The log bench/accuracy.py analyses for (seed, snr, plant)."""
    return accuracy.simulate_run(seed, snr, plant)


def naive_residuals(phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A-priori residuals of one RLS over the whole log, P = 1000 I, never reset."""
    d = phi.shape[1]
    theta, P = np.zeros(d), 1000.0 * np.eye(d)
    eps = np.empty(len(y))
    for i in range(len(y)):
        g = P @ phi[i]
        den = 1.0 + phi[i] @ g
        eps[i] = y[i] - phi[i] @ theta
        theta = theta + g * (eps[i] / den)
        P = P - np.outer(g, g) / den
    return eps


def window_fits(phi, y, cond):
    """Disjoint ISO_WINDOW windows (regression rows): [(theta, residual var, condition or -1)]."""
    out = []
    for s in range(0, len(y) - ISO_WINDOW + 1, ISO_WINDOW):
        sl = slice(s, s + ISO_WINDOW)
        theta, *_ = np.linalg.lstsq(phi[sl], y[sl], rcond=None)
        r = y[sl] - phi[sl] @ theta
        c = cond[sl]
        out.append((theta, float(r @ r) / (ISO_WINDOW - len(theta)), int(c[0]) if (c == c[0]).all() else -1))
    return out


# ---------------------------------------------------------------- the methods

def fdi_audit_run(r):
    segments = accuracy.analyse(r, load_config(preset="default"))
    alarms = [s.detected_at for s in segments if s.kind == "transition" and s.detected_at is not None]
    conv = [s for s in segments if s.kind == "converged" and s.cluster is not None]
    conds = [r.condition[s.start:s.end] for s in conv]
    clusters = [np.full(s.end - s.start, s.cluster) for s in conv]
    truth = np.concatenate(conds) if conds else np.zeros(0, int)
    pred = np.concatenate(clusters) if clusters else np.zeros(0, int)
    return np.array(alarms, int), (truth, pred)


def ruptures_alarms(first, eps, phi, yr, sigma2, dt):
    import ruptures as rpt

    out = {}
    n = len(eps)
    x = eps[int(WARMUP / dt) - first:] ** 2  # the RLS start-up transient would dominate var(x)
    algo = rpt.Pelt(model="l2", min_size=20, jump=10).fit(x.reshape(-1, 1))
    out["ruptures Pelt l2 (eps^2)"] = (np.array(algo.predict(pen=3 * math.log(len(x)) * np.var(x))[:-1])
                                       + int(WARMUP / dt))
    signal = np.column_stack([yr, phi])
    algo = rpt.Binseg(model="linear", min_size=20, jump=10).fit(signal)
    out["ruptures Binseg linear (ARX)"] = np.array(algo.predict(pen=3 * math.log(n) * sigma2)[:-1]) + first
    algo = rpt.Binseg(model="ar", params={"order": 2}, min_size=20, jump=10).fit(yr.reshape(-1, 1))
    out["ruptures Binseg ar(2) (y)"] = np.array(algo.predict(pen=3 * math.log(n) * sigma2)[:-1]) + first
    return out


def river_alarms(first, eps, dt):
    from river import drift

    x = eps ** 2
    a, b = int(2.0 / dt) - first, int(WARMUP / dt) - first
    x = x / max(float(np.mean(x[a:b])), 1e-300)
    out = {}
    for name, det in (("river ADWIN (eps^2)", drift.ADWIN()),
                      ("river PageHinkley (eps^2)", drift.PageHinkley(mode="up"))):
        alarms = []
        for i in range(b, len(x)):
            det.update(float(x[i]))
            if det.drift_detected:
                alarms.append(i + first)
        out[name] = np.array(alarms, int)
    return out


def cusum_sq_alarms(first, phi, yr):
    import statsmodels.api as sm

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sm.RecursiveLS(yr, phi).fit()
    d = max(res.nobs_diffuse, res.loglikelihood_burn)
    stat = res.cusum_squares  # element j belongs to regression row d + j
    lower, upper = res._cusum_squares_significance_bounds(0.05, points=np.arange(d + 1, res.nobs + 1))
    outside = (stat < lower) | (stat > upper)
    entries = np.flatnonzero(outside & ~np.concatenate([[False], outside[:-1]]))
    return entries + d + first


def kmeans_isolation(fits, k):
    from sklearn.cluster import KMeans

    kept = [(theta, c) for theta, _, c in fits if c >= 0]
    X = np.array([t for t, _ in kept])
    X = (X - X.mean(0)) / np.where(X.std(0) > 0, X.std(0), 1.0)
    labels = KMeans(n_clusters=k, n_init=10, random_state=0).fit_predict(X)
    return np.array([c for _, c in kept]), labels


# ---------------------------------------------------------------- scoring

def matched(truth: np.ndarray, pred: np.ndarray) -> tuple[int, int]:
    """(correct after the best one-to-one cluster-to-condition matching, total)."""
    pairs = assignment(truth, pred)
    return sum(int(np.sum((truth == t) & (pred == p))) for t, p in pairs.items()), len(truth)


def detection(alarms, changes, n, dt, offline: bool):
    """(delays of detected changes [s], missed, false alarms, steady seconds)."""
    w, lead, warm = int(round(DETECT_WINDOW / dt)), int(round(OFFLINE_LEAD / dt)), int(round(WARMUP / dt))
    lo = lead if offline else 0
    alarms = np.asarray(alarms, int)
    alarms = alarms[alarms >= warm]
    used = np.zeros(len(alarms), bool)
    delays, missed = [], 0
    for c in changes:
        inside = (alarms >= c - lo) & (alarms < c + w)
        used |= inside
        if inside.any():
            a = alarms[inside]
            delays.append((np.min(np.abs(a - c)) if offline else a.min() - c) * dt)
        else:
            missed += 1
    covered = np.zeros(n, bool)
    for c in changes:
        covered[max(c - lo, 0):c + w] = True
    steady = (n - warm - covered[warm:].sum()) * dt
    return delays, missed, int((~used).sum()), steady


def one_log(task):
    plant, snr, seed = task
    r = make_log(seed, snr, plant)
    dt, n = PLANTS[plant].sample_time, len(r.y)
    changes = np.flatnonzero(np.diff(r.condition)) + 1
    phi, yr, first = regressor_matrix(r.u, r.y, NA, NB, NK)
    eps = naive_residuals(phi, yr)
    fits = window_fits(phi, yr, r.condition[first:])
    sigma2 = float(np.median([v for _, v, _ in fits]))
    timings = {}
    t0 = time.perf_counter()
    alarms_fdi, iso_fdi = fdi_audit_run(r)
    timings["fdi-audit (default)"] = time.perf_counter() - t0
    alarms = {"fdi-audit (default)": alarms_fdi}
    for fn, args in ((ruptures_alarms, (first, eps, phi, yr, sigma2, dt)), (river_alarms, (first, eps, dt))):
        t0 = time.perf_counter()
        got = fn(*args)
        for k_ in got:
            timings[k_] = (time.perf_counter() - t0) / len(got)
        alarms.update(got)
    t0 = time.perf_counter()
    alarms["statsmodels RecursiveLS CUSUM-sq"] = cusum_sq_alarms(first, phi, yr)
    timings["statsmodels RecursiveLS CUSUM-sq"] = time.perf_counter() - t0
    alarms["always-alarm"] = np.arange(n)
    alarms["never-alarm"] = np.zeros(0, int)
    det = {m: detection(a, changes, n, dt, m in OFFLINE) for m, a in alarms.items()}
    iso = {"fdi-audit (default)": matched(*iso_fdi) + (len(iso_fdi[0]), n),
           "k-means (oracle k)": matched(*kmeans_isolation(fits, len(r.names))) + (1, 1)}
    return plant, snr, seed, det, iso, timings


# ---------------------------------------------------------------- tables

def p95(x):
    return float(np.percentile(x, 95)) if len(x) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--snr", type=float, nargs="+", default=[50, 40, 30, 20])
    ap.add_argument("--plants", nargs="+", default=["servo", "msd"], choices=sorted(PLANTS))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    tasks = [(p, s, seed) for p in args.plants for s in args.snr
             for seed in range(args.first_seed, args.first_seed + args.seeds)]
    t0 = time.perf_counter()
    # spawn, not fork: forked workers deadlock on the parent's BLAS threads
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = pool.map(one_log, tasks, chunksize=1)
    elapsed = time.perf_counter() - t0
    det = defaultdict(lambda: [[], 0, 0, 0.0, 0])  # delays, missed, false, steady s, changes
    iso = defaultdict(lambda: [0, 0, 0, 0])
    timing = defaultdict(float)
    for plant, snr, _, d, i, tm in results:
        for m, (delays, missed, false, steady) in d.items():
            acc = det[plant, snr, m]
            acc[0] += delays
            acc[1] += missed
            acc[2] += false
            acc[3] += steady
            acc[4] += len(delays) + missed
        for m, v in i.items():
            iso[plant, snr, m] = [a + b for a, b in zip(iso[plant, snr, m], v)]
        for m, s in tm.items():
            timing[m] += s
    print(f"seeds {args.first_seed}..{args.first_seed + args.seeds - 1} ({args.seeds} per cell), "
          f"{len(tasks)} logs, {elapsed:.0f} s wall with {args.jobs} jobs\n")
    for plant in args.plants:
        print(f"### {plant} (sample time {PLANTS[plant].sample_time} s)\n")
        print("| SNR [dB] | method | delay mean [s] | delay p95 [s] | missed / changes "
              "| false alarms / h | isolation accuracy |")
        print("|---|---|---|---|---|---|---|")
        for snr in args.snr:
            for m in METHODS + ["k-means (oracle k)"]:
                if m == "k-means (oracle k)":
                    c, t, _, _ = iso[plant, snr, m]
                    print(f"| {snr:g} | {m} | – | – | – | – | {100 * c / t:.1f} % ({t} windows) |")
                    continue
                delays, missed, false, steady, total = det[plant, snr, m]
                mean = f"{np.mean(delays):.2f}" if delays else "–"
                p = f"{p95(delays):.2f}" if delays else "–"
                cell = "–"
                if (plant, snr, m) in iso:
                    c, t, covered, n = iso[plant, snr, m]
                    cell = (f"{100 * c / t:.1f} % (coverage {100 * covered / n:.0f} %)" if t else "none classified")
                star = "*" if m in OFFLINE else ""
                print(f"| {snr:g} | {m}{star} | {mean} | {p} | {missed} / {total} "
                      f"| {false / (steady / 3600):.1f} | {cell} |")
        print()
    print("\\* offline: sees the whole log; delay = |estimated - true change point|.\n")
    print("| method | CPU s per log (mean) |\n|---|---|")
    for m, s in timing.items():
        print(f"| {m} | {s / len(tasks):.2f} |")


if __name__ == "__main__":
    main()
