"""Monte Carlo on logs shaped like real recordings (issue 16): random plants, random faults,
operational commands, real clocks (run by hand).

    python bench/realistic.py --plant servo msd --snr 40 30 --runs 100 --jobs 2

Each log is analysed in both modes (``--mode``): two-sided (the default) and causal
(``--causal``), scored by the same rules (bench/accuracy.py's, ``outcome_of``) side by side.

Seeds: REPORT seeds are 100 000 and up (the default ``--first-seed``); seeds below
100 000 are for development (the tests use 0-99). Do not report numbers made on
development seeds, and do not tune on report seeds.

Each run (seed s, plant family, SNR): a plant drawn at random (``fdi_audit.sim.random_plants``:
physical parameters over ranges, armature inductance / actuator lag, drive saturation,
Coulomb + viscous friction, an encoder), three faults each a change of one random
physical parameter by a factor in 0.3-0.7 or 1.5-5 (visible to a linear model), in the
order nominal, f1, f2, nominal, f3, f1, 40 s each (servo, 0.02 s) or 90 s (msd, 0.05 s);
integrated at 50 internal steps per sample; a command of a kind drawn per run from
prbs, steps, ramps, sweep, mixed (``--command`` fixes it); a clock with jitter drawn in
0-2 % of the sample time and drops in 0-0.5 % (``--jitter``, ``--drop`` fix them). The
log is written to a CSV with its recorded times and analysed as a user's would be
(``fdi_audit.analyze``: reader, aligner, stage 1, stage 2; no registry); each analysed
sample's true condition is that of the last simulated sample at or before its time.

A run passes as in bench/accuracy.py: every condition in exactly one cluster, distinct
conditions in distinct clusters, no pure/impure mix-up, no transition zone inside a steady
condition, every change detected within 5 s (changes inside unexcited input are not
counted). ``--without EFFECT ...`` switches effects off (inductance, saturation, coulomb,
quantisation, clock) to see which one failures come from. Also counted: "long zones", the transition zones that last longer than
``--zone-bound`` detector windows (default stage 1's bound ``ZONE_BOUND_WINDOWS``, 10: 30 s
on the servo, 75 s on the msd, the start-up's included; stage 1 reports such a zone with the
reason "model-mismatch") within one stationary
stretch, and per failure kind
the runs that show it (a run may show several).

Runs are spread over ``--jobs`` spawned processes; the results do not depend on it."""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import (MODES, SUMMARY_HEADER, Cell, RunOutcome, config_for, outcome_of, print_confusion,  # noqa: E402
                      run_tasks)

import fdi_audit  # noqa: E402

from fdi_audit.config import Config, load_config  # noqa: E402
from fdi_audit.errors import FdiAuditError  # noqa: E402
from fdi_audit.logs import write_csv  # noqa: E402
from fdi_audit.sim.commands import KINDS  # noqa: E402
from fdi_audit.sim.faults import Condition  # noqa: E402
from fdi_audit.sim.realistic import REAL_PLANTS, random_setup, simulate_realistic  # noqa: E402
from fdi_audit.stage1.stretches import ZONE_BOUND_WINDOWS  # noqa: E402

SECONDS = {"servo": 40.0, "msd": 90.0}  # per condition
REPORT_SEEDS = 100_000
ROLES = ["nominal", "fault 1", "fault 2", "fault 3"]
JITTER = (0.0, 0.02)  # std / sample time, drawn per run
DROP = (0.0, 0.005)  # probability, drawn per run
INTERNAL_RATE = 50
FAILURE_KINDS = ("missed change", "late detection (> 5 s)", "false transition", "long zone",
                 "condition never classified", "condition split over clusters",
                 "conditions merged into one cluster", "impure segment")


@dataclass(frozen=True)
class Setting:
    """What one run draws besides the plant: command kind, jitter, drop."""

    command: str
    jitter: float
    drop: float


def setting_of(seed: int, command: str | None, jitter: float | None, drop: float | None) -> Setting:
    """The run's command and clock, from the random stream (seed, 2); fixed ones as given."""
    rng = np.random.default_rng([seed, 2])
    drawn = Setting(KINDS[rng.integers(len(KINDS))], rng.uniform(*JITTER), rng.uniform(*DROP))
    return Setting(command or drawn.command, drawn.jitter if jitter is None else jitter,
                   drawn.drop if drop is None else drop)


#: ``--without`` EFFECT: the parameter values that switch it off, per plant
NEUTRAL = {
    "inductance": {"servo": {"La": 1e-6}, "msd": {"tau": 1e-6}},
    "saturation": {"servo": {"Vmax": 1e9}, "msd": {"Fmax": 1e9}},
    "coulomb": {"servo": {"Tc": 0.0}, "msd": {"Fc": 0.0}},
    "quantisation": {"servo": {"counts": 1e12}, "msd": {"counts": 1e12}},
}
EFFECTS = (*NEUTRAL, "clock")


def without_effects(plant: str, base, schedule, effects) -> tuple:
    """``base`` and ``schedule`` with ``effects`` (``EFFECTS`` but "clock") switched off; a
    fault of a neutralised parameter keeps its factor."""
    neutral = {k: v for e in effects if e in NEUTRAL for k, v in NEUTRAL[e][plant].items()}
    new = base.with_overrides(neutral)
    out = []
    for c in schedule:
        over = tuple((k, v / getattr(base, k) * getattr(new, k)) for k, v in c.overrides)
        out.append(Condition(c.name, over, c.duration, c.input))
    return new, out


def simulate_run(seed: int, snr: float, plant: str, setting: Setting, without=()):
    base, schedule = random_setup(plant, seed, SECONDS[plant])
    base, schedule = without_effects(plant, base, schedule, without)
    if "clock" in without:
        setting = Setting(setting.command, 0.0, 0.0)
    r = simulate_realistic(schedule, seed=seed, sample_time=REAL_PLANTS[plant].sample_time, snr_db=snr,
                           command=setting.command, jitter=setting.jitter, drop=setting.drop,
                           internal_rate=INTERNAL_RATE, base=base)
    order = {name: ROLES[i] for i, name in enumerate(r.names)}  # nominal, f1, f2, f3 by appearance
    r.names = [order[n] for n in r.names]
    return r


def long_zones(segments, condition: np.ndarray, bound: int) -> int:
    """Transition zones with more than ``bound`` samples inside one stationary stretch."""
    edges = np.concatenate([[0], np.flatnonzero(np.diff(condition)) + 1, [len(condition)]])
    count = 0
    for s in segments:
        if s.kind != "transition":
            continue
        inside = np.minimum(edges[1:], s.end) - np.maximum(edges[:-1], s.start)
        count += bool(inside.max() > bound)
    return count


@dataclass
class RealOutcome:
    """A RunOutcome plus the run's setting, its long zones and its failure kinds."""

    outcome: RunOutcome
    setting: Setting
    long_zones: int
    failures: tuple[str, ...]
    unexcited: float  # share of the samples in unexcited segments


def failure_kinds(o: RunOutcome, zones: int) -> tuple[str, ...]:
    s, d = o.score, np.array(o.score.delays)
    found = {
        "missed change": bool(np.isinf(d).any()),
        "late detection (> 5 s)": bool((np.isfinite(d) & (d > 5.0)).any()),
        "false transition": s.false_transitions > 0,
        "long zone": zones > 0,
        "condition never classified": any(len(c) == 0 for c in s.mapping.values()),
        "condition split over clusters": any(len(c) > 1 for c in s.mapping.values()),
        "conditions merged into one cluster": not s.distinct_clusters,
        "impure segment": s.impure > 0,
    }
    return tuple(k for k in FAILURE_KINDS if found[k])


def read_as_logged(r, cfg: Config):
    """The log as a user has it: written to a CSV with its recorded times, then analysed by
    ``fdi_audit.analyze`` (the reader and the aligner included: a dropped sample is filled
    in, the sample time estimated). (its ``LogResult``, with the aligned t, u, y; the true
    condition of each analysed sample, (n,) int, from the last simulated sample at or
    before its time)."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.csv"
        write_csv(path, r.t, r.u, r.y)
        log = fdi_audit.analyze(path, cfg, keep_samples=True).logs[0]
    at = np.searchsorted(r.t, log.log.t0 + log.log.t + 1e-9 * log.log.sample_time, side="right") - 1
    return log, r.condition[np.clip(at, 0, len(r.t) - 1)]


def analyse_as_logged(r, cfg: Config) -> tuple[list, np.ndarray]:
    """``read_as_logged``'s (segments, true condition per analysed sample)."""
    log, condition = read_as_logged(r, cfg)
    return log.segments, condition


def one_run(seed: int, snr: float, plant: str, setting: Setting, base: Config | None,
            zone_bound: float, without=(), modes: tuple[str, ...] = tuple(MODES)) -> dict[str, RealOutcome]:
    """One simulated log analysed in each of ``modes``: {mode: RealOutcome}."""
    r = simulate_run(seed, snr, plant, setting, without)
    ts = REAL_PLANTS[plant].sample_time
    out = {}
    for mode in modes:
        cfg = config_for(base, None, mode)
        segments, condition = analyse_as_logged(r, cfg)
        outcome = outcome_of(segments, condition, r.names, ROLES, cfg, ts, r.t[-1] / 3600)
        zones = long_zones(segments, condition, int(round(zone_bound * cfg.detection.window)))
        unexcited = sum(s.end - s.start for s in segments if s.kind == "unexcited") / len(condition)
        out[mode] = RealOutcome(outcome, setting, zones, failure_kinds(outcome, zones), unexcited)
    return out


def _run_task(args):
    return one_run(*args)


def evaluate(plants: list[str], snrs: list[float], seeds: range, *, command=None, jitter=None, drop=None,
             base: Config | None = None, zone_bound: float = ZONE_BOUND_WINDOWS, without=(), jobs: int = 1,
             modes: tuple[str, ...] = tuple(MODES)) -> dict:
    """{mode: {plant: {snr: [RealOutcome per seed]}}}; each log simulated once."""
    keys = [(p, s, seed) for p in plants for s in snrs for seed in seeds]
    tasks = [(seed, s, p, setting_of(seed, command, jitter, drop), base, zone_bound, tuple(without), modes)
             for p, s, seed in keys]
    out: dict = {m: {p: {s: [] for s in snrs} for p in plants} for m in modes}
    for (p, s, _), result in zip(keys, run_tasks(tasks, jobs, _run_task)):
        for m in modes:
            out[m][p][s].append(result[m])
    return out


def print_tables(results: dict, zone_bound: float) -> None:
    """``evaluate``'s results: the summary with the modes side by side, then per mode the
    failure kinds, the runs passing by command and the confusion matrices."""
    modes = list(results)
    first = results[modes[0]]
    head, rule = SUMMARY_HEADER.split("\n")
    print(f"{head} long zones (> {zone_bound:g} windows) | runs with long zones |\n{rule}---|---|")
    for plant, cells in first.items():
        for snr in cells:
            for m in modes:
                runs = results[m][plant][snr]
                cell = Cell(plant, [r.outcome for r in runs])
                print(cell.row(snr, m) + f" {sum(r.long_zones for r in runs)} | {sum(r.long_zones > 0 for r in runs)} |")
    print("\nRuns failing by failure kind (a run may show several):\n")
    print("| plant | SNR [dB] | mode | runs | failing | " + " | ".join(FAILURE_KINDS)
          + " | changes inside unexcited input | samples unexcited [%] |")
    print("|---|---|---|---|---|" + "---|" * (len(FAILURE_KINDS) + 2))
    for plant, cells in first.items():
        for snr in cells:
            for m in modes:
                runs = results[m][plant][snr]
                kinds = Counter(k for r in runs for k in r.failures)
                print(f"| {plant} | {snr:g} | {m} | {len(runs)} | {sum(not r.outcome.passed for r in runs)} | "
                      + " | ".join(str(kinds[k]) for k in FAILURE_KINDS)
                      + f" | {sum(r.outcome.score.unexcited_changes for r in runs)} of "
                      f"{sum(len(r.outcome.changes) for r in runs)} | {100 * np.mean([r.unexcited for r in runs]):.0f} |")
    print("\nRuns passing by command:\n")
    print("| plant | SNR [dB] | mode | " + " | ".join(KINDS) + " |")
    print("|---|---|---|" + "---|" * len(KINDS))
    for plant, cells in first.items():
        for snr in cells:
            for m in modes:
                runs = results[m][plant][snr]
                row = []
                for k in KINDS:
                    of = [r for r in runs if r.setting.command == k]
                    row.append(f"{sum(r.outcome.passed for r in of)} / {len(of)}")
                print(f"| {plant} | {snr:g} | {m} | " + " | ".join(row) + " |")
    for m in modes:
        for plant, cells in results[m].items():
            for snr, runs in cells.items():
                conf = Cell(plant, [r.outcome for r in runs]).confusion()
                print_confusion(conf, f"Confusion, {m}, {plant}, {snr:g} dB, {len(runs)} runs (samples)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", nargs="+", default=["servo", "msd"], choices=sorted(REAL_PLANTS))
    ap.add_argument("--snr", type=float, nargs="+", default=[40, 30])
    ap.add_argument("--runs", type=int, default=50, help="runs per (plant, SNR)")
    ap.add_argument("--first-seed", type=int, default=REPORT_SEEDS,
                    help=f"first seed (report seeds: >= {REPORT_SEEDS}; development: below)")
    ap.add_argument("--command", choices=KINDS, default=None, help="fix the command kind (default: drawn per run)")
    ap.add_argument("--jitter", type=float, default=None, help="fix the clock jitter (std / sample time)")
    ap.add_argument("--drop", type=float, default=None, help="fix the drop probability")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--zone-bound", type=float, default=ZONE_BOUND_WINDOWS, help="long-zone bound [detector windows]")
    ap.add_argument("--without", nargs="+", choices=EFFECTS, default=[],
                    help="switch effects off, to see which one a failure comes from")
    ap.add_argument("--mode", nargs="+", choices=list(MODES), default=list(MODES),
                    help="segmentation modes (default: both, side by side)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = ap.parse_args(argv)
    try:
        base = load_config(preset=args.preset)
    except FdiAuditError as err:
        ap.error(str(err))
    seeds = range(args.first_seed, args.first_seed + args.runs)
    kind = "REPORT" if seeds.start >= REPORT_SEEDS else "DEVELOPMENT"
    print(f"## realistic plants, preset {args.preset}, estimator {base.estimator.name}, "
          f"seeds {seeds.start}..{seeds.stop - 1} ({kind} seeds)"
          + (f", without {', '.join(args.without)}" if args.without else "") + "\n")
    results = evaluate(args.plant, args.snr, seeds, command=args.command, jitter=args.jitter, drop=args.drop,
                       base=base, zone_bound=args.zone_bound, without=args.without, jobs=args.jobs,
                       modes=tuple(args.mode))
    print_tables(results, args.zone_bound)


if __name__ == "__main__":
    main()
