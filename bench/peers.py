"""fdi-audit against peer methods on the same simulated logs (run by hand, never in the tests).

    pip install ruptures river statsmodels scikit-learn
    python bench/peers.py --bench accuracy --seeds 20 --snr 50 40 30 20 --plants servo msd [--jobs 2]
    python bench/peers.py --bench realistic --seeds 50 --plants servo msd [--jobs 2]
    python bench/peers.py --localisation --bench accuracy --first-seed 100000 --seeds 50 --snr 40 30 [--jobs 2]

``--bench`` chooses the logs; every method, fdi-audit included, is scored on exactly the
same samples, by the same rules:

- ``accuracy`` (default): bench/accuracy.py's linear PRBS logs: nominal, two shuffled faults,
  nominal, the third fault, the first fault again (30 s each; the shuffle seeded exactly as
  there), servo (0.02 s) and mass-spring-damper (0.05 s); fdi-audit analyses them as there
  (a CSV read by ``fdi_audit.analyze``, the default two-sided segmentation). Default seeds 200.., SNR 50 40 30 20 dB.
- ``realistic``: bench/realistic.py's logs (issue 16): a random plant with unmodelled
  dynamics, random faults, an operational command and a real clock drawn per seed exactly as
  there; the log goes through a CSV and ``fdi_audit.analyze`` (reader and aligner: drops
  filled in) and every method gets the aligned samples fdi-audit analysed, with the true
  condition of each. Default seeds 100 000.. (report seeds), SNR 40 30 dB.

Detection. Each method yields alarm samples. A change counts as detected by the first alarm
in [change, change + 10 s) (offline change-point methods: [change - 2 s, change + 10 s), and
their delay is |estimated change - true change|, a localisation error, since they see the
whole log). Alarms outside those windows are false alarms, per hour of steady operation
(log time minus the first 5 s of start-up, which is ignored for every method, minus the
detection windows). Every change counts, for every method; a second count leaves out the
changes that ``fdi_audit.sim.scoring.score`` excuses fdi-audit from (inside input it calls
unexcited), the same changes for every method. Methods:

- fdi-audit: the default preset, as its bench runs it; alarms = transition segments'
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
  samples it classified (transition, guard and unexcited samples are not classified).

Localisation (``--localisation``: only these methods run; issue 17). fdi-audit's two-sided
``change_at`` (and whether the true change is in ``change_ci``) against ruptures' offline
estimates on the ARX regression (y on phi, cost "linear", min_size 20): Binseg given the
true number of changes (an oracle advantage), jump 5 (estimates on a 5-sample grid), and
Pelt with pen = 3 log(n) sigma^2 (sigma^2 as above), jump 10 (at 5 it costs 4 times the CPU); the changes are those
``fdi_audit.sim.scoring.score`` does not excuse, each located by the nearest estimate
within the detector's reach (``fdi_audit.sim.scoring.localise``, the rule bench/accuracy.py
applies to fdi-audit), the same changes and rule for every method.

CPU seconds per log (``time.process_time`` in the worker) are printed per method; fdi-audit's
include, on ``realistic``, writing and reading the CSV. The header names the commit of the
fdi_audit package that ran (with "+dirty" when that package has uncommitted changes) and the peers' versions.
"""

from __future__ import annotations

import argparse
import datetime
import math
import subprocess
import sys
import time
import warnings
from collections import defaultdict
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import accuracy  # noqa: E402  (bench/accuracy.py: the PRBS logs and their analysis)
import realistic  # noqa: E402  (bench/realistic.py: the issue-16 logs, read as a user's)

import fdi_audit  # noqa: E402
from fdi_audit.config import load_config  # noqa: E402
from fdi_audit.stage1.regressor import regressor_matrix  # noqa: E402
from fdi_audit.sim.scoring import (assignment, detector_reach, localise, localise_segments, score,  # noqa: E402
                                   true_changes, unobservable)
from fdi_audit.sim import PLANTS  # noqa: E402
from fdi_audit.sim.realistic import REAL_PLANTS  # noqa: E402

BENCHES = {"accuracy": PLANTS, "realistic": REAL_PLANTS}  # the plants (and sample times) of each
DEFAULT_SEEDS = {"accuracy": 200, "realistic": realistic.REPORT_SEEDS}
DEFAULT_SNRS = {"accuracy": [50, 40, 30, 20], "realistic": [40, 30]}
PEERS = ("ruptures", "river", "statsmodels", "scikit-learn")

DETECT_WINDOW = 10.0  # s after a change in which the first alarm counts as its detection
OFFLINE_LEAD = 2.0  # s before a change an offline change point may lie
WARMUP = 5.0  # s of start-up ignored for every method
ISO_WINDOW = 150  # samples per k-means window
NA, NB, NK = 2, 2, 1

FDI = "fdi-audit (default)"
KMEANS = "k-means (oracle k)"
OFFLINE = {"ruptures Pelt l2 (eps^2)", "ruptures Binseg linear (ARX)", "ruptures Binseg ar(2) (y)"}
METHODS = [FDI, "ruptures Pelt l2 (eps^2)", "ruptures Binseg linear (ARX)",
           "ruptures Binseg ar(2) (y)", "river ADWIN (eps^2)", "river PageHinkley (eps^2)",
           "statsmodels RecursiveLS CUSUM-sq", "always-alarm", "never-alarm"]


# ---------------------------------------------------------------- the logs

@dataclass
class PeerLog:
    """One log as every method sees it: ``u``, ``y``, ``condition`` (n,) (condition indexes
    ``names``); ``dt`` the plant's sample time [s]; ``segments`` fdi-audit's analysis of
    exactly these samples, in ``fdi_cpu`` CPU seconds; ``command`` the command kind."""

    u: np.ndarray
    y: np.ndarray
    condition: np.ndarray
    names: list[str]
    dt: float
    segments: list
    fdi_cpu: float
    command: str


def make_log(bench: str, seed: int, snr: float, plant: str) -> PeerLog:
    """The log ``bench`` (accuracy or realistic) makes for (seed, snr, plant), analysed by
    fdi-audit as that bench analyses it."""
    cfg = accuracy.config_for(load_config(preset="default"), None)
    if bench == "accuracy":
        r = accuracy.simulate_run(seed, snr, plant)
        t0 = time.process_time()
        segments = accuracy.analyse(r, cfg)
        return PeerLog(r.u, r.y, r.condition, r.names, PLANTS[plant].sample_time, segments,
                       time.process_time() - t0, "prbs")
    setting = realistic.setting_of(seed, None, None, None)
    r = realistic.simulate_run(seed, snr, plant, setting)
    t0 = time.process_time()
    log, condition = realistic.read_as_logged(r, cfg)
    return PeerLog(log.log.u, log.log.y, condition, r.names, REAL_PLANTS[plant].sample_time, log.segments,
                   time.process_time() - t0, setting.command)


def excused(segments, changes: np.ndarray, n: int) -> np.ndarray:
    """(len(changes),) bool: the changes ``score`` excuses as unobservable (its rule, applied
    to one change at a time)."""
    return np.array([score(segments, (np.arange(n) >= c).astype(np.int64), ["before", "after"], 1.0)
                     .unexcited_changes == 1 for c in changes], bool)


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

def fdi_audit_run(log: PeerLog):
    """(alarm samples, (true condition, cluster) of every classified sample)."""
    segments = log.segments
    alarms = [s.detected_at for s in segments if s.kind == "transition" and s.detected_at is not None]
    conv = [s for s in segments if s.kind == "converged" and s.cluster is not None]
    conds = [log.condition[s.start:s.end] for s in conv]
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
    """((len(changes),) delays [s], inf = missed; false alarms; steady seconds)."""
    w, lead, warm = int(round(DETECT_WINDOW / dt)), int(round(OFFLINE_LEAD / dt)), int(round(WARMUP / dt))
    lo = lead if offline else 0
    alarms = np.asarray(alarms, int)
    alarms = alarms[alarms >= warm]
    used = np.zeros(len(alarms), bool)
    delays = np.full(len(changes), np.inf)
    for j, c in enumerate(changes):
        inside = (alarms >= c - lo) & (alarms < c + w)
        used |= inside
        if inside.any():
            a = alarms[inside]
            delays[j] = (np.min(np.abs(a - c)) if offline else a.min() - c) * dt
    covered = np.zeros(n, bool)
    for c in changes:
        covered[max(c - lo, 0):c + w] = True
    steady = (n - warm - covered[warm:].sum()) * dt
    return delays, int((~used).sum()), steady


def one_log(task):
    """(plant, snr, seed, command, {method: (delays, excused, false, steady)},
    {method: (correct, scored, classified, samples)}, {method: CPU s})."""
    bench, plant, snr, seed = task
    log = make_log(bench, seed, snr, plant)
    dt, n = log.dt, len(log.y)
    changes = np.flatnonzero(np.diff(log.condition)) + 1
    phi, yr, first = regressor_matrix(log.u, log.y, NA, NB, NK)
    eps = naive_residuals(phi, yr)
    fits = window_fits(phi, yr, log.condition[first:])
    sigma2 = float(np.median([v for _, v, _ in fits]))
    timings = {FDI: log.fdi_cpu}
    alarms_fdi, iso_fdi = fdi_audit_run(log)
    alarms = {FDI: alarms_fdi}
    for fn, args in ((ruptures_alarms, (first, eps, phi, yr, sigma2, dt)), (river_alarms, (first, eps, dt))):
        t0 = time.process_time()
        got = fn(*args)
        for k_ in got:
            timings[k_] = (time.process_time() - t0) / len(got)
        alarms.update(got)
    t0 = time.process_time()
    alarms["statsmodels RecursiveLS CUSUM-sq"] = cusum_sq_alarms(first, phi, yr)
    timings["statsmodels RecursiveLS CUSUM-sq"] = time.process_time() - t0
    alarms["always-alarm"] = np.arange(n)
    alarms["never-alarm"] = np.zeros(0, int)
    skip = excused(log.segments, changes, n)
    det = {m: (d, skip, false, steady) for m, a in alarms.items()
           for d, false, steady in [detection(a, changes, n, dt, m in OFFLINE)]}
    t0 = time.process_time()
    iso = {FDI: matched(*iso_fdi) + (len(iso_fdi[0]), n),
           KMEANS: matched(*kmeans_isolation(fits, len(log.names))) + (1, 1)}
    timings[KMEANS] = time.process_time() - t0
    return plant, snr, seed, log.command, det, iso, timings


# ---------------------------------------------------------------- localisation (issue 17)

LOCATORS = ("fdi-audit (two-sided)", "ruptures Binseg linear (ARX), true k", "ruptures Pelt linear (ARX)")
JUMP = {"Binseg": 5, "Pelt": 10}  # ruptures' grid of candidate change points [samples] (Pelt at 5: 4x the CPU)


def localisation_log(task):
    """(plant, snr, seed, {method: Localisation}, {method: CPU s}) on ``make_log``'s log."""
    import ruptures as rpt

    bench, plant, snr, seed = task
    log = make_log(bench, seed, snr, plant)
    cfg = load_config(preset="default")
    reach, dt = detector_reach(cfg), log.dt
    changes = true_changes(log.condition)
    observable = changes[~unobservable(log.segments, changes)]
    phi, yr, first = regressor_matrix(log.u, log.y, NA, NB, NK)
    signal = np.column_stack([yr, phi])
    sigma2 = float(np.median([v for _, v, _ in window_fits(phi, yr, log.condition[first:])]))
    out = {LOCATORS[0]: localise_segments(log.segments, log.condition, dt, reach)}
    timings = {LOCATORS[0]: log.fdi_cpu}
    for name, run in ((LOCATORS[1], lambda: rpt.Binseg(model="linear", min_size=20, jump=JUMP["Binseg"]).fit(signal)
                       .predict(n_bkps=len(changes))),
                      (LOCATORS[2], lambda: rpt.Pelt(model="linear", min_size=20, jump=JUMP["Pelt"]).fit(signal)
                       .predict(pen=3 * math.log(len(yr)) * sigma2))):
        t0 = time.process_time()
        points = np.array(run()[:-1], int) + first
        timings[name] = time.process_time() - t0
        out[name] = localise(points, observable, dt, reach)
    return plant, snr, seed, out, timings


def print_localisation(results: list, plants: list[str], snrs: list[float]) -> None:
    print("| plant | SNR [dB] | method | changes located | error median [s] | error p95 [s] | error max [s] "
          "| true change in the interval [%] | estimates matching no change | CPU s per log |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for plant in plants:
        for snr in snrs:
            rows = [r for r in results if r[0] == plant and r[1] == snr]
            for m in LOCATORS:
                errors = np.concatenate([r[3][m].errors for r in rows])
                found = errors[np.isfinite(errors)]
                cov = [r[3][m].covered for r in rows if r[3][m].covered is not None]
                cov = np.concatenate(cov) if cov else np.zeros(0, bool)
                stats = (f"{np.median(found):.3f} | {p95(found):.3f} | {found.max():.2f}" if len(found)
                         else "– | – | –")
                print(f"| {plant} | {snr:g} | {m} | {len(found)} / {len(errors)} | {stats} "
                      f"| {f'{100 * cov.mean():.0f}' if len(cov) else '–'} | {sum(r[3][m].extra for r in rows)} "
                      f"| {np.mean([r[4][m] for r in rows]):.2f} |")


# ---------------------------------------------------------------- tables

def p95(x):
    return float(np.percentile(x, 95)) if len(x) else float("nan")


def provenance() -> str:
    """The commit of the fdi_audit package that runs ('+dirty' with uncommitted changes in it)."""
    where = Path(fdi_audit.__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(where), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no", "--", "."],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"{where} (not a git checkout)"
    return f"{head}{'+dirty' if dirty else ''} ({where})"


def print_tables(results: list, plants: list[str], snrs: list[float], bench: str) -> None:
    det = defaultdict(lambda: {"delays": [], "missed": 0, "changes": 0, "missed_x": 0, "changes_x": 0,
                               "false": 0, "steady": 0.0})
    iso = defaultdict(lambda: [0, 0, 0, 0])
    by_command = defaultdict(lambda: [0, 0])  # (plant, method, command): missed, changes
    commands = sorted({r[3] for r in results})
    timing = defaultdict(float)
    for plant, snr, _, command, d, i, tm in results:
        for m, (delays, skip, false, steady) in d.items():
            acc = det[plant, snr, m]
            hit = np.isfinite(delays)
            acc["delays"] += delays[hit].tolist()
            acc["missed"] += int((~hit).sum())
            acc["changes"] += len(delays)
            acc["missed_x"] += int((~hit & ~skip).sum())
            acc["changes_x"] += int((~skip).sum())
            acc["false"] += false
            acc["steady"] += steady
            cmd = by_command[plant, m, command]
            cmd[0] += int((~hit).sum())
            cmd[1] += len(delays)
        for m, v in i.items():
            iso[plant, snr, m] = [a + b for a, b in zip(iso[plant, snr, m], v)]
        for m, s in tm.items():
            timing[m] += s
    for plant in plants:
        print(f"### {plant} (sample time {BENCHES[bench][plant].sample_time} s)\n")
        print("| SNR [dB] | method | delay mean [s] | delay p95 [s] | missed / changes "
              "| missed / changes on excited input | false alarms / h | isolation accuracy |")
        print("|---|---|---|---|---|---|---|---|")
        for snr in snrs:
            for m in METHODS + [KMEANS]:
                if m == KMEANS:
                    c, t, _, _ = iso[plant, snr, m]
                    print(f"| {snr:g} | {m} | – | – | – | – | – | {100 * c / t:.1f} % ({t} windows) |")
                    continue
                a = det[plant, snr, m]
                mean = f"{np.mean(a['delays']):.2f}" if a["delays"] else "–"
                p = f"{p95(a['delays']):.2f}" if a["delays"] else "–"
                cell = "–"
                if (plant, snr, m) in iso:
                    c, t, covered, n = iso[plant, snr, m]
                    cell = (f"{100 * c / t:.1f} % (coverage {100 * covered / n:.0f} %)" if t else
                            "none classified")
                star = "*" if m in OFFLINE else ""
                print(f"| {snr:g} | {m}{star} | {mean} | {p} | {a['missed']} / {a['changes']} "
                      f"| {a['missed_x']} / {a['changes_x']} | {a['false'] / (a['steady'] / 3600):.1f} | {cell} |")
        print()
    print("\\* offline: sees the whole log; delay = |estimated - true change point|. \"Excited input\": the "
          "changes fdi_audit.sim.scoring.score does not excuse as inside unexcited input.\n")
    if len(commands) > 1:
        print("Missed / changes by command kind (all SNRs):\n")
        print("| plant | method | " + " | ".join(commands) + " |")
        print("|---|---|" + "---|" * len(commands))
        for plant in plants:
            for m in METHODS[:-2]:
                print(f"| {plant} | {m} | " + " | ".join("{} / {}".format(*by_command[plant, m, c]) for c in commands)
                      + " |")
        print()
    print("| method | CPU s per log (mean) |\n|---|---|")
    for m, s in timing.items():
        print(f"| {m} | {s / len(results):.2f} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", choices=sorted(BENCHES), default="accuracy", help="which benchmark's logs")
    ap.add_argument("--seeds", type=int, default=20, help="seeds per (plant, SNR)")
    ap.add_argument("--first-seed", type=int, default=None,
                    help="default: 200 (accuracy), 100000 (realistic: its report seeds)")
    ap.add_argument("--snr", type=float, nargs="+", default=None,
                    help="default: 50 40 30 20 (accuracy), 40 30 (realistic)")
    ap.add_argument("--plants", nargs="+", default=["servo", "msd"], choices=sorted(PLANTS))
    ap.add_argument("--localisation", action="store_true",
                    help="only the change-point localisation: fdi-audit two-sided against ruptures Binseg / Pelt")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    first = DEFAULT_SEEDS[args.bench] if args.first_seed is None else args.first_seed
    snrs = DEFAULT_SNRS[args.bench] if args.snr is None else args.snr
    seeds = range(first, first + args.seeds)
    tasks = [(args.bench, p, s, seed) for p in args.plants for s in snrs for seed in seeds]
    kind = ""
    if args.bench == "realistic":
        kind = " (REPORT seeds)" if first >= realistic.REPORT_SEEDS else " (DEVELOPMENT seeds)"
    print(f"## peers on bench/{args.bench}.py's logs, fdi_audit at {provenance()}\n")
    print(f"seeds {seeds.start}..{seeds.stop - 1}{kind}, {args.seeds} per cell, {len(tasks)} logs, "
          f"started {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
          + ", ".join(f"{p} {version(p)}" for p in PEERS))
    t0 = time.perf_counter()
    results = accuracy.run_tasks(tasks, args.jobs, localisation_log if args.localisation else one_log)
    print(f"{time.perf_counter() - t0:.0f} s wall with {args.jobs} jobs\n")
    if args.localisation:
        print_localisation(results, args.plants, snrs)
    else:
        print_tables(results, args.plants, snrs, args.bench)


if __name__ == "__main__":
    main()
