"""What a consistent registry is (fdi_audit/registry/models.py), checked with plain
sqlite3 on a copy of the file:

- SQLite itself: ``PRAGMA integrity_check`` is ok, ``PRAGMA foreign_key_check`` is empty;
- every run has segments at positions 0..n-1 that are contiguous, start at sample 0 and
  end at the run's ``samples`` (a run never lacks its segments);
- every cluster's ``count`` is the sum of the runs' ``contribution`` counts for it, and the
  sum of the ``patterns`` of the converged segments in it (no partial run: a run's
  patterns are in its clusters exactly when the run is there);
- cluster mean, covariance and r0 have the system's dimension (na + nb) and are finite."""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
import tempfile
from collections import defaultdict
from pathlib import Path

VOLATILE = ("analysed_at", "created_at", "updated_at", "uid")  # timestamps, random ids


def open_copy(path: Path, tmp: str) -> sqlite3.Connection:
    copy = Path(tmp) / "copy.sqlite"
    shutil.copyfile(path, copy)
    for side in ("-wal",):
        if Path(str(path) + side).is_file():
            shutil.copyfile(str(path) + side, str(copy) + side)
    return sqlite3.connect(copy)


def problems(path: Path, check_patterns: bool = True) -> list[str]:
    """Everything inconsistent in the registry file ``path`` (empty list: consistent). A
    missing or empty file is consistent (nothing was written)."""
    p = Path(path)
    if not p.exists() or p.stat().st_size == 0:
        return []
    out: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            con = open_copy(p, tmp)
            ok = con.execute("PRAGMA integrity_check").fetchall()
        except sqlite3.DatabaseError as err:
            return [f"not readable SQLite: {err}"]
        if ok != [("ok",)]:
            return ["integrity_check: " + "; ".join(r[0] for r in ok[:5])]
        try:
            fk = con.execute("PRAGMA foreign_key_check").fetchall()
            if fk:
                out.append(f"foreign_key_check: {fk[:5]}")
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if "runs" not in tables:
                return out  # an empty registry (created, nothing analysed)
            out += _runs(con) + _clusters(con, check_patterns)
        finally:
            con.close()
    return out


def _runs(con) -> list[str]:
    out = []
    segs = defaultdict(list)
    for run_id, pos, start, end in con.execute("SELECT run_id, position, start, \"end\" FROM segments "
                                               "ORDER BY run_id, position"):
        segs[run_id].append((pos, start, end))
    for run_id, samples in con.execute("SELECT id, samples FROM runs"):
        s = segs.get(run_id, [])
        if not s:
            out.append(f"run {run_id} has no segments")
            continue
        if [x[0] for x in s] != list(range(len(s))):
            out.append(f"run {run_id}: segment positions {[x[0] for x in s][:10]}")
        if s[0][1] != 0 or s[-1][2] != samples or any(a[2] != b[1] for a, b in zip(s, s[1:])):
            out.append(f"run {run_id}: segments do not cover [0, {samples}) contiguously")
    orphans = set(segs) - {r[0] for r in con.execute("SELECT id FROM runs")}
    if orphans:
        out.append(f"segments of missing runs {sorted(orphans)[:5]}")
    return out


def _clusters(con, check_patterns: bool) -> list[str]:
    out = []
    dims = {sid: na + nb for sid, na, nb in con.execute("SELECT id, na, nb FROM systems")}
    contributed = defaultdict(int)
    for (contribution,) in con.execute("SELECT contribution FROM runs"):
        for cid, c in (json.loads(contribution) if contribution else {}).items():
            contributed[int(cid)] += int(c["count"])
    in_segments = defaultdict(int)
    for cid, n in con.execute("SELECT cluster_id, sum(patterns) FROM segments WHERE kind = 'converged' "
                              "AND cluster_id IS NOT NULL GROUP BY cluster_id"):
        in_segments[cid] = n
    for cid, sid, count, mean, cov, r0 in con.execute("SELECT id, system_id, count, mean, covariance, r0 "
                                                       "FROM clusters"):
        d = dims.get(sid)
        try:
            m, c, r = json.loads(mean), json.loads(cov), json.loads(r0)
            shape_ok = (len(m) == d and len(c) == d and all(len(row) == d for row in c)
                        and len(r) == d and all(len(row) == d for row in r))
            finite = all(math.isfinite(v) for v in m + [x for row in c + r for x in row])
        except (TypeError, ValueError):
            shape_ok, finite = False, False
        if not shape_ok or not finite:
            out.append(f"cluster {cid}: mean/covariance/r0 not finite of dimension {d}")
        if count != contributed.get(cid, 0):
            out.append(f"cluster {cid}: count {count} != sum of run contributions {contributed.get(cid, 0)}")
        if check_patterns and count != in_segments.get(cid, 0):
            out.append(f"cluster {cid}: count {count} != patterns of its converged segments "
                       f"{in_segments.get(cid, 0)}")
    known = {r[0] for r in con.execute("SELECT id FROM clusters")}
    lost = set(contributed) - known
    if lost:
        out.append(f"run contributions to missing clusters {sorted(lost)[:5]}")
    return out


def normalized_dump(path: Path) -> dict | None:
    """Every table's rows without the timestamps: equal for two registries that hold the
    same analyses. None for a missing or empty file."""
    from .harness import logical_dump

    p = Path(path)
    if not p.exists() or p.stat().st_size == 0:
        return None
    dump = logical_dump(p, VOLATILE)
    if dump is None:
        return {"unreadable": True}
    return dump["tables"]
