"""Hostile-input suite of issue 14 (run by hand, never part of the default test run).

    /work/venv/bin/python bench/hostile.py [--jobs 2] [--kills 60] [--json out.json]
                                           [--only REGEX] [--seed N] [--smoke] [--list]

Generates every bad input itself into a temporary directory (nothing is committed but the
generators in bench/hostile_cases/): malformed CSVs, malformed and hostile MCAPs
(truncations, flipped bytes, bad CRCs, decompression bombs, bad ROS 2 schemas), hostile
registries, config TOMLs and flags, arguments (huge ids, invalid UTF-8, FIFOs, /dev/zero),
import files, simulate arguments, and the multi-command scenarios of the issue's defects.
Each case runs as a subprocess of the installed ``fdi-audit`` with a timeout, a memory
watch and its own copy of the registry, and is classified (bench/hostile_cases/harness.py):
ok-refused / ok-usage / ok-accepted, or a failure (hang, crash, over-memory, traceback,
internal-error, registry-changed, wrongly-accepted, wrongly-refused, check-failed,
unclear-stderr, slow). Then at least ``--kills`` SIGKILLs of analyze at random moments,
each followed by an integrity and consistency check of the registry
(bench/hostile_cases/sigkill.py). Prints a summary table, the figures and every failing
case grouped by area; ``--json`` writes all of it. Exit status 1 if anything failed."""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from hostile_cases import Context, all_cases, prepare, run_all  # noqa: E402
from hostile_cases.harness import FAILURES, OK  # noqa: E402

AREAS = ["registry", "mcap", "csv-input", "cli-config", "other"]


def select(cases, only: str | None, smoke: bool):
    if smoke:
        cases = [c for c in cases if c.smoke]
    if only:
        pattern = re.compile(only)
        cases = [c for c in cases if pattern.search(c.name)]
    return cases


def figures(results, kills: dict | None, ctx=None) -> dict:
    flags = Counter(f for r in results for f in r.flags)
    changed_fail = sum(1 for r in results if "registry-changed" in r.flags and r.proc.exit != 0)
    changed_ro = sum(1 for r in results if "registry-changed" in r.flags and r.proc.exit == 0)
    out = {
        "cases": len(results),
        "expected_refusals": sum(r.case.expect == "refuse" for r in results),
        "expected_either": sum(r.case.expect == "either" for r in results),
        "expected_accepts": sum(r.case.expect == "accept" for r in results),
        "failing_cases": sum(bool(r.flags) for r in results),
        "internal_errors": flags["internal-error"],
        "tracebacks": flags["traceback"],
        "wrongly_accepted": flags["wrongly-accepted"],
        "wrongly_refused": flags["wrongly-refused"],
        "hangs": flags["hang"],
        "crashes": flags["crash"],
        "over_memory": flags["over-memory"],
        "registry_changed_on_failure": changed_fail,
        "registry_changed_by_read_only_command": changed_ro,
        "unclear_stderr": flags["unclear-stderr"],
        "check_failed": flags["check-failed"],
        "slow": flags["slow"],
        "setup_failed": flags["setup-failed"],
        "usage_errors_exit_2": sum(r.outcome == "ok-usage" for r in results),
    }
    if ctx is not None and ctx.baseline_mb:
        out["plain_analyze_peak_mb"] = round(ctx.baseline_mb)
        out["memory_limit_mb"] = round(ctx.memory_limit_mb)
    if kills is not None:
        out.update({"sigkills": kills["kills"], "sigkills_aimed_at_the_write": kills["aimed_at_write"],
                    "sigkills_after_the_write_began": kills["after_write_began"],
                    "corrupt_or_partial_registries": kills["corrupt_or_partial"],
                    "registries_not_opening": kills["not_opening"]})
    return out


def table(results) -> str:
    cols = OK + FAILURES + ["setup-failed"]
    cols = [c for c in cols if any(r.outcome == c for r in results)]
    by = defaultdict(Counter)
    for r in results:
        by[r.case.category][r.outcome] += 1
    head = ["category", "cases"] + cols
    rows = [[cat, str(sum(cnt.values()))] + [str(cnt[c] or "") for c in cols] for cat, cnt in by.items()]
    total = Counter(r.outcome for r in results)
    rows.append(["TOTAL", str(len(results))] + [str(total[c] or "") for c in cols])
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "| " + " | ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths))) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(head), sep] + [line(r) for r in rows])


def failures_by_area(results) -> str:
    out = []
    by = defaultdict(list)
    for r in results:
        if r.flags:
            by[r.case.area].append(r)
    for area in AREAS + sorted(set(by) - set(AREAS)):
        if not by.get(area):
            continue
        out.append(f"\n## {area}: {len(by[area])} failing")
        for r in sorted(by[area], key=lambda r: r.case.name):
            argv = " ".join(a if isinstance(a, str) else repr(a) for a in r.proc.argv[1:])
            argv = argv if len(argv) < 160 else argv[:157] + "..."
            lines = r.proc.stderr.strip().splitlines()
            err = " | ".join(lines[-2:])[:300]
            why = "; ".join(d for d in r.detail.split("; ") if d and d not in lines)
            out.append(f"- {r.case.name} [{', '.join(r.flags)}] exit {r.proc.exit}, {r.proc.cpu_s:.1f} s CPU, "
                       f"{r.proc.peak_mb:.0f} MB\n    $ fdi-audit {argv}\n    stderr: {err or '(empty)'}"
                       + (f"\n    why: {why}" if why else ""))
    return "\n".join(out)


def print_figures(fig: dict) -> None:
    print("\nfigures:")
    for k, v in fig.items():
        print(f"  {k.replace('_', ' ')}: {v}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    ap.add_argument("--kills", type=int, default=60, help="SIGKILLs of analyze (0: none)")
    ap.add_argument("--only", help="run only cases whose name matches this regex, e.g. 'mcap/bomb'")
    ap.add_argument("--smoke", action="store_true", help="only the smoke subset (tests/test_hostile_smoke.py)")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--workdir", type=Path, help="keep generated inputs here (default: a temporary directory)")
    ap.add_argument("--list", action="store_true", help="list the selected cases and exit")
    ap.add_argument("--kills-only", action="store_true", help="only the SIGKILL test")
    args = ap.parse_args(argv)

    root = args.workdir or Path(tempfile.mkdtemp(prefix="fdi-hostile-"))
    ctx = Context(root, args.seed)
    t0 = time.monotonic()
    try:
        print(f"preparing inputs in {root} ...", flush=True)
        inp = prepare(ctx)
        cases = select(all_cases(ctx, inp), args.only, args.smoke)
        if args.list:
            for c in cases:
                print(f"{c.name:70s} {c.area:10s} expect {c.expect}")
            print(f"{len(cases)} cases")
            return 0
        print(f"{len(cases)} cases on {args.jobs} jobs; a plain analyze peaks at {ctx.baseline_mb:.0f} MB: memory "
              f"limit {ctx.memory_limit_mb:.0f} MB (decompression bombs 300 MB)", flush=True)

        def progress(res, done, total):
            mark = "FAIL " + ",".join(res.flags) if res.flags else res.outcome
            print(f"[{done}/{total}] {res.case.name}: {mark} ({res.proc.wall_s:.1f} s)", flush=True)
        results = [] if args.kills_only else run_all(cases, ctx, args.jobs, progress)
        kills = None
        if args.kills > 0 and (args.kills_only or not (args.only or args.smoke)):
            from hostile_cases.sigkill import run_kills

            print(f"\n{args.kills} SIGKILLs of analyze ...", flush=True)

            def kprog(k, done, total):
                print(f"  kill {k.index} ({k.scenario}, {k.mode}, {k.delay_s:.3f} s): "
                      + (f"{k.state}, opens {k.opens}" + (f", PROBLEMS {k.problems}" if k.problems else "")
                         if k.killed else "finished first"), flush=True)
            kills = run_kills(root / "kills", ctx.base_registry, inp.third_csv, ctx.inputs / "first.csv",
                              args.kills, seed=args.seed, progress=kprog)
        fig = figures(results, kills, ctx)
        print("\n" + table(results))
        print_figures(fig)
        if kills is not None:
            print(f"  sigkill states: {kills['states']}; finished before the kill: {kills['finished_before_kill']}; "
                  f"reference runs: {kills['reference']}")
        print(failures_by_area(results))
        print(f"\n{time.monotonic() - t0:.0f} s in all")
        if args.json:
            args.json.write_text(json.dumps({"figures": fig, "cases": [r.as_json() for r in results],
                                             "sigkill": kills, "seed": args.seed}, indent=1))
            print(f"wrote {args.json}")
        bad = fig["failing_cases"] or (kills and (kills["corrupt_or_partial"] or kills["kills"] < args.kills))
        return 1 if bad else 0
    finally:
        if args.workdir is None:
            from hostile_cases.harness import unfreeze

            for d in (root / "cases").glob("*"):
                unfreeze(d)
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
