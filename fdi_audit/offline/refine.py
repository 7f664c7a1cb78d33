"""A log's segments made two-sided: each transition zone between two classified stretches
shrinks to the confidence interval of its change point, and the zones at the start and
the end of a piece shrink to where the neighbouring model stops explaining the output.
Patterns and clusters are not touched: only where segments begin and end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdi_audit.config import ModelConfig
from fdi_audit.offline.keep import Chunk, ZoneSamples
from fdi_audit.offline.split import locate_change, locate_onset, loglik
from fdi_audit.stage1.regressor import regressor_matrix
from fdi_audit.stage2 import Segment

#: fewest residuals a noise variance is estimated from
MIN_PAD = 20


def two_sided(segments: list[Segment], zones: ZoneSamples, model: ModelConfig, pieces: list[tuple[int, int]],
              window: int, level: float = 0.95) -> list[Segment]:
    """``segments`` (one log's, contiguous) with every transition zone whose samples
    ``zones`` kept refined from both sides, using the models of its converged neighbours
    (``Segment.theta``: the log's own estimates, so the result depends on nothing but the
    log and its segments): between two clusters, the zone becomes the interval at
    ``level`` of the change point, searched from a tile (``window`` N samples) before it (``change_at``, ``change_ci``); after the start of a
    gap-free piece (``pieces``: [start, end) log indices) the next cluster's segment
    begins where its model explains the output; before a piece's end the previous one
    ends where its model stops explaining it. The causal detection (``detected_at``) is
    kept. Returns new segments, still contiguous."""
    out = [replace(s) for s in segments]
    starts, ends = {a for a, _ in pieces}, {b for _, b in pieces}
    for i, s in enumerate(out):
        if s.kind != "transition" or s.end <= s.start:
            continue
        # no model reaches across a gap: a piece's first zone has nothing before it
        before = out[i - 1] if i > 0 and out[i - 1].theta is not None and s.start not in starts else None
        after = out[i + 1] if i + 1 < len(out) and out[i + 1].theta is not None and s.end not in ends else None
        chunk = zones.around(s.start, s.end)
        if chunk is None:
            continue
        if before is not None and after is not None and before.cluster != after.cluster:
            change(s, before, after, chunk, model, level, window)
        elif after is not None and s.start in starts:
            onset(s, after, chunk, model)
        elif before is not None and s.end in ends:
            ending(s, before, chunk, model)
    return [s for s in out if s.end > s.start]


def residuals(chunk: Chunk, theta: np.ndarray, model: ModelConfig) -> tuple[np.ndarray, int]:
    """(e, first): the equation errors y - phi' theta of the chunk's samples from its
    ``first`` (log index) on, the first with a full regressor."""
    phi, y, first = regressor_matrix(chunk.u, chunk.y, model.na, model.nb, model.nk)
    return y - phi @ theta, chunk.start + first


def change(s: Segment, before: Segment, after: Segment, chunk: Chunk, model: ModelConfig, level: float,
           reach: int) -> None:
    """Locate the change in zone ``s`` between the models of ``before`` and ``after``, from
    ``reach`` samples before the zone on."""
    e_a, first = residuals(chunk, before.theta, model)
    e_b, _ = residuals(chunk, after.theta, model)
    # the zone begins where stage 1's last committed tile ended, and that tile may straddle
    # the change: the search reaches one tile (``reach``) into the stretch before
    lo, hi = max(s.start - reach, before.start + 1, first) - first, s.end - first
    if hi <= lo:
        return
    var_a = np.mean(e_a[:lo] ** 2) if lo >= MIN_PAD else None
    var_b = np.mean(e_b[hi:] ** 2) if len(e_b) - hi >= MIN_PAD else None
    if var_a is None and var_b is None:
        return
    var_a = var_b if var_a is None else var_a
    var_b = var_a if var_b is None else var_b
    cp = locate_change(loglik(e_a, var_a) - loglik(e_b, var_b), lo, hi, level, seed=s.start)
    s.change_at, s.change_ci = first + cp.at, (first + cp.lo, first + cp.hi)
    s.start = before.end = first + cp.lo
    s.end = after.start = max(first + cp.hi, s.start + 1)


def onset(s: Segment, after: Segment, chunk: Chunk, model: ModelConfig) -> None:
    """The start-up zone ``s``: ``after``'s segment begins where its model explains the output."""
    e, first = residuals(chunk, after.theta, model)
    hi = s.end - first
    if len(e) - hi < MIN_PAD or hi <= 0:
        return
    at = locate_onset(e[:hi], np.mean(e[hi:] ** 2))
    s.end = after.start = s.start if at == 0 else first + at


def ending(s: Segment, before: Segment, chunk: Chunk, model: ModelConfig) -> None:
    """A zone ``s`` that runs to the end of its piece: ``before``'s segment ends where its
    model stops explaining the output (``locate_onset`` backwards)."""
    e, first = residuals(chunk, before.theta, model)
    lo = max(s.start - first, 0)
    if lo < MIN_PAD or lo >= len(e):
        return
    at = locate_onset(e[lo:][::-1], np.mean(e[:lo] ** 2))
    s.start = before.end = s.end if at == 0 else first + len(e) - at
