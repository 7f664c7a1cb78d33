"""Case generators and the harness of bench/hostile.py (the hostile-input suite of issue 14)."""

from __future__ import annotations

from . import (args_cases, config_cases, csv_cases, import_cases, mcap_cases, registry_cases, scenarios,
               simulate_cases)
from .harness import Case, Context, Result, run_all, run_case
from .inputs import Inputs

MODULES = [csv_cases, mcap_cases, registry_cases, import_cases, config_cases, args_cases, simulate_cases, scenarios]


def prepare(ctx: Context) -> Inputs:
    """Make the good material every case starts from (simulated logs, base registry, export)."""
    from concurrent.futures import ThreadPoolExecutor

    inp = Inputs(ctx)
    with ThreadPoolExecutor(3) as pool:  # the simulations run beside the base registry's analyses
        jobs = [pool.submit(getattr, inp, a) for a in ("good_csv", "third_csv")]
        inp.make_base()
        for j in jobs:
            j.result()
    inp.export_json
    inp.measure_baseline()
    return inp


def all_cases(ctx: Context, inp: Inputs) -> list[Case]:
    cases = [c for m in MODULES for c in m.cases(ctx, inp)]
    names = [c.name for c in cases]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"duplicate case names: {sorted(dup)[:5]}")
    return cases


__all__ = ["Case", "Context", "Inputs", "Result", "all_cases", "prepare", "run_all", "run_case"]
