"""numba loops for the element-wise numpy expressions of stage 2, one call instead of several.

Each function computes exactly the numpy expression in its docstring, operation by
operation in the same order (numba without fastmath does IEEE arithmetic and fuses no
multiply-add), so the bits are the same; tests/test_clustering_fast.py checks them against
the expressions. Products of matrices stay with numpy (BLAS), as do decompositions. The
results are allocated here and filled by the compiled loops (numba boxes a returned array
more slowly than numpy allocates one)."""

from __future__ import annotations

import numpy as np
from numba import njit


def joined(R: np.ndarray, mean: np.ndarray, r0: np.ndarray, x: np.ndarray, cov: np.ndarray,
           n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 11 with the old n: diff = x - mean;
    (R + (n / (n + 1) * np.outer(diff, diff) - R) / (n + 1), mean + diff / (n + 1),
    r0 + (cov - r0) / (n + 1)). R, r0, cov: (d, d); mean, x: (d,)."""
    out = np.empty(R.shape), np.empty(mean.shape), np.empty(r0.shape)
    _joined(R, mean, r0, x, cov, n / (n + 1), float(n + 1), *out)
    return out


def symmetric(W: np.ndarray) -> np.ndarray:
    """(W + W.T) / 2 of a (d, d) W."""
    out = np.empty(W.shape)
    _symmetric(W, out)
    return out


def scaled_columns(V: np.ndarray, w: np.ndarray, low: float) -> np.ndarray:
    """V * np.maximum(w, low) of V (d, d), w (d,), for low > 0 (np.maximum's SIMD loop may
    pick either zero of a tie -0.0 vs 0.0; with low > 0 there is no such tie)."""
    out = np.empty(V.shape)
    _scale_columns(V, w, low, out)
    return out


def scaled_columns_each(V: np.ndarray, w: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``scaled_columns`` of each V[k] (n, d, d), w[k] (n, d), low[k] (n,)."""
    out = np.empty(V.shape)
    _scale_columns_each(V, w, low, out)
    return out


@njit(cache=True)
def all_at_least(w, low):  # pragma: no cover - compiled
    """w.min() >= low for w (d,) (False with a NaN, as numpy's min propagates it)."""
    for v in w:
        if not v >= low:
            return False
    return True


@njit(cache=True)
def _joined(R, mean, r0, x, cov, k, m, R_out, mean_out, r0_out):  # pragma: no cover - compiled
    d = x.shape[0]
    diff = x - mean
    for i in range(d):
        for j in range(d):
            R_out[i, j] = R[i, j] + (k * (diff[i] * diff[j]) - R[i, j]) / m
            r0_out[i, j] = r0[i, j] + (cov[i, j] - r0[i, j]) / m
        mean_out[i] = mean[i] + diff[i] / m


@njit(cache=True)
def _symmetric(W, out):  # pragma: no cover - compiled
    d = W.shape[0]
    for i in range(d):
        for j in range(d):
            out[i, j] = (W[i, j] + W[j, i]) / 2.0


@njit(cache=True)
def _scale_columns(V, w, low, out):  # pragma: no cover - compiled
    d = w.shape[0]
    for j in range(d):
        s = w[j] if (w[j] >= low or w[j] != w[j]) else low  # a NaN propagates
        for i in range(d):
            out[i, j] = V[i, j] * s


@njit(cache=True)
def _scale_columns_each(V, w, low, out):  # pragma: no cover - compiled
    for k in range(V.shape[0]):
        _scale_columns(V[k], w[k], low[k], out[k])
