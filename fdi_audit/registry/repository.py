"""Reading and writing the registry's rows. Portable SQLAlchemy only (no dialect SQL).

Cluster ids are global over the registry (``show 3`` needs no system name) and never
reused: new clusters take the ``counters`` row "cluster" (``next_cluster_id``), advanced in
the write transaction that inserts them (``advance_cluster_counter``)."""

from __future__ import annotations

import json
import uuid
from datetime import datetime, timezone

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from fdi_audit.config import Config, ModelConfig
from fdi_audit.errors import RegistryError
from fdi_audit.stage2 import ClusterState, Segment, apply_floor
from fdi_audit.registry import stats
from fdi_audit.registry.models import Cluster, Counter, MalformedRow, PendingPatternRow, Run, SegmentRow, System, utcnow

#: a rig's own clock: its logs' sample times (mean periods, ``logs.align``) differ by jitter
#: and drift, well under 1 %; a log of another rate differs by far more
SAMPLE_TIME_RTOL = 0.01
#: ids, counts and sample indices are Integer columns: 32 bits on PostgreSQL (64 on SQLite;
#: the same limit on both, checked before a write)
MAX_ID = 2**31 - 1


def check_integer(value: int, what: str) -> int:
    """``value`` if an Integer column can hold it on every back end, else a RegistryError."""
    if not -MAX_ID - 1 <= value <= MAX_ID:
        raise RegistryError(f"{what} is {value}, more than the registry's integer columns hold "
                            f"({MAX_ID}, PostgreSQL's INTEGER); nothing was written")
    return value


def check_text(value: str, what: str, limit: int, fix: str = "pass it in UTF-8") -> str:
    """``value`` if it can be stored as a text of at most ``limit`` characters, else a
    RegistryError naming ``what`` (a label, a system name)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:  # undecodable command-line bytes arrive as surrogate escapes
        raise RegistryError(f"the {what} is not valid UTF-8 text; {fix}") from None
    if "\x00" in value:  # PostgreSQL's text cannot hold one
        raise RegistryError(f"the {what} holds a NUL character, which the registry cannot keep; remove it")
    if len(value) > limit:
        raise RegistryError(f"the {what} has {len(value)} characters, more than the {limit} the registry "
                            f"keeps; shorten it")
    return value


def get_system(session: Session, name: str) -> System | None:
    return session.scalars(select(System).where(System.name == name)).one_or_none()


def check_system(system: System | None, model: ModelConfig, sample_time: float, path: str) -> None:
    """Refuse a log whose sample time or model structure differs from its system's."""
    if system is None:
        return
    if (system.na, system.nb, system.nk) != (model.na, model.nb, model.nk):
        raise RegistryError(
            f"{path}: system {system.name!r} in the registry uses na={system.na} nb={system.nb} "
            f"nk={system.nk}, this analysis na={model.na} nb={model.nb} nk={model.nk}; pass another "
            f"--system NAME for a different model structure (or the system's --na/--nb/--nk)")
    if abs(sample_time - system.sample_time) > SAMPLE_TIME_RTOL * system.sample_time:
        raise RegistryError(
            f"{path}: sample time {sample_time:g} s differs from system {system.name!r} "
            f"({system.sample_time:g} s); pass another --system NAME for logs of another rate")


SELECTOR_FLAGS = {"time": "--time", "input": "--input", "output": "--output", "time_unit": "--time-unit",
                  "sample_time": "--sample-time"}


def plain(value):
    """``value`` as it reads back from a JSON column (tuples become lists)."""
    return json.loads(json.dumps(value))


def analysis_differences(run: Run, selectors: dict, config: dict) -> list[str]:
    """What differs between how ``run`` was analysed and ``selectors`` / ``config``
    (``Selectors`` and ``Config.as_dict()`` as dicts), e.g. ["--input 'u' (now 'cmd')"].
    Runs stored before selectors were kept compare on the config only."""
    from fdi_audit.errors import ConfigError

    out = []
    if run.selectors is not None:
        out += [f"{SELECTOR_FLAGS.get(k, k)} {run.selectors.get(k)!r} (now {v!r})"
                for k, v in plain(selectors).items() if run.selectors.get(k) != v]
    try:  # a field added since gets its default
        stored = plain(Config.from_dict(run.config).as_dict())
    except (ConfigError, TypeError, ValueError):
        stored = run.config or {}
    now = plain(config)
    for section in sorted(set(stored) | set(now)):
        a, b = stored.get(section) or {}, now.get(section) or {}
        out += [f"{section}.{k} {a.get(k)!r} (now {b.get(k)!r})" for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k)]
    return out


def refuse_other_analysis(run: Run, path: str, selectors: dict, config: dict) -> None:
    """Refuse to report stored ``run`` for ``path`` when it was analysed another way."""
    differences = analysis_differences(run, selectors, config)
    if differences:
        raise RegistryError(f"{path} was analysed before (run {run.id}) with other options: "
                            f"{'; '.join(differences[:4])}{'; ...' if len(differences) > 4 else ''}; pass "
                            f"--force to analyse it again with these and replace run {run.id}, or the "
                            f"options it was analysed with to see it")


def create_system(session: Session, name: str, model: ModelConfig, sample_time: float, config: dict,
                  created_at: datetime | None = None) -> System:
    system = System(name=name, na=model.na, nb=model.nb, nk=model.nk, sample_time=sample_time,
                    config=config, created_at=created_at or utcnow())
    session.add(system)
    session.flush()
    return system


def to_state(row: Cluster) -> ClusterState:
    """The cluster as the clusterer holds it; MalformedRow where its arrays do not have the
    shapes of its system's model (the file was changed outside fdi-audit)."""
    mean, cov, r0 = (np.array(v, float) for v in (row.mean, row.covariance, row.r0))
    d = row.system.na + row.system.nb
    if mean.shape != (d,) or cov.shape != (d, d) or r0.shape != (d, d) or row.count < 1:
        raise MalformedRow(f"cluster {row.id} does not have the mean, covariance and count of a model "
                           f"with {d} parameters")
    return ClusterState(row.id, mean, cov, r0, row.count, row.label)


def clusters_of(session: Session, system_id: int) -> list[Cluster]:
    return list(session.scalars(select(Cluster).where(Cluster.system_id == system_id).order_by(Cluster.id)))


def cluster_counter(session: Session) -> Counter:
    row = session.get(Counter, "cluster")
    if row is None:  # (every revision >= 0002 has it; a hand-made database may not)
        row = Counter(name="cluster", value=1)
        session.add(row)
    return row


def next_cluster_id(session: Session) -> int:
    """The id the next new cluster takes: never one given before (forgotten or merged)."""
    row = session.get(Counter, "cluster")
    return max(row.value if row else 1, (session.scalar(select(func.max(Cluster.id))) or 0) + 1)


IDS_EXHAUSTED = (f"the registry has given every cluster id below {MAX_ID} (the largest its integer "
                 f"columns hold) and ids are never reused; start a new registry (--registry)")


def advance_cluster_counter(session: Session, next_id: int) -> None:
    """Record that ids below ``next_id`` are given (inside the write that inserts them);
    the counter itself must fit (so the largest id ever given is MAX_ID - 1)."""
    row = cluster_counter(session)
    value = max(row.value, next_id, next_cluster_id(session))
    if value > MAX_ID:
        raise RegistryError(IDS_EXHAUSTED)
    row.value = value


def allocate_cluster_id(session: Session, wanted: int) -> int:
    """``wanted`` if no cluster ever had it here (and the counter can pass it), else the
    next new id; given either way."""
    given = next_cluster_id(session)
    chosen = wanted if given <= wanted < MAX_ID else given
    if chosen >= MAX_ID:
        raise RegistryError(IDS_EXHAUSTED)
    cluster_counter(session).value = chosen + 1
    return chosen


#: values in one IN (...): SQLite allows 32 766 bound parameters a statement
IN_CHUNK = 1000


def runs_by_sha(session: Session, system_id: int, shas) -> dict[str, Run]:
    """{sha256: run} of the system's runs of these contents (a fleet's audit asks for
    tens of thousands at once)."""
    shas, found = list(shas), {}
    for i in range(0, len(shas), IN_CHUNK):
        rows = session.scalars(select(Run).where(Run.system_id == system_id, Run.sha256.in_(shas[i:i + IN_CHUNK])))
        found.update((r.sha256, r) for r in rows)
    return found


def segments_of_run(run: Run) -> list[Segment]:
    return [Segment(s.kind, s.start, s.end, s.cluster_id, False, s.distance, s.detected_at, s.test,
                    s.patterns, change_at=s.change_at,
                    change_ci=None if s.change_lo is None else (s.change_lo, s.change_hi)) for s in run.segments]


def get_cluster(session: Session, cluster_id: int) -> Cluster:
    row = session.get(Cluster, cluster_id) if 0 < cluster_id <= MAX_ID else None
    if row is None:
        raise RegistryError(f"no cluster {cluster_id} in the registry; list them with `fdi-audit clusters`")
    return row


def detach_cluster(session: Session, cluster_id: int, replacement: int | None = None) -> None:
    """Point segments of ``cluster_id`` at ``replacement`` (None: no cluster)."""
    session.execute(update(SegmentRow).where(SegmentRow.cluster_id == cluster_id)
                    .values(cluster_id=replacement))


def forget_cluster(session: Session, row: Cluster) -> None:
    """Delete a cluster: its segments keep their place with no cluster, and no run's stored
    contribution names it any more (``--force`` of such a run takes nothing out of it)."""
    key = str(row.id)
    for run in session.scalars(select(Run).where(Run.system_id == row.system_id)):
        if key in (run.contribution or {}):
            run.contribution = {k: v for k, v in run.contribution.items() if k != key}
    detach_cluster(session, row.id)
    session.delete(row)
    session.flush()


def remove_run(session: Session, run: Run, floor: float) -> None:
    """Take ``run``'s patterns out of its clusters (stats.remove) and delete the run.
    A cluster left with no patterns is deleted. Exact for count and mean; the covariance is
    the pooled-statistics inverse, floored again at floor * r0."""
    for key, c in (run.contribution or {}).items():
        row = session.get(Cluster, int(key))
        if row is None:
            continue
        rest = stats.remove(row.count, np.array(row.mean), np.array(row.covariance),
                            int(c["count"]), np.array(c["mean"]), np.array(c["covariance"]))
        if rest is None:
            detach_cluster(session, row.id)
            session.delete(row)
            session.flush()
            continue
        n, m, R = rest
        R = apply_floor(R, np.array(row.r0), floor)
        row.count, row.mean, row.covariance, row.updated_at = n, m.tolist(), R.tolist(), utcnow()
    session.flush()
    for column in (Cluster.first_run_id, Cluster.last_run_id):
        session.execute(update(Cluster).where(column == run.id).values({column.key: None}))
    session.execute(update(PendingPatternRow).where(PendingPatternRow.run_id == run.id).values(run_id=None))
    session.delete(run)
    session.flush()


def merge_clusters(session: Session, keep_id: int, other_id: int) -> Cluster:
    """Pool ``other`` into ``keep`` (both of one system), move its segments, delete it."""
    if keep_id == other_id:
        raise RegistryError(f"cannot merge cluster {keep_id} with itself; pass two different ids")
    keep, other = get_cluster(session, keep_id), get_cluster(session, other_id)
    to_state(keep), to_state(other)  # refuse malformed rows before pooling them
    if keep.system_id != other.system_id:
        raise RegistryError(f"clusters {keep_id} and {other_id} belong to different systems "
                            f"({keep.system.name!r}, {other.system.name!r}) and cannot be merged")
    n, m, R = stats.pool(keep.count, np.array(keep.mean), np.array(keep.covariance),
                         other.count, np.array(other.mean), np.array(other.covariance))
    check_integer(n, f"the count of the merged cluster {keep_id}")
    r0 = (keep.count * np.array(keep.r0) + other.count * np.array(other.r0)) / n
    keep.mean, keep.covariance, keep.r0, keep.count = m.tolist(), R.tolist(), r0.tolist(), n
    keep.label = keep.label or other.label
    runs = {r.id: r for r in (keep.first_run, other.first_run, keep.last_run, other.last_run) if r}
    if runs:
        keep.first_run_id = min(runs.values(), key=lambda r: (r.analysed_at, r.id)).id
        keep.last_run_id = max(runs.values(), key=lambda r: (r.analysed_at, r.id)).id
    keep.created_at = min(as_aware(keep.created_at), as_aware(other.created_at))
    keep.updated_at = utcnow()
    for run in session.scalars(select(Run).where(Run.system_id == keep.system_id)):
        contribution = dict(run.contribution or {})
        b = contribution.pop(str(other_id), None)
        if b is None:
            continue
        a = contribution.get(str(keep_id))
        if a is not None:
            k, mb, Rb = stats.pool(a["count"], np.array(a["mean"]), np.array(a["covariance"]),
                                   b["count"], np.array(b["mean"]), np.array(b["covariance"]))
            b = {"count": k, "mean": mb.tolist(), "covariance": Rb.tolist()}
        contribution[str(keep_id)] = b
        run.contribution = contribution
    session.flush()
    detach_cluster(session, other_id, keep_id)
    session.delete(other)
    session.flush()
    return keep


def as_aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


def iso(dt: datetime | None) -> str | None:
    """ISO 8601 in UTC (PostgreSQL hands timestamps back in the server's time zone)."""
    return None if dt is None else as_aware(dt).astimezone(timezone.utc).isoformat()


def cluster_summary(row: Cluster) -> dict:
    return {"id": row.id, "system": row.system.name, "label": row.label, "count": row.count,
            "mean": row.mean, "created_at": iso(row.created_at), "updated_at": iso(row.updated_at),
            "first_seen": row.first_run.path if row.first_run else None,
            "last_seen": row.last_run.path if row.last_run else None}


def cluster_detail(session: Session, row: Cluster) -> dict:
    out = cluster_summary(row) | {"covariance": row.covariance, "r0": row.r0}
    seen = session.execute(select(SegmentRow, Run).join(Run, SegmentRow.run_id == Run.id)
                           .where(SegmentRow.cluster_id == row.id).order_by(Run.id, SegmentRow.position))
    ts = row.system.sample_time
    out["segments"] = [{"run": run.id, "path": run.path, "sha256": run.sha256, "start": s.start,
                        "end": s.end, "t_start": s.start * ts, "t_end": s.end * ts,
                        "patterns": s.patterns} for s, run in seen]
    return out


def run_summaries(session: Session) -> list[dict]:
    """One dict per run; ``unexcited_s``: seconds of its log the input did not excite."""
    rows = session.execute(select(Run, System).join(System, Run.system_id == System.id).order_by(Run.id))
    out = []
    for run, system in rows:
        clusters = sorted({s.cluster_id for s in run.segments if s.cluster_id is not None})
        unexcited = sum(s.end - s.start for s in run.segments if s.kind == "unexcited")
        out.append({"id": run.id, "system": system.name, "path": run.path, "sha256": run.sha256,
                    "samples": run.samples, "analysed_at": iso(run.analysed_at),
                    "segments": len(run.segments), "clusters": clusters,
                    "unexcited_s": unexcited * system.sample_time})
    return out


# --- export / import ------------------------------------------------------------------
EXPORT_SCHEMA = "fdi-audit/registry-1"
#: keep equal to the copy in migrations/versions/0002_*.py
LEGACY_UID_NAMESPACE = uuid.UUID("6f1c2a34-8d0e-4b7a-9c55-0f4a1e2d3b6c")


def legacy_uid(system: str, cluster_id: int, created_at: datetime) -> str:
    """The uid of a cluster stored or exported before clusters had one: the same for its
    row (migration 0002) and for its entry in an old export."""
    when = as_aware(created_at).astimezone(timezone.utc)
    return uuid.uuid5(LEGACY_UID_NAMESPACE, f"{system}/{cluster_id}/{when.isoformat()}").hex


def export_data(session: Session) -> dict:
    """The whole registry as plain data (``export_schema`` describes it)."""
    systems = []
    for system in session.scalars(select(System).order_by(System.id)):
        runs = list(session.scalars(select(Run).where(Run.system_id == system.id).order_by(Run.id)))
        systems.append({
            "name": system.name, "na": system.na, "nb": system.nb, "nk": system.nk,
            "sample_time": system.sample_time, "config": system.config, "created_at": iso(system.created_at),
            "clusters": [{"id": c.id, "uid": c.uid or legacy_uid(system.name, c.id, c.created_at),
                          "label": c.label, "count": c.count, "mean": c.mean,
                          "covariance": c.covariance, "r0": c.r0, "created_at": iso(c.created_at),
                          "updated_at": iso(c.updated_at), "first_run": c.first_run_id,
                          "last_run": c.last_run_id} for c in clusters_of(session, system.id)],
            "runs": [{"id": r.id, "path": r.path, "sha256": r.sha256, "samples": r.samples,
                      "analysed_at": iso(r.analysed_at), "config": r.config, "selectors": r.selectors,
                      "contribution": r.contribution,
                      "segments": [{"kind": s.kind, "start": s.start, "end": s.end, "cluster": s.cluster_id,
                                    "new_cluster": s.new_cluster, "distance": s.distance,
                                    "detected_at": s.detected_at, "test": s.test, "patterns": s.patterns,
                                    "change_at": s.change_at,
                                    "change_ci": None if s.change_lo is None else [s.change_lo, s.change_hi]}
                                   for s in r.segments]} for r in runs],
            "pending": [{"x": p.x, "cov": p.cov, "run": p.run_id, "created_at": iso(p.created_at)}
                        for p in session.scalars(select(PendingPatternRow)
                                                 .where(PendingPatternRow.system_id == system.id)
                                                 .order_by(PendingPatternRow.id))],
        })
    return {"schema": EXPORT_SCHEMA, "systems": systems}


def parse_time(value: str | None) -> datetime:
    """An export's time as UTC (SQLite keeps no offset: it stores what it is given as UTC)."""
    return utcnow() if value is None else as_aware(datetime.fromisoformat(value)).astimezone(timezone.utc)


def import_data(session: Session, data: dict) -> dict[int, int]:
    """Add an export (checked by ``export_schema.check_export`` first) to this registry.

    A system of the same name must have the same model structure and sample time. A cluster
    is recognised by its uid: one the registry has is not added again (an import is
    idempotent), but the patterns the export's new runs contributed to it are pooled into
    it. Other clusters keep their id if it was never given here, else take a new one. Runs
    whose sha256 the system has are skipped, and so are pending patterns it holds already.
    Returns {export id: new id} of the clusters added."""
    added: dict[int, int] = {}
    for s in data["systems"]:
        model = ModelConfig(na=s["na"], nb=s["nb"], nk=s["nk"])
        system = get_system(session, s["name"])
        check_system(system, model, float(s["sample_time"]), f"import of system {s['name']!r}")
        if system is None:
            system = create_system(session, s["name"], model, float(s["sample_time"]), s["config"],
                                   parse_time(s["created_at"]))
        known = runs_by_sha(session, system.id, [r["sha256"] for r in s["runs"]])
        run_ids = {r["id"]: known[r["sha256"]].id for r in s["runs"] if r["sha256"] in known}
        new_runs = [(r, Run(system_id=system.id, path=r["path"], sha256=r["sha256"], samples=r["samples"],
                            analysed_at=parse_time(r["analysed_at"]), config=r["config"],
                            selectors=r.get("selectors"), contribution={}))
                    for r in s["runs"] if r["sha256"] not in known]
        session.add_all([run for _, run in new_runs])
        session.flush()
        run_ids.update({r["id"]: run.id for r, run in new_runs})
        mapping, pooled = import_clusters(session, system, s, run_ids)
        added.update({k: v for k, v in mapping.items() if v not in pooled})
        for r, run in new_runs:
            run.contribution = {str(mapping[int(k)]): v for k, v in r["contribution"].items() if int(k) in mapping}
            for key, part in run.contribution.items():
                if int(key) in pooled:
                    pool_into(pooled[int(key)], part)
            for i, g in enumerate(r["segments"]):
                run.segments.append(SegmentRow(
                    position=i, kind=g["kind"], start=g["start"], end=g["end"],
                    cluster_id=None if g["cluster"] is None else mapping[g["cluster"]],
                    new_cluster=g["new_cluster"], distance=g["distance"], detected_at=g["detected_at"],
                    test=g["test"], patterns=g["patterns"], change_at=g.get("change_at"),
                    change_lo=(g.get("change_ci") or (None, None))[0], change_hi=(g.get("change_ci") or (None, None))[1]))
        held = {(json.dumps(p.x), json.dumps(p.cov)) for p in session.scalars(
            select(PendingPatternRow).where(PendingPatternRow.system_id == system.id))}
        for p in s["pending"]:
            if (json.dumps(p["x"]), json.dumps(p["cov"])) not in held:
                session.add(PendingPatternRow(system_id=system.id, run_id=run_ids.get(p["run"]), x=p["x"],
                                              cov=p["cov"], created_at=parse_time(p["created_at"])))
        session.flush()
    return added


def import_clusters(session: Session, system: System, s: dict, run_ids: dict[int, int]):
    """({export id: id here}, {id here: row} of the clusters the registry had already)."""
    uids = {c["id"]: c.get("uid") or legacy_uid(s["name"], c["id"], parse_time(c["created_at"]))
            for c in s["clusters"]}
    have = {row.uid: row for row in session.scalars(select(Cluster).where(Cluster.uid.in_(list(uids.values()))))}
    mapping, pooled = {}, {}
    for c in sorted(s["clusters"], key=lambda c: c["id"]):
        row = have.get(uids[c["id"]])
        if row is not None:
            if row.system_id != system.id:
                raise RegistryError(f"cluster {c['id']} of system {s['name']!r} in the export is cluster {row.id} "
                                    f"of system {row.system.name!r} here; import it under its own system")
            mapping[c["id"]] = row.id
            pooled[row.id] = row
            continue
        row = Cluster(id=allocate_cluster_id(session, c["id"]), uid=uids[c["id"]], system_id=system.id,
                      mean=c["mean"], covariance=c["covariance"], r0=c["r0"], count=c["count"], label=c["label"],
                      created_at=parse_time(c["created_at"]), updated_at=parse_time(c["updated_at"]),
                      first_run_id=run_ids.get(c["first_run"]), last_run_id=run_ids.get(c["last_run"]))
        session.add(row)
        mapping[c["id"]] = row.id
    session.flush()
    return mapping, pooled


def pool_into(row: Cluster, part: dict) -> None:
    """Add the patterns ``part`` ({count, mean, covariance}) to cluster ``row``."""
    n, m, R = stats.pool(row.count, np.array(row.mean), np.array(row.covariance),
                         part["count"], np.array(part["mean"], float), np.array(part["covariance"], float))
    row.count, row.mean, row.covariance, row.updated_at = (check_integer(n, f"the count of cluster {row.id}"),
                                                            m.tolist(), R.tolist(), utcnow())
