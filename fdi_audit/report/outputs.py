"""Write the visual outputs of an analysis: PNG plots, annotated MCAPs, the HTML page.

The CLI calls ``write_outputs`` after an analysis (or on a run loaded from the registry);
each log's trace (stage 1's per-sample history: kept by the analysis when it was asked for,
``LogResult.trace``, else from stage 1 run again) is shared by all three.
With several logs, ``out.png`` becomes ``out.<log stem>.png`` (same for .mcap)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from fdi_audit.errors import ConfigError
from fdi_audit.logs.output_file import check_target, replaced_whole
from fdi_audit.report.trace import LogView, log_view, view_of

FIGURES = ("overview", "residuals", "parameters", "ellipses", "bode", "step")


def per_log(out: Path, log_path: str, several: bool) -> Path:
    """``out`` for one log; ``out.<log stem><suffix>`` when there are several."""
    return out.with_name(f"{out.stem}.{Path(log_path).stem}{out.suffix}") if several else out


def parse_pair(text: str | None, names: list[str]) -> tuple[int, int]:
    """'a1,a2' (names or 0-based indices) -> (0, 1); None -> (0, 1)."""
    if not text:
        return (0, 1)
    parts = [p.strip() for p in text.split(",")]
    try:
        idx = tuple(int(p) if p.isdigit() else names.index(p) for p in parts)
    except ValueError:
        idx = ()
    if len(idx) != 2 or idx[0] == idx[1] or not all(0 <= i < len(names) for i in idx):
        raise ConfigError(f"--pair {text!r}: give two different parameters of {', '.join(names)}, "
                          f"e.g. --pair {names[0]},{names[1]}")
    return idx


def figure(view: LogView, kind: str = "overview", pair: tuple[int, int] = (0, 1), model=None):
    """The Figure ``kind`` (one of FIGURES) of ``view``; bode and step need ``model``, the
    ARX structure (a ModelConfig: na, nb, nk)."""
    from fdi_audit.report import plots

    if kind not in FIGURES:
        raise ConfigError(f"unknown figure {kind!r}; choose from {', '.join(FIGURES)}")
    if kind in ("bode", "step"):
        from fdi_audit.meaning import Structure

        structure = Structure(model.na, model.nb, model.nk, view.sample_time)
        return plots.bode_figure(view, structure) if kind == "bode" else plots.step_figure(view, structure)
    if kind == "overview":
        return plots.overview_figure(view, pair)
    if kind == "ellipses":
        return plots.ellipse_figure(view, pair)
    return plots.residual_figure(view) if kind == "residuals" else plots.parameter_figure(view)


def write_outputs(result, *, plot: Path | None = None, annotate: Path | None = None,
                  html: Path | None = None, pair: str | None = None, kind: str = "overview",
                  progress: Callable[[str], Callable[[int, int], None] | None] | None = None,
                  every: int | None = None, views: list[LogView] | None = None) -> list[Path]:
    """Write the requested outputs for every log of ``result`` (an AnalysisResult); returns
    the files written. ``progress(description)`` may return a (done, total) callback;
    ``views`` (one per log, e.g. from ``trace.analyze_traced``) skips the tracing."""
    if not (plot or annotate or html):
        return []
    from fdi_audit.report import plots
    from fdi_audit.report.annotate import annotate as write_annotated
    from fdi_audit.report.html import page

    several = len(result.logs) > 1
    written, done = [], []
    for i, r in enumerate(result.logs):
        if views is not None:
            view = views[i]
        elif r.trace is not None and every is None:
            view = view_of(r.log, r.trace, r.stretches, r.segments, result)
        else:
            cb = progress(f"tracing {Path(r.log.path).name}") if progress else None
            view = log_view(r.log, r.segments, result.clusters, result.config, every,
                            result.new_clusters, cb)
        idx = parse_pair(pair, view.names)
        done.append(view)
        if plot:
            written.append(plots.save(figure(view, kind, idx, result.config.model), per_log(Path(plot), r.log.path, several)))
        if annotate:
            written.append(write_annotated(view, r.log, per_log(Path(annotate), r.log.path, several),
                                           result.config.as_dict()))
    if html:
        text = page(done, result.config.as_dict(), pair=parse_pair(pair, done[0].names))
        with replaced_whole(html, "w") as f:
            f.write(text)
        written.append(Path(html))
    return written


def write_with_progress(result, quiet: bool = False, **kw) -> list[Path]:
    """``write_outputs`` with a progress bar on stderr (TTY only) and a 'wrote FILE' line
    per file on stderr unless ``quiet``."""
    from fdi_audit.report.tables import callback, console, progress_bar

    with progress_bar(quiet) as bar:
        written = write_outputs(result, progress=lambda d: callback(bar, d), **kw)
    if not quiet:
        err = console(stderr=True)
        for path in written:
            err.print(f"wrote {path}", markup=False, highlight=False)
    return written


def preflight(logs, config, *, plot=None, annotate=None, html=None, pair: str | None = None) -> None:
    """Refuse bad output options before anything is analysed or written to the registry."""
    from fdi_audit.errors import FdiAuditError, LogWriteError
    from fdi_audit.report.trace import parameter_names

    if plot or html:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise FdiAuditError("plots need matplotlib: pip install 'fdi-audit[plot]'") from None
        parse_pair(pair, parameter_names(config))
    for option, out in (("--plot", plot), ("--annotate", annotate), ("--html", html)):
        for p in logs if out else []:  # before the analysis: the run is committed before they are written
            check_target(per_log(Path(out), str(p), len(logs) > 1 and option != "--html"),
                         f"pass a file name for {option}")
    if annotate:
        targets = {per_log(Path(annotate), str(p), len(logs) > 1).resolve() for p in logs}
        if targets & {Path(p).resolve() for p in logs}:
            raise LogWriteError(f"--annotate {annotate} would overwrite an input log; pick another file name")
