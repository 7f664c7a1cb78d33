"""The ``fdi-audit/analysis-1`` JSON contract."""

from __future__ import annotations

import math

from fdi_audit.analysis import AnalysisResult

SCHEMA = "fdi-audit/analysis-1"


def finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def analysis_to_json(result: AnalysisResult) -> dict:
    """Segments are contiguous over each log, start/end sample indices (end exclusive),
    t_start/t_end seconds since the log's first sample. A two-sided transition (between two
    clusters) carries ``change_at``, the most likely first sample of the new condition, and
    ``change_ci`` [lo, hi], its confidence interval (``[segmentation] level``), with
    ``t_change`` / ``t_change_ci`` in seconds; ``detected_at`` is the causal detection. ``stored``: the log had been
    analysed before (same sha256, selectors and config) and this is its stored run.
    ``model``: the ARX structure and how it was got ("configured", "data": chosen from the
    head of ``path``, with the criterion's table, or "system": the registry system's)."""
    labels = {c.id: c.label for c in result.clusters}
    logs = []
    for r in result.logs:
        ts = r.log.sample_time
        seconds = r.log.seconds
        segments = [{
            "kind": s.kind, "start": s.start, "end": s.end,
            "t_start": seconds(s.start), "t_end": seconds(s.end),
            "cluster": s.cluster, "label": labels.get(s.cluster),
            "new_cluster": s.new_cluster,
            "distance": finite(s.distance),
            "detected_at": s.detected_at,
            "t_detected": None if s.detected_at is None else seconds(s.detected_at),
            "test": s.test, "patterns": s.patterns, "reason": s.reason,
            "change_at": s.change_at,
            "t_change": None if s.change_at is None else seconds(s.change_at),
            "change_ci": None if s.change_ci is None else list(s.change_ci),
            "t_change_ci": None if s.change_ci is None else [seconds(k) for k in s.change_ci],
        } for s in r.segments]
        logs.append({"path": r.log.path, "sha256": r.log.sha256, "stored": r.stored, "samples": len(r.log),
                     "sample_time": ts, "pieces": [list(p) for p in r.log.pieces],
                     "warnings": list(r.log.warnings), "segments": segments})
    clusters = [{"id": c.id, "label": c.label, "count": c.count,
                 "mean": c.mean.tolist(), "covariance": c.covariance.tolist(),
                 "new": c.id in result.new_clusters} for c in result.clusters]
    m = result.config.model
    model = (result.model.as_dict(result.logs[0].log.sample_time if result.logs else None) if result.model
             else {"na": m.na, "nb": m.nb, "nk": m.nk, "source": "configured", "path": None, "system": None,
                   "choice": None})
    return {"schema": SCHEMA, "config": result.config.as_dict(), "model": model, "logs": logs, "clusters": clusters}
