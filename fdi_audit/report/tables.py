"""Terminal summary tables (rich): segments per log, clusters. Colour only on a TTY.

``print_summary`` renders to a rich Console; piped output gets ASCII tables with no colour
and no width limit, so ``grep`` and ``cut`` work on it."""

from __future__ import annotations

import math
import sys
from typing import IO

from fdi_audit.analysis import AnalysisResult
from fdi_audit.stage1.stretches import ZONE_BOUND_WINDOWS

KIND_STYLE = {"transition": "yellow", "converged": "green", "guard": "magenta", "unexcited": "blue"}


def console(file: IO | None = None, stderr: bool = False, quiet: bool = False):
    """A rich Console on ``file`` (default stdout / stderr): colour only when it is a TTY."""
    from rich.console import Console

    file = file or (sys.stderr if stderr else sys.stdout)
    tty = file.isatty() if hasattr(file, "isatty") else False
    return Console(file=file, force_terminal=tty, no_color=not tty, highlight=False,
                   width=None if tty else 400, quiet=quiet, soft_wrap=not tty)


def _box(con):
    from rich import box
    return box.ROUNDED if con.is_terminal else box.ASCII


def format_distance(d: float | None) -> str:
    """Q for a table cell: '-' when there is none (the first pattern ever) or it is inf."""
    return "-" if d is None or not math.isfinite(d) else f"{d:.3g}"


def segment_note(s, seconds, level: float = 0.95) -> str:
    """The note of segment ``s``: new cluster, the change point and its interval at ``level``,
    the test that fired (``seconds(k)`` turns a sample index into seconds), a zone that did
    not end, unexcited input and what follows it."""
    note = []
    if s.new_cluster:
        note.append("NEW cluster")
    if s.change_at is not None:
        lo, hi = s.change_ci
        note.append(f"change at {seconds(s.change_at):.2f} s, {level:.0%} in {seconds(lo):.2f}-{seconds(hi):.2f} s")
    if s.detected_at is not None:
        note.append(f"{s.test} test fired at {seconds(s.detected_at):.2f} s")
    if s.reason == "model-mismatch":
        note.append(f"no fit for over {ZONE_BOUND_WINDOWS} windows: the model does not fit here (try --model auto "
                    "or a larger --na) or the plant kept changing")
    if s.kind == "unexcited":
        note.append("input does not excite the model: not classified")
    elif s.test == "unexcited":
        note.append("next to unexcited input, no test fired")
    return "; ".join(note)


def segments_table(result: AnalysisResult, index: int, con):
    """Table of log ``index``: from [s], to [s], kind, cluster, label, distance Q, note."""
    from rich.table import Table
    from rich.text import Text

    r = result.logs[index]
    ts = r.log.sample_time
    labels = {c.id: c.label for c in result.clusters}
    title = f"{r.log.path}: {len(r.log)} samples, sample time {ts:g} s"
    if r.stored:
        title += (f"\n  already analysed (same sha256): stored run {r.run_id}, not counted again "
                  f"(--force re-analyses it)")
    table = Table(title=Text(title), box=_box(con), title_justify="left")
    for name, justify in (("from [s]", "right"), ("to [s]", "right"), ("kind", "left"),
                          ("cluster", "right"), ("label", "left"), ("Q", "right"), ("note", "left")):
        table.add_column(Text(name), justify=justify)
    for s in r.segments:
        cells = [f"{r.log.seconds(s.start):.2f}", f"{r.log.seconds(s.end):.2f}", s.kind,
                 "-" if s.cluster is None else str(s.cluster), labels.get(s.cluster) or "-",
                 format_distance(s.distance),
                 segment_note(s, r.log.seconds, result.config.segmentation.level)]
        table.add_row(*map(Text, cells), style=KIND_STYLE.get(s.kind))
    return table


def clusters_table(result: AnalysisResult, con, seen: dict[int, tuple[str | None, str | None]] | None = None):
    """Clusters: id, label, count, mean theta, new; first/last seen when ``seen`` is given
    ({id: (first run path, last run path)}, e.g. from the registry)."""
    from rich.table import Table
    from rich.text import Text

    table = Table(title=f"clusters ({len(result.clusters)}, new in this run: {len(result.new_clusters)})",
                  box=_box(con), title_justify="left")
    for name in ("id", "label", "count", "theta", "new") + (("first seen", "last seen") if seen else ()):
        table.add_column(Text(name), justify="right" if name in ("id", "count") else "left")
    for c in result.clusters:
        row = [str(c.id), c.label or "-", str(c.count), " ".join(f"{v:+.4f}" for v in c.mean),
               "NEW" if c.id in result.new_clusters else ""]
        if seen:
            first, last = seen.get(c.id, (None, None))
            row += [first or "-", last or "-"]
        table.add_row(*map(Text, row), style="bold" if c.id in result.new_clusters else None)
    return table


def cluster_seen(registry: str | None) -> dict[int, tuple[str | None, str | None]]:
    """{cluster id: (first seen, last seen)} run paths from the registry."""
    from fdi_audit.registry.service import list_clusters

    return {row["id"]: (row.get("first_seen"), row.get("last_seen")) for row in list_clusters(registry)[1]}


def print_summary(result: AnalysisResult, con, seen=None) -> None:
    """The model line when the structure was not simply configured, every log's segment
    table, then the cluster table, then the registry line."""
    if result.model is not None and result.model.source != "configured":
        con.print(result.model.line(result.logs[0].log.sample_time if result.logs else None), markup=False)
    for i in range(len(result.logs)):
        con.print(segments_table(result, i, con))
    con.print(clusters_table(result, con, seen))
    if result.registry is not None:
        con.print(f"registry: {result.registry} (system {result.system!r})", markup=False)


def progress_bar(quiet: bool = False):
    """A rich Progress on stderr (transient; disabled with ``quiet`` or when not a TTY).
    Use as a context manager; ``callback(progress, description)`` gives a
    ``(done, total)`` function for ``report.trace.traced``."""
    if quiet or not sys.stderr.isatty():  # what rich would show: nothing, so skip importing it
        return NoProgress()
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeRemainingColumn(), console=console(stderr=True), transient=True)


class NoProgress:
    """A disabled Progress (the part of its interface used here)."""

    def __enter__(self) -> "NoProgress":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def add_task(self, description: str, total=None) -> int:
        return 0

    def update(self, task: int, **fields) -> None:
        pass


def callback(progress, description: str):
    """A ``(done, total)`` callback advancing one task of ``progress``."""
    task = progress.add_task(description, total=None)

    def update(done: int, total: int) -> None:
        progress.update(task, completed=done, total=total)

    return update


def log_callback(progress, total: int):
    """A ``progress(path)`` callback for ``analysis.analyze*``: one step per log."""
    task = progress.add_task("analysing", total=total)
    state = {"seen": 0}

    def update(path: str) -> None:
        progress.update(task, completed=state["seen"], description=f"analysing {path}")
        state["seen"] += 1

    return update
