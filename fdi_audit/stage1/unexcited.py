"""Mark unexcited input in stage 1's stretches (after the zone tracker, before clustering).

Where the input does not excite the system (``detection.excitation``) nothing about the
dynamics can be learned, so those samples become stretches of kind "unexcited" with no
patterns: transition and converged stretches are split around them, and tiles overlapping
them are dropped, so they are never classified. A transition zone whose test fired on
windows that overlap unexcited input is no evidence of a fault: it loses its detection
(``detected_at`` None, ``test`` "unexcited"), and so does any part of a transition that goes
on after unexcited input (the estimator re-converging). A converged part left without a
whole tile joins the unexcited stretch beside it. Works on the stretches of one gap-free
piece, in its sample indices; stretches stay contiguous and end-exclusive.

The tracker itself runs through unexcited input (a fresh tracker after it would have to
decide the noise structure again on four windows, which measured worse at 20 dB SNR; see
docs/excitation.md)."""

from __future__ import annotations

from dataclasses import replace

UNEXCITED = "unexcited"


def fired_on_unexcited(detected_at: int, spans: list[tuple[int, int]], reach: int) -> bool:
    """True if the windows of up to ``reach`` samples ending at ``detected_at`` overlap a span."""
    return any(a <= detected_at and detected_at - reach < b for a, b in spans)


def pieces(stretch, spans: list[tuple[int, int]]) -> list:
    """``stretch`` cut at the unexcited ``spans``: the parts outside keep its kind and the
    tiles that lie wholly inside them; the parts inside are unexcited."""
    out, at = [], stretch.start
    for a, b in spans:
        lo, hi = max(a, stretch.start), min(b, stretch.end)
        if lo >= hi:
            continue
        out.append(part(stretch, at, lo, first=not out))
        out.append(replace(stretch, kind=UNEXCITED, start=lo, end=hi, detected_at=None, test=None, patterns=[],
                           reason=None))
        at = hi
    out.append(part(stretch, at, stretch.end, first=not out))
    return [p for p in out if p.end > p.start]


def part(stretch, start: int, end: int, first: bool):
    """The part [start, end) of ``stretch`` with its tiles; a transition's parts after a
    span carry no detection."""
    patterns = [p for p in stretch.patterns if start <= p.start and p.end <= end]
    if first:
        return replace(stretch, start=start, end=end, patterns=patterns)
    detection = {"detected_at": None, "test": UNEXCITED} if stretch.kind == "transition" else {}
    return replace(stretch, start=start, end=end, patterns=patterns, **detection)


def mark_unexcited(stretches: list, spans: list[tuple[int, int]], reach: int) -> list:
    """Stage-1 ``stretches`` (contiguous) with the unexcited ``spans`` ([start, end) sample
    ranges, sorted, disjoint) marked; ``reach``: the longest detector window [samples]."""
    if not spans:
        return stretches
    return mark_into([], stretches, spans, reach)


def mark_into(out: list, stretches: list, spans: list[tuple[int, int]], reach: int) -> list:
    """``mark_unexcited`` of ``stretches`` appended to ``out`` (the marked stretches before
    them: an unexcited last one is extended rather than followed by another); returns out.
    Marking is local: a stretch needs only the spans up to its end to be marked."""
    if not spans:
        out.extend(stretches)
        return out
    for stretch in stretches:
        if (stretch.kind == "transition" and stretch.detected_at is not None
                and fired_on_unexcited(stretch.detected_at, spans, reach)):
            stretch = replace(stretch, detected_at=None, test=UNEXCITED)
        for p in pieces(stretch, spans):
            if p.kind == "converged" and not p.patterns:
                p = replace(p, kind=UNEXCITED)
            if out and out[-1].kind == UNEXCITED and p.kind == UNEXCITED:
                out[-1].end = p.end
            else:
                out.append(p)
    return out
