"""How an audit (``fleet.audit``) is shown: progress on a TTY (rich) or as JSON lines, and
its summary."""

from __future__ import annotations

import sys

from fdi_audit.fleet import AuditResult, LogOutcome, Progress
from fdi_audit.report.tables import clusters_table

#: what each phase is called on the progress line
PHASES = {"probe": "probing", "stage1": "analysing"}


def progress_json(p: Progress) -> dict:
    """One JSON line of progress: event "progress" and the counts of ``Progress``."""
    return {"event": "progress", "phase": p.phase, "path": p.path, "status": p.status, "done": p.done,
            "total": p.total, "remaining": p.remaining, "failed": p.failed, "stored": p.stored,
            "committed": p.committed,
            "samples": p.samples, "elapsed": round(p.elapsed, 3), "logs_per_s": round(p.logs_per_s, 3),
            "samples_per_s": round(p.samples_per_s, 1), "workers": p.workers}


def outcome_json(o: LogOutcome) -> dict:
    return {"path": o.path, "status": o.status, "reason": o.reason, "run_id": o.run_id, "samples": o.samples,
            "segments": o.segments, "clusters": list(o.clusters)}


def summary_json(result: AuditResult) -> dict:
    """The last JSON line: event "summary", every log's outcome, the clusters."""
    counts = result.counts
    return {"event": "summary", "registry": result.registry, "system": result.system, "workers": result.workers,
            "elapsed": round(result.elapsed, 3), "samples": result.samples, **counts,
            "logs": [outcome_json(o) for o in result.logs],
            "clusters": [{"id": c.id, "label": c.label, "count": c.count, "mean": c.mean.tolist(),
                          "new": c.id in result.new_clusters} for c in result.clusters]}


def progress_line(p: Progress) -> str:
    before = f", {p.stored} stored before" if p.stored else ""
    return (f"{PHASES[p.phase]} {p.done}/{p.total}: {p.committed} stored, {p.failed} failed{before}; "
            f"{p.logs_per_s:.1f} logs/s, {p.samples_per_s / 1e6:.2f} M samples/s")


class AuditBar:
    """A transient rich progress bar on stderr, one task a phase (nothing when not a TTY);
    call it with each ``Progress``."""

    def __init__(self, quiet: bool = False):
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from rich.progress import BarColumn, Progress as Bar, TextColumn, TimeRemainingColumn

            from fdi_audit.report.tables import console

            self.bar = Bar(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn(),
                           console=console(stderr=True), transient=True)
        self.tasks: dict[str, int] = {}

    def __enter__(self) -> "AuditBar":
        if self.bar is not None:
            self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)

    def __call__(self, p: Progress) -> None:
        if self.bar is None:
            return
        if p.phase not in self.tasks:
            self.tasks[p.phase] = self.bar.add_task(PHASES[p.phase], total=p.total)
        self.bar.update(self.tasks[p.phase], completed=p.done, description=progress_line(p))


def print_audit_summary(result: AuditResult, con) -> None:
    """One line of counts and throughput, the cluster table, the registry line."""
    counts = result.counts
    rate = counts["analysed"] / result.elapsed if result.elapsed > 0 else 0.0
    con.print(f"audited {len(result.logs)} logs in {result.elapsed:.1f} s on {result.workers} worker(s): "
              f"{counts['analysed']} analysed ({rate:.1f} logs/s, {result.samples / max(result.elapsed, 1e-9) / 1e6:.2f}"
              f" M samples/s), {counts['stored']} stored before, {counts['failed']} failed", markup=False)
    con.print(clusters_table(result, con))
    con.print(f"registry: {result.registry} (system {result.system!r})", markup=False)
