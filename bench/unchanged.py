"""The check logs' results, to show a refactor leaves them unchanged.

Simulates the check logs (both plants, 30 and 40 dB SNR, CSV and MCAP), analyses each with
every estimator (a fresh registry per estimator and plant, so later logs are recognised
against earlier ones) and writes the ``--json`` segments and clusters of every run.
``--compare OLD.json`` lists every difference against an earlier run of this script.

    python bench/unchanged.py --json before.json            # on the old commit
    python bench/unchanged.py --json after.json --compare before.json [--rtol 1e-9]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from math import inf
from pathlib import Path

ESTIMATORS = ("auto", "rls", "els", "iv", "sriv", "kalman")
PLANTS = ("servo", "msd")
SNRS = (40, 30)
FORMATS = ("csv", "mcap")
SEED = 7  # not a seed any threshold was tuned on: this checks identity, not accuracy


def fdi_audit(*args: str) -> str:
    """stdout of one fdi-audit command; exits with its stderr if it fails."""
    done = subprocess.run([sys.executable, "-m", "fdi_audit", *args], capture_output=True, text=True)
    if done.returncode not in (0, 3):
        sys.exit(f"fdi-audit {' '.join(args)}: exit {done.returncode}: {done.stderr.strip()}")
    return done.stdout


def kept(report: dict) -> dict:
    """The parts of an analysis JSON a refactor must not change (no paths, times, ids of runs)."""
    logs = [{"segments": log["segments"], "samples": log["samples"], "warnings": log["warnings"]} for log in report["logs"]]
    return {"logs": logs, "clusters": report["clusters"]}


def run_all(folder: Path) -> dict:
    results = {}
    for plant in PLANTS:
        logs = []
        for snr in SNRS:
            for fmt in FORMATS:
                path = folder / f"{plant}-{snr}dB.{fmt}"
                fdi_audit("simulate", "--plant", plant, "--snr", str(snr), "--seed", str(SEED), "-o", str(path))
                logs.append(path)
        for estimator in ESTIMATORS:
            registry = folder / f"{plant}-{estimator}.db"
            for path in logs:
                out = fdi_audit("analyze", str(path), "--estimator", estimator, "--registry", str(registry), "--json")
                results[f"{path.name} {estimator}"] = kept(json.loads(out))
                print(f"{path.name:18} {estimator:7} {len(results[f'{path.name} {estimator}']['logs'][0]['segments'])} segments",
                      flush=True)
    return results


def float_gap(old, new) -> float:
    """The largest relative difference between the floats of ``old`` and ``new`` (JSON
    values), each relative to the largest magnitude among its siblings (a vector's or a
    matrix row's scale); inf if anything else differs (a kind, a bound, a cluster, a count)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return inf if old.keys() != new.keys() else max([float_gap(old[k], new[k]) for k in old], default=0.0)
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return inf
        if all(type(x) is float for x in old + new) and old:
            scale = max(abs(x) for x in old + new) or 1.0
            return max(abs(a - b) / scale for a, b in zip(old, new))
        return max([float_gap(a, b) for a, b in zip(old, new)], default=0.0)
    if type(old) is float and type(new) is float:
        return abs(old - new) / (max(abs(old), abs(new)) or 1.0)
    return 0.0 if old == new else inf


def differences(old: dict, new: dict, rtol: float) -> list[str]:
    """One line per run that is missing or differs beyond ``rtol`` (relative, floats only)."""
    out = [f"{key}: missing" for key in old if key not in new]
    for key in old:
        if key in new and old[key] != new[key]:
            gap = float_gap(old[key], new[key])
            if gap > rtol:
                out.append(f"{key}: differs" + ("" if gap == inf else f" (floats by {gap:.1e} relative)"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True, help="file to write the results to")
    parser.add_argument("--compare", help="an earlier --json file to compare against")
    parser.add_argument("--rtol", type=float, default=0.0,
                        help="floats may differ by this much, relative to their vector's scale "
                             "(a rounding-level change); everything else must be equal (default 0: bit for bit)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        results = run_all(Path(folder))
    Path(args.json).write_text(json.dumps(results, indent=1, sort_keys=True))
    if args.compare:
        old = json.loads(Path(args.compare).read_text())
        diff = differences(old, results, args.rtol)
        exact = sum(old.get(key) == value for key, value in results.items())
        gap = max([float_gap(old[k], results[k]) for k in results if k in old], default=0.0)
        print("\n".join(diff) if diff else f"all {len(results)} runs unchanged: {exact} bit for bit, "
              f"the others' floats within {gap:.1e} relative")
        sys.exit(1 if diff else 0)


if __name__ == "__main__":
    main()
