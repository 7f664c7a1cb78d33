"""The ARX regressor phi(t) = [y(t-1)..y(t-na), u(t-nk)..u(t-nk-nb+1)], and stability of A(q)."""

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


def is_stable(a: np.ndarray, margin: float = 1e-6) -> bool:
    """True if 1 - a1 z^-1 - ... - a_n z^-n has all roots inside the unit circle; a: (n,)."""
    if len(a) == 0:
        return True
    roots = np.roots(np.concatenate([[1.0], -np.asarray(a, float)]))
    return bool(np.all(np.abs(roots) < 1.0 - margin))


def stabilised(a: np.ndarray, radius: float = 0.999) -> np.ndarray:
    """``a`` (n,) of A(q) = 1 - a1 q^-1 - ... - a_n q^-n with every root on or outside the
    unit circle reflected inside it (r -> 1 / conj(r), then at most ``radius``): the same
    magnitude response up to a gain, a filter 1/A(q) that cannot blow up. ``a`` itself if
    stable."""
    if is_stable(a):
        return a
    roots = np.roots(np.concatenate([[1.0], -np.asarray(a, float)]))
    outside = np.abs(roots) >= 1.0
    roots[outside] = 1.0 / np.conj(roots[outside])
    roots *= np.minimum(1.0, radius / np.maximum(np.abs(roots), 1e-300))
    return -np.real(np.poly(roots))[1:]

