"""numba loops for the element-wise numpy expressions of stage 2, one call instead of several.

Each function computes exactly the numpy expression in its docstring, operation by
operation in the same order (numba without fastmath does IEEE arithmetic and fuses no
multiply-add), so the bits are the same; tests/test_clustering_fast.py checks them against
the expressions. Products of matrices stay with numpy (BLAS), as do decompositions."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def joined(R, mean, r0, x, cov, k, m):  # pragma: no cover - compiled
    """Eq. 11 with the old n, for k = n / (n + 1) and m = n + 1 (float):
    diff = x - mean; (R + (k * outer(diff, diff) - R) / m, mean + diff / m, r0 + (cov - r0) / m).
    R, r0, cov: (d, d); mean, x: (d,)."""
    d = x.shape[0]
    diff = x - mean
    R_new = np.empty((d, d))
    r0_new = np.empty((d, d))
    mean_new = np.empty(d)
    for i in range(d):
        for j in range(d):
            R_new[i, j] = R[i, j] + (k * (diff[i] * diff[j]) - R[i, j]) / m
            r0_new[i, j] = r0[i, j] + (cov[i, j] - r0[i, j]) / m
        mean_new[i] = mean[i] + diff[i] / m
    return R_new, mean_new, r0_new


@njit(cache=True)
def symmetric(W):  # pragma: no cover - compiled
    """(W + W.T) / 2 of a (d, d) W."""
    d = W.shape[0]
    out = np.empty((d, d))
    for i in range(d):
        for j in range(d):
            out[i, j] = (W[i, j] + W[j, i]) / 2.0
    return out


@njit(cache=True)
def scaled_columns(V, w, low):  # pragma: no cover - compiled
    """V * np.maximum(w, low) of V (d, d), w (d,), for low > 0 (np.maximum's SIMD loop may
    pick either zero of a tie -0.0 vs 0.0; with low > 0 there is no such tie)."""
    out = np.empty(V.shape)
    _scale_columns(V, w, low, out)
    return out


@njit(cache=True)
def scaled_columns_each(V, w, low):  # pragma: no cover - compiled
    """``scaled_columns`` of each V[k] (n, d, d), w[k] (n, d), low[k] (n,)."""
    out = np.empty(V.shape)
    for k in range(V.shape[0]):
        _scale_columns(V[k], w[k], low[k], out[k])
    return out


@njit(cache=True)
def _scale_columns(V, w, low, out):  # pragma: no cover - compiled
    d = w.shape[0]
    for j in range(d):
        s = w[j] if (w[j] >= low or w[j] != w[j]) else low  # a NaN propagates
        for i in range(d):
            out[i, j] = V[i, j] * s


@njit(cache=True)
def all_at_least(w, low):  # pragma: no cover - compiled
    """w.min() >= low for w (d,) (False with a NaN, as numpy's min propagates it)."""
    for v in w:
        if not v >= low:
            return False
    return True
