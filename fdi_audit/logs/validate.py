"""Pure checks on log arrays. Each raises LogDataError naming the row and the fix.

``locate`` maps a 0-based sample index to the words a user can find in the file, e.g.
``"data row 5 (line 7)"`` for CSV or ``"message 5 on /servo"`` for MCAP.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from fdi_audit.errors import LogDataError

Locate = Callable[[int], str]

_FIX_TIME = "or pass --sample-time SECONDS to treat rows as uniformly spaced"


def default_locate(i: int) -> str:
    return f"row {i + 1}"


def check_finite(a: np.ndarray, name: str, *, source: str,
                 locate: Locate = default_locate) -> None:
    """Raise if ``a`` (shape (n,)) holds NaN or +-inf."""
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        i = int(bad[0])
        what = "NaN" if np.isnan(a[i]) else ("inf" if a[i] > 0 else "-inf")
        raise LogDataError(f"{name} is {what} at {locate(i)} of {source} ({bad.size} such "
                           f"value(s)); remove or fill in those rows, NaN and inf cannot be "
                           f"analysed")


def check_increasing(t: np.ndarray, raw: np.ndarray, name: str, *, source: str,
                     locate: Locate = default_locate) -> None:
    """Raise unless ``t`` (shape (n,)) strictly increases; ``raw`` is shown in the message."""
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero(~(np.diff(t) > 0))
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeats the previous timestamp" if t[i] == t[i - 1] else "goes back in time"
        raise LogDataError(f"{name} value {raw[i]:.10g} at {locate(i)} of {source} {what} "
                           f"({raw[i - 1]:.10g} before it); timestamps must strictly increase: "
                           f"sort the log and drop duplicate rows, {_FIX_TIME}")


def infer_sample_time(t: np.ndarray, *, source: str, locate: Locate = default_locate) -> float:
    """Median step of strictly increasing ``t`` [s], shape (n,), n >= 2; raises if any step
    differs from it by more than half a sample time."""
    d = np.diff(t)
    ts = float(np.median(d))
    bad = np.flatnonzero(np.abs(d - ts) > 0.5 * ts)
    if bad.size:
        i = int(bad[0])
        raise LogDataError(f"{source} is irregularly sampled at {locate(i + 1)} (step "
                           f"{d[i]:.6g} s, typical {ts:.6g} s); resampling is not supported yet: "
                           f"pass --sample-time SECONDS to treat rows as uniformly spaced")
    return ts


def timebase(raw: np.ndarray | None, divisor: float, n: int, sample_time: float | None, *,
             source: str, name: str = "time", locate: Locate = default_locate,
             no_time_hint: str = "pass --sample-time SECONDS or --time COL"
             ) -> tuple[np.ndarray, float, float]:
    """(t, sample_time, t0) for ``n`` samples. ``raw``: time values, shape (n,), in units of
    ``1/divisor`` s, or None. A given ``sample_time`` [s] wins over ``raw``:
    t = arange(n) * sample_time, and ``raw`` only supplies t0 (0.0 if unusable)."""
    if sample_time is not None:
        t0 = float(raw[0]) / divisor if raw is not None and n else 0.0
        return np.arange(n, dtype=np.float64) * sample_time, sample_time, \
            (t0 if np.isfinite(t0) else 0.0)
    if raw is None:
        raise LogDataError(f"{source} has no time column, so its sample time is unknown; "
                           f"{no_time_hint}")
    if n < 2:
        raise LogDataError(f"{source} has only {n} sample(s), too few to infer the sample time; "
                           f"record a longer log or pass --sample-time SECONDS")
    check_finite(raw, name, source=source, locate=locate)
    with np.errstate(over="ignore", invalid="ignore"):
        t = (raw - raw[0]) / divisor
    t = np.asarray(t, dtype=np.float64)
    if not np.isfinite(t).all():
        raise LogDataError(f"the time span of {source} overflows float64 ({name} runs from "
                           f"{raw.min():.6g} to {raw.max():.6g}); check --time-unit and the "
                           f"time column, {_FIX_TIME}")
    check_increasing(t, raw, name, source=source, locate=locate)
    return t, infer_sample_time(t, source=source, locate=locate), float(raw[0]) / divisor
