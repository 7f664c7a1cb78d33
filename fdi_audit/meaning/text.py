"""Text of the meaning of clusters (``assemble.meaning_of``'s dicts) for the terminal."""

from __future__ import annotations

from fdi_audit.meaning.figures import TITLES, UNITS, base_name


def title(key: str) -> str:
    base = base_name(key)
    return TITLES.get(base, base) + key[len(base):].replace("_", " ")


def number(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def figure_line(key: str, f: dict) -> str:
    unit = UNITS.get(base_name(key), "")
    unit = f" {unit}" if unit else ""
    iv = "" if f["low"] is None else f" ({number(f['low'])}-{number(f['high'])})"
    return f"{title(key)} {number(f['value'])}{unit}{iv}"


def change_text(key: str, c: dict) -> str:
    if c["kind"] == "ratio":
        head = f"{title(key)} x{c['value']:.3g}"
        iv = f"({c['low']:.3g}-{c['high']:.3g})" if c["low"] is not None else "(no interval)"
    else:
        unit = UNITS.get(base_name(key), "")
        head = f"{title(key)} {c['value']:+.3g}{' ' + unit if unit else ''}"
        iv = f"({c['low']:+.3g} to {c['high']:+.3g})" if c["low"] is not None else "(no interval)"
    return f"{head} {iv if c['significant'] else '(n.s.)'}"


def continuous_lines(m: dict) -> list[str]:
    if m["continuous"] is None:
        return [f"  continuous-time model: none ({m['no_continuous_model']})"]
    c = m["continuous"]
    poles = ", ".join(f"{p['re']:.4g}{p['im']:+.4g}j" for p in c["poles"])
    lines = ["  continuous-time model (ZOH d2c; 95 % intervals from the mean's uncertainty):",
             f"    poles [1/s]: {poles}" + (f"; dead time {c['delay_s']:g} s" if c["delay_s"] else "")]
    lines += [f"    {figure_line(k, f)}" for k, f in c["figures"].items()]
    return lines


def changes_line(m: dict) -> list[str]:
    """The changes against the reference ([] for the reference itself or without one)."""
    if m.get("changes") is None:
        return []
    if not m["changes"]:
        why = (f"this cluster has no continuous-time model: {m['no_continuous_model']}" if m["continuous"] is None
               else "the reference has no continuous-time model")
        return [f"  against cluster {m['reference']}: no figures to compare ({why})"]
    return [f"  against cluster {m['reference']}: " + ", ".join(change_text(k, c) for k, c in m["changes"].items())]


def factor_text(f: dict) -> str:
    """'F x5.1 (4.6-5.6)'; a factor at 0 or infinity with the side the data bound."""
    if f["factor"] == 0 or f["factor"] is None:
        end = "0" if f["factor"] == 0 else "infinity"
        bound = f" (below x{f['high']:.3g})" if f["factor"] == 0 and f["high"] is not None else \
            f" (above x{f['low']:.3g})" if f["factor"] is None and f["low"] else " (unbounded)"
        return f"{f['param']} -> {end}{bound}"
    if f["high"] is None:
        return f"{f['param']} x{f['factor']:.3g} (above x{f['low']:.3g})"
    return f"{f['param']} x{f['factor']:.3g} ({f['low']:.3g}-{f['high']:.3g})"


#: rivals of the best hint at least this likely (relative likelihood) are named beside it
NEARLY = 0.1


def joined(items, c: dict) -> str:
    """Alternatives of one group with "or", the two changes of a pair with "and"."""
    return (" and " if len(c["params"]) > 1 else " or ").join(items)


def candidate_text(c: dict) -> str:
    return joined((factor_text(f) for f in c["factors"]), c)


def hint_lines(h: dict | None, top: int = 5) -> list[str]:
    if h is None:
        return []
    lines = []
    if not h["nominal_fits"]:
        lines.append(f"  hint ({h['plant']}): the reference cluster {h['reference']} does not fit the {h['plant']} "
                     f"structure (chi2 {h['nominal_misfit_chi2']:.3g} > {h['misfit_bound_chi2']:.3g}); "
                     "no physical claim is made")
    elif not h["ranking"][0]["params"]:
        lines.append(f"  hint ({h['plant']}): cluster {h['cluster']} is explained best by no change of the "
                     f"physical parameters (within its uncertainty); no physical claim is made")
    elif not h["explained"]:
        lines.append(f"  hint ({h['plant']}): no single or paired parameter change explains cluster {h['cluster']} "
                     f"(best misfit chi2 {h['ranking'][0]['misfit_chi2']:.3g} > {h['misfit_bound_chi2']:.3g}); "
                     "no physical claim is made")
    else:
        best = h["ranking"][0]
        meaning = joined(dict.fromkeys(f["meaning"] for f in best["factors"] if f["meaning"]), best)
        note = "" if best["identifiable"] else " (not separately identifiable from the ARX model)"
        lines.append(f"  hint ({h['plant']}): {candidate_text(best)} explains it: {meaning}{note}")
        rivals = [c for c in h["ranking"][1:] if c["relative_likelihood"] >= NEARLY and c["params"]]
        if rivals:
            lines.append("  about as likely: " + "; ".join(f"{candidate_text(c)} (relative likelihood "
                                                          f"{c['relative_likelihood']:.2g})" for c in rivals))
    lines.append("  candidates (relative likelihood, log-likelihood, misfit chi2):")
    for c in h["ranking"][:top]:
        lines.append(f"    {c['relative_likelihood']:.3g}  {c['log_likelihood']:.4g}  {c['misfit_chi2']:.3g}  "
                     f"{candidate_text(c) or 'no change'}")
    return lines


def meaning_lines(m: dict) -> list[str]:
    none = [] if m.get("reference") is not None else [
        "  no reference cluster: label the nominal one (fdi-audit label ID nominal) or pass --against ID "
        "to see what changed"]
    return continuous_lines(m) + changes_line(m) + none + hint_lines(m.get("hint"))


def suggestion_lines(m: dict, cluster_id: int) -> list[str]:
    """``label --suggest``: the changes and, if a plant was given (a "hint" key), the hint."""
    lines = [f"cluster {cluster_id} against cluster {m['reference']}:", *changes_line(m)]
    if "hint" not in m:
        lines.append("  no --plant given: the structure is unknown, so no physical parameter is claimed")
        return lines
    lines += hint_lines(m["hint"], top=8)
    if m["hint"]["explained"]:
        lines.append(f"  to accept: fdi-audit label {cluster_id} \"TEXT\"")
    return lines
