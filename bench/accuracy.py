"""Monte-Carlo accuracy of the default pipeline on the paper's servo (run by hand).

    python bench/accuracy.py --snr 50 40 30 20 --seeds 60 --first-seed 200 [--estimator rls]

Each run: nominal, two shuffled faults, nominal, the third fault, the first fault again
(30 s each). A run passes when every condition maps to exactly one cluster, distinct
conditions to distinct clusters, no transition zone lies inside a steady condition and
every change is detected within 5 s."""

from __future__ import annotations

import argparse

import numpy as np

from fdi_audit.clustering import DecisionDirectedClusterer
from fdi_audit.config import load_config
from fdi_audit.pipeline import classify, run_stage1
from fdi_audit.scoring import score
from fdi_audit.sim import parse_schedule, simulate

FAULTS = ["no-speed-feedback", "low-armature-resistance", "high-friction"]


def one_run(seed: int, snr: float, preset: str, estimator: str | None):
    rng = np.random.default_rng(1000 + seed)
    f = list(rng.permutation(FAULTS))
    order = ["nominal", f[0], f[1], "nominal", f[2], f[0]]
    r = simulate(parse_schedule(",".join(f"{c}:30" for c in order)), seed=seed, snr_db=snr)
    cfg = load_config(preset=preset).with_overrides("estimator", name=estimator)
    segments = classify([run_stage1(r.u, r.y, cfg)],
                        DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))[0]
    steady_hours = len(r.y) * 0.02 / 3600
    return score(segments, r.condition, r.names, 0.02), steady_hours


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--snr", type=float, nargs="+", default=[50, 40, 30])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--estimator", default=None, help="override the preset's estimator")
    args = ap.parse_args()
    print(f"| SNR [dB] | runs | runs passing | missed changes | false transitions / h "
          f"| isolation errors | delay mean [s] | delay p95 [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for snr in args.snr:
        passed = missed = false = isolation = 0
        delays, hours = [], 0.0
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            s, h = one_run(seed, snr, args.preset, args.estimator)
            hours += h
            finite = [d for d in s.delays if np.isfinite(d)]
            delays += finite
            missed += len(s.delays) - len(finite)
            false += s.false_transitions
            bad_iso = not (s.one_cluster_per_condition and s.distinct_clusters) or s.impure > 0
            isolation += bad_iso
            passed += (not bad_iso and s.false_transitions == 0 and len(finite) == len(s.delays)
                       and max(s.delays) <= 5.0)
        print(f"| {snr:g} | {args.seeds} | {passed} | {missed} | {false / hours:.2f} | {isolation} "
              f"| {np.mean(delays):.2f} | {np.percentile(delays, 95):.2f} |", flush=True)


if __name__ == "__main__":
    main()
