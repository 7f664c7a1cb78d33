"""The ARX regressor phi(t) = [y(t-1)..y(t-na), u(t-nk)..u(t-nk-nb+1)]."""

from __future__ import annotations

import numpy as np


def regressor_matrix(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> tuple[np.ndarray, np.ndarray, int]:
    """All regressors of a log at once.

    u, y: shape (n,). Returns (Phi, Y, first): Phi shape (n - first, na + nb), Y = y[first:],
    where ``first`` = max(na, nk + nb - 1) is the first sample with a full regressor."""
    first = max(na, nk + nb - 1)
    n = len(y)
    cols = [y[first - i:n - i] for i in range(1, na + 1)]
    cols += [u[first - nk - j:n - nk - j] for j in range(nb)]
    return np.column_stack(cols), y[first:], first


def push(history: np.ndarray, value: float) -> np.ndarray:
    """Shift ``history`` (newest first) by one and put ``value`` in front."""
    return np.concatenate([[value], history[:-1]]) if len(history) else history
