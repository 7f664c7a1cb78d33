"""Figures of one analysed log (matplotlib, Agg canvas, no pyplot state).

Each ``*_figure`` takes a ``LogView`` (see ``report.trace``) and returns a matplotlib
``Figure``; ``draw_*`` draw into given axes so ``overview_figure`` can compose them. Nothing
here reads or writes files except ``save``. matplotlib is imported lazily: install the
``plot`` extra (``pip install fdi-audit[plot]``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fdi_audit.errors import FdiAuditError
from fdi_audit.report.trace import LogView

#: confidence of the cluster ellipses (chi-square, 2 degrees of freedom)
CONFIDENCE = 0.95
ZONE_COLOUR = "#f4c7a1"
#: a located change point: a line inside its interval (the zone's shade)
CHANGE_COLOUR = "#b5451b"
#: unexcited input: grey-blue and hatched, so it is not read as a transition zone
UNEXCITED_COLOUR = "#9fb3d1"


def _figure(width: float, height: float):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FdiAuditError("plots need matplotlib: pip install 'fdi-audit[plot]'") from None
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _colour(cluster_id: int):
    from matplotlib import colormaps
    return colormaps["tab10"]((cluster_id - 1) % 10)


def shade_zones(ax, view: LogView) -> None:
    """Shade the transition zones (a two-sided one is its change point's interval, the
    change point a line in it) and, hatched in another colour, the unexcited spans (seconds
    on the x axis)."""
    for i, s in enumerate(s for s in view.segments if s.kind == "transition"):
        ax.axvspan(view.seconds(s.start), view.seconds(s.end), color=ZONE_COLOUR, alpha=0.5, lw=0,
                   label="transition zone" if i == 0 else None)
    changes = [view.seconds(s.change_at) for s in view.segments if s.change_at is not None]
    if changes:  # one collection, not a line each: the axes' lines are the data
        ax.vlines(changes, 0, 1, transform=ax.get_xaxis_transform(), color=CHANGE_COLOUR, lw=1,
                  label="change point (zone: its interval)")
    for i, s in enumerate(s for s in view.segments if s.kind == "unexcited"):
        ax.axvspan(view.seconds(s.start), view.seconds(s.end), facecolor=UNEXCITED_COLOUR, alpha=0.4,
                   hatch="//", edgecolor="#5a6f8f", lw=0, label="unexcited input" if i == 0 else None)


def draw_residuals(ax, view: LogView) -> None:
    """Figures 3-5, top: window sum of squared residuals, threshold aT when absolute."""
    shade_zones(ax, view)
    ax.semilogy(view.t, np.maximum(view.energy, np.finfo(float).tiny), lw=0.8, color="C0",
                label="window sum of squares")
    if view.energy_threshold is not None:
        ax.axhline(view.energy_threshold, color="C3", ls="--", lw=1, label=f"aT = {view.energy_threshold:g}")
    ax.set_ylabel("sum of squares of residuals")
    ax.set_title(f"{Path(view.path).name}: residuals, zones and decisions")
    ax.legend(loc="upper right", fontsize="small")


def draw_statistic(ax, view: LogView) -> None:
    """Parameter-test statistic F over the samples with its threshold."""
    shade_zones(ax, view)
    ax.semilogy(view.t, view.statistic, lw=0.8, color="C2", label="parameter test F")
    if view.statistic_threshold is not None:
        ax.axhline(view.statistic_threshold, color="C3", ls="--", lw=1,
                   label=f"threshold {view.statistic_threshold:.2f}")
    ax.set_ylabel("parameter test F")
    ax.legend(loc="upper right", fontsize="small")


def draw_decision(ax, view: LogView) -> None:
    """Figures 3-5, bottom: the classifier's decision (cluster id) over the samples."""
    shade_zones(ax, view)
    ax.step(view.t, view.decision(), where="post", color="k", lw=1.2)
    ids = sorted({c.id for c in view.clusters} | {s.cluster for s in view.segments if s.cluster})
    ax.set_yticks(ids or [1])
    ax.set_ylim(0.5, max(ids or [1]) + 0.5)
    ax.set_ylabel("class (cluster)")
    ax.set_xlabel("time [s]")


def draw_parameters(ax, view: LogView) -> None:
    """Parameter trajectories; each cluster's mean as dashed lines over its segments."""
    shade_zones(ax, view)
    means = {c.id: c.mean for c in view.clusters}
    for j, name in enumerate(view.names):
        colour = f"C{j % 10}"
        ax.plot(view.t, view.theta[:, j], lw=0.8, color=colour, label=name)
        for s in view.segments:
            if s.kind == "converged" and s.cluster in means:
                ax.hlines(means[s.cluster][j], view.seconds(s.start), view.seconds(s.end),
                          colors=colour, ls="--", lw=1.5)
    ax.set_ylabel("estimated parameter")
    ax.set_xlabel("time [s]")
    ax.set_title("parameter trajectories (dashed: cluster means)")
    ax.legend(loc="upper right", fontsize="small", ncols=min(4, len(view.names)))


def draw_ellipses(ax, view: LogView, pair: tuple[int, int] = (0, 1)) -> None:
    """Figure 1: each cluster as its CONFIDENCE ellipse in parameters ``pair``, with the
    committed patterns as dots coloured by cluster."""
    from filterpy.stats import covariance_ellipse
    from matplotlib.patches import Ellipse
    from scipy.stats import chi2

    i, j = pair
    sel = np.ix_([i, j], [i, j])
    for theta, cid in view.pattern_clusters():
        ax.plot(theta[i], theta[j], ".", ms=4, color=_colour(cid) if cid else "0.5")
    deviations = float(np.sqrt(chi2.ppf(CONFIDENCE, 2)))
    for c in view.clusters:
        angle, w, h = covariance_ellipse(np.asarray(c.covariance)[sel], deviations)
        label = f"{c.id}" + (f" {c.label}" if c.label else "")
        ax.add_patch(Ellipse((c.mean[i], c.mean[j]), 2 * w, 2 * h, angle=np.degrees(angle),
                             fill=False, lw=1.5, color=_colour(c.id), label=label))
        ax.annotate(str(c.id), (c.mean[i], c.mean[j]), ha="center", va="center", fontsize="small")
    ax.autoscale_view()
    ax.set_xlabel(view.names[i])
    ax.set_ylabel(view.names[j])
    ax.set_title(f"clusters, {CONFIDENCE:.0%} ellipses")
    if view.clusters:
        ax.legend(loc="best", fontsize="small")


def residual_figure(view: LogView):
    """Figures 3-5 (2 axes, shared time): residual energy (+ F test), decision."""
    fig = _figure(10, 5)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    draw_residuals(top, view)
    draw_decision(bottom, view)
    return fig


def parameter_figure(view: LogView):
    fig = _figure(10, 4)
    draw_parameters(fig.subplots(), view)
    return fig


def ellipse_figure(view: LogView, pair: tuple[int, int] = (0, 1)):
    fig = _figure(6, 5)
    draw_ellipses(fig.subplots(), view, pair)
    return fig


def overview_figure(view: LogView, pair: tuple[int, int] = (0, 1)):
    """All panels: residuals, parameter test, decision, parameters (left); ellipses (right)."""
    fig = _figure(14, 10)
    grid = fig.add_gridspec(4, 3)
    residual = fig.add_subplot(grid[0, :2])
    statistic = fig.add_subplot(grid[1, :2], sharex=residual)
    decision = fig.add_subplot(grid[2, :2], sharex=residual)
    parameters = fig.add_subplot(grid[3, :2], sharex=residual)
    draw_residuals(residual, view)
    draw_statistic(statistic, view)
    draw_decision(decision, view)
    decision.set_xlabel("")
    draw_parameters(parameters, view)
    parameters.set_title("")
    draw_ellipses(fig.add_subplot(grid[1:3, 2]), view, pair)
    return fig


def save(fig, path: str | Path, dpi: int = 100) -> Path:
    """Write ``fig`` as PNG (or any format matplotlib knows from the suffix)."""
    from fdi_audit.logs.output_file import replaced_whole

    path = Path(path)
    with replaced_whole(path, "wb", "pass a writable file path") as f:
        fig.savefig(f, format=path.suffix[1:].lower() or "png", dpi=dpi)
    return path


def png_bytes(fig, dpi: int = 100) -> bytes:
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def cluster_curves(view: LogView, structure):
    """``meaning.curves`` of the view's clusters (structure: ``meaning.Structure``)."""
    from fdi_audit.meaning.curves import curves

    return curves([c.id for c in view.clusters], [c.mean for c in view.clusters], structure)


def _curve_label(view: LogView, cid: int) -> str:
    label = view.labels.get(cid)
    return f"{cid}" + (f" {label}" if label else "")


def step_figure(view: LogView, structure):
    """The clusters' continuous-time unit step responses overlaid."""
    c = cluster_curves(view, structure)
    fig = _figure(8, 4.5)
    ax = fig.subplots()
    for cid, y in zip(c.ids, c.step):
        ax.plot(c.t, y, lw=1.5, color=_colour(cid), label=_curve_label(view, cid))
    ax.set_xlabel("time since the step [s]")
    ax.set_ylabel("output per unit input")
    ax.set_title("step responses of the clusters (ZOH d2c of each mean)"
                 + (f"; no model for {', '.join(map(str, c.skipped))}" if c.skipped else ""))
    if c.ids:
        ax.legend(loc="best", fontsize="small")
    return fig


def bode_figure(view: LogView, structure):
    """The clusters' continuous-time frequency responses (magnitude, phase) up to Nyquist."""
    c = cluster_curves(view, structure)
    fig = _figure(8, 6)
    mag, phase = fig.subplots(2, 1, sharex=True)
    for cid, m, p in zip(c.ids, c.magnitude, c.phase):
        mag.loglog(c.w, m, lw=1.5, color=_colour(cid), label=_curve_label(view, cid))
        phase.semilogx(c.w, p, lw=1.5, color=_colour(cid))
    mag.set_ylabel("|G(jw)|")
    phase.set_ylabel("phase [deg]")
    phase.set_xlabel("frequency [rad/s] (to Nyquist)")
    mag.set_title("Bode plots of the clusters (ZOH d2c of each mean)"
                  + (f"; no model for {', '.join(map(str, c.skipped))}" if c.skipped else ""))
    if c.ids:
        mag.legend(loc="best", fontsize="small")
    return fig
