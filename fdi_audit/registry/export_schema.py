"""The strict check of a registry export (``fdi-audit/registry-1``) before import writes
anything.

A hand-written check rather than a JSON Schema: most of what breaks later commands is not
expressible in one (a mean of na + nb numbers where na, nb are fields of the enclosing
system; a symmetric positive semi-definite covariance; a segment's cluster that must be one
of its system's clusters; a config the ``Config`` classes accept), and it adds no
dependency. Every refusal names the place, e.g. ``systems[0].clusters[2].mean``.

Shape of the export (keys marked ? may be missing; every other key is required, no other
key is allowed; d = na + nb; ids are whole numbers in 1..2^31-1; times are ISO 8601 or null)::

    {"schema": "fdi-audit/registry-1",
     "systems": [{"name": str, "na": int, "nb": int, "nk": int, "sample_time": float > 0,
                  "config": Config, "created_at": time,
                  "clusters": [{"id": id, "uid"?: 32 hex, "label": str | null, "count": int >= 1,
                                "mean": [d], "covariance": [d][d], "r0": [d][d],
                                "created_at": time, "updated_at": time,
                                "first_run": run id | null, "last_run": run id | null}],
                  "runs": [{"id": id, "path": str, "sha256": 64 hex, "samples": int >= 0,
                            "analysed_at": time, "config": Config, "selectors"?: Selectors | null,
                            "contribution": {"<cluster id>": {"count": int >= 1, "mean": [d],
                                                              "covariance": [d][d]}},
                            "segments": [{"kind": KIND, "start": int, "end": int,
                                          "cluster": cluster id | null, "new_cluster": bool,
                                          "distance": float >= 0 | null, "detected_at": int | null,
                                          "test": str | null, "patterns": int >= 0,
                                          "change_at"?: int | null, "change_ci"?: [int, int] | null}]}],
                  "pending": [{"x": [d], "cov": [d][d], "run": run id | null, "created_at": time}]}]}
"""

from __future__ import annotations

import math
import re
from datetime import datetime
from typing import Any, Callable

import numpy as np

from fdi_audit.config import Config
from fdi_audit.errors import ConfigError
from fdi_audit.registry.models import LABEL_LENGTH, PATH_LENGTH, SYSTEM_NAME_LENGTH

SCHEMA = "fdi-audit/registry-1"
MAX_INT = 2**31 - 1  # Integer columns: 32 bits on PostgreSQL
KINDS = ("transition", "converged", "guard", "unexcited")
HEX = re.compile(r"[0-9a-f]+")
SELECTOR_LENGTH = 1000


class Invalid(ValueError):
    """``where``: the place in the export; ``what``: what is wrong there."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}")


Check = Callable[[Any, str], Any]


def integer(lo: int = 0, hi: int = MAX_INT) -> Check:
    def check(value, where):
        if type(value) is not int or not lo <= value <= hi:
            raise Invalid(where, f"must be a whole number in {lo}..{hi}, not {brief(value)}")
        return value
    return check


def number(lo: float = -math.inf, positive: bool = False) -> Check:
    def check(value, where):
        if type(value) not in (int, float) or not math.isfinite(value) or value < lo or (positive and value <= 0):
            bound = "a positive" if positive else "a" if lo == -math.inf else f"a >= {lo:g}"
            raise Invalid(where, f"must be {bound} finite number, not {brief(value)}")
        return float(value)
    return check


def string(limit: int, pattern: re.Pattern | None = None, length: int | None = None) -> Check:
    def check(value, where):
        if type(value) is not str:
            raise Invalid(where, f"must be a text, not {brief(value)}")
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise Invalid(where, "is not valid UTF-8 text (a lone surrogate escape)") from None
        if "\x00" in value:
            raise Invalid(where, "holds a NUL character (PostgreSQL's text cannot)")
        if len(value) > limit or (length is not None and len(value) != length):
            raise Invalid(where, f"must be at most {limit} characters" if length is None
                          else f"must be {length} characters")
        if pattern is not None and not pattern.fullmatch(value):
            raise Invalid(where, "must be lower-case hexadecimal digits")
        return value
    return check


def boolean(value, where):
    if type(value) is not bool:
        raise Invalid(where, f"must be true or false, not {brief(value)}")
    return value


def nullable(check: Check) -> Check:
    return lambda value, where: None if value is None else check(value, where)


def timestamp(value, where):
    if value is None:
        return None
    string(64)(value, where)
    try:
        return datetime.fromisoformat(value)
    except ValueError:
        raise Invalid(where, f"must be an ISO 8601 time, e.g. 2026-01-31T12:00:00+00:00, not {brief(value)}") from None


def items(value, where) -> list:
    if type(value) is not list:
        raise Invalid(where, f"must be a list, not {brief(value)}")
    return value


def record(value, where, fields: dict[str, Check], optional: dict[str, Check] | None = None) -> dict:
    """Check a JSON object with exactly ``fields`` (and maybe ``optional``) keys."""
    optional = optional or {}
    if type(value) is not dict:
        raise Invalid(where, f"must be an object, not {brief(value)}")
    unknown = set(value) - set(fields) - set(optional)
    if unknown:
        raise Invalid(where, f"has unknown key(s) {', '.join(sorted(map(str, unknown))[:5])}")
    missing = set(fields) - set(value)
    if missing:
        raise Invalid(where, f"lacks {', '.join(sorted(missing))}")
    for key, check in (fields | optional).items():
        if key in value:
            check(value[key], f"{where}.{key}")
    return value


def vector(d: int) -> Check:
    def check(value, where):
        if type(value) is not list or len(value) != d:
            raise Invalid(where, f"must be a list of {d} numbers (na + nb), not {brief(value)}")
        for i, v in enumerate(value):
            number()(v, f"{where}[{i}]")
        return value
    return check


def covariance(d: int) -> Check:
    """A (d, d) symmetric positive semi-definite matrix of finite numbers."""
    def check(value, where):
        if type(value) is not list or len(value) != d:
            raise Invalid(where, f"must be a {d} x {d} matrix (na + nb rows), not {brief(value)}")
        for i, row in enumerate(value):
            vector(d)(row, f"{where}[{i}]")
        R = np.array(value, float)
        scale = max(float(np.abs(R).max()), 1e-300)
        if not np.allclose(R, R.T, rtol=1e-9, atol=1e-12 * scale):
            raise Invalid(where, "must be symmetric")
        if np.linalg.eigvalsh((R + R.T) / 2).min() < -1e-9 * scale:
            raise Invalid(where, "must be positive semi-definite (a covariance)")
        return value
    return check


def brief(value) -> str:
    text = repr(value) if not isinstance(value, (list, dict)) else type(value).__name__
    return {"NoneType": "null"}.get(type(value).__name__, text if len(text) <= 40 else text[:37] + "...")


def config_check(na: int, nb: int, nk: int) -> Check:
    """A ``Config.as_dict()`` the Config classes accept, with the system's model."""
    def check(value, where):
        record(value, where, {}, {k: section_check for k in ("model", "estimator", "detection", "clustering",
                                                             "segmentation")})
        try:
            config = Config.from_dict(value)
        except (ConfigError, TypeError, ValueError) as err:
            raise Invalid(where, f"is not a valid configuration ({err})") from None
        if (config.model.na, config.model.nb, config.model.nk) != (na, nb, nk):
            raise Invalid(where, f"has model na={config.model.na} nb={config.model.nb} nk={config.model.nk}, "
                                 f"its system na={na} nb={nb} nk={nk}")
        return value
    return check


def section_check(value, where):
    if type(value) is not dict:
        raise Invalid(where, f"must be an object, not {brief(value)}")
    for key, v in value.items():
        if isinstance(v, dict) or (isinstance(v, list) and any(isinstance(x, (list, dict)) for x in v)):
            raise Invalid(f"{where}.{key}", "must be a number, a text, null or a flat list")
    return value


SELECTORS = {"time": nullable(string(SELECTOR_LENGTH)), "input": string(SELECTOR_LENGTH),
             "output": string(SELECTOR_LENGTH), "time_unit": string(SELECTOR_LENGTH),
             "sample_time": nullable(number(positive=True))}


def check_system(s, where: str, cluster_ids: set[int], run_ids: set[int], uids: set[str]) -> None:
    record(s, where, {"name": string(SYSTEM_NAME_LENGTH), "na": integer(0, 20), "nb": integer(1, 20),
                      "nk": integer(0, 10_000), "sample_time": number(positive=True), "config": lambda v, w: v,
                      "created_at": timestamp, "clusters": items, "runs": items, "pending": items})
    from fdi_audit.config import ModelConfig
    try:
        ModelConfig(na=s["na"], nb=s["nb"], nk=s["nk"])
    except ConfigError as err:
        raise Invalid(where, f"has an invalid model ({err})") from None
    d, conf = s["na"] + s["nb"], config_check(s["na"], s["nb"], s["nk"])
    conf(s["config"], f"{where}.config")
    mine_runs: set[int] = set()
    for i, r in enumerate(s["runs"]):  # ids first: clusters name runs
        w = f"{where}.runs[{i}]"
        record(r, w, {"id": integer(1), "path": string(PATH_LENGTH), "sha256": string(64, HEX, 64),
                      "samples": integer(0), "analysed_at": timestamp, "config": conf,
                      "contribution": lambda v, w: v, "segments": items},
               {"selectors": nullable(lambda v, w: record(v, w, SELECTORS))})
        if r["id"] in run_ids:
            raise Invalid(f"{w}.id", f"run {r['id']} appears twice")
        run_ids.add(r["id"])
        mine_runs.add(r["id"])
    shas = [r["sha256"] for r in s["runs"]]
    if len(set(shas)) != len(shas):
        raise Invalid(f"{where}.runs", "hold one log (sha256) twice")
    run_ref = nullable(member(mine_runs, "a run of this system"))
    mine: set[int] = set()
    for i, c in enumerate(s["clusters"]):
        w = f"{where}.clusters[{i}]"
        record(c, w, {"id": integer(1), "label": nullable(string(LABEL_LENGTH)), "count": integer(1),
                      "mean": vector(d), "covariance": covariance(d), "r0": covariance(d),
                      "created_at": timestamp, "updated_at": timestamp, "first_run": run_ref, "last_run": run_ref},
               {"uid": string(32, HEX, 32)})
        if c["id"] in cluster_ids:
            raise Invalid(f"{w}.id", f"cluster {c['id']} appears twice")
        if c.get("uid") is not None and c["uid"] in uids:
            raise Invalid(f"{w}.uid", "appears twice")
        cluster_ids.add(c["id"])
        mine.add(c["id"])
        uids.add(c.get("uid"))
    cluster_ref = nullable(member(mine, "a cluster of this system"))
    part = {"count": integer(1), "mean": vector(d), "covariance": covariance(d)}
    for i, r in enumerate(s["runs"]):
        w = f"{where}.runs[{i}]"
        if type(r["contribution"]) is not dict:
            raise Invalid(f"{w}.contribution", f"must be an object, not {brief(r['contribution'])}")
        for key, v in r["contribution"].items():
            if not (key.isdigit() and key.isascii()):
                raise Invalid(f"{w}.contribution", f"key {brief(key)} must be a cluster id")
            record(v, f"{w}.contribution.{key}", part)
        for j, g in enumerate(r["segments"]):
            wg = f"{w}.segments[{j}]"
            sample = integer(0, r["samples"])
            record(g, wg, {"kind": member(KINDS, "one of " + ", ".join(KINDS)), "start": sample,
                           "end": sample, "cluster": cluster_ref, "new_cluster": boolean,
                           "distance": nullable(number(lo=0)), "detected_at": nullable(sample),
                           "test": nullable(string(40)), "patterns": integer(0)},
                   {"change_at": nullable(sample), "change_ci": nullable(interval(sample))})
            if g["end"] < g["start"]:
                raise Invalid(wg, f"ends ({g['end']}) before it starts ({g['start']})")
    for i, p in enumerate(s["pending"]):
        record(p, f"{where}.pending[{i}]", {"x": vector(d), "cov": covariance(d), "run": run_ref,
                                            "created_at": timestamp})


def interval(bound: Check) -> Check:
    """[lo, hi], each checked by ``bound``, lo <= hi."""
    def check(value, where):
        if type(value) is not list or len(value) != 2:
            raise Invalid(where, f"must be a list [lo, hi], not {brief(value)}")
        lo, hi = bound(value[0], f"{where}[0]"), bound(value[1], f"{where}[1]")
        if hi < lo:
            raise Invalid(where, f"ends ({hi}) before it starts ({lo})")
        return value
    return check


def member(allowed, what: str) -> Check:
    def check(value, where):
        if isinstance(value, (list, dict)) or value not in allowed or type(value) is bool:
            raise Invalid(where, f"must be {what}, not {brief(value)}")
        return value
    return check


def check_export(data) -> None:
    """Raise ``Invalid`` at the first thing in ``data`` (parsed JSON) that is not a valid
    export; names of systems and ids of clusters and runs must be unique."""
    record(data, "the file", {"schema": lambda v, w: v, "systems": items})
    if data["schema"] != SCHEMA:
        raise Invalid("schema", f"is {brief(data['schema'])}, not {SCHEMA!r}")
    names = [s.get("name") if isinstance(s, dict) else None for s in data["systems"]]
    cluster_ids: set[int] = set()
    run_ids: set[int] = set()
    uids: set[str] = set()
    for i, s in enumerate(data["systems"]):
        check_system(s, f"systems[{i}]", cluster_ids, run_ids, uids)
        if names.count(s["name"]) > 1:
            raise Invalid(f"systems[{i}].name", f"system {s['name']!r} appears twice")
