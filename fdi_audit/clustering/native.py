"""numpy's own LAPACK and BLAS routines called from numba: ``ddc.factor``,
``ddc.apply_floor`` and the distances of ``DecisionDirectedClusterer.nearest`` in one
compiled call each instead of several numpy calls, without the GIL.

Stage 2 searches the nearest cluster for every pattern and factors and floors a cluster
covariance at every join. Through numpy that is a batched solve and product, cholesky, inv,
five matrix products, eigh and three element-wise loops, each paying numpy's per-call
overhead (most of stage 2's time) and holding the GIL that stage 1 needs. Here the
same routines of the same library (the OpenBLAS numpy links, found through its
``_umath_linalg`` module) are called with the arguments numpy passes: the matrix copied to
column-major order for LAPACK as numpy's ``linearize_matrix`` does, the same JOBZ/UPLO, the
workspace sizes LAPACK's own query gives, and ``cblas_dgemm`` with the transpose flags
numpy's ``dot`` and ``matmul`` choose for C-ordered operands and transposed views. So the
bits are numpy's (tests/test_clustering_native.py checks every function against the numpy
expressions). Where numpy's LAPACK is not that OpenBLAS (its symbols differ) ``AVAILABLE``
is False and stage 2 stays with numpy; a call whose LAPACK routine reports a failure
returns None and the caller repeats it through numpy, which raises."""

from __future__ import annotations

import ctypes

import numpy as np
from numba import njit, types
from numpy.linalg import _umath_linalg

from fdi_audit.clustering.fused import _scale_columns, _symmetric, all_at_least

#: numpy's ILP64 OpenBLAS (numpy >= 2 wheels): scipy_ prefix, 64_ suffix
SYMBOLS = {"potrf": "scipy_dpotrf_64_", "gesv": "scipy_dgesv_64_", "syevd": "scipy_dsyevd_64_",
           "gemm": "scipy_cblas_dgemm64_", "dot": "scipy_cblas_ddot64_"}
ROW_MAJOR, NO_TRANS, TRANS = 101, 111, 112  # CBLAS enums
UPLO_L, JOBZ_V = 76, 86  # 'L', 'V'


def _bind() -> bool:
    """Make numpy's routines visible to numba's linker; whether they are all there."""
    try:
        lib = ctypes.CDLL(_umath_linalg.__file__)
        if not all(hasattr(lib, name) for name in SYMBOLS.values()):
            return False
        import llvmlite.binding

        llvmlite.binding.load_library_permanently(_umath_linalg.__file__)
        return True
    except OSError:
        return False


#: whether numpy's linear algebra runs on the OpenBLAS these routines are bound to
AVAILABLE = _bind()

_v, _i64, _f64 = types.voidptr, types.int64, types.float64
_potrf = types.ExternalFunction(SYMBOLS["potrf"], types.void(_v, _v, _v, _v, _v))
_gesv = types.ExternalFunction(SYMBOLS["gesv"], types.void(_v, _v, _v, _v, _v, _v, _v, _v))
_syevd = types.ExternalFunction(SYMBOLS["syevd"], types.void(_v, _v, _v, _v, _v, _v, _v, _v, _v, _v, _v))
_ddot = types.ExternalFunction(SYMBOLS["dot"], types.float64(_i64, _v, _i64, _v, _i64))
_dgemm = types.ExternalFunction(SYMBOLS["gemm"], types.void(types.intc, types.intc, types.intc, _i64, _i64,
                                                             _i64, _f64, _v, _i64, _v, _i64, _f64, _v, _i64))


def usable(a: np.ndarray) -> bool:
    """Whether ``a`` can go to these routines (a C-ordered float64 array, and numpy's
    LAPACK is theirs)."""
    return AVAILABLE and a.dtype == np.float64 and a.flags.c_contiguous


def factor(r0: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(L, L^-1) of ``ddc.factor`` for a (d, d) r0, or None if LAPACK reported a failure."""
    L, Linv = np.empty(r0.shape), np.empty(r0.shape)
    return (L, Linv) if _factor_into(r0, L, Linv) == 0 else None


def floored(R: np.ndarray, L: np.ndarray, Linv: np.ndarray, floor: float) -> np.ndarray | None:
    """``ddc.apply_floor(R, r0, floor, (L, Linv))`` for floor > 0, (d, d); None if LAPACK
    reported a failure."""
    out = np.empty(R.shape)
    return out if _floored_into(R, L, Linv, floor, out) == 0 else None


def distances(x: np.ndarray, means: np.ndarray, metrics: np.ndarray) -> np.ndarray:
    """Q = (x - m_k)' R_k^-1 (x - m_k) of x (d,) to each of means (K, d) with metrics (K, d, d):
    (K,), NaN where the solve failed, bit for bit numpy's ``diffs[:, None, :] @
    lapack.solve(metrics, diffs[..., None])`` (a vector @ vector product is numpy's
    ``cblas_ddot`` added to 0.0)."""
    out = np.empty(len(means))
    _distances_into(x, means, metrics, out)
    return out


@njit(nogil=True, cache=True)
def _distances_into(x, means, metrics, out):  # pragma: no cover - compiled
    K, d = means.shape
    ints = np.empty(3 + d, np.int64)  # d, nrhs = 1, info, pivots
    ints[0] = d
    ints[1] = 1
    diff = np.empty(d)
    for k in range(K):
        for i in range(d):
            diff[i] = x[i] - means[k, i]
        a = metrics[k].T.copy()  # column-major
        b = diff.copy()
        _gesv(ints[0:].ctypes, ints[1:].ctypes, a.ctypes, ints[0:].ctypes, ints[3:].ctypes, b.ctypes,
              ints[0:].ctypes, ints[2:].ctypes)
        out[k] = np.nan if ints[2] != 0 else 0.0 + _ddot(d, diff.ctypes, 1, b.ctypes, 1)


@njit(nogil=True, cache=True)
def _gemm(a, b, transpose_b, out):  # pragma: no cover - compiled
    """out = a @ b (or a @ b.T), all (d, d) C-ordered: numpy's call for either."""
    d = a.shape[0]
    _dgemm(ROW_MAJOR, NO_TRANS, TRANS if transpose_b else NO_TRANS, d, d, d, 1.0, a.ctypes, d,
           b.ctypes, d, 0.0, out.ctypes, d)


@njit(nogil=True, cache=True)
def _factor_into(r0, L, Linv):  # pragma: no cover - compiled
    """lapack.cholesky(r0) into L, lapack.inv(L) into Linv; LAPACK's info (0: done)."""
    d = r0.shape[0]
    ints = np.empty(4 + d, np.int64)  # d, info, d (nrhs), info, pivots
    ints[0] = d
    ints[2] = d
    chars = np.full(1, UPLO_L, np.uint8)
    f = r0.T.copy()  # column-major r0
    _potrf(chars.ctypes, ints[0:].ctypes, f.ctypes, ints[0:].ctypes, ints[1:].ctypes)
    if ints[1] != 0:
        return ints[1]
    for i in range(d):
        for j in range(d):
            L[i, j] = f[j, i] if j <= i else 0.0
    a = L.T.copy()  # column-major L
    b = np.eye(d)
    _gesv(ints[0:].ctypes, ints[2:].ctypes, a.ctypes, ints[0:].ctypes, ints[4:].ctypes, b.ctypes,
          ints[0:].ctypes, ints[3:].ctypes)
    for i in range(d):
        for j in range(d):
            Linv[i, j] = b[j, i]
    return ints[3]


@njit(nogil=True, cache=True)
def _eigh_into(a, w, V):  # pragma: no cover - compiled
    """lapack.eigh(a) into w (ascending), V (eigenvectors in columns); LAPACK's info."""
    d = a.shape[0]
    ints = np.empty(4, np.int64)  # d, lwork, liwork, info
    ints[0] = d
    ints[1] = -1
    ints[2] = -1
    chars = np.array([JOBZ_V, UPLO_L], np.uint8)
    f = a.T.copy()
    size = np.empty(1)
    isize = np.empty(1, np.int64)
    _syevd(chars[0:].ctypes, chars[1:].ctypes, ints[0:].ctypes, f.ctypes, ints[0:].ctypes, w.ctypes,
           size.ctypes, ints[1:].ctypes, isize.ctypes, ints[2:].ctypes, ints[3:].ctypes)  # the sizes
    ints[1] = int(size[0])
    ints[2] = isize[0]
    work = np.empty(ints[1])
    iwork = np.empty(ints[2], np.int64)
    _syevd(chars[0:].ctypes, chars[1:].ctypes, ints[0:].ctypes, f.ctypes, ints[0:].ctypes, w.ctypes,
           work.ctypes, ints[1:].ctypes, iwork.ctypes, ints[2:].ctypes, ints[3:].ctypes)
    for i in range(d):
        for j in range(d):
            V[i, j] = f[j, i]
    return ints[3]


@njit(nogil=True, cache=True)
def _floored_into(R, L, Linv, floor, out):  # pragma: no cover - compiled
    """ddc.apply_floor(R, r0, floor, (L, Linv)) into out, floor > 0; LAPACK's info."""
    d = R.shape[0]
    t, M = np.empty((d, d)), np.empty((d, d))
    _gemm(Linv, R, False, t)  # eig_in_metric: np.dot(Linv, R) @ Linv.T, symmetrised
    _gemm(t, Linv, True, M)
    S = np.empty((d, d))
    _symmetric(M, S)
    w, V = np.empty(d), np.empty((d, d))
    info = _eigh_into(S, w, V)
    if info != 0:
        return info
    if all_at_least(w, floor):
        _symmetric(R, out)
        return 0
    scaled = np.empty((d, d))  # raised: np.dot(L, scaled @ V.T) @ L.T
    _scale_columns(V, w, floor, scaled)
    _gemm(scaled, V, True, t)
    _gemm(L, t, False, M)
    _gemm(M, L, True, out)
    return 0
