"""Small-matrix arithmetic with every sum taken left to right, one term at a time.

Stage 1's reference (the estimators, ``MovingWindow`` and the window tests) does its sums
here and the C loop (``fdi_audit/kernel/stage1_loop.h``, built with -ffp-contract=off) does
the same operations in the same order in scalar loops, so the two agree bit for bit without calling BLAS or LAPACK per sample
(BLAS kernels sum in blocks whose order depends on the machine). ``np.cumsum`` is a
sequential sum; elementwise numpy operations round exactly as the scalar ones."""

from __future__ import annotations

import numpy as np


def total(x: np.ndarray, axis: int = 0) -> np.ndarray | float:
    """Sum of ``x`` along ``axis``, left to right (0.0 for an empty axis)."""
    x = np.asarray(x, float)
    if x.shape[axis] == 0:
        return np.sum(x, axis=axis)
    s = np.take(np.cumsum(x, axis=axis), -1, axis=axis)
    return float(s) if np.ndim(s) == 0 else s


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """a @ b for vectors (n,)."""
    return total(np.asarray(a) * np.asarray(b))


def trace(M: np.ndarray) -> float:
    """The sum of the diagonal of a square (d, d) matrix."""
    return total(np.diag(M))


def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A @ x: (m, n) @ (n,) -> (m,)."""
    return total(A * x, axis=1)


def vecmat(x: np.ndarray, A: np.ndarray) -> np.ndarray:
    """x @ A: (m,) @ (m, n) -> (n,)."""
    return total(x[:, None] * A, axis=0)


def matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B: (m, k) @ (k, n) -> (m, n), each entry summed over k in order."""
    return total(A[:, :, None] * B[None, :, :], axis=1)


def gram(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X' Y summed over the rows in order: (n, p), (n, q) -> (p, q); (n, p), (n,) -> (p,)."""
    if Y.ndim == 1:
        return total(X * Y[:, None], axis=0)
    return total(X[:, :, None] * Y[:, None, :], axis=0)


def _pivot(W: np.ndarray, c: int) -> None:
    """Partial pivoting: swap the row with the largest |W[i, c]|, i >= c (first on ties),
    into row c; raise LinAlgError if it is zero (the matrix is singular)."""
    p = c + int(np.argmax(np.abs(W[c:, c])))
    if W[p, c] == 0.0 or not np.isfinite(W[p, c]):
        raise np.linalg.LinAlgError("singular matrix")
    if p != c:
        W[[c, p]] = W[[p, c]]


def inverse(M: np.ndarray) -> np.ndarray:
    """M^-1 of a square (d, d) matrix by Gauss-Jordan elimination with partial pivoting;
    raises numpy.linalg.LinAlgError if M is singular."""
    d = M.shape[0]
    W = np.concatenate([np.array(M, float), np.eye(d)], axis=1)
    for c in range(d):
        _pivot(W, c)
        W[c] = W[c] / W[c, c]
        for i in range(d):
            if i != c:
                W[i] = W[i] - W[i, c] * W[c]
    return W[:, d:].copy()


def solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with M x = b, M (d, d), b (d,), by Gaussian elimination with partial pivoting and
    back substitution; raises numpy.linalg.LinAlgError if M is singular."""
    d = M.shape[0]
    W = np.concatenate([np.array(M, float), np.asarray(b, float)[:, None]], axis=1)
    for c in range(d):
        _pivot(W, c)
        for i in range(c + 1, d):
            W[i, c:] = W[i, c:] - (W[i, c] / W[c, c]) * W[c, c:]
    x = np.zeros(d)
    for i in range(d - 1, -1, -1):
        x[i] = (W[i, d] - dot(W[i, i + 1:d], x[i + 1:])) / W[i, i]
    return x
