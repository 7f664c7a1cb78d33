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
