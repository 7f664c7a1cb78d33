"""Analyse logs into a persistent registry: the logs analysed outside any transaction, the results written in one."""

from __future__ import annotations

from dataclasses import asdict
from typing import Callable

import numpy as np
from sqlalchemy import insert, select

from fdi_audit.analysis import AnalysisResult, LogResult, Selectors, analyse_log, finish_segments
from fdi_audit.analysis.structure import resolve_model
from fdi_audit.stage2.ddc import PendingPattern
from fdi_audit.config import Config
from fdi_audit.errors import RegistryError
from fdi_audit.registry import repository as repo
from fdi_audit.registry.db import shown
from fdi_audit.registry.models import (PATH_LENGTH, SYSTEM_NAME_LENGTH, Cluster, PendingPatternRow, Run, SegmentRow,
                                       utcnow)
from fdi_audit.registry.stats import batch
from fdi_audit.stage2 import Classifier, DecisionDirectedClusterer, LogOutput, feed_stage2
from fdi_audit.report.json_report import finite


def check_names(paths: list[str], system: str) -> None:
    """Refuse a system name or a log path the registry cannot store."""
    repo.check_text(system, "system name (--system)", SYSTEM_NAME_LENGTH)
    if not system.strip():
        raise RegistryError("the system name (--system) is empty; pass a name, e.g. --system bench-servo")
    for path in paths:
        repo.check_text(path, f"log path {shown(path)}", PATH_LENGTH, "rename the file (or link it under a UTF-8 name)")


def analyze_with_registry(paths: list[str], config: Config, registry, system: str = "default",
                          selectors: Selectors = Selectors(), force: bool = False,
                          progress: Callable[[str], None] | None = None,
                          arrays: bool = False, trace_every: int | None = 0) -> AnalysisResult:
    """``analyze`` against a persistent ``Registry`` (fdi_audit.registry.Registry).

    Each log goes through ``analysis.analyse_log`` (stage 1, stage 2 beside it) from the
    system's clusters and pending guard-zone patterns as read before; nothing is written
    meanwhile. ONE short write transaction then checks the registry still holds those; if
    it does not (another process wrote meanwhile, a stored run is replaced, a log is
    reported as stored), stage 2 runs again there over the kept stretches (not stage 1).
    It writes clusters, runs, segments and pending patterns. Any failure before the commit
    leaves the registry as it was.

    A log whose sha256 the system already has is not counted again: its stored run is
    reported (``LogResult.stored``), if it was analysed with the same selectors and config
    (else a RegistryError). With ``force`` the stored run is replaced: its patterns are
    first taken out of their clusters (``repository.remove_run``: exact counts and means,
    covariance by the pooled-statistics inverse, re-floored), then the log is clustered
    afresh. ``arrays``: keep the logs' samples (plots, annotations); ``trace_every``: keep
    stage 1's trace (``analysis.analyse_log``). With ``[model] auto`` a system that exists
    keeps its structure; a new one gets the structure chosen from the head of the first
    log (``analysis.structure.resolve_model``), stored with it for later runs."""
    check_names(paths, system)
    config, model = settled_model(paths, config, registry, system, selectors)
    with registry.session() as session:
        stored_system = repo.get_system(session, system)
        if stored_system is not None and paths:  # the model now; sample times once read
            repo.check_system(stored_system, config.model, stored_system.sample_time, paths[0])
        start, *_, start_state = registry_clusterer(session, stored_system, config)
    classifier = Classifier(start, keep_thetas=True)
    analysed = []
    for path in paths:
        if progress:
            progress(path)
        result, classifier = analyse_log(path, selectors, config, classifier, arrays, trace_every)
        analysed.append(result)
    return store(registry, system, config, selectors, analysed, model, force, (classifier, start_state))


def settled_model(paths: list[str], config: Config, registry, system: str, selectors: Selectors):
    """(config, ModelChoice): with ``[model] auto`` a system that exists keeps its
    structure; a new one gets the one chosen from the head of the first log."""
    known = None
    if config.model.auto:
        with registry.session() as session:
            row = repo.get_system(session, system)
            known = None if row is None else (row.name, row.na, row.nb, row.nk)
    return resolve_model(paths, config, selectors, known)


def store(registry, system: str, config: Config, selectors: Selectors, analysed: list[LogResult],
          model=None, force: bool = False, beside: tuple | None = None) -> AnalysisResult:
    """Write the logs ``analysed`` (stage 1 done: their stretches) into ``registry`` in ONE
    write transaction, clustering them there in order from the clusters it holds then.
    ``beside``: (Classifier, state) of a stage 2 already run beside stage 1 from the
    registry ``state``; it is kept if the registry still holds that state, else (or when
    None) stage 2 runs over the stretches (``stage2.feed_stage2``), with the same result."""
    how = asdict(selectors), config.as_dict()  # stored with each run; a stored run must match them
    with registry.session() as session:
        stored_system = repo.get_system(session, system)
    for result in analysed:
        admit(result.log, stored_system, config, analysed[0].log)
    ref_ts = stored_system.sample_time if stored_system else (analysed[0].log.sample_time if analysed else None)

    with registry.write() as session:
        sysrow = repo.get_system(session, system)
        for result in analysed:
            repo.check_system(sysrow, config.model, result.log.sample_time, result.log.path)
        if sysrow is None:
            sysrow = repo.create_system(session, system, config.model, ref_ts, config.as_dict())
        stored = repo.runs_by_sha(session, sysrow.id, [r.log.sha256 for r in analysed])
        fresh: dict[str, LogResult] = {}  # sha256 -> the first log of that content, to store
        for result in analysed:
            sha = result.log.sha256
            if sha in fresh:  # the same content twice: reported as the first
                continue
            if sha in stored and not force:
                repo.refuse_other_analysis(stored[sha], result.log.path, *how)
                result.stored = True
                continue
            if sha in stored:
                repo.remove_run(session, stored.pop(sha), config.clustering.floor)
            fresh[sha] = result
        clusterer, rows, pending_rows, now_state = registry_clusterer(session, sysrow, config)
        order = list(fresh.values())
        classifier, start_state = beside or (None, None)
        if classifier is None or now_state != start_state or len(order) != len(analysed):
            classifier = feed_stage2([r.stretches for r in order], Classifier(clusterer, keep_thetas=True))
        clusterer = classifier.clusterer
        finish_segments(order, classifier, config)
        runs = []
        for result, output in zip(order, classifier.logs):
            run = Run(system_id=sysrow.id, path=result.log.path, sha256=result.log.sha256,
                      samples=len(result.log), analysed_at=utcnow(), config=how[1], selectors=how[0],
                      contribution=contribution(output))
            session.add(run)
            runs.append(run)
        session.flush()
        for result, run in zip(order, runs):
            result.run_id = run.id
        by_id = {r.id: r for r in rows}
        now = utcnow()
        for c in clusterer.clusters:
            seen = [run.id for result, run in zip(order, runs)
                    if any(s.cluster == c.id and s.kind == "converged" for s in result.segments)]
            row = by_id.get(c.id)
            if row is None:
                row = Cluster(id=c.id, system_id=sysrow.id, label=c.label, created_at=now,
                              first_run_id=seen[0] if seen else None)
                session.add(row)
            elif row.count == c.count and np.array_equal(row.mean, c.mean):
                continue
            row.mean, row.covariance, row.r0 = c.mean.tolist(), c.covariance.tolist(), c.r0.tolist()
            row.count, row.updated_at = repo.check_integer(c.count, f"the count of cluster {c.id}"), now
            if seen:
                row.last_run_id = seen[-1]
        repo.advance_cluster_counter(session, clusterer.next_id)  # ids given are never given again
        session.flush()
        # after the clusters (segments reference them); rows, not objects: a one-hour log has
        # hundreds of segments, and the ORM's per-object work was most of a write
        segments = [dict(run_id=run.id, position=i, kind=s.kind, start=s.start, end=s.end, cluster_id=s.cluster,
                         new_cluster=s.new_cluster, distance=finite(s.distance), detected_at=s.detected_at,
                         test=s.test, patterns=s.patterns, change_at=s.change_at,
                         change_lo=s.change_ci[0] if s.change_ci else None,
                         change_hi=s.change_ci[1] if s.change_ci else None)
                    for result, run in zip(order, runs) for i, s in enumerate(result.segments)]
        if segments:  # Core's executemany: the ORM's bulk insert splits the rows where a None moves
            session.connection().execute(insert(SegmentRow.__table__), segments)
        run_of = {i: run.id for i, run in enumerate(runs)}
        keep = {p.key[1] for p in clusterer.pending if p.key[0] == -1}
        for p in pending_rows:
            if p.id not in keep:
                session.delete(p)
        for p in clusterer.pending:
            if p.key[0] != -1:
                session.add(PendingPatternRow(system_id=sysrow.id, run_id=run_of[p.key[0]], x=p.x.tolist(),
                                              cov=p.cov.tolist(), created_at=now))
        session.flush()
        final = [repo.to_state(r) for r in repo.clusters_of(session, sysrow.id)]
        stored = repo.runs_by_sha(session, sysrow.id, [r.log.sha256 for r in analysed if r.stored])
        for result in analysed:
            if result.stored:
                run = stored[result.log.sha256]
                result.run_id, result.segments, result.stretches = run.id, repo.segments_of_run(run), []
    results = [fresh.get(r.log.sha256, r) for r in analysed]
    return AnalysisResult(results, final, set(clusterer.founded) & {c.id for c in final}, config,
                          registry=registry.display, system=system, model=model)


def admit(log, stored_system, config: Config, first) -> None:
    """Refuse the log ``log`` (a LogData) if its model or sample time differs from its
    system's or, for a system not created yet (``stored_system`` None), if its sample time
    differs from that of ``first``, the first log stored with it."""
    if stored_system is None and abs(log.sample_time - first.sample_time) > repo.SAMPLE_TIME_RTOL * first.sample_time:
        raise RegistryError(f"{log.path}: sample time {log.sample_time:g} s differs from {first.path} "
                            f"({first.sample_time:g} s); analyse logs of different rates under different "
                            f"--system NAMEs")
    repo.check_system(stored_system, config.model, log.sample_time, log.path)
    repo.check_integer(len(log), f"the number of samples of {shown(log.path)}")


def registry_clusterer(session, sysrow, config: Config):
    """(clusterer, cluster rows, pending-pattern rows, state) of ``sysrow`` (None: a system
    not created yet) as the registry holds them now: the clusterer starts from the rows,
    and ``state`` compares equal while the registry still holds the same."""
    rows = repo.clusters_of(session, sysrow.id) if sysrow else []
    pending_rows = list(session.scalars(select(PendingPatternRow)  # in id order: PostgreSQL has no rowid order
                                        .where(PendingPatternRow.system_id == sysrow.id)
                                        .order_by(PendingPatternRow.id))) if sysrow else []
    next_id = repo.next_cluster_id(session)
    clusterer = DecisionDirectedClusterer(config.clustering, config.model.dim,
                                          [repo.to_state(r) for r in rows], next_id)
    for p in pending_rows:
        clusterer.pending.append(PendingPattern((-1, p.id, 0), np.array(p.x, float),
                                                np.array(p.cov, float), (-1, p.id)))
    state = (next_id, [(r.id, r.count, r.mean, r.covariance, r.r0) for r in rows],
             [(p.id, p.x, p.cov) for p in pending_rows])
    return clusterer, rows, pending_rows, state


def contribution(log: LogOutput) -> dict:
    """{cluster id: {count, mean, covariance}} of the patterns this log's converged segments
    added to each cluster (``stage2.LogOutput``, thetas kept)."""
    out = {}
    for cluster in log.thetas:
        k, m, R = batch(log.contribution(cluster))
        out[str(cluster)] = {"count": k, "mean": m.tolist(), "covariance": R.tolist()}
    return out
