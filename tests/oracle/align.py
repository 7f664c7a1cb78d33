"""The frozen whole-array aligner (fdi_audit/logs/align.py at 99709c4), kept only to check the
product's (``fdi_audit.logs.align``: one streaming aligner, a whole log one block) against:
put input and output samples, taken at their own times, on one uniform grid (pure numpy).

Input u is a held command: zero-order hold. Output y is interpolated linearly. The sample
time is the median step of the output's timestamps unless given. A step longer than
``gap_factor`` sample times (in either signal) is a gap: the log is split into pieces and
nothing is interpolated across it. When u and y share regular timestamps (every step within
``REGULAR`` of the sample time) the samples are used as they are, without resampling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_audit.errors import LogDataError

REGULAR = 0.25  #: relative step deviation below which shared timestamps are used as they are
GAP_FACTOR = 3.0


@dataclass
class Aligned:
    """``t`` absolute time [s] (n,), ``u``, ``y`` (n,); ``pieces``: contiguous [start, end)
    index ranges; ``jitter``: {signal: {"median_step", "std", "max_dev"} in s}; ``resampled``: bool."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    sample_time: float
    pieces: list[tuple[int, int]]
    jitter: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    resampled: bool = False


def jitter_of(t: np.ndarray, ts: float) -> dict:
    """Step statistics of timestamps ``t`` [s] about their own mean step (steps over
    GAP_FACTOR * max(ts, median step) are gaps and left out); all values in seconds."""
    d = np.diff(t)
    if d.size == 0:
        return {"median_step": float("nan"), "std": 0.0, "max_dev": 0.0}
    step = float(np.median(d))
    normal = d[d <= GAP_FACTOR * max(ts, step)]
    mean = float(normal.mean()) if normal.size else step
    dev = np.abs(normal - mean) if normal.size else np.zeros(1)
    return {"median_step": step, "std": float(np.std(normal)) if normal.size else 0.0,
            "max_dev": float(dev.max())}


def _runs(t: np.ndarray, limit: float) -> list[tuple[float, float]]:
    """Time intervals [a, b] of ``t`` with no step longer than ``limit``."""
    cut = np.flatnonzero(np.diff(t) > limit)
    starts = np.r_[0, cut + 1]
    ends = np.r_[cut, len(t) - 1]
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def _intersect(a: list, b: list) -> list[tuple[float, float]]:
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi >= lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def _mean_step(t: np.ndarray, limit: float) -> float | None:
    """Mean period of ``t`` over the runs without gaps, to 9 significant digits: a step
    within 25 % of k >= 2 median steps counts as k periods (issue 16: dropped samples; the
    one change made to this frozen copy, following the product's ``logs.align``)."""
    d = np.diff(t)
    ok = d[d <= limit]
    ratio = ok / np.median(d)
    k = np.rint(ratio)
    periods = np.where((k >= 2) & (np.abs(ratio - k) <= 0.25), k, 1.0)
    return float(f"{np.sum(ok) / np.sum(periods):.9g}") if ok.size else None


def grid_count(a: float, b: float, ts: float) -> int:
    """Number of grid points of step ``ts`` from ``a`` that a run [a, b] [s] holds (the
    last one may still fall a rounding error past b, see ``grid``)."""
    return int(np.floor((b - a) / ts + 1e-9)) + 1


def grid(a: float, ts: float, j0: int, j1: int, end: float | None = None) -> np.ndarray:
    """Grid points j0..j1-1 of a run starting at ``a`` [s], without those past ``end``."""
    g = a + ts * np.arange(j0, j1)
    return g if end is None else g[g <= end + 1e-12 * max(abs(end), 1.0)]


def sample_at(g: np.ndarray, ts: float, tu, u, ty, y) -> tuple[np.ndarray, np.ndarray]:
    """u (held) and y (interpolated) at grid times ``g``; the samples ``tu``, ``ty`` must
    reach past g (by 1e-6 ts for u)."""
    iu = np.clip(np.searchsorted(tu, g + 1e-6 * ts, side="right") - 1, 0, len(tu) - 1)
    return u[iu], np.interp(g, ty, y)


def jitter_warning(max_dev: float, ts: float, source: str) -> list[str]:
    rel = max_dev / ts
    if rel > 0.05:
        return [f"{source}: timestamps jitter by up to {100 * rel:.0f} % of the sample time "
                f"{ts:.6g} s; samples used as recorded"]
    return []


def piece_warnings(pieces: int, dropped: int, gap_factor: float, source: str) -> list[str]:
    out = []
    if pieces > 1:
        out.append(f"{source} has {pieces - 1} gap(s) longer than {gap_factor:g} sample times; "
                   f"analysed as {pieces} separate pieces")
    if dropped:
        out.append(f"{source}: {dropped} stretch(es) of under two samples between gaps were "
                   f"dropped")
    return out


def align(tu: np.ndarray, u: np.ndarray, ty: np.ndarray, y: np.ndarray,
          sample_time: float | None = None, gap_factor: float = GAP_FACTOR,
          source: str = "the log", breaks: int = 0) -> Aligned:
    """Align u at ``tu`` and y at ``ty`` (strictly increasing, seconds, shape (n_u,), (n_y,)).
    ``breaks``: gaps the caller put between episodes (not counted as gaps in the warning)."""
    if len(ty) < 2 or len(tu) < 1:
        raise LogDataError(f"{source} has {len(ty)} output and {len(tu)} input sample(s), too "
                           f"few to infer the sample time; record a longer log")
    ts = float(sample_time) if sample_time else float(f"{np.median(np.diff(ty)):.9g}")
    if not ts > 0:
        raise LogDataError(f"the output timestamps of {source} do not advance; check --time")
    jit = {"output": jitter_of(ty, ts), "input": jitter_of(tu, ts)}
    warnings: list[str] = []
    same = len(tu) == len(ty) and np.array_equal(tu, ty)
    d = np.diff(ty)
    if same and np.all(np.abs(d - ts) <= REGULAR * ts) and sample_time is None:
        warnings += jitter_warning(jit["output"]["max_dev"], ts, source)
        return Aligned(ty, u, y, ts, [(0, len(y))], jit, warnings, False)
    step_u = float(np.median(np.diff(tu))) if len(tu) > 1 else ts
    runs = _intersect(_runs(ty, gap_factor * ts), _runs(tu, gap_factor * max(ts, step_u)))
    if not sample_time:  # the mean step within runs: unbiased by periodic jitter
        ts = _mean_step(ty, gap_factor * ts) or ts
    # the input holds from its first sample on; the output needs samples on both sides
    ts_list, us, ys, pieces, n = [], [], [], [], 0
    dropped = 0
    for a, b in runs:
        k = grid_count(a, b, ts)
        if k < 2:
            dropped += 1
            continue
        g = grid(a, ts, 0, k, end=b)
        uk, yk = sample_at(g, ts, tu, u, ty, y)
        ts_list.append(g)
        us.append(uk)
        ys.append(yk)
        pieces.append((n, n + len(g)))
        n += len(g)
    if not pieces:
        raise LogDataError(f"input and output of {source} do not overlap in time (input "
                           f"{tu[0]:.6g}..{tu[-1]:.6g} s, output {ty[0]:.6g}..{ty[-1]:.6g} s); "
                           f"pick an input and output recorded together")
    warnings += piece_warnings(len(pieces) - breaks, dropped, gap_factor, source)
    return Aligned(np.concatenate(ts_list), np.concatenate(us), np.concatenate(ys), ts, pieces,
                   jit, warnings, True)
