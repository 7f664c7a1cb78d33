"""The meaning of a system's clusters together: each one's continuous-time description,
its changes against the reference cluster and, for a known plant, the diagnosis hint.
Plain data in, plain data out (the registry service reads, the CLI formats)."""

from __future__ import annotations

import re

from fdi_audit.errors import RegistryError
from fdi_audit.meaning.continuous import Structure
from fdi_audit.meaning.hint import Hint, Mean, suggest
from fdi_audit.meaning.plants import KnownPlant
from fdi_audit.meaning.uncertainty import Description, compare, describe

NOMINAL = re.compile("nominal", re.IGNORECASE)


def reference_of(clusters: list[dict], against: int | None) -> dict | None:
    """The reference cluster among ``clusters`` (dicts with id, label, ...): ``against``
    (an error if it is not one of them), else the first labelled like "nominal", else None."""
    if against is not None:
        for c in clusters:
            if c["id"] == against:
                return c
        raise RegistryError(f"--against {against}: no such cluster of this system; list them with "
                            "`fdi-audit clusters`")
    return next((c for c in clusters if c.get("label") and NOMINAL.search(c["label"])), None)


def description_of(c: dict, structure: Structure) -> Description:
    return describe(c["id"], c["mean"], c["covariance"], c["count"], structure)


def meaning_of(cluster: dict, clusters: list[dict], structure: Structure, against: int | None = None,
               plant: KnownPlant | None = None, cache: dict | None = None) -> dict:
    """JSON-ready new keys for ``cluster``: ``continuous`` (figures with intervals, or None
    and ``no_continuous_model``), ``reference`` (its id or None), ``changes`` (figure ->
    ratio or difference with interval and significance; None without a reference or for the
    reference itself) and, with a ``plant``, ``hint`` (``hint.Hint.as_dict``; None for the
    reference). ``cache``: id -> Description, shared across calls."""
    cache = {} if cache is None else cache

    def desc(c):
        if c["id"] not in cache:
            cache[c["id"]] = description_of(c, structure)
        return cache[c["id"]]

    if plant is not None:
        plant.check(structure)
    ref = reference_of(clusters, against)
    out = desc(cluster).as_dict()
    out["reference"] = None if ref is None else ref["id"]
    out["changes"] = None
    if ref is not None and ref["id"] != cluster["id"]:
        out["changes"] = {k: v.as_dict() for k, v in compare(desc(cluster), desc(ref)).items()}
    if plant is not None:
        out["hint"] = None
        if ref is not None and ref["id"] != cluster["id"]:
            out["hint"] = hint_of(cluster, ref, structure, plant).as_dict()
    return out


def hint_of(cluster: dict, reference: dict, structure: Structure, plant: KnownPlant) -> Hint:
    return suggest(plant, Mean.of(reference["id"], reference["mean"], reference["covariance"], reference["count"]),
                   Mean.of(cluster["id"], cluster["mean"], cluster["covariance"], cluster["count"]), structure)


def system_meanings(systems: list[dict], only: int | None = None, against: int | None = None,
                    plant: KnownPlant | None = None) -> dict[int, dict]:
    """``meaning_of`` of each cluster of ``systems`` (dicts of name, na, nb, nk,
    sample_time, clusters: registry.service.system_clusters), or of cluster ``only``;
    id -> the new keys. ``against`` is the reference in its own system (an error if no
    system has it); other systems use their "nominal" cluster."""
    ids = {c["id"] for s in systems for c in s["clusters"]}
    if only is not None and only not in ids:
        raise RegistryError(f"no cluster {only} in the registry; list them with `fdi-audit clusters`")
    if against is not None and against not in ids:
        raise RegistryError(f"--against {against}: no cluster {against} in the registry; list them with "
                            "`fdi-audit clusters`")
    out: dict[int, dict] = {}
    for s in systems:
        mine = {c["id"] for c in s["clusters"]}
        if only is not None and only not in mine:
            continue
        structure = Structure(s["na"], s["nb"], s["nk"], s["sample_time"])
        ref = against if against in mine else None
        if against is not None and ref is None and only is not None:
            raise RegistryError(f"--against {against}: cluster {against} is of another system than cluster {only}")
        cache: dict = {}
        for c in s["clusters"]:
            if only is None or c["id"] == only:
                out[c["id"]] = meaning_of(c, s["clusters"], structure, ref, plant, cache)
    return out


def check_suggestion(m: dict, cluster_id: int) -> dict:
    """``m`` (``meaning_of``'s keys) if a suggestion can be made for it: it has a reference
    other than itself."""
    if m["reference"] is None:
        raise RegistryError(f"cluster {cluster_id}: no reference to compare with; label the nominal cluster "
                            "(fdi-audit label ID nominal) or pass --against ID")
    if m["reference"] == cluster_id:
        raise RegistryError(f"cluster {cluster_id} is the reference itself; pass --against ID of another cluster")
    return m
