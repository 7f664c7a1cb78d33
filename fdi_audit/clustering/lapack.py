"""numpy.linalg's LAPACK gufuncs without its per-call Python wrapper.

Stage 2 calls eigh, cholesky, inv and solve on (d, d) float64 matrices several times per
pattern; numpy.linalg spends most of that time in type checks and ``errstate``. These call
the very gufunc with the very signature numpy.linalg calls for float64 input (numpy 2.x
``_linalg.py``; a test checks numpy still does), so the bits are the same. Inputs must be
float64 arrays (numpy.linalg would give float32 results for float32). A LAPACK failure
fills the gufunc's output with NaN; then the call is repeated through numpy.linalg, which
raises its usual LinAlgError (numpy may warn "invalid value" first); a false alarm (NaN
in the input) only costs the repeat, which returns the same bits."""

from __future__ import annotations

import numpy as np
from numpy.linalg import _umath_linalg


def _failed(out: np.ndarray, core: int) -> bool:
    """Whether ``out`` (``core`` = 1 for vectors, 2 for matrices, per problem) holds a NaN
    where a failed problem would: for one problem all of it is NaN, so one element tells."""
    first = out.item(0) if out.ndim == core else np.add.reduce(out, axis=None)
    return first != first


def eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """np.linalg.eigh(a) (lower triangle): eigenvalues (..., d) ascending, vectors (..., d, d)."""
    w, v = _umath_linalg.eigh_lo(a, signature="d->dd")
    if _failed(w, 1):
        return tuple(np.linalg.eigh(a))
    return w, v


def cholesky(a: np.ndarray) -> np.ndarray:
    """np.linalg.cholesky(a): lower-triangular L (..., d, d) with L L' = a."""
    out = _umath_linalg.cholesky_lo(a, signature="d->d")
    return np.linalg.cholesky(a) if _failed(out, 2) else out


def inv(a: np.ndarray) -> np.ndarray:
    """np.linalg.inv(a), shape (..., d, d)."""
    out = _umath_linalg.inv(a, signature="d->d")
    return np.linalg.inv(a) if _failed(out, 2) else out


def solve(a: np.ndarray, b: np.ndarray, check: bool = True) -> np.ndarray:
    """np.linalg.solve(a, b) for a (..., d, d) and b (..., d, k). ``check=False`` leaves
    the NaN of a failure to the caller (who then calls numpy.linalg to raise)."""
    out = _umath_linalg.solve(a, b, signature="dd->d")
    return np.linalg.solve(a, b) if check and _failed(out, 2) else out


def solve_vector(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.linalg.solve(a, b) for one a (d, d) and b (d,)."""
    out = _umath_linalg.solve1(a, b, signature="dd->d")
    return np.linalg.solve(a, b) if _failed(out, 1) else out
