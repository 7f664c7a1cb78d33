"""Smoke run of the hostile-input suite of issue 14 (bench/hostile.py).

A representative subset of its cases (the ones marked ``smoke``: malformed CSVs, damaged
MCAPs and a decompression bomb, broken and foreign registries, hostile imports, configs,
arguments, FIFOs and /dev/zero, a simulate memory bomb) runs through the same harness
functions as the full suite: each case a subprocess of the installed ``fdi-audit`` with a
timeout, a memory watch and its own registry copy. Every bad input must be refused with
one ``fdi-audit: error:`` line, without an internal error or traceback, without leaving
the registry changed, and nothing that should be refused may be accepted. The full suite
and its figures: ``python bench/hostile.py`` (docs/hardening.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
SMOKE_TIMEOUT_S = 120.0  # generous: CI runs it on a loaded machine


def describe(results) -> str:
    return "\n".join(f"{r.case.name} [{', '.join(r.flags)}] exit {r.proc.exit}: {r.detail or r.proc.stderr[-200:]}"
                     for r in results)


@pytest.mark.slow
def test_hostile_inputs_smoke_subset(tmp_path):
    sys.path.insert(0, str(BENCH))
    try:
        from hostile_cases import Context, all_cases, prepare, run_all
        from hostile_cases.harness import FDI
    finally:
        sys.path.remove(str(BENCH))
    if not FDI.exists():
        pytest.skip(f"no installed fdi-audit at {FDI}")
    ctx = Context(tmp_path, seed=14)
    cases = [c for c in all_cases(ctx, prepare(ctx)) if c.smoke]
    for c in cases:
        c.timeout = min(c.timeout, SMOKE_TIMEOUT_S)
    results = run_all(cases, ctx, jobs=2, confirm_hangs=False)
    assert len(results) >= 20

    def having(flag) -> str:
        return describe([r for r in results if flag in r.flags])
    assert having("internal-error") == "", "internal errors:\n" + having("internal-error")
    assert having("traceback") == "", "tracebacks:\n" + having("traceback")
    assert having("wrongly-accepted") == "", "wrongly accepted:\n" + having("wrongly-accepted")
    assert having("registry-changed") == "", "registry changed:\n" + having("registry-changed")
    failing = describe([r for r in results if r.flags])
    assert failing == "", "failing cases:\n" + failing
