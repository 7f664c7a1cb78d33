"""Sequences of commands from issue 14's defects that no single bad input shows: cluster-id
reuse after forget (1), re-import (4), export -> import -> export (15), a stored result
returned for another config without saying so (19), the ms-timeline crash (20), merge
then --force (1, contributions)."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from .consistency import problems
from .harness import Case

REGRESSIONS = Path("/work/shared/regressions")


def rows(reg, sql, *args):
    con = sqlite3.connect(reg)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def check_no_id_reuse(proc, where):
    """Defect 1: after `forget 3`, a new cluster must not get id 3 again, and re-analysing
    an old log with --force must not take its patterns out of somebody else's cluster."""
    if proc.exit != 0:
        return None
    reg = where["reg"]
    run = rows(reg, "SELECT id FROM runs WHERE path LIKE '%third.csv'")
    if not run:
        return "third.csv's run is missing"
    segs = rows(reg, "SELECT cluster_id FROM segments WHERE run_id = ? AND kind = 'converged'", run[0][0])
    if any(c is None for (c,) in segs):
        return "third.csv lost the cluster of a converged segment after another log's --force (defect 1)"
    if any(c == 3 for (c,) in segs):
        return "the forgotten cluster id 3 was given to a new cluster (defect 1)"
    bad = problems(reg, check_patterns=False)
    return "; ".join(bad) if bad else None


def check_consistent(proc, where):
    if proc.exit != 0:
        return None
    bad = problems(where["reg"], check_patterns=False)
    return "; ".join(bad) if bad else None


def check_round_trip(proc, where):
    """Defect 15: export -> import -> export keeps the systems' created_at and the clusters."""
    if proc.exit != 0:
        return None
    a = json.loads((where["ctx"].inputs / "export.json").read_text())
    b = json.loads((where["case_dir"] / "again.json").read_text())
    for sa, sb in zip(a["systems"], b["systems"]):
        if sa["created_at"] != sb["created_at"]:
            return f"system created_at {sa['created_at']} became {sb['created_at']} (defect 15)"
        ka = [(c["label"], c["count"], c["mean"]) for c in sa["clusters"]]
        kb = [(c["label"], c["count"], c["mean"]) for c in sb["clusters"]]
        if ka != kb:
            return "clusters differ after export -> import -> export"
    return None


def check_stored_marked(new_window: int | None):
    """Defect 19: a stored result says so ("stored": true) or the log was analysed again
    with the new configuration."""
    def check(proc, where):
        if proc.exit != 0:
            return None
        doc = json.loads(proc.stdout)
        log = doc["logs"][0]
        if log.get("stored") is True:
            return None
        if new_window is not None:
            (cfg,) = rows(where["reg"], "SELECT config FROM runs WHERE path LIKE '%first.csv'")[0:1] or [(None,)]
            if cfg and json.loads(cfg)["detection"]["window"] == new_window:
                return None
        return "a stored run was returned without \"stored\": true" + (
            " for another config (defect 19)" if new_window else " (defect 19)")
    return check


def cases(ctx, inp) -> list[Case]:
    out = [
        Case("scenario/forget-then-force/analyze", "registry", ["analyze", "{IN}/second.csv", "--force", "-q"],
             "accept", steps=[["forget", "3"], ["analyze", "{IN}/third.csv", "-q"]], check=check_no_id_reuse,
             timeout=90),
        Case("scenario/merge-then-force/analyze", "registry", ["analyze", "{IN}/first.csv", "--force", "-q"],
             "either", steps=[["merge", "1", "2"]], check=check_consistent, timeout=90),
        Case("scenario/export-import-export/export", "registry", ["export", "{CASE}/again.json"], "accept",
             registry="empty", steps=[["import", "{IN}/export.json"]], check=check_round_trip),
        Case("scenario/stored-result-other-config/analyze", "registry",
             ["analyze", "{IN}/first.csv", "--json", "--window", "100"], "either", check=check_stored_marked(100),
             timeout=60),
        Case("scenario/stored-result-marked/analyze", "registry", ["analyze", "{IN}/first.csv", "--json"], "accept",
             check=check_stored_marked(None), timeout=60),
    ]
    crash = REGRESSIONS / "ms-timeline-crash.csv"
    if crash.is_file():
        sel = ["--time", "time_ms", "--time-unit", "ms", "--input", "cmd_rad", "--output", "pos_rad"]
        out.append(Case("scenario/ms-timeline-crash/analyze", "csv-input", ["analyze", str(crash), *sel], "accept",
                        registry="empty", timeout=90))
        out.append(Case("scenario/ms-timeline-crash-json/analyze", "csv-input", ["analyze", str(crash), *sel, "--json"],
                        "accept", registry="empty", timeout=90))
    return out
