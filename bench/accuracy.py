"""Monte-Carlo accuracy of the pipeline on simulated plants (run by hand).

    python bench/accuracy.py --plant servo msd --snr 50 40 30 20 --seeds 40 --first-seed 200 [--estimator rls]

Each run: nominal, two shuffled faults, nominal, the third fault, the first fault again,
each held for 1500 (servo, 30 s) or 1800 (msd, 90 s) samples. A run passes when every
condition maps to exactly one cluster, distinct conditions to distinct clusters, no
transition zone lies inside a steady condition and every change is detected within 5 s."""

from __future__ import annotations

import argparse

import numpy as np

from fdi_audit.clustering import DecisionDirectedClusterer
from fdi_audit.config import load_config
from fdi_audit.pipeline import classify, run_stage1
from fdi_audit.scoring import score
from fdi_audit.sim import PLANTS, parse_schedule, simulate

SECONDS = {"servo": 30.0, "msd": 90.0}  # per condition
FAULTS = [f for f in PLANTS["servo"].faults if f != "nominal"]


def faults_of(plant: str) -> list[str]:
    return [f for f in PLANTS[plant].faults if f != "nominal"]


def schedule_order(seed: int, faults: list[str]) -> list[str]:
    rng = np.random.default_rng(1000 + seed)
    f = list(rng.permutation(faults))
    return ["nominal", f[0], f[1], "nominal", f[2], f[0]]


def simulate_run(seed: int, snr: float, plant: str = "servo"):
    p = PLANTS[plant]
    order = schedule_order(seed, faults_of(plant))
    text = ",".join(f"{c}:{SECONDS[plant]:g}" for c in order)
    return simulate(parse_schedule(text, p), seed=seed, snr_db=snr, sample_time=p.sample_time,
                    base=p.params)


def one_run(seed: int, snr: float, preset: str = "default", estimator: str | None = None,
            plant: str = "servo"):
    """(Score, hours of operation) of one simulated run analysed from scratch."""
    r = simulate_run(seed, snr, plant)
    cfg = load_config(preset=preset).with_overrides("estimator", name=estimator)
    segments = classify([run_stage1(r.u, r.y, cfg)],
                        DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))[0]
    ts = PLANTS[plant].sample_time
    return score(segments, r.condition, r.names, ts), len(r.y) * ts / 3600


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", nargs="+", default=["servo"], choices=sorted(PLANTS))
    ap.add_argument("--snr", type=float, nargs="+", default=[50, 40, 30])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--estimator", default=None, help="override the preset's estimator")
    args = ap.parse_args()
    print("| plant | SNR [dB] | runs | runs passing | missed changes | false transitions / h "
          "| isolation errors | delay mean [s] | delay p95 [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for plant in args.plant:
        for snr in args.snr:
            passed = missed = false = isolation = 0
            delays, hours = [], 0.0
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                s, h = one_run(seed, snr, args.preset, args.estimator, plant)
                hours += h
                finite = [d for d in s.delays if np.isfinite(d)]
                delays += finite
                missed += len(s.delays) - len(finite)
                false += s.false_transitions
                bad_iso = not (s.one_cluster_per_condition and s.distinct_clusters) or s.impure > 0
                isolation += bad_iso
                passed += (not bad_iso and s.false_transitions == 0
                           and len(finite) == len(s.delays) and max(s.delays) <= 5.0)
            mean = f"{np.mean(delays):.2f}" if delays else "-"
            p95 = f"{np.percentile(delays, 95):.2f}" if delays else "-"
            print(f"| {plant} | {snr:g} | {args.seeds} | {passed} | {missed} | {false / hours:.2f} "
                  f"| {isolation} | {mean} | {p95} |", flush=True)


if __name__ == "__main__":
    main()
