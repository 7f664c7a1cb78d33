"""The human summary of an analysis: segments per log, then clusters."""

from __future__ import annotations

from fdi_audit.analysis import AnalysisResult


def describe_cluster(cluster_id: int | None, labels: dict[int, str | None]) -> str:
    if cluster_id is None:
        return "-"
    label = labels.get(cluster_id)
    return f"{cluster_id} ({label})" if label else str(cluster_id)


def analysis_to_text(result: AnalysisResult) -> str:
    labels = {c.id: c.label for c in result.clusters}
    lines = []
    for r in result.logs:
        ts = r.log.sample_time
        lines.append(f"{r.log.path}: {len(r.log.y)} samples, sample time {ts:g} s")
        if r.stored:
            lines.append(f"  already analysed (same sha256): stored run {r.run_id}, not counted again "
                         f"(--force re-analyses it)")
        lines.append(f"  {'from [s]':>9} {'to [s]':>9}  {'kind':<10} {'cluster':<24} note")
        for s in r.segments:
            note = []
            if s.new_cluster:
                note.append("NEW cluster")
            if s.detected_at is not None:
                note.append(f"{s.test} test fired at {s.detected_at * ts:.2f} s")
            if s.kind == "guard":
                note.append("in the guard zone, not yet decided")
            lines.append(f"  {s.start * ts:9.2f} {s.end * ts:9.2f}  {s.kind:<10} "
                         f"{describe_cluster(s.cluster, labels):<24} {'; '.join(note)}")
    lines.append("")
    lines.append(f"clusters ({len(result.clusters)}, new in this run: {len(result.new_clusters)}):")
    for c in result.clusters:
        mean = " ".join(f"{v:+.4f}" for v in c.mean)
        flag = "  NEW" if c.id in result.new_clusters else ""
        lines.append(f"  {describe_cluster(c.id, labels):<24} n={c.count:<5} theta=[{mean}]{flag}")
    if result.registry is not None:
        lines.append(f"registry: {result.registry} (system {result.system!r})")
    return "\n".join(lines)
