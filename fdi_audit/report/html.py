"""``report --html``: one self-contained HTML page (plots as base64 PNG, tables, config)."""

from __future__ import annotations

import base64
import html
import json

from fdi_audit.report.tables import format_distance, segment_note
from fdi_audit.report.trace import LogView

_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f3f3f3}tr.transition td{background:#fdf1e7}tr.guard td{background:#f6e8f6}
tr.unexcited td{background:#e3e9f4}
img{max-width:100%;border:1px solid #ddd}code,pre{background:#f6f6f6}"""


def _e(x) -> str:
    return html.escape("-" if x is None else str(x))


def segments_html(view: LogView) -> str:
    labels = view.labels
    rows = []
    for s in view.segments:
        note = segment_note(s, view.seconds)
        rows.append(f'<tr class="{s.kind}"><td>{view.seconds(s.start):.2f}</td><td>{view.seconds(s.end):.2f}</td>'
                    f"<td>{s.kind}</td><td>{_e(s.cluster)}</td><td>{_e(labels.get(s.cluster))}</td>"
                    f"<td>{format_distance(s.distance)}</td><td>{_e(note)}</td></tr>")
    head = "".join(f"<th>{h}</th>" for h in ("from [s]", "to [s]", "kind", "cluster", "label", "Q", "note"))
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def clusters_html(view: LogView) -> str:
    rows = "".join(f"<tr><td>{c.id}</td><td>{_e(c.label)}</td><td>{c.count}</td>"
                   f"<td><code>{' '.join(f'{v:+.4f}' for v in c.mean)}</code></td>"
                   f"<td>{'NEW' if c.id in view.new_clusters else ''}</td></tr>" for c in view.clusters)
    return ("<table><tr><th>id</th><th>label</th><th>count</th><th>theta ("
            + _e(", ".join(view.names)) + f")</th><th>new</th></tr>{rows}</table>")


def models_html(view: LogView, model: dict, dpi: int = 80) -> str:
    """The clusters as continuous-time models: step and Bode figures overlaid, and each
    cluster's figures with 95 % intervals and its changes against the nominal cluster."""
    from fdi_audit.meaning import Structure
    from fdi_audit.meaning.assemble import meaning_of
    from fdi_audit.meaning.text import change_text, figure_line
    from fdi_audit.report import plots

    structure = Structure(model["na"], model["nb"], model["nk"], view.sample_time)
    clusters = [{"id": c.id, "label": c.label, "count": c.count, "mean": c.mean, "covariance": c.covariance}
                for c in view.clusters]
    parts = [img(plots.png_bytes(plots.step_figure(view, structure), dpi), "step responses of the clusters"),
             img(plots.png_bytes(plots.bode_figure(view, structure), dpi), "Bode plots of the clusters")]
    rows, cache = [], {}
    for c in clusters:
        m = meaning_of(c, clusters, structure, cache=cache)
        figs = ("none: " + m["no_continuous_model"]) if m["continuous"] is None else \
            "<br>".join(_e(figure_line(k, f)) for k, f in m["continuous"]["figures"].items())
        changes = "<br>".join(_e(change_text(k, v)) for k, v in (m["changes"] or {}).items()) or "-"
        rows.append(f"<tr><td>{c['id']}</td><td>{_e(c['label'])}</td><td>{figs}</td><td>{changes}</td></tr>")
    parts.append("<table><tr><th>id</th><th>label</th><th>continuous-time figures (95 % intervals)</th>"
                 f"<th>against the nominal cluster</th></tr>{''.join(rows)}</table>")
    return "\n".join(parts)


def img(png: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def page(views: list[LogView], config: dict, title: str = "fdi-audit report", pair=(0, 1),
         dpi: int = 80) -> str:
    """The whole page as a string: per log the overview figure, segments; then clusters."""
    from fdi_audit import __version__
    from fdi_audit.report import plots

    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{_e(title)}</title>"
             f"<style>{_STYLE}</style></head><body><h1>{_e(title)}</h1>"
             f"<p>fdi-audit {_e(__version__)}</p>"]
    for v in views:
        parts.append(f"<h2>{_e(v.path)}</h2><p>{v.samples} samples, sample time {v.sample_time:g} s</p>")
        parts.append(img(plots.png_bytes(plots.overview_figure(v, pair), dpi), f"overview of {v.path}"))
        parts.append(segments_html(v))
    if views:
        parts.append("<h2>Clusters</h2>" + clusters_html(views[-1]))
        if views[-1].clusters and "model" in config:
            parts.append("<h2>Clusters as continuous-time models</h2>" + models_html(views[-1], config["model"], dpi))
    parts.append("<h2>Configuration</h2><pre>" + _e(json.dumps(config, indent=2)) + "</pre></body></html>")
    return "\n".join(parts)
