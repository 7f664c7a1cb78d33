"""Stage 2 alone, in patterns per CPU second (run by hand: python bench/stage2_speed.py).

The patterns are stage 1's on bench/speed.py's simulated log; stage 2 is timed as the CLI
runs it (``stage2.classify``: the decision-directed clusterer through ``stage2.Classifier``)
and as analysis.beside feeds it (tiles in steps of ``beside.STEP``), CPU time, min of
``--repeat``. ``--profile`` prints cProfile's top calls of one run instead."""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from speed import make_log  # noqa: E402


def stage1_logs(samples: int, preset: str | None):
    from fdi_audit.config import load_config
    from fdi_audit.stage1 import run_stage1

    cfg = load_config(preset=preset)
    u, y = make_log(samples)
    return cfg, [run_stage1(u, y, cfg)]


def classify_whole(cfg, logs):
    from fdi_audit.stage2 import DecisionDirectedClusterer
    from fdi_audit.stage2 import classify

    return classify(logs, DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))


def classify_stepped(cfg, logs):
    """As analysis.beside feeds the classifier: each stretch's tiles in steps of STEP."""
    from fdi_audit.stage2 import DecisionDirectedClusterer
    from fdi_audit.stage2 import Classifier
    from fdi_audit.analysis.beside import STEP

    c = Classifier(DecisionDirectedClusterer(cfg.clustering, cfg.model.dim))
    for stretches in logs:
        c.begin_log()
        for s in stretches:
            for i in range(0, len(s.patterns), STEP):
                c.patterns(s.patterns[i:i + STEP])
            c.stretch(s)
        c.end_log()
    return c.finish()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2_000_000)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    cfg, logs = stage1_logs(args.samples, args.preset)
    n = sum(len(s.patterns) for log in logs for s in log)
    print(f"{args.samples} samples, preset {args.preset}: {n} patterns in "
          f"{sum(len(log) for log in logs)} stretches")
    if args.profile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.runcall(classify_stepped, cfg, logs)
        pstats.Stats(pr).sort_stats("tottime").print_stats(25)
        return
    for name, fn in (("whole stretches (classify)", classify_whole), ("steps (analysis.beside)", classify_stepped)):
        best = float("inf")
        for _ in range(args.repeat):
            t = time.process_time()
            fn(cfg, logs)
            best = min(best, time.process_time() - t)
        print(f"{name}: {n / best:,.0f} patterns/s ({best:.3f} s CPU)")


if __name__ == "__main__":
    main()
