"""The numba kernel of stage 1: estimator update, moving-window sums and the enabled window
tests, sample by sample, over a block of (u, y).

It works on the numeric state of a ``ZoneTracker`` packed into flat arrays (see
``fdi_audit.kernel.tracker``) and returns to Python at the first sample where something
rare happens (the zone state changes, a zone is stuck for another 4 N samples, or the
tile buffer is full) or at the end of the block. Every operation follows the order of the reference (``ZoneTracker`` with
``MovingWindow``, ``ZoneDetector`` and the estimators' ``*_step`` kernels); only the
matrix products that numpy hands to BLAS (window recompute, inverse, solve) may round
differently in the last bits.

Importing this module imports numba; do it lazily."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# return codes
BLOCK_END, CONVERGED, ENTERED, TILES_FULL, STUCK = 0, 1, 2, 3, 4
# test codes (the order of config.RESIDUAL_TESTS)
WHITENESS, MEAN, ENERGY, TRACE, PARAMETER = 0, 1, 2, 3, 4
# istate slots
K, STATE, TILE_ORIGIN, RAW_COUNT, HAS_AUX, EVENT_K, FAILED, NTILES, FIT_OK, HIST_SEQ, FIT_LEVEL, RESET_AT = range(12)
# HIST_SEQ bits: the history (uf, yf, x, xf) is a negative-stride view (just set by a batch
# refinement), which numpy does not hand to BLAS: its dot is a plain sequential sum
SEQ_UF, SEQ_YF, SEQ_X, SEQ_XF = 1, 2, 4, 8
# icfg slots
NA, NB, NK, FIRST, KIND, PREFILTER, WINDOW, LAGS, NSCALES, ENERGY_ABS, TRACE_ABS, NTESTS, TILE_CAP, FAST_DOT = range(14)
# fcfg slots
FORGET, WHITE_Z, MEAN_Z, ENERGY_THR, TRACE_THR, ENERGY_FACTOR = range(6)


@njit(cache=True)
def _pairwise_block(a, lo, n):
    """numpy's pairwise_sum (umath loops) of a[lo:lo + n] for n <= 128."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise(a, lo, n):
    """The bits of ``a[lo:lo + n].sum()``: numpy's pairwise summation, its recursion
    (halves rounded down to a multiple of 8) unrolled on an explicit stack (numba cannot
    load recursive functions from its cache)."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    los = np.empty(64, np.int64)
    ns = np.empty(64, np.int64)
    phase = np.zeros(64, np.int64)
    vals = np.empty(64)
    top, vtop = 0, 0
    los[0], ns[0], phase[0] = lo, n, 0
    while top >= 0:
        l, m = los[top], ns[top]
        if m <= 128:
            vals[vtop] = _pairwise_block(a, l, m)
            vtop += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if phase[top] == 0:
            phase[top] = 1
            top += 1
            los[top], ns[top], phase[top] = l, n2, 0
        elif phase[top] == 1:
            phase[top] = 2
            top += 1
            los[top], ns[top], phase[top] = l + n2, m - n2, 0
        else:
            vals[vtop - 2] = vals[vtop - 2] + vals[vtop - 1]
            vtop -= 1
            top -= 1
    return vals[0]


@njit(cache=True)
def _fit_inverse(s, rz, Rzp, theta, A):
    """First stage of MovingWindow.fit: A = inv(Rzp), theta = A rz, with numpy's calls
    (numba routes np.dot and np.linalg.solve to the same OpenBLAS / LAPACK); False when
    the reference returns None (singular, or theta not finite)."""
    d = theta.shape[0]
    try:
        # numpy.linalg.inv is gesv on I, returned C-ordered (numba returns F order)
        Ai = np.ascontiguousarray(np.linalg.solve(Rzp[s], np.eye(d)))
    except Exception:
        return False
    th = np.dot(Ai, rz[s])
    for i in range(d):
        if not math.isfinite(th[i]):
            return False
    for i in range(d):
        theta[i] = th[i]
        for j in range(d):
            A[i, j] = Ai[i, j]
    return True


@njit(cache=True)
def _fit_noise(s, size, R, r, yy, theta):
    """Second stage: the residual variance of the fit."""
    rss = yy[s] - np.dot(2 * theta, r[s]) + np.dot(np.dot(theta, R[s]), theta)
    if rss < 0.0:  # max(rss, 0.0)
        rss = 0.0
    return rss / (size - theta.shape[0])


@njit(cache=True)
def _fit_cov(s, nv, Rzz, A, cov):
    """Third stage: cov = nv A Rzz A', symmetrised."""
    d = A.shape[0]
    c = nv * np.dot(np.dot(A, Rzz[s]), A.T)
    for i in range(d):
        for j in range(d):
            cov[i, j] = (c[i, j] + c[j, i]) / 2


@njit(cache=True)
def _fit(s, off, size, wphi, R, r, yy, Rzp, rz, Rzz, theta, cov, A):
    """MovingWindow.fit of window s into theta, cov, A (= inv_info); (ok, noise_var)."""
    if not _fit_inverse(s, rz, Rzp, theta, A):
        return False, 0.0
    nv = _fit_noise(s, size, R, r, yy, theta)
    _fit_cov(s, nv, Rzz, A, cov)
    return True, nv


@njit(cache=True)
def _statistic(theta, theta_w, cov_w):
    diff = theta - theta_w
    try:
        x = np.linalg.solve(cov_w, diff)
    except Exception:
        return np.inf
    return np.dot(diff, x) / theta.shape[0]


@njit(cache=True)
def _window_update(s, off, size, wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz, Rzz, phi, z, yv, eps):
    d = phi.shape[0]
    c = wcount[s]
    i = c % size
    row = off + i
    if c >= size:
        py = wy[row]
        for a in range(d):
            pa = wphi[row, a]
            za = wz[row, a]
            for b in range(d):
                R[s, a, b] += -1.0 * (pa * wphi[row, b])
                Rzp[s, a, b] += -1.0 * (za * wphi[row, b])
                Rzz[s, a, b] += -1.0 * (za * wz[row, b])
            r[s, a] += (-1.0 * pa) * py
            rz[s, a] += (-1.0 * za) * py
        yy[s] += (-1.0 * py) * py
    for a in range(d):
        wphi[row, a] = phi[a]
        wz[row, a] = z[a]
    wy[row] = yv
    weps[row] = eps
    for a in range(d):
        for b in range(d):
            R[s, a, b] += 1.0 * (phi[a] * phi[b])
            Rzp[s, a, b] += 1.0 * (z[a] * phi[b])
            Rzz[s, a, b] += 1.0 * (z[a] * z[b])
        r[s, a] += (1.0 * phi[a]) * yv
        rz[s, a] += (1.0 * z[a]) * yv
    yy[s] += (1.0 * yv) * yv
    wcount[s] = c + 1
    if i == size - 1:  # MovingWindow.recompute (the window is full here)
        X = wphi[off:off + size]
        Z = wz[off:off + size]
        Y = wy[off:off + size]
        R[s] = np.dot(X.T, X)
        r[s] = np.dot(X.T, Y)
        yy[s] = np.dot(Y, Y)
        Rzp[s] = np.dot(Z.T, X)
        rz[s] = np.dot(Z.T, Y)
        Rzz[s] = np.dot(Z.T, Z)


@njit(cache=True, fastmath={"contract"})
def fma_dot(a, b, n):
    """a[:n] @ b[:n] as a sequential fused multiply-add loop: the bits of OpenBLAS's ddot
    for short vectors on FMA machines (checked at run time by ``fast_dot_ok``)."""
    acc = 0.0
    for i in range(n):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def blas_dot(a, b, n):
    return np.dot(a[:n], b[:n])


@njit(cache=True)
def _dot(a, b, n, fast):
    """a[:n] @ b[:n] with numpy's bits: the FMA loop when it is known to equal BLAS here."""
    if n == 0:
        return 0.0
    if fast:
        return fma_dot(a, b, n)
    return np.dot(a[:n], b[:n])


@njit(cache=True)
def _trace(P):
    """np.trace(P): numpy's pairwise sum of the diagonal (sequential below 8)."""
    d = P.shape[0]
    if d < 8:
        acc = 0.0
        for i in range(d):
            acc += P[i, i]
        return acc
    return _pairwise(np.diag(P).copy(), 0, d)


@njit(cache=True)
def _vdot(a, b, n, seq, fast):
    """a[:n] @ b[:n] as numpy computes it (0.0 when n = 0): BLAS ddot, or, when ``seq``
    (b is a view numpy cannot pass to BLAS), numpy's own sequential loop."""
    if n == 0:
        return 0.0
    if seq:
        acc = 0.0
        for i in range(n):
            acc += a[i] * b[i]
        return acc
    return _dot(a, b, n, fast)


@njit(cache=True)
def _ensure_fit(level, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz, fit_theta, fit_cov, fit_inv):
    """The shortest window's fit, each stage computed at most once per sample: level 1
    inverse and theta, 2 noise variance, 3 covariance. FIT_OK: -1 not yet, 0 none, 1 ok."""
    if istate[FIT_OK] < 0:
        ok = _fit_inverse(0, rz, Rzp, fit_theta, fit_inv)
        istate[FIT_OK] = 1 if ok else 0
        istate[FIT_LEVEL] = 1
    if istate[FIT_OK] != 1:
        return False
    if level >= 2 and istate[FIT_LEVEL] < 2:
        fstate[0] = _fit_noise(0, size0, R, r, yy, fit_theta)
        istate[FIT_LEVEL] = 2
    if level >= 3 and istate[FIT_LEVEL] < 3:
        _fit_cov(0, fstate[0], Rzz, fit_inv, fit_cov)
        istate[FIT_LEVEL] = 3
    return True


@njit(cache=True)
def advance(u, y, start, icfg, fcfg, tests, fthr, istate, fstate,
            theta, P, u_hist, y_hist, aux, x_hist, xf_hist, yf_hist, uf_hist, raw,
            offsets, sizes, wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz, Rzz,
            fit_theta, fit_cov, fit_inv, tile_end, tile_theta, tile_cov):
    """Advance from sample index ``start`` of the block (u, y); returns (next index, code).
    Mirrors ZoneTracker.update + ZoneDetector.update + the tile branch of step_zones."""
    na, nb, nk, first = icfg[NA], icfg[NB], icfg[NK], icfg[FIRST]
    kind, prefilter, n_win, lags = icfg[KIND], icfg[PREFILTER], icfg[WINDOW], icfg[LAGS]
    nscales, ntests, cap = icfg[NSCALES], icfg[NTESTS], icfg[TILE_CAP]
    forget = fcfg[FORGET]
    fast = icfg[FAST_DOT] == 1
    d = theta.shape[0]
    phi = np.zeros(d)
    z = np.zeros(d)
    phi_w = np.zeros(d)
    wtheta = np.zeros(d)
    wcov = np.zeros((d, d))
    wA = np.zeros((d, d))
    nu = u_hist.shape[0]
    ny = y_hist.shape[0]
    nuf = uf_hist.shape[0]
    raw_size = raw.shape[0]
    size0 = sizes[0]
    off0 = offsets[0]
    eps_t = np.zeros(size0)  # window 0 residuals in time order
    sqrt_n0 = np.sqrt(size0)
    for idx in range(start, u.shape[0]):
        uk = u[idx]
        yk = y[idx]
        k = istate[K]
        for j in range(nu - 1, 0, -1):
            u_hist[j] = u_hist[j - 1]
        u_hist[0] = uk
        rc = istate[RAW_COUNT]
        raw[rc % raw_size, 0] = yk
        raw[rc % raw_size, 1] = uk
        istate[RAW_COUNT] = rc + 1
        code = BLOCK_END
        if k >= first:
            for j in range(na):
                phi[j] = y_hist[j]
            for j in range(nb):
                phi[na + j] = u_hist[nk + j]
            # ---- the regression the estimator solves (RecursiveIV.update)
            yw = yk
            if kind == 1 and istate[HAS_AUX] == 1:
                seq = istate[HIST_SEQ]
                istate[HIST_SEQ] = 0  # the pushes below make every history contiguous
                val = phi[na]
                if prefilter == 1:
                    val = val + _vdot(aux, uf_hist, na, (seq & SEQ_UF) != 0, fast)
                for j in range(nuf - 1, 0, -1):
                    uf_hist[j] = uf_hist[j - 1]
                if nuf > 0:
                    uf_hist[0] = val
                if prefilter == 1:
                    for j in range(na):
                        phi_w[j] = yf_hist[j]
                    for j in range(nb):
                        phi_w[na + j] = uf_hist[j]
                else:
                    for j in range(d):
                        phi_w[j] = phi[j]
                for j in range(na):
                    z[j] = xf_hist[j]
                for j in range(nb):
                    z[na + j] = uf_hist[j] if prefilter == 1 else phi[na + j]
                if prefilter == 1:
                    yw = yk + _vdot(aux, yf_hist, na, (seq & SEQ_YF) != 0, fast)
                xv = _vdot(aux, x_hist, na, (seq & SEQ_X) != 0, fast) + _dot(aux[na:], phi[na:], nb, fast)
                xfv = xv
                if prefilter == 1:
                    xfv = xv + _vdot(aux, xf_hist, na, (seq & SEQ_XF) != 0, fast)
                for j in range(na - 1, 0, -1):
                    xf_hist[j] = xf_hist[j - 1]
                    x_hist[j] = x_hist[j - 1]
                    yf_hist[j] = yf_hist[j - 1]
                if na > 0:
                    xf_hist[0] = xfv
                    x_hist[0] = xv
                    yf_hist[0] = yw
            else:
                for j in range(d):
                    phi_w[j] = phi[j]
                    z[j] = phi[j]
            # ---- rls_step (kind 0) / iv_step (kind 1)
            g = np.dot(P, z)
            den = forget + _dot(phi_w, g, d, fast)
            eps = yw - _dot(phi_w, theta, d, fast)
            q = eps / den
            for a in range(d):
                theta[a] = theta[a] + g[a] * q
            if kind == 0:
                for a in range(d):
                    for b in range(d):
                        P[a, b] = (P[a, b] - (g[a] * g[b]) / den) / forget
            else:
                h = np.dot(phi_w, P)
                for a in range(d):
                    for b in range(d):
                        P[a, b] = (P[a, b] - (g[a] * h[b]) / den) / forget
            # ---- windows
            for s in range(nscales):
                _window_update(s, offsets[s], sizes[s], wcount, wphi, wz, wy, weps,
                               R, r, yy, Rzp, rz, Rzz, phi_w, z, yw, eps)
            # ---- detector
            if wcount[0] >= size0:
                istate[FIT_OK] = -1  # the fit is computed when first needed
                failed = -1
                head = wcount[0] % size0  # ring index of the oldest sample of window 0
                have_eps = False
                for ti in range(ntests):
                    test = tests[ti]
                    ok = True
                    if (test == WHITENESS or test == MEAN or test == ENERGY) and not have_eps:
                        for t in range(size0 - head):
                            eps_t[t] = weps[off0 + head + t]
                        for t in range(head):
                            eps_t[size0 - head + t] = weps[off0 + t]
                        have_eps = True
                    if test == WHITENESS:
                        r0 = np.dot(eps_t, eps_t)
                        if r0 > 0:
                            for tau in range(1, lags + 1):
                                rt = np.dot(eps_t[tau:], eps_t[:size0 - tau])
                                if not (abs(rt) / r0 * sqrt_n0 <= fcfg[WHITE_Z]):
                                    ok = False
                                    break
                    elif test == MEAN:
                        mean = _pairwise(eps_t, 0, size0) / size0
                        dev = eps_t - mean
                        sd = np.sqrt(_pairwise(dev * dev, 0, size0) / (size0 - 1))
                        if sd <= 0:
                            for t in range(size0):
                                if eps_t[t] != 0.0:
                                    ok = False
                        else:
                            ok = sqrt_n0 * abs(mean) / sd <= fcfg[MEAN_Z]
                    elif test == ENERGY:
                        en = np.dot(eps_t, eps_t)
                        if icfg[ENERGY_ABS] == 1:
                            ok = en < fcfg[ENERGY_THR]
                        else:
                            ok = (_ensure_fit(2, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                              fit_theta, fit_cov, fit_inv)
                                  and en < fstate[0] * fcfg[ENERGY_FACTOR])
                    elif test == TRACE:
                        if icfg[TRACE_ABS] == 1:
                            thr = fcfg[TRACE_THR]
                        elif _ensure_fit(1, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                         fit_theta, fit_cov, fit_inv):
                            thr = _trace(fit_inv)
                        else:
                            thr = -np.inf
                        ok = _trace(P) < thr
                    else:  # parameter
                        if not _ensure_fit(3, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                           fit_theta, fit_cov, fit_inv):
                            ok = False
                        elif _statistic(theta, fit_theta, fit_cov) > fthr[0]:
                            ok = False
                        elif istate[STATE] == 1:
                            for s in range(1, nscales):
                                if wcount[s] >= sizes[s]:
                                    w_ok, _nv = _fit(s, offsets[s], sizes[s], wphi, R, r, yy, Rzp, rz, Rzz,
                                                     wtheta, wcov, wA)
                                    if not w_ok or _statistic(theta, wtheta, wcov) > fthr[s]:
                                        ok = False
                                        break
                    if not ok:
                        failed = ti
                        break
                if istate[STATE] == 0 and failed < 0:
                    istate[STATE] = 1
                    code = CONVERGED
                elif istate[STATE] == 1 and failed >= 0:
                    istate[STATE] = 0
                    istate[FAILED] = failed
                    code = ENTERED
                elif (istate[STATE] == 0 and k + 1 > istate[RESET_AT] + n_win
                      and (k + 1 - istate[RESET_AT]) % (4 * n_win) == 0
                      and _ensure_fit(3, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                      fit_theta, fit_cov, fit_inv)):
                    code = STUCK  # ZoneTracker.stuck: the reference refreshes the estimator
                if code != BLOCK_END:
                    _ensure_fit(3, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                fit_theta, fit_cov, fit_inv)
                elif istate[STATE] == 1 and (k + 1 - istate[TILE_ORIGIN]) % n_win == 0:
                    if _ensure_fit(3, istate, fstate, off0, size0, wphi, R, r, yy, Rzp, rz, Rzz,
                                   fit_theta, fit_cov, fit_inv):
                        nt = istate[NTILES]
                        tile_end[nt] = k + 1
                        for a in range(d):
                            tile_theta[nt, a] = fit_theta[a]
                            for b in range(d):
                                tile_cov[nt, a, b] = fit_cov[a, b]
                        istate[NTILES] = nt + 1
                        if nt + 1 >= cap:
                            code = TILES_FULL
            else:
                istate[FIT_OK] = 0
        for j in range(ny - 1, 0, -1):
            y_hist[j] = y_hist[j - 1]
        y_hist[0] = yk
        istate[K] = k + 1
        if code != BLOCK_END:
            istate[EVENT_K] = k
            return idx + 1, code
    return u.shape[0], BLOCK_END
