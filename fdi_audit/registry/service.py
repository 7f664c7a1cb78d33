"""Registry commands as functions: open the registry, do one thing, return plain data.

The CLI calls these and formats the result; each write is one transaction."""

from __future__ import annotations

import json
from pathlib import Path

from sqlalchemy import select

from fdi_audit.errors import RegistryError
from fdi_audit.registry import repository as repo
from fdi_audit.registry.db import Registry, head_revision
from fdi_audit.registry.models import Cluster, utcnow


def list_clusters(registry: str | None) -> tuple[str, list[dict]]:
    with Registry(registry) as reg, reg.session() as s:
        return reg.display, [repo.cluster_summary(c) for c in s.scalars(select(Cluster).order_by(Cluster.id))]


def show_cluster(registry: str | None, cluster_id: int) -> dict:
    with Registry(registry) as reg, reg.session() as s:
        return repo.cluster_detail(s, repo.get_cluster(s, cluster_id))


def label_cluster(registry: str | None, cluster_id: int, text: str | None) -> dict:
    if text is not None and not text.strip():
        raise RegistryError("the label is empty; pass some text, or --clear to remove the label")
    with Registry(registry) as reg, reg.write() as s:
        row = repo.get_cluster(s, cluster_id)
        row.label = None if text is None else text.strip()
        row.updated_at = utcnow()
        return repo.cluster_summary(row)


def forget_cluster(registry: str | None, cluster_id: int) -> dict:
    """Delete a cluster; its segments keep their place in their runs with no cluster."""
    with Registry(registry) as reg, reg.write() as s:
        row = repo.get_cluster(s, cluster_id)
        out = repo.cluster_summary(row)
        repo.detach_cluster(s, cluster_id)
        s.delete(row)
        return out


def merge_clusters(registry: str | None, keep: int, other: int) -> dict:
    with Registry(registry) as reg, reg.write() as s:
        return repo.cluster_summary(repo.merge_clusters(s, keep, other))


def list_runs(registry: str | None) -> tuple[str, list[dict]]:
    with Registry(registry) as reg, reg.session() as s:
        return reg.display, repo.run_summaries(s)


def export_registry(registry: str | None, path: Path) -> dict:
    with Registry(registry) as reg, reg.session() as s:
        data = repo.export_data(s)
    try:
        Path(path).write_text(json.dumps(data, indent=1))
    except OSError as err:
        raise RegistryError(f"cannot write {path}: {err.strerror}; pass a writable FILE.json") from None
    return data


def import_registry(registry: str | None, path: Path) -> dict[int, int]:
    try:
        data = json.loads(Path(path).read_text())
    except OSError as err:
        raise RegistryError(f"cannot read {path}: {err.strerror}; pass a file made by `fdi-audit export`") from None
    except ValueError as err:
        raise RegistryError(f"{path} is not JSON ({err}); pass a file made by `fdi-audit export`") from None
    with Registry(registry) as reg, reg.write() as s:
        return repo.import_data(s, data)


def db_upgrade(registry: str | None) -> tuple[str, str | None, str | None]:
    """(display, revision before, revision after)."""
    with Registry(registry, upgrade=False) as reg:
        before = reg.current_revision()
        reg.upgrade()
        return reg.display, before, reg.current_revision()


def db_current(registry: str | None) -> tuple[str, str | None, str | None]:
    """(display, current revision or None for an empty database, head revision)."""
    with Registry(registry, upgrade=False) as reg:
        return reg.display, reg.current_revision(), head_revision()
