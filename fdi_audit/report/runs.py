"""Load a registry run back for plots and reports: its log (re-read, sha256 checked), its
stored segments, its system's clusters and the config it was analysed with."""

from __future__ import annotations

from fdi_audit.analysis import AnalysisResult, LogResult, Selectors, read_logs
from fdi_audit.config import Config
from fdi_audit.errors import LogDataError, RegistryError


def load_run(registry: str | None, run_id: int, selectors: Selectors = Selectors()) -> AnalysisResult:
    """An ``AnalysisResult`` holding run ``run_id`` only (``new_clusters``: those the run founded)."""
    from fdi_audit.registry import Registry
    from fdi_audit.registry import repository as repo
    from fdi_audit.registry.models import Run, System

    with Registry(registry, read_only=True) as reg, reg.session() as s:  # never creates nor migrates it
        run = s.get(Run, run_id) if 0 < run_id <= repo.MAX_ID else None
        if run is None:
            raise RegistryError(f"no run {run_id} in the registry {reg.display}; list them with `fdi-audit runs`")
        config = Config.from_dict(run.config)
        segments = repo.segments_of_run(run)
        for seg, row in zip(segments, run.segments):
            seg.new_cluster = bool(row.new_cluster)
        clusters = [repo.to_state(c) for c in repo.clusters_of(s, run.system_id)]
        path, sha, display = run.path, run.sha256, reg.display
        system = s.get(System, run.system_id).name
    log = read_logs([path], selectors)[0]
    if log.sha256 != sha:
        raise LogDataError(f"{path} changed since run {run_id} was analysed (sha256 differs); "
                           f"analyse it again with `fdi-audit analyze {path} --force`")
    new = {seg.cluster for seg in segments if seg.new_cluster and seg.cluster is not None}
    return AnalysisResult([LogResult(log, [], segments, run_id)], clusters, new, config,
                          registry=display, system=system)


def load(run_or_log: str, registry: str | None, preset: str = "default",
         selectors: Selectors = Selectors()):
    """(AnalysisResult, views or None): a run id (digits) from the registry (views None: to be
    traced), or a log path analysed afresh with ``preset`` in one traced pass (the registry
    is not touched)."""
    from pathlib import Path

    from fdi_audit.config import load_config
    from fdi_audit.report.trace import analyze_traced

    if run_or_log.isdigit() and not Path(run_or_log).exists():
        return load_run(registry, int(run_or_log), selectors), None
    return analyze_traced([run_or_log], load_config(None, preset), selectors)
