"""Hostile `import` files: deep nesting, wrong types, NaN, null sha256, wrong shapes,
and re-imports of a good export (which must add nothing)."""

from __future__ import annotations

import copy
import json
import sqlite3

from .harness import Case

AREA = "registry"


def raw(data: bytes):
    return lambda doc: data


def mutate(fn):
    def make(doc):
        d = copy.deepcopy(doc)
        fn(d)
        return json.dumps(d, allow_nan=True).encode()
    return make


def sys0(d):
    return d["systems"][0]


def setter(path, value):
    """Set d[path...] = value; path items are keys/indices, "S" = systems[0], "C" = its
    first cluster, "R" = its first run, "G" = that run's first segment, "P" = pending[0]."""
    def fn(d):
        node = d
        short = {"S": ("systems", 0), "C": ("systems", 0, "clusters", 0), "R": ("systems", 0, "runs", 0),
                 "G": ("systems", 0, "runs", 0, "segments", 0)}
        keys = []
        for p in path:
            keys.extend(short.get(p, (p,)) if isinstance(p, str) else (p,))
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return fn


def deleter(path):
    def fn(d):
        node = d
        short = {"S": ("systems", 0), "C": ("systems", 0, "clusters", 0), "R": ("systems", 0, "runs", 0)}
        keys = []
        for p in path:
            keys.extend(short.get(p, (p,)))
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]
    return fn


NAN = float("nan")
VARIANTS = {
    "deep-nesting": (raw(b"[" * 100_000), "refuse"),
    "deep-nesting-objects": (raw(b'{"a":' * 100_000), "refuse"),
    "empty-file": (raw(b""), "refuse"),
    "binary": (raw(bytes(range(256)) * 10), "refuse"),
    "latin1": (raw('{"schema": "fdi-audit/registry-1", "systems": [], "x": "\xe9"}'.encode("latin-1")), "either"),
    "a-list": (raw(b"[1, 2, 3]"), "refuse"),
    "wrong-schema": (mutate(setter(["schema"], "other/1")), "refuse"),
    "systems-object": (mutate(setter(["systems"], {})), "refuse"),
    "systems-null": (mutate(setter(["systems"], None)), "refuse"),
    "system-name-list": (mutate(setter(["S", "name"], ["a"])), "refuse"),
    "system-name-missing": (mutate(deleter(["S", "name"])), "refuse"),
    "system-name-10k": (mutate(setter(["S", "name"], "n" * 10_000)), "refuse"),
    "na-negative": (mutate(setter(["S", "na"], -1)), "refuse"),
    "na-text": (mutate(setter(["S", "na"], "two")), "refuse"),
    "na-1000": (mutate(setter(["S", "na"], 1000)), "refuse"),
    "sample-time-zero": (mutate(setter(["S", "sample_time"], 0)), "refuse"),
    "sample-time-negative": (mutate(setter(["S", "sample_time"], -1)), "refuse"),
    "sample-time-nan": (mutate(setter(["S", "sample_time"], NAN)), "refuse"),
    "sample-time-1e999": (raw(b""), "refuse"),  # filled in below (needs the text)
    "sample-time-other-system": (mutate(setter(["S", "sample_time"], 0.05)), "refuse"),
    "config-list": (mutate(setter(["S", "config"], [1, 2])), "refuse"),
    "created-at-garbage": (mutate(setter(["S", "created_at"], "yesterday")), "refuse"),
    "mean-text": (mutate(setter(["C", "mean"], "abc")), "refuse"),
    "mean-wrong-length": (mutate(setter(["C", "mean"], [1.0, 2.0])), "refuse"),
    "mean-nan": (mutate(setter(["C", "mean"], [NAN, 0.0, 0.0, 0.0])), "refuse"),
    "mean-strings": (mutate(setter(["C", "mean"], ["a", "b", "c", "d"])), "refuse"),
    "covariance-wrong-shape": (mutate(setter(["C", "covariance"], [[1.0, 0.0], [0.0, 1.0]])), "refuse"),
    "covariance-ragged": (mutate(setter(["C", "covariance"], [[1.0], [0.0, 1.0, 2.0], [], [1.0]])), "refuse"),
    "r0-missing": (mutate(deleter(["C", "r0"])), "refuse"),
    "count-negative": (mutate(setter(["C", "count"], -5)), "refuse"),
    "count-text": (mutate(setter(["C", "count"], "many")), "refuse"),
    "count-1e300": (mutate(setter(["C", "count"], 1e300)), "refuse"),
    "count-2^70": (mutate(setter(["C", "count"], 2**70)), "refuse"),
    "cluster-id-text": (mutate(setter(["C", "id"], "one")), "refuse"),
    "cluster-label-100kB": (mutate(setter(["C", "label"], "x" * 100_000)), "refuse"),
    "cluster-label-list": (mutate(setter(["C", "label"], ["x"])), "refuse"),
    "sha256-null": (mutate(setter(["R", "sha256"], None)), "refuse"),
    "sha256-list": (mutate(setter(["R", "sha256"], ["ab"])), "refuse"),
    "samples-negative": (mutate(setter(["R", "samples"], -1)), "refuse"),
    "analysed-at-garbage": (mutate(setter(["R", "analysed_at"], "not a date")), "refuse"),
    "contribution-garbage": (mutate(setter(["R", "contribution"], {"x": "y"})), "refuse"),
    "segments-object": (mutate(setter(["R", "segments"], {"a": 1})), "refuse"),
    "segment-start-text": (mutate(setter(["G", "start"], "zero")), "refuse"),
    "segment-kind-bogus": (mutate(setter(["G", "kind"], "bogus")), "refuse"),
    "segment-end-before-start": (mutate(setter(["G", "end"], -10)), "refuse"),
    "segment-cluster-unknown": (mutate(setter(["G", "cluster"], 12345)), "either"),
    "pending-garbage": (mutate(setter(["S", "pending"], [{"x": "a", "cov": 1, "run": None, "created_at": None}])),
                        "refuse"),
}


def _with_inf_sample_time(doc) -> bytes:
    text = json.dumps(copy.deepcopy(doc))
    return text.replace('"sample_time": 0.02', '"sample_time": 1e999', 1).encode()


VARIANTS["sample-time-1e999"] = (_with_inf_sample_time, "refuse")


def clusters_in(reg) -> int:
    con = sqlite3.connect(reg)
    try:
        return con.execute("SELECT count(*) FROM clusters").fetchone()[0]
    finally:
        con.close()


def check_idempotent(expected: int):
    def check(proc, where):
        if proc.exit != 0:
            return None
        n = clusters_in(where["reg"])
        return None if n == expected else f"re-import left {n} clusters (expected {expected}; defect 4)"
    return check


def cases(ctx, inp) -> list[Case]:
    doc = inp.export_doc()
    n_clusters = sum(len(s["clusters"]) for s in doc["systems"])
    out = []
    smoke = {"deep-nesting", "mean-text"}
    for name, (maker, expect) in VARIANTS.items():
        fname = f"import/{name}.json"
        inputs = {fname: lambda p, maker=maker: p.write_bytes(maker(doc))}
        out.append(Case(f"import/{name}/import", AREA, ["import", "{IN}/" + fname], expect, inputs,
                        smoke=name in smoke))
    # the base registry's own export imported into it: nothing to add
    out.append(Case("import/reimport-into-source/import", AREA, ["import", "{IN}/export.json"], "accept",
                    check=check_idempotent(n_clusters), smoke=True))
    out.append(Case("import/reimport-twice/import", AREA, ["import", "{IN}/export.json"], "accept",
                    registry="empty", steps=[["import", "{IN}/export.json"]], check=check_idempotent(n_clusters)))
    out.append(Case("import/into-empty/import", AREA, ["import", "{IN}/export.json"], "accept", registry="empty"))
    return out
