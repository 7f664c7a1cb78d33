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


#: the magnitudes the analysis is exact for (measured, see ``check_magnitude``)
MAGNITUDE_MAX = 1e50
MAGNITUDE_MIN = 1e-50


def largest(a: np.ndarray) -> float:
    """max |a| of a finite array (0.0 if empty), without a temporary of |a|."""
    return float(max(a.max(), -a.min())) if a.size else 0.0


def check_magnitude(largest_value: float, name: str, *, source: str,
                    complete: bool = True) -> None:
    """Raise unless the largest |value| of a signal is within [MAGNITUDE_MIN, MAGNITUDE_MAX)
    or 0 (a signal of zeros is only unexcited). ``complete``: it is the whole signal's (the
    lower bound is checked only then).

    Why (measured on a simulated servo log, every estimator): u and y scaled by 2**k, with
    the prior p0 by 2**-2k so that exact arithmetic gives the same answer, give
    bit-identical segments and clusters for max |values| from 1e-121 to 1e+147; beyond,
    squares and covariances overflow or underflow (RuntimeWarnings, LinAlgError, or one
    transition segment and no word). The parameters scale as y / u and their covariances
    as (y / u)**2, so u = 1e-100 with y = 1e+100 overflows; within 1e+-50 each, no pair of
    scales overflows (1e+-50 and 1e+-60 checked). Kalman is the exception: its filter
    diverges when u is ~1e30 times larger than y, at any magnitude."""
    if largest_value >= MAGNITUDE_MAX:
        raise LogDataError(f"{name} of {source} holds values as large as {largest_value:.3g}; "
                           f"the analysis is exact for |values| < {MAGNITUDE_MAX:.0e}: rescale "
                           f"it (e.g. to SI units)")
    if complete and 0.0 < largest_value < MAGNITUDE_MIN:
        raise LogDataError(f"{name} of {source} holds only values as small as "
                           f"{largest_value:.3g} or smaller; the analysis is exact when the "
                           f"largest |value| is at least {MAGNITUDE_MIN:.0e}: rescale it (e.g. "
                           f"to SI units)")


class MagnitudeGuard:
    """A sink (see ``align``) that checks the magnitude of the samples before it
    hands them to ``sink``: too large ones raise before the analysis sees them, a signal
    too small is refused by ``finish_check`` once every sample has been seen. Other
    attributes are the sink's."""

    def __init__(self, sink, names: tuple[str, str], source: str):
        self.sink, self.names, self.source = sink, names, source
        self.largest = [0.0, 0.0]

    def start_piece(self, start: int) -> None:
        self.sink.start_piece(start)

    def feed(self, u: np.ndarray, y: np.ndarray) -> None:
        for i, a in enumerate((u, y)):
            self.largest[i] = max(self.largest[i], largest(a))
            check_magnitude(self.largest[i], self.names[i], source=self.source, complete=False)
        self.sink.feed(u, y)

    def end_piece(self) -> None:
        self.sink.end_piece()

    def finish_check(self) -> None:
        for name, value in zip(self.names, self.largest):
            check_magnitude(value, name, source=self.source)

    def __getattr__(self, name):
        if name == "sink":  # not set yet (e.g. while copied)
            raise AttributeError(name)
        return getattr(self.sink, name)
