"""Monte-Carlo accuracy of the pipeline on simulated plants (run by hand).

    python bench/accuracy.py --plant servo msd --snr 50 40 30 20 --seeds 50 --first-seed 200 --estimator auto
    python bench/accuracy.py --plant servo msd --snr 50 40 30 20 --seeds 10 --first-seed 200 --estimator rls iv sriv kalman

Each run: nominal, two shuffled faults, nominal, the third fault, the first fault again,
each held for 30 s (servo, 0.02 s sampling) or 90 s (msd, 0.05 s). A run passes when every
condition maps to exactly one cluster, distinct conditions to distinct clusters, no
transition zone lies inside a steady condition and every change is detected within 5 s.

Per estimator (default: every estimator fdi_audit.estimation registers) it prints:
- the summary per (plant, SNR): passing runs, missed changes, false transitions per hour,
  detection delay (mean, p95, mean in samples), isolation accuracy (correctly clustered /
  classified samples after a one-to-one cluster-to-condition matching per run), coverage
  (classified / all samples) and within-log recurrence (repeated stretches of nominal and
  the first fault that got the cluster of the condition's first stretch);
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

from fdi_audit.stage2 import DecisionDirectedClusterer
from fdi_audit.config import Config, load_config
from fdi_audit.errors import FdiAuditError
from fdi_audit.config import ESTIMATOR_NAMES as ESTIMATORS
from fdi_audit.logs.writers import write_log
from fdi_audit.stage1 import run_stage1
from fdi_audit.stage2 import Segment, classify
from fdi_audit.registry import Registry
from fdi_audit.registry.persist import analyze_with_registry
from fdi_audit.sim.scoring import (Confusion, Score, across_log_recurrence, confusion,
                               match_clusters, score, within_log_recurrence)
from fdi_audit.sim import PLANTS, SimResult, parse_schedule, simulate

SECONDS = {"servo": 30.0, "msd": 90.0}  # per condition
SECOND_LOG_SEED = 10_000  # the across-log pair's second log: the first seed from here on with another fault order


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


def config_for(base: Config | None, estimator: str | None) -> Config:
    """``base`` (None: the default configuration) with ``estimator`` (None: its own)."""
    return (base or load_config()).with_overrides("estimator", name=estimator)


def analyse(r: SimResult, cfg: Config) -> list[Segment]:
    """One simulated log analysed from scratch (no registry)."""
    return classify([run_stage1(r.u, r.y, cfg)], DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))[0]


@dataclass
class RunOutcome:
    """One run scored: ``changes`` (condition before, after) per true change, in the order of
    ``score.delays``; ``within`` (recognised, repeats); ``hours`` of log."""

    score: Score
    changes: list[tuple[str, str]]
    confusion: Confusion
    within: tuple[int, int]
    hours: float

    @property
    def isolation_error(self) -> bool:
        s = self.score
        return not (s.one_cluster_per_condition and s.distinct_clusters) or s.impure > 0

    @property
    def passed(self) -> bool:
        d = self.score.delays
        return (not self.isolation_error and self.score.false_transitions == 0
                and all(np.isfinite(d)) and max(d, default=0.0) <= 5.0)  # no change counted: none late


def one_run(seed: int, snr: float, base: Config | None = None, estimator: str | None = None,
            plant: str = "servo") -> RunOutcome:
    r = simulate_run(seed, snr, plant)
    segments = analyse(r, config_for(base, estimator))
    at = np.flatnonzero(np.diff(r.condition)) + 1
    changes = [(r.names[r.condition[c - 1]], r.names[r.condition[c]]) for c in at]
    ts = PLANTS[plant].sample_time
    return RunOutcome(score(segments, r.condition, r.names, ts), changes,
                      confusion(segments, r.condition, r.names, conditions_of(plant)),
                      within_log_recurrence(segments, r.condition), len(r.y) * ts / 3600)


def second_seed(seed: int, plant: str) -> int:
    """The seed of the across-log pair's second log: other noise and another fault order."""
    order = schedule_order(seed, faults_of(plant))
    other = SECOND_LOG_SEED + seed
    while schedule_order(other, faults_of(plant)) == order:
        other += 1
    return other


def across_logs(seed: int, snrs: tuple[float, float], base: Config | None = None,
                estimator: str | None = None, plant: str = "servo") -> tuple[int, int, int]:
    """Two logs (seed at snrs[0], ``second_seed`` at snrs[1]) analysed one after the other into
    one temporary SQLite registry from MCAP files: (conditions of the second log recognised
    as the cluster they got in the first, conditions comparable, clusters the second founded)."""
    cfg = config_for(base, estimator)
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

    def row(self, snr: float) -> str:
        delays, runs = self.delays(), self.runs
        total = sum(len(r.score.delays) for r in runs)
        hours = sum(r.hours for r in runs)
        false = sum(r.score.false_transitions for r in runs)
        conf = self.confusion()
        recognised, repeats = np.sum([r.within for r in runs], axis=0)
        ts = PLANTS[self.plant].sample_time
        mean = f"{np.mean(delays):.2f} | {np.percentile(delays, 95):.2f} | {np.mean(delays) / ts:.0f}" \
            if delays else "- | - | -"
        return (f"| {self.plant} | {snr:g} | {len(runs)} | {sum(r.passed for r in runs)} | {total - len(delays)} "
                f"| {false / hours:.2f} | {mean} | {sum(r.isolation_error for r in runs)} "
                f"| {100 * conf.accuracy:.2f} | {100 * conf.counts[:, :-1].sum() / conf.counts.sum():.0f} "
                f"| {recognised} / {repeats} |")


SUMMARY_HEADER = ("| plant | SNR [dB] | runs | runs passing | missed changes | false transitions / h "
                  "| delay mean [s] | delay p95 [s] | delay mean [samples] | runs with isolation errors "
                  "| isolation accuracy [%] | coverage [%] | within-log recurrence |\n"
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def print_delays_by_condition(cells: dict[float, Cell], plant: str) -> None:
    names = conditions_of(plant)
    print(f"\nMean delay [s] by the condition a change leads into, {plant}:\n")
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


def print_across(results: dict[str, list[tuple[int, int, int]]], snrs: tuple[float, float]) -> None:
    print(f"\nRecurrence across logs: first log at {snrs[0]:g} dB, second (other seed and fault order) "
          f"at {snrs[1]:g} dB, one registry:\n")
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
             across: tuple[float, float] | None = (40, 30), base: Config | None = None, jobs: int = 1):
    """({estimator: {plant: {snr: Cell}}}, {estimator: {plant: [across_logs(...)]}})."""
    runs = [(e, p, s, seed) for e in estimators for p in plants for s in snrs for seed in seeds]
    pairs = [(e, p, seed) for e in estimators for p in plants for seed in seeds] if across else []
    tasks = ([("run", (seed, s, base, e, p)) for e, p, s, seed in runs]
             + [("across", (seed, across, base, e, p)) for e, p, seed in pairs])
    results = run_tasks(tasks, jobs)
    cells: dict = {e: {p: {s: Cell(p) for s in snrs} for p in plants} for e in estimators}
    for (e, p, s, _), outcome in zip(runs, results):
        cells[e][p][s].runs.append(outcome)
    recurrence: dict = {e: {p: [] for p in plants} for e in estimators}
    for (e, p, _), outcome in zip(pairs, results[len(runs):]):
        recurrence[e][p].append(outcome)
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
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = ap.parse_args(argv)
    try:
        base = load_config(preset=args.preset).with_overrides("detection", window=args.window,
                                                              parameter_scales=args.scales)
    except FdiAuditError as err:
        ap.error(str(err))
    default = base.estimator.name
    estimators = args.estimator or sorted(ESTIMATORS, key=lambda e: e != default)
    across = None if args.no_across else tuple(args.across)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    cells, recurrence = evaluate(args.plant, args.snr, seeds, estimators, across, base, args.jobs)
    for e in estimators:
        print(f"\n## estimator {e}{' (the default)' if e == default else ''}, "
              f"seeds {seeds.start}..{seeds.stop - 1}\n")
        print(SUMMARY_HEADER)
        for plant in args.plant:
            for snr, cell in cells[e][plant].items():
                print(cell.row(snr))
        for plant in args.plant:
            print_delays_by_condition(cells[e][plant], plant)
        for plant in args.plant:
            for snr, cell in cells[e][plant].items():
                print_confusion(cell.confusion(), f"Confusion, {e}, {plant}, {snr:g} dB, {len(cell.runs)} runs "
                                                  f"(samples)")
        if across:
            print_across(recurrence[e], across)


if __name__ == "__main__":
    main()
