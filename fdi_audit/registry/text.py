"""Human-readable tables of registry contents."""

from __future__ import annotations


def clusters_table(display: str, clusters: list[dict]) -> str:
    lines = [f"registry {display}: {len(clusters)} clusters"]
    if clusters:
        lines.append(f"  {'id':>4} {'system':<12} {'label':<28} {'n':>6}  theta")
    for c in clusters:
        theta = " ".join(f"{v:+.4f}" for v in c["mean"])
        lines.append(f"  {c['id']:>4} {c['system']:<12} {c['label'] or '-':<28} {c['count']:>6}  [{theta}]")
    return "\n".join(lines)


def cluster_text(c: dict) -> str:
    lines = [f"cluster {c['id']} of system {c['system']!r}: {c['label'] or '(no label)'}",
             f"  patterns: {c['count']}, created {c['created_at']}, updated {c['updated_at']}",
             f"  first seen in {c['first_seen'] or '-'}, last seen in {c['last_seen'] or '-'}",
             "  mean theta: [" + " ".join(f"{v:+.6f}" for v in c["mean"]) + "]",
             "  covariance:"]
    lines += ["    [" + " ".join(f"{v:+.3e}" for v in row) + "]" for row in c["covariance"]]
    lines.append(f"  seen in {len(c['segments'])} segments:")
    lines += [f"    run {s['run']:>4} {s['path']}  {s['t_start']:.2f}-{s['t_end']:.2f} s "
              f"({s['patterns']} patterns)" for s in c["segments"]]
    return "\n".join(lines)


def runs_table(display: str, runs: list[dict]) -> str:
    lines = [f"registry {display}: {len(runs)} runs"]
    for r in runs:
        clusters = ",".join(str(c) for c in r["clusters"]) or "-"
        unexcited = f"unexcited {r['unexcited_s']:.1f} s  " if r["unexcited_s"] else ""
        lines.append(f"  {r['id']:>4} {r['system']:<12} {r['analysed_at'][:19]}  {r['sha256'][:12]}  "
                     f"clusters {clusters:<10} {unexcited}{r['path']}")
    return "\n".join(lines)
