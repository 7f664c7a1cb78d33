"""The persistent-excitation check on simulated plants (run by hand).

    python bench/excitation.py --plant servo msd --snr 50 40 30 20 --seeds 30 --first-seed 10

Part 1, PRBS logs (nominal, 60 s servo / 150 s msd): the weakest direction's information
per window (``stage1.excitation``), worst window of each log; a log with any window
below the threshold counts as flagged. Part 2, a held input: nominal T, nominal with the
input held T/3, nominal T, one fault T (T = 30 s servo, 90 s msd; the fault cycles over
the plant's faults by seed), analysed against the same log without the hold (same seed).
A run passes when its only unexcited segment lies within one window of the hold, the
converged segments go to the same clusters in the same order as without the hold, every
change is detected and no transition is false."""

from __future__ import annotations

import argparse

import numpy as np

from fdi_audit.stage2 import DecisionDirectedClusterer
from fdi_audit.config import load_config
from fdi_audit.stage1.excitation import MIN_INFORMATION
from fdi_audit.stage1 import excitation_monitor, run_stage1
from fdi_audit.stage2 import classify
from fdi_audit.sim.scoring import score
from fdi_audit.sim import PLANTS, parse_schedule, simulate

SECONDS = {"servo": 30, "msd": 90}


def simulated(plant: str, schedule: str, seed: int, snr: float):
    p = PLANTS[plant]
    return simulate(parse_schedule(schedule, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                    base=p.params)


def worst_information(plant: str, seed: int, snr: float) -> float:
    r = simulated(plant, f"nominal:{SECONDS[plant] * 5 / 3:g}", seed, snr)
    return min(excitation_monitor(load_config()).feed(r.u).information)


def clusters_in_order(segments) -> list[int]:
    out = [s.cluster for s in segments if s.kind == "converged"]
    return [c for i, c in enumerate(out) if i == 0 or out[i - 1] != c]


def analysed(r, plant: str):
    cfg = load_config()
    segments = classify([run_stage1(r.u, r.y, cfg)], DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))[0]
    return segments, score(segments, r.condition, r.names, PLANTS[plant].sample_time)


def hold_run(plant: str, seed: int, snr: float) -> tuple[bool, bool]:
    """(with the hold passes, without the hold the same criteria but the unexcited one pass)."""
    t = SECONDS[plant]
    faults = [f for f in PLANTS[plant].faults if f != "nominal"]
    schedule = f"nominal:{t},nominal@hold:{t / 3:g},nominal:{t},{faults[seed % len(faults)]}:{t}"
    held, plain = simulated(plant, schedule, seed, snr), simulated(plant, schedule.replace("@hold", ""), seed, snr)
    (sh, ch), (sp, cp) = analysed(held, plant), analysed(plain, plant)
    (h0, h1), = [(s["start"], s["end"]) for s in held.truth["segments"] if s["input"] == "hold"]
    n = load_config().detection.window
    unexcited = [s for s in sh if s.kind == "unexcited"]
    covered = len(unexcited) == 1 and abs(unexcited[0].start - h0) <= n and abs(unexcited[0].end - h1) <= n

    def clean(s):
        return np.isfinite(s.delays).all() and s.false_transitions == 0

    return covered and clean(ch) and clusters_in_order(sh) == clusters_in_order(sp), clean(cp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", nargs="+", default=["servo", "msd"], choices=sorted(PLANTS))
    ap.add_argument("--snr", type=float, nargs="+", default=[50, 40, 30, 20])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=10)
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(f"| plant | SNR [dB] | PRBS logs | flagged (< {MIN_INFORMATION:g}) | worst window, min over logs "
          "| worst window, median | hold runs passing | the same runs without the hold passing |")
    print("|---|---|---|---|---|---|---|---|")
    for plant in args.plant:
        for snr in args.snr:
            worst = [worst_information(plant, seed, snr) for seed in seeds]
            runs = [hold_run(plant, seed, snr) for seed in seeds]
            print(f"| {plant} | {snr:g} | {len(worst)} | {sum(w < MIN_INFORMATION for w in worst)} "
                  f"| {min(worst):.1f} | {np.median(worst):.1f} | {sum(h for h, _ in runs)} "
                  f"| {sum(p for _, p in runs)} |", flush=True)


if __name__ == "__main__":
    main()
