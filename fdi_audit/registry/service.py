"""Registry commands as functions: open the registry, do one thing, return plain data.

The CLI calls these and formats the result; each write is one transaction. Listing
commands open the registry read-only (they never create, migrate or write it); label,
forget and merge need one that exists."""

from __future__ import annotations

import json
from pathlib import Path

from sqlalchemy import select

from fdi_audit.errors import RegistryError
from fdi_audit.logs.regular_file import NotRegularFile, open_regular
from fdi_audit.logs.output_file import replaced_whole
from fdi_audit.registry import repository as repo
from fdi_audit.registry.db import Registry, head_revision, shown
from fdi_audit.registry.export_schema import Invalid, check_export
from fdi_audit.registry.models import LABEL_LENGTH, Cluster, utcnow

#: the largest export ``import`` reads (a registry of ~10^5 runs is a few hundred MB)
MAX_IMPORT_BYTES = 512 * 2**20


def list_clusters(registry: str | None) -> tuple[str, list[dict]]:
    with Registry(registry, read_only=True) as reg:
        if reg.empty:
            return reg.display, []
        with reg.session() as s:
            return reg.display, [repo.cluster_summary(c) for c in s.scalars(select(Cluster).order_by(Cluster.id))]


def show_cluster(registry: str | None, cluster_id: int) -> dict:
    with Registry(registry, read_only=True) as reg, reg.session() as s:
        return repo.cluster_detail(s, repo.get_cluster(s, cluster_id))


def label_cluster(registry: str | None, cluster_id: int, text: str | None) -> dict:
    if text is not None:
        text = repo.check_text(text, "label", LABEL_LENGTH).strip()
        if not text:
            raise RegistryError("the label is empty; pass some text, or --clear to remove the label")
    with Registry(registry, create=False) as reg, reg.write() as s:
        row = repo.get_cluster(s, cluster_id)
        row.label = text
        row.updated_at = utcnow()
        return repo.cluster_summary(row)


def forget_cluster(registry: str | None, cluster_id: int) -> dict:
    """Delete a cluster; its segments keep their place in their runs with no cluster."""
    with Registry(registry, create=False) as reg, reg.write() as s:
        row = repo.get_cluster(s, cluster_id)
        out = repo.cluster_summary(row)
        repo.forget_cluster(s, row)
        return out


def merge_clusters(registry: str | None, keep: int, other: int) -> dict:
    with Registry(registry, create=False) as reg, reg.write() as s:
        return repo.cluster_summary(repo.merge_clusters(s, keep, other))


def list_runs(registry: str | None) -> tuple[str, list[dict]]:
    with Registry(registry, read_only=True) as reg:
        if reg.empty:
            return reg.display, []
        with reg.session() as s:
            return reg.display, repo.run_summaries(s)


def export_registry(registry: str | None, path: Path) -> dict:
    """Write the registry to ``path`` (whole or not at all: a temporary file renamed)."""
    with Registry(registry, read_only=True) as reg, reg.session() as s:
        data = repo.export_data(s)
    with replaced_whole(path, "w", "pass a writable file path for the export, e.g. registry.json") as f:
        json.dump(data, f, indent=1)
    return data


def read_export(path: Path) -> dict:
    """The parsed and checked export in ``path`` (a regular file of at most MAX_IMPORT_BYTES)."""
    hint = "pass a file made by `fdi-audit export`"
    name = shown(str(path))
    try:
        with open_regular(path) as f:
            raw = f.read(MAX_IMPORT_BYTES + 1)
    except NotRegularFile:
        raise RegistryError(f"{name} is not a regular file; {hint}") from None
    except OSError as err:
        raise RegistryError(f"cannot read {name}: {err.strerror}; {hint}") from None
    if len(raw) > MAX_IMPORT_BYTES:
        raise RegistryError(f"{name} is larger than {MAX_IMPORT_BYTES // 2**20} MB, more than an export of "
                            f"this registry format can be; {hint}")
    try:
        data = json.loads(raw)
    except RecursionError:
        raise RegistryError(f"{name} nests lists or objects too deeply to be an export; {hint}") from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise RegistryError(f"{name} is not JSON ({err}); {hint}") from None
    try:
        check_export(data)
    except Invalid as err:
        raise RegistryError(f"{name} is not a valid registry export ({err}); nothing was imported; "
                            f"{hint}") from None
    return data


def import_registry(registry: str | None, path: Path) -> dict[int, int]:
    """Add the export in ``path``; {export id: new id} of the clusters added."""
    data = read_export(path)
    with Registry(registry) as reg, reg.write() as s:
        return repo.import_data(s, data)


def db_upgrade(registry: str | None) -> tuple[str, str | None, str | None]:
    """(display, revision before, revision after)."""
    with Registry(registry, upgrade=False) as reg:
        before = reg.current_revision()
        reg.upgrade()
        return reg.display, before, reg.current_revision()


def db_current(registry: str | None) -> tuple[str, str | None, str | None]:
    """(display, current revision or None for an empty or missing database, head revision)."""
    with Registry(registry, read_only=True) as reg:
        return reg.display, reg.current_revision(), head_revision()



def system_clusters(registry: str | None) -> tuple[str, list[dict]]:
    """(display, per system: name, na, nb, nk, sample_time [s] and its clusters as dicts of
    id, label, count, mean (d,), covariance (d, d)): what ``fdi_audit.meaning`` reads."""
    with Registry(registry, read_only=True) as reg:
        if reg.empty:
            return reg.display, []
        with reg.session() as s:
            systems: dict[int, dict] = {}
            for c in s.scalars(select(Cluster).order_by(Cluster.id)):
                sy = c.system
                entry = systems.setdefault(sy.id, {"system": sy.name, "na": sy.na, "nb": sy.nb, "nk": sy.nk,
                                                   "sample_time": sy.sample_time, "clusters": []})
                entry["clusters"].append({"id": c.id, "label": c.label, "count": c.count, "mean": c.mean,
                                          "covariance": c.covariance})
            return reg.display, list(systems.values())
