"""A log's segments made two-sided. Each transition zone is attributed from the classified
segments on either side within its gap-free piece, from the log's own samples only:

- between two different conditions, the change is located by maximum likelihood between
  least-squares fits of the two sides' samples, with a confidence interval
  (``split.locate_change``), and only that interval stays a transition;
- a zone with one classified side and no detection (the start-up, or a piece's end) joins
  that side as far as its model (``Segment.theta``, the segment's mean tile estimate)
  explains the output (``split.locate_onset``);
- a zone between two segments of one cluster, or beside one side when its test fired,
  stays as it is: a detection is a change the causal pass found, and no side's fit may
  undo it (stage 2 may have put two conditions in one cluster).

Unexcited input is left as it is: a neighbour's model that fits there is no evidence, since
every model fits input that excites none of them (measured: on the realistic plants such
spans joined neighbours across three conditions). Patterns and clusters are not touched:
only where segments begin and end, and which unclassified samples join a neighbour."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdi_audit.config import ModelConfig
from fdi_audit.offline.keep import Chunk, ZoneSamples
from fdi_audit.offline.split import locate_change, locate_onset, loglik, square_inflation
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.stage2 import Segment

#: fewest residuals a noise variance is estimated from
MIN_PAD = 20


def two_sided(segments: list[Segment], zones: ZoneSamples, model: ModelConfig, pieces: list[tuple[int, int]],
              window: int, level: float = 0.95) -> list[Segment]:
    """``segments`` (one log's, contiguous) with every transition zone whose samples ``zones``
    kept attributed from both sides (module docstring); a located change is searched from a
    tile (``window`` N samples) before the zone to its detection, with its interval at ``level``
    (``change_at``, ``change_ci``). ``pieces``: the log's gap-free [start, end) ranges: no
    model reaches across a gap. The causal detection (``detected_at``) is kept. Returns new
    segments, still contiguous."""
    out = [replace(s) for s in segments]
    starts = {a for a, _ in pieces}
    result: list[Segment] = []
    for i, s in enumerate(out):
        if s.kind != "transition":
            result.append(s)
            continue
        before = result[-1] if result and result[-1].theta is not None and s.start not in starts else None
        after = out[i + 1] if i + 1 < len(out) and out[i + 1].theta is not None and s.end not in starts else None
        at_end = i + 1 == len(out) or out[i + 1].start in starts
        # one side only where a piece begins or ends: beside unexcited input a change may hide
        sides = (before and after) or (after and s.start in starts) or (before and at_end)
        chunk = zones.around(s.start, s.end) if sides else None
        if chunk is None:
            result.append(s)
        else:
            result += attribute(s, before, after, chunk, model, window, level)
    return [s for s in result if s.end > s.start]


def attribute(zone: Segment, before: Segment | None, after: Segment | None, chunk: Chunk,
              model: ModelConfig, window: int, level: float) -> list[Segment]:
    """What is left of transition ``zone`` once ``before`` and ``after`` (moved in place)
    have taken what their models explain. Between two clusters the change is located;
    between two segments of one cluster, or beside one classified side when its test
    fired, the zone stays as it is: its detection is a change the causal pass found, and no
    side's fit may undo it (on the realistic plants that missed 42 more changes of 360)."""
    b0, b1 = zone.start, zone.end
    if before is not None and after is not None:
        if before.cluster == after.cluster:  # no fit may join them: stage 2 may have merged two conditions
            return [zone]
    elif zone.detected_at is not None:  # one side only and a change found: it stays
        return [zone]
    else:  # a start-up zone, or one a piece ends in: the side's model as far as it explains
        side = before or after
        e, first = residuals(chunk, side.theta, model)
        lo, hi = max(b0 - first, 0), b1 - first  # the zone in residual rows
        pad = (max(before.start - first, 0), lo) if before else (hi, min(after.end - first, len(e)))
        var, inflation = noise(e, *pad)
        if var is None:
            return [zone]
        if before is not None:
            row = hi - locate_onset(e[lo:hi][::-1], var, inflation=inflation)
            return extend(zone, before, None, b1 if row >= hi else first + row, b1)
        row = lo + locate_onset(e[lo:hi], var, inflation=inflation)
        return extend(zone, None, after, b0, b0 if row <= lo else first + row)
    phi, y, first = regressor_matrix(chunk.u, chunk.y, model.na, model.nb, model.nk)
    first += chunk.start  # the first row's sample
    hi = b1 - first  # the zone's end in residual rows
    start = max(b0 - window, before.start + 1, first) - first  # the last tile may straddle the change
    a0 = max(before.start - first, 0)
    b_end = after.end - first
    fit_a, fit_b = least_squares(phi[a0:start], y[a0:start]), least_squares(phi[hi:b_end], y[hi:b_end])
    if fit_a is None or fit_b is None:
        return extend(zone, before, after, b0, b1)
    e_a, e_b = y - phi @ fit_a, y - phi @ fit_b
    # one noise variance for both: the equation error's variance follows the signal's level
    # wherever a model is a little wrong, and a variance term would locate that instead
    # (dev seeds 0-7, servo, 40 dB: p95 error 0.84 -> 0.52 s)
    var = (np.mean(e_a[a0:start] ** 2) + np.mean(e_b[hi:b_end] ** 2)) / 2
    if not (np.isfinite(var) and var > 0):  # no noise to weigh the fits by
        return extend(zone, before, after, b0, b1)
    # the change came before the test that detected it fired (a fit of local data alone
    # could put it later: on the realistic msd, 27 s after the change)
    top = hi if zone.detected_at is None else min(hi, zone.detected_at + 1 - first)
    if top <= start:
        return extend(zone, before, after, b0, b1)
    # the walk's increments from the zone only: the rows the fits were made on favour
    # their own model, and would make the interval too narrow
    cp = locate_change((loglik(e_a, var) - loglik(e_b, var))[start:hi], 0, top - start, level, seed=b0)
    cp = replace(cp, at=cp.at + start, lo=cp.lo + start, hi=cp.hi + start)
    # one change: a side's absolute fit is no test of a second one inside (the same reason)
    upto, since = cp.lo, max(cp.hi, cp.lo + 1)
    extend(zone, before, after, first + upto, first + since)
    return [replace(zone, start=first + upto, end=first + since, change_at=first + cp.at,
                    change_ci=(first + cp.lo, first + cp.hi))]


def residuals(chunk: Chunk, theta: np.ndarray, model: ModelConfig) -> tuple[np.ndarray, int]:
    """(e, first): the equation errors y - phi' theta of the chunk's samples from its
    ``first`` (log index) on, the first with a full regressor."""
    phi, y, first = regressor_matrix(chunk.u, chunk.y, model.na, model.nb, model.nk)
    return y - phi @ theta, chunk.start + first


def least_squares(phi: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """The least-squares fit theta (d,) of y (m,) on phi (m, d), None with fewer than
    MIN_PAD rows or a rank-deficient phi. The change is located between the two sides'
    least-squares fits, not their stage-1 estimates: under sensor noise an IV estimate is
    consistent but predicts worse than least squares, so the wrong side's model could fit
    better (dev seeds 0-7, servo, 30 dB: median error 5 s with the segments' estimates)."""
    if len(y) < max(MIN_PAD, 5 * phi.shape[1]):
        return None
    theta, _, rank, _ = np.linalg.lstsq(phi, y, rcond=None)
    return theta if rank == phi.shape[1] else None


def noise(e: np.ndarray | None, a: int, b: int) -> tuple[float | None, float]:
    """(mean square, ``split.square_inflation``) of residuals e[a:b], a classified side's
    noise; (None, 1) if too few or without noise."""
    if e is None or b - a < MIN_PAD:
        return None, 1.0
    var = float(np.mean(e[a:b] ** 2))
    return (var, square_inflation(e[a:b])) if np.isfinite(var) and var > 0 else (None, 1.0)


def extend(zone: Segment, before: Segment | None, after: Segment | None, upto: int, since: int) -> list[Segment]:
    """``before`` extended to sample ``upto``, ``after`` back to ``since``, ``zone`` clipped
    to [upto, since) in between (none if empty)."""
    if before is not None:
        before.end = upto
    if after is not None:
        after.start = since
    start, end = max(zone.start, upto), min(zone.end, since)
    return [replace(zone, start=start, end=end)] if start < end else []
