"""Monte-Carlo accuracy of the pipeline on simulated plants (run by hand).

    python bench/accuracy.py --plant servo msd --snr 50 40 30 20 --seeds 50 --first-seed 200 --estimator auto
    python bench/accuracy.py --plant servo msd --snr 50 40 30 20 --seeds 10 --first-seed 200 --estimator rls iv sriv kalman
    python bench/accuracy.py --plant servo msd --snr 40 30 --seeds 50 --first-seed 100000 --estimator auto --no-across

Each log is analysed as a user's is (written to a CSV, read by ``fdi_audit.analyze``) in
both modes (``--mode``): two-sided (the default, ``[segmentation] two_sided = true``) and
causal (``--causal``: the paper's one pass), scored by the same rules side by side.

Each run: nominal, two shuffled faults, nominal, the third fault, the first fault again,
each held for 30 s (servo, 0.02 s sampling) or 90 s (msd, 0.05 s). A run passes when every
condition maps to exactly one cluster, distinct conditions to distinct clusters, no
false detection and every change detected within 5 s (``fdi_audit.sim.scoring.score``: a
detection, a transition's ``detected_at``, belongs to the latest change at or before it
within the detector's reach, ``detector_reach``; a change is detected by the first one that
belongs to it; every other detection is false; no converged segment holds more than one
detector window of another condition).

Per estimator (default: every estimator fdi_audit.estimation registers) it prints:
- the summary per (plant, SNR, mode): passing runs, missed changes, false detections per
  hour, detection delay (mean, p95), isolation accuracy (correctly clustered / classified
  samples after a one-to-one cluster-to-condition matching per run), classified / all
  samples, coverage (per condition, its samples in the cluster matched to it: the mean over
  conditions and runs, the median over runs of each run's worst condition, the runs whose
  every condition reaches 90 %), within-log recurrence (repeated stretches of nominal and
  the first fault that got the cluster of the condition's first stretch) and, two-sided,
  localisation: the changes with a ``change_at`` within the detector's reach, |change_at -
  change| (median, p95) and the share of changes inside ``change_ci``;
- the mean delay by the condition a change leads into;
- the confusion matrix per (plant, SNR): conditions x matched clusters, other clusters and
  not-classified samples, summed over the runs;
- recurrence across logs: per seed, a log at the first ``--across`` SNR and a log of
  another seed and fault order at the second are analysed one after the other into one
  SQLite registry (a temporary file) by ``analyze_with_registry``, from MCAP files.

Runs are spread over ``--jobs`` processes; the results do not depend on it."""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import fdi_audit
from fdi_audit.config import Config, load_config
from fdi_audit.errors import FdiAuditError
from fdi_audit.config import ESTIMATOR_NAMES as ESTIMATORS
from fdi_audit.logs.writers import write_csv, write_log
from fdi_audit.stage2 import Segment
from fdi_audit.registry import Registry
from fdi_audit.registry.persist import analyze_with_registry
from fdi_audit.sim.scoring import (Confusion, Localisation, Score, across_log_recurrence, confusion,
                                   detector_reach, localise_segments, match_clusters, score,
                                   within_log_recurrence)
from fdi_audit.sim import PLANTS, SimResult, parse_schedule, simulate

SECONDS = {"servo": 30.0, "msd": 90.0}  # per condition
SECOND_LOG_SEED = 10_000  # the across-log pair's second log: the first seed from here on with another fault order
MODES = {"two-sided": True, "causal": False}  # [segmentation] two_sided of each mode


def faults_of(plant: str) -> list[str]:
    return [f for f in PLANTS[plant].faults if f != "nominal"]


def conditions_of(plant: str) -> list[str]:
    return ["nominal", *faults_of(plant)]


def schedule_order(seed: int, faults: list[str]) -> list[str]:
    rng = np.random.default_rng(1000 + seed)
    f = list(rng.permutation(faults))
    return ["nominal", f[0], f[1], "nominal", f[2], f[0]]


def simulate_run(seed: int, snr: float, plant: str = "servo") -> SimResult:
    p = PLANTS[plant]
    order = schedule_order(seed, faults_of(plant))
    text = ",".join(f"{c}:{SECONDS[plant]:g}" for c in order)
    return simulate(parse_schedule(text, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                    base=p.params)


def config_for(base: Config | None, estimator: str | None, mode: str | None = None) -> Config:
    """``base`` (None: the default configuration) with ``estimator`` (None: its own) and the
    segmentation of ``mode`` (a ``MODES`` key; None: its own)."""
    cfg = (base or load_config()).with_overrides("estimator", name=estimator)
    return cfg if mode is None else cfg.with_overrides("segmentation", two_sided=MODES[mode])


def analyse(r: SimResult, cfg: Config) -> list[Segment]:
    """One simulated log analysed from scratch (no registry) as a user's is: written to a
    CSV (floats in repr form: the same samples) and read by ``fdi_audit.analyze``."""
    with tempfile.TemporaryDirectory(prefix="fdi-bench-") as tmp:
        path = Path(tmp) / "log.csv"
        write_csv(path, r.t, r.u, r.y)
        log = fdi_audit.analyze(path, cfg, keep_samples=True).logs[0]
    if not (np.array_equal(log.log.u, r.u) and np.array_equal(log.log.y, r.y)):
        raise FdiAuditError(f"{path}: the analysed samples are not those written")
    return log.segments


@dataclass
class RunOutcome:
    """One run scored: ``changes`` (condition before, after) per true change, in the order of
    ``score.delays``; ``within`` (recognised, repeats); ``hours`` of log; ``located`` the
    change points against the true changes (none in the causal mode)."""

    score: Score
    changes: list[tuple[str, str]]
    confusion: Confusion
    within: tuple[int, int]
    hours: float
    located: Localisation | None = None

    @property
    def isolation_error(self) -> bool:
        s = self.score
        return not (s.one_cluster_per_condition and s.distinct_clusters) or s.impure > 0

    @property
    def passed(self) -> bool:
        d = self.score.delays
        return (not self.isolation_error and self.score.false_transitions == 0
                and all(np.isfinite(d)) and max(d, default=0.0) <= 5.0)  # no change counted: none late


def outcome_of(segments, condition: np.ndarray, names: list[str], rows: list[str], cfg: Config,
               sample_time: float, hours: float) -> RunOutcome:
    """One analysed log scored (``rows``: the confusion's condition order), by the same rules
    in either mode: detections within ``detector_reach``, converged segments impure beyond one
    detector window of another condition, change points located within the reach."""
    reach = detector_reach(cfg)
    at = np.flatnonzero(np.diff(condition)) + 1
    changes = [(names[condition[c - 1]], names[condition[c]]) for c in at]
    return RunOutcome(score(segments, condition, names, sample_time, reach, cfg.detection.window), changes,
                      confusion(segments, condition, names, rows), within_log_recurrence(segments, condition),
                      hours, localise_segments(segments, condition, sample_time, reach))


def one_run(seed: int, snr: float, base: Config | None = None, estimator: str | None = None,
            plant: str = "servo", modes: tuple[str, ...] = tuple(MODES)) -> dict[str, RunOutcome]:
    """One simulated log analysed in each of ``modes``: {mode: RunOutcome}."""
    r = simulate_run(seed, snr, plant)
    ts = PLANTS[plant].sample_time
    out = {}
    for mode in modes:
        cfg = config_for(base, estimator, mode)
        out[mode] = outcome_of(analyse(r, cfg), r.condition, r.names, conditions_of(plant), cfg, ts,
                               len(r.y) * ts / 3600)
    return out


def second_seed(seed: int, plant: str) -> int:
    """The seed of the across-log pair's second log: other noise and another fault order."""
    order = schedule_order(seed, faults_of(plant))
    other = SECOND_LOG_SEED + seed
    while schedule_order(other, faults_of(plant)) == order:
        other += 1
    return other


def across_logs(seed: int, snrs: tuple[float, float], base: Config | None = None,
                estimator: str | None = None, plant: str = "servo", mode: str | None = None) -> tuple[int, int, int]:
    """Two logs (seed at snrs[0], ``second_seed`` at snrs[1]) analysed one after the other into
    one temporary SQLite registry from MCAP files: (conditions of the second log recognised
    as the cluster they got in the first, conditions comparable, clusters the second founded)."""
    cfg = config_for(base, estimator, mode)
    logs = [simulate_run(seed, snrs[0], plant), simulate_run(second_seed(seed, plant), snrs[1], plant)]
    matches, founded = [], []
    with tempfile.TemporaryDirectory(prefix="fdi-bench-") as tmp, Registry(str(Path(tmp) / "registry.sqlite")) as reg:
        for i, r in enumerate(logs):
            path = str(Path(tmp) / f"log{i}.mcap")
            write_log(path, r.t, r.u, r.y)
            result = analyze_with_registry([path], cfg, reg)
            log = result.logs[0]
            if len(log.log.y) != len(r.y):
                raise FdiAuditError(f"{path}: read {len(log.log.y)} samples, wrote {len(r.y)}")
            matches.append(match_clusters(log.segments, r.condition, r.names))
            founded.append(len(result.new_clusters))
    return (*across_log_recurrence(*matches), founded[1])


# ---------------------------------------------------------------- aggregation and tables

@dataclass
class Cell:
    """The runs of one (estimator, plant, SNR)."""

    plant: str
    runs: list[RunOutcome] = field(default_factory=list)

    def delays(self) -> list[float]:
        return [d for r in self.runs for d in r.score.delays if np.isfinite(d)]

    def confusion(self) -> Confusion:
        return sum((r.confusion for r in self.runs[1:]), self.runs[0].confusion)

    def coverage(self) -> tuple[np.ndarray, np.ndarray]:
        """Per run, the mean and the minimum over its conditions of ``Confusion.coverage``
        (conditions the run has samples of): two (runs,) arrays."""
        per = [r.confusion.coverage[r.confusion.counts.sum(axis=1) > 0] for r in self.runs]
        return np.array([c.mean() for c in per]), np.array([c.min() for c in per])

    def localisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, int]:
        """(errors [s] of every observable change (inf: not located), those of the located
        ones, the located ones' in-interval flags or None, estimates nearest to no change)."""
        located = [r.located for r in self.runs if r.located is not None]
        errors = np.concatenate([x.errors for x in located]) if located else np.zeros(0)
        covered = [x.covered for x in located if x.covered is not None]
        return (errors, errors[np.isfinite(errors)], np.concatenate(covered) if covered else None,
                sum(x.extra for x in located))

    def row(self, snr: float, mode: str = "") -> str:
        delays, runs = self.delays(), self.runs
        total = sum(len(r.score.delays) for r in runs)
        hours = sum(r.hours for r in runs)
        false = sum(r.score.false_transitions for r in runs)
        conf = self.confusion()
        recognised, repeats = np.sum([r.within for r in runs], axis=0)
        mean = f"{np.mean(delays):.2f} | {np.percentile(delays, 95):.2f}" if delays else "- | -"
        cov_mean, cov_min = self.coverage()
        errors, found, covered, _ = self.localisation()
        where = (f"{len(found)} / {len(errors)} | {np.median(found):.2f} | {np.percentile(found, 95):.2f} "
                 f"| {100 * covered.mean():.0f}" if len(found) and covered is not None and len(covered)
                 else f"0 / {len(errors)} | - | - | -")
        return (f"| {self.plant} | {snr:g} | {mode} | {len(runs)} | {sum(r.passed for r in runs)} "
                f"| {total - len(delays)} | {false / hours:.2f} | {mean} | {sum(r.isolation_error for r in runs)} "
                f"| {100 * conf.accuracy:.2f} | {100 * conf.counts[:, :-1].sum() / conf.counts.sum():.0f} "
                f"| {100 * np.nanmean(cov_mean):.1f} | {100 * np.nanmedian(cov_min):.1f} "
                f"| {int(np.sum(cov_min >= 0.9))} | {recognised} / {repeats} | {where} |")


SUMMARY_HEADER = ("| plant | SNR [dB] | mode | runs | runs passing | missed changes | false detections / h "
                  "| delay mean [s] | delay p95 [s] | runs with isolation errors "
                  "| isolation accuracy [%] | classified [%] | coverage mean [%] | coverage worst condition, "
                  "median [%] | runs with every condition >= 90 % | within-log recurrence "
                  "| changes located | localisation median [s] | localisation p95 [s] | in interval [%] |\n"
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def print_delays_by_condition(cells: dict[float, Cell], plant: str, mode: str = "") -> None:
    names = conditions_of(plant)
    print(f"\nMean delay [s] by the condition a change leads into, {plant}{', ' + mode if mode else ''}:\n")
    print("| SNR [dB] | " + " | ".join(f"into {n}" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    for snr, cell in cells.items():
        into = defaultdict(list)
        for r in cell.runs:
            for (_, after), d in zip(r.changes, r.score.delays):
                if np.isfinite(d):
                    into[after].append(d)
        print(f"| {snr:g} | " + " | ".join(f"{np.mean(into[n]):.2f}" if into[n] else "-" for n in names) + " |")


def print_confusion(conf: Confusion, title: str) -> None:
    print(f"\n{title}: isolation accuracy {100 * conf.accuracy:.2f} % "
          f"({np.trace(conf.counts[:, :-2])} of {conf.counts[:, :-1].sum()} classified samples)\n")
    print("| condition \\ cluster of | " + " | ".join(conf.columns) + " |")
    print("|---|" + "---|" * len(conf.columns))
    for name, row in zip(conf.conditions, conf.counts):
        print(f"| {name} | " + " | ".join(str(v) for v in row) + " |")


def print_across(results: dict[str, list[tuple[int, int, int]]], snrs: tuple[float, float], mode: str = "") -> None:
    print(f"\nRecurrence across logs{', ' + mode if mode else ''}: first log at {snrs[0]:g} dB, second (other seed "
          f"and fault order) at {snrs[1]:g} dB, one registry:\n")
    print("| plant | pairs | conditions of the second log recognised | pairs with all recognised "
          "| clusters founded by the second logs | pairs founding none |")
    print("|---|---|---|---|---|---|")
    for plant, rows in results.items():
        rec, comp, new = np.sum(rows, axis=0)
        print(f"| {plant} | {len(rows)} | {rec} / {comp} ({100 * rec / comp:.1f} %) "
              f"| {sum(r == c for r, c, _ in rows)} | {new} | {sum(n == 0 for *_, n in rows)} |")


def _run_task(task):
    kind, args = task
    return one_run(*args) if kind == "run" else across_logs(*args)


def run_tasks(tasks: list, jobs: int, worker=_run_task) -> list:
    """``worker`` (a module-level function) of each task, in input order, in ``jobs`` spawned
    processes (forked workers deadlock on the parent's BLAS threads). The other benches use it
    too."""
    if jobs <= 1:
        return [worker(t) for t in tasks]
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        return pool.map(worker, tasks, chunksize=1)


def evaluate(plants: list[str], snrs: list[float], seeds: range, estimators: list[str],
             across: tuple[float, float] | None = (40, 30), base: Config | None = None, jobs: int = 1,
             modes: tuple[str, ...] = tuple(MODES)):
    """({mode: {estimator: {plant: {snr: Cell}}}}, {mode: {estimator: {plant: [across_logs(...)]}}});
    each log is simulated once and analysed in every mode."""
    runs = [(e, p, s, seed) for e in estimators for p in plants for s in snrs for seed in seeds]
    pairs = [(m, e, p, seed) for m in modes for e in estimators for p in plants for seed in seeds] if across else []
    tasks = ([("run", (seed, s, base, e, p, modes)) for e, p, s, seed in runs]
             + [("across", (seed, across, base, e, p, m)) for m, e, p, seed in pairs])
    results = run_tasks(tasks, jobs)
    cells: dict = {m: {e: {p: {s: Cell(p) for s in snrs} for p in plants} for e in estimators} for m in modes}
    for (e, p, s, _), outcomes in zip(runs, results):
        for m in modes:
            cells[m][e][p][s].runs.append(outcomes[m])
    recurrence: dict = {m: {e: {p: [] for p in plants} for e in estimators} for m in modes}
    for (m, e, p, _), outcome in zip(pairs, results[len(runs):]):
        recurrence[m][e][p].append(outcome)
    return cells, recurrence


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", nargs="+", default=["servo"], choices=sorted(PLANTS))
    ap.add_argument("--snr", type=float, nargs="+", default=[50, 40, 30])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--window", type=int, default=None, help="override the detection window N [samples]")
    ap.add_argument("--scales", type=int, nargs="+", default=None,
                    help="override the parameter test's window scales (multiples of N, from 1)")
    ap.add_argument("--estimator", nargs="+", choices=list(ESTIMATORS), default=None,
                    help="estimators to benchmark (default: all, the preset's first)")
    ap.add_argument("--across", type=float, nargs=2, default=[40, 30], metavar=("SNR1", "SNR2"),
                    help="SNRs of the across-log recurrence pair")
    ap.add_argument("--no-across", action="store_true", help="skip the across-log recurrence")
    ap.add_argument("--mode", nargs="+", choices=list(MODES), default=list(MODES),
                    help="segmentation modes (default: both, side by side)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = ap.parse_args(argv)
    modes = tuple(args.mode)
    try:
        base = load_config(preset=args.preset).with_overrides("detection", window=args.window,
                                                              parameter_scales=args.scales)
    except FdiAuditError as err:
        ap.error(str(err))
    default = base.estimator.name
    estimators = args.estimator or sorted(ESTIMATORS, key=lambda e: e != default)
    across = None if args.no_across else tuple(args.across)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    cells, recurrence = evaluate(args.plant, args.snr, seeds, estimators, across, base, args.jobs, modes)
    for e in estimators:
        print(f"\n## estimator {e}{' (the default)' if e == default else ''}, "
              f"seeds {seeds.start}..{seeds.stop - 1}\n")
        print(SUMMARY_HEADER)
        for plant in args.plant:
            for snr in args.snr:
                for m in modes:
                    print(cells[m][e][plant][snr].row(snr, m))
        for m in modes:
            for plant in args.plant:
                print_delays_by_condition(cells[m][e][plant], plant, m)
        for m in modes:
            for plant in args.plant:
                for snr, cell in cells[m][e][plant].items():
                    print_confusion(cell.confusion(), f"Confusion, {e}, {m}, {plant}, {snr:g} dB, "
                                                      f"{len(cell.runs)} runs (samples)")
        if across:
            for m in modes:
                print_across(recurrence[m][e], across, m)


if __name__ == "__main__":
    main()
