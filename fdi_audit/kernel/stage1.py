"""The numba kernel of stage 1: estimator update, moving-window sums and the enabled window
tests, sample by sample, over a block of (u, y).

It works on the numeric state of a ``ZoneTracker`` packed into flat arrays (see
``fdi_audit.kernel.tracker``) and returns to Python at the first sample where something
rare happens (the zone state changes, a zone is stuck for another 4 N samples, or the
tile buffer is full) or at the end of the block. Every operation follows the order of the
reference (``ZoneTracker`` with ``MovingWindow``, ``ZoneDetector`` and the estimators'
``*_step`` kernels), whose sums are those of ``fdi_audit.sequential``: the results are the
same to the last bit. Nothing here allocates per sample or calls BLAS/LAPACK. The loop is
compiled for 4 parameters (``advance4``, the presets') and for any other size (``advance``).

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
K, STATE, TILE_ORIGIN, RAW_COUNT, HAS_AUX, EVENT_K, FAILED, NTILES, FIT_OK, FIT_LEVEL, RESET_AT = range(11)
# icfg slots
NA, NB, NK, FIRST, KIND, PREFILTER, WINDOW, LAGS, NSCALES, ENERGY_ABS, TRACE_ABS, NTESTS, TILE_CAP, FIT_NEED = range(14)
# fcfg slots
FORGET, WHITE_Z, MEAN_Z, ENERGY_THR, TRACE_THR, ENERGY_FACTOR = range(6)


@njit(cache=True, inline="always", error_model="numpy")
def _dot(a, b, n):
    """sequential.dot of a[:n], b[:n]."""
    if n == 0:
        return 0.0
    acc = a[0] * b[0]
    for i in range(1, n):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, inline="always", error_model="numpy")
def _matvec(A, x, out, d):
    """out = sequential.matvec(A, x)."""
    for i in range(d):
        acc = A[i, 0] * x[0]
        for j in range(1, d):
            acc += A[i, j] * x[j]
        out[i] = acc


@njit(cache=True, inline="always", error_model="numpy")
def _vecmat(x, A, out, d):
    """out = sequential.vecmat(x, A)."""
    for j in range(d):
        acc = x[0] * A[0, j]
        for i in range(1, d):
            acc += x[i] * A[i, j]
        out[j] = acc


@njit(cache=True, inline="always", error_model="numpy")
def _matmul(A, B, out, d):
    """out = sequential.matmul(A, B)."""
    for i in range(d):
        for j in range(d):
            acc = A[i, 0] * B[0, j]
            for k in range(1, d):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True, inline="always", error_model="numpy")
def _trace(P, d):
    """sequential.trace."""
    acc = P[0, 0]
    for i in range(1, d):
        acc += P[i, i]
    return acc


@njit(cache=True, inline="always", error_model="numpy")
def _pivot(W, c, d, cols):
    """sequential._pivot: False when the pivot is zero or not finite."""
    p = c
    best = abs(W[c, c])
    if not math.isnan(best):  # np.argmax: the first maximum, a nan counts as the maximum
        for i in range(c + 1, d):
            v = abs(W[i, c])
            if math.isnan(v):
                p = i
                break
            if v > best:
                best = v
                p = i
    piv = W[p, c]
    if piv == 0.0 or not math.isfinite(piv):
        return False
    if p != c:
        for j in range(cols):
            t = W[c, j]
            W[c, j] = W[p, j]
            W[p, j] = t
    return True


@njit(cache=True, inline="always", error_model="numpy")
def _inverse(M, out, W, d):
    """out = sequential.inverse(M); W: (d, 2 d) work. False when M is singular."""
    for i in range(d):
        for j in range(d):
            W[i, j] = M[i, j]
            W[i, d + j] = 1.0 if i == j else 0.0
    for c in range(d):
        if not _pivot(W, c, d, 2 * d):
            return False
        piv = W[c, c]
        for j in range(2 * d):
            W[c, j] = W[c, j] / piv
        for i in range(d):
            if i != c:
                f = W[i, c]
                for j in range(2 * d):
                    W[i, j] = W[i, j] - f * W[c, j]
    for i in range(d):
        for j in range(d):
            out[i, j] = W[i, d + j]
    return True


@njit(cache=True, inline="always", error_model="numpy")
def _solve(M, b, x, W, d):
    """x = sequential.solve(M, b); W: (d, d + 1) work. False when M is singular."""
    for i in range(d):
        for j in range(d):
            W[i, j] = M[i, j]
        W[i, d] = b[i]
    for c in range(d):
        if not _pivot(W, c, d, d + 1):
            return False
        for i in range(c + 1, d):
            f = W[i, c] / W[c, c]
            for j in range(c, d + 1):
                W[i, j] = W[i, j] - f * W[c, j]
    for i in range(d - 1, -1, -1):
        acc = 0.0
        if i + 1 < d:
            acc = W[i, i + 1] * x[i + 1]
            for j in range(i + 2, d):
                acc += W[i, j] * x[j]
        x[i] = (W[i, d] - acc) / W[i, i]
    return True


@njit(cache=True, inline="always", error_model="numpy")
def _fit_inverse(s, rz, Rzp, theta, A, W, d):
    """First stage of MovingWindow.fit: A = inverse(Rzp), theta = A rz; False when the
    reference returns None (singular, or theta not finite)."""
    if not _inverse(Rzp[s], A, W, d):
        return False
    _matvec(A, rz[s], theta, d)
    for i in range(d):
        if not math.isfinite(theta[i]):
            return False
    return True


@njit(cache=True, inline="always", error_model="numpy")
def _fit_noise(s, size, R, r, yy, theta, v, d):
    """Second stage: the residual variance of the fit; v: (d,) work."""
    two_r = (2 * theta[0]) * r[s, 0]
    for i in range(1, d):
        two_r += (2 * theta[i]) * r[s, i]
    _vecmat(theta, R[s], v, d)
    rss = yy[s] - two_r + _dot(v, theta, d)
    if rss < 0.0:  # max(rss, 0.0), nan kept
        rss = 0.0
    return rss / (size - d)


@njit(cache=True, inline="always", error_model="numpy")
def _fit_cov(s, nv, Rzz, A, cov, T, C, d):
    """Third stage: cov = nv A Rzz A', symmetrised; T, C: (d, d) work."""
    _matmul(A, Rzz[s], T, d)
    _matmul(T, A.T, C, d)
    for i in range(d):
        for j in range(d):
            C[i, j] = nv * C[i, j]
    for i in range(d):
        for j in range(d):
            cov[i, j] = (C[i, j] + C[j, i]) / 2


@njit(cache=True, inline="always", error_model="numpy")
def _statistic(theta, theta_w, nv, Rzp, Rzz, diff, w, x, W, d):
    """tests.parameter_statistic; diff, w, x: (d,), W: (d, d + 1) work."""
    if not nv > 0.0:
        return np.inf
    for i in range(d):
        diff[i] = theta[i] - theta_w[i]
    _matvec(Rzp, diff, w, d)
    if not _solve(Rzz, w, x, W, d):
        return np.inf
    return _dot(w, x, d) / (nv * d)


@njit(cache=True, inline="always", error_model="numpy")
def _estimate(s, size, R, r, yy, Rzp, rz, theta, W, v, d):
    """MovingWindow.estimate of window s: theta by one solve; its noise variance, or -1.0
    when the reference returns None (singular, or theta not finite)."""
    if not _solve(Rzp[s], rz[s], theta, W, d):
        return -1.0
    for i in range(d):
        if not math.isfinite(theta[i]):
            return -1.0
    return _fit_noise(s, size, R, r, yy, theta, v, d)


@njit(cache=True, inline="always", error_model="numpy")
def _ring_sumsq(x, off, head, n):
    """sequential.dot(e, e) of the ring x[off:off + n] read in time order from ``head``."""
    acc = x[off + head] * x[off + head]
    for t in range(off + head + 1, off + n):
        acc += x[t] * x[t]
    for t in range(off, off + head):
        acc += x[t] * x[t]
    return acc


@njit(cache=True, inline="always", error_model="numpy")
def _same_bits(a, b):
    """a and b hold the same doubles, bit for bit (no nan)."""
    fa, fb = a.ravel(), b.ravel()
    for i in range(fa.shape[0]):
        if not (fa[i] == fb[i] and math.copysign(1.0, fa[i]) == math.copysign(1.0, fb[i])):
            return False
    return True


@njit(cache=True, error_model="numpy")
def least_squares(icfg, istate, wz, wphi, R, r, Rzp, rz, Rzz):
    """True when z is phi in every sample of the windows and will be in the next ``advance``
    call (least squares, or IV before its auxiliary model, which only Python sets between
    calls): then Rzp = Rzz = R and rz = r bit for bit, and ``advance`` may keep one set."""
    return ((icfg[KIND] == 0 or istate[HAS_AUX] == 0) and _same_bits(wz, wphi) and _same_bits(Rzp, R)
            and _same_bits(Rzz, R) and _same_bits(rz, r))


@njit(cache=True, inline="always", error_model="numpy")
def _add_sample(s, row, sign, wphi, wz, wy, R, r, yy, Rzp, rz, Rzz, zphi, d):
    """MovingWindow.add of ring row ``row`` to window s's sums; ``zphi``: R and r only."""
    yv = wy[row]
    if zphi:
        for a in range(d):
            pa = wphi[row, a]
            for b in range(d):
                R[s, a, b] += sign * (pa * wphi[row, b])
            r[s, a] += (sign * pa) * yv
    else:
        for a in range(d):
            pa = wphi[row, a]
            za = wz[row, a]
            for b in range(d):
                R[s, a, b] += sign * (pa * wphi[row, b])
                Rzp[s, a, b] += sign * (za * wphi[row, b])
                Rzz[s, a, b] += sign * (za * wz[row, b])
            r[s, a] += (sign * pa) * yv
            rz[s, a] += (sign * za) * yv
    yy[s] += (sign * yv) * yv


@njit(cache=True, inline="always", error_model="numpy")
def _recompute(s, off, size, wphi, wz, wy, R, r, yy, Rzp, rz, Rzz, zphi, d):
    """MovingWindow.recompute of a full window s (sequential.gram); ``zphi``: R and r only."""
    hi = off + size
    for a in range(d):
        for b in range(d):
            acc_r = wphi[off, a] * wphi[off, b]
            if zphi:
                for t in range(off + 1, hi):
                    acc_r += wphi[t, a] * wphi[t, b]
            else:
                acc_zp = wz[off, a] * wphi[off, b]
                acc_zz = wz[off, a] * wz[off, b]
                for t in range(off + 1, hi):
                    acc_r += wphi[t, a] * wphi[t, b]
                    acc_zp += wz[t, a] * wphi[t, b]
                    acc_zz += wz[t, a] * wz[t, b]
                Rzp[s, a, b] = acc_zp
                Rzz[s, a, b] = acc_zz
            R[s, a, b] = acc_r
        acc_r = wphi[off, a] * wy[off]
        if zphi:
            for t in range(off + 1, hi):
                acc_r += wphi[t, a] * wy[t]
        else:
            acc_z = wz[off, a] * wy[off]
            for t in range(off + 1, hi):
                acc_r += wphi[t, a] * wy[t]
                acc_z += wz[t, a] * wy[t]
            rz[s, a] = acc_z
        r[s, a] = acc_r
    yy[s] = _dot(wy[off:hi], wy[off:hi], size)


@njit(cache=True, inline="always", error_model="numpy")
def _window_update(s, off, size, wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz, Rzz, phi, z, yv, eps, zphi, d):
    """MovingWindow.update of window s. ``zphi``: z is phi in every sample (least squares),
    so Rzp = Rzz = R and rz = r: the caller passes R, r, R for them and only those are kept."""
    c = wcount[s]
    i = c % size
    row = off + i
    if c >= size and i != size - 1:  # at i = size - 1 the sums are recomputed instead
        _add_sample(s, row, -1.0, wphi, wz, wy, R, r, yy, Rzp, rz, Rzz, zphi, d)
    for a in range(d):
        wphi[row, a] = phi[a]
        wz[row, a] = z[a]
    wy[row] = yv
    weps[row] = eps
    wcount[s] = c + 1
    if i == size - 1:
        _recompute(s, off, size, wphi, wz, wy, R, r, yy, Rzp, rz, Rzz, zphi, d)
    else:
        _add_sample(s, row, 1.0, wphi, wz, wy, R, r, yy, Rzp, rz, Rzz, zphi, d)


def _fit_stages(level, istate, fstate, s0, size0, R, r, yy, Rzp, rz, Rzz, fit_theta, fit_cov, fit_inv, work, d):
    """The shortest window's fit, each stage computed at most once per sample: level 1
    inverse and theta, 2 noise variance, 3 covariance. FIT_OK: -1 not yet, 0 none, 1 ok."""
    W, v, T, C = work
    if istate[FIT_OK] < 0:
        ok = _fit_inverse(s0, rz, Rzp, fit_theta, fit_inv, W, d)
        istate[FIT_OK] = 1 if ok else 0
        istate[FIT_LEVEL] = 1
    if istate[FIT_OK] != 1:
        return False
    if level >= 2 and istate[FIT_LEVEL] < 2:
        fstate[0] = _fit_noise(s0, size0, R, r, yy, fit_theta, v, d)
        istate[FIT_LEVEL] = 2
    if level >= 3 and istate[FIT_LEVEL] < 3:
        _fit_cov(s0, fstate[0], Rzz, fit_inv, fit_cov, T, C, d)
        istate[FIT_LEVEL] = 3
    return True


# the same function inlined at the one per-sample call and called at the rare events
_ensure_fit_inline = njit(cache=True, inline="always", error_model="numpy")(_fit_stages)
_ensure_fit = njit(cache=True, error_model="numpy")(_fit_stages)


@njit(cache=True, error_model="numpy", nogil=True)  # a reader thread may run meanwhile
def advance(u, y, start, state, zphi):
    """Advance from sample index ``start`` of the block (u, y); returns (next index, code).
    Mirrors ZoneTracker.update + ZoneDetector.update + the tile branch of step_zones.
    ``state``: the tuple ``CompiledZoneTracker.state_arrays``; ``zphi`` (``least_squares``):
    it holds R, r, R for Rzp, rz, Rzz, and the caller copies them back."""
    return _advance(u, y, start, state, zphi, state[6].shape[0])


@njit(cache=True, error_model="numpy", nogil=True)
def advance4(u, y, start, state, zphi):
    """``advance`` for models of 4 parameters (the presets' na = nb = 2), compiled for that
    size: the small loops unrolled. Compiled on first use, like ``advance``."""
    return _advance(u, y, start, state, zphi, 4)


def kernel_for(dim: int):
    """``advance4`` for 4 parameters, else ``advance``."""
    return advance4 if dim == 4 else advance


@njit(cache=True, inline="always", error_model="numpy")
def _advance(u, y, start, state, zphi, d):
    """The loop of ``advance`` for d parameters (a constant in ``advance4``)."""
    (icfg, fcfg, tests, fthr, istate, fstate, theta, P, u_hist, y_hist, aux, x_hist, xf_hist,
     yf_hist, uf_hist, raw, offsets, sizes, wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz,
     Rzz, fit_theta, fit_cov, fit_inv, tile_end, tile_theta, tile_cov) = state
    na, nb, nk, first = icfg[NA], icfg[NB], icfg[NK], icfg[FIRST]
    kind, prefilter, n_win, lags = icfg[KIND], icfg[PREFILTER], icfg[WINDOW], icfg[LAGS]
    nscales, ntests, cap = icfg[NSCALES], icfg[NTESTS], icfg[TILE_CAP]
    forget = fcfg[FORGET]
    phi = np.zeros(d)
    z = np.zeros(d)
    phi_w = np.zeros(d)
    g = np.zeros(d)
    h = np.zeros(d)
    wtheta = np.zeros(d)
    diff = np.zeros(d)
    xw = np.zeros(d)
    xs = np.zeros(d)
    xv_work = np.zeros(d)
    work = (np.zeros((d, 2 * d)), np.zeros(d), np.zeros((d, d)), np.zeros((d, d)))
    solve_work = np.zeros((d, d + 1))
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
                val = phi[na]
                if prefilter == 1:
                    val = val + _dot(aux, uf_hist, na)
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
                    yw = yk + _dot(aux, yf_hist, na)
                xv = _dot(aux, x_hist, na) + _dot(aux[na:], phi[na:], nb)
                xfv = xv
                if prefilter == 1:
                    xfv = xv + _dot(aux, xf_hist, na)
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
            _matvec(P, z, g, d)
            den = forget + _dot(phi_w, g, d)
            eps = yw - _dot(phi_w, theta, d)
            q = eps / den
            for a in range(d):
                theta[a] = theta[a] + g[a] * q
            if kind == 0:
                for a in range(d):
                    for b in range(d):
                        P[a, b] = (P[a, b] - (g[a] * g[b]) / den) / forget
            else:
                _vecmat(phi_w, P, h, d)
                for a in range(d):
                    for b in range(d):
                        P[a, b] = (P[a, b] - (g[a] * h[b]) / den) / forget
            # ---- windows
            for s in range(nscales):
                _window_update(s, offsets[s], sizes[s], wcount, wphi, wz, wy, weps,
                               R, r, yy, Rzp, rz, Rzz, phi_w, z, yw, eps, zphi, d)
            # ---- detector
            if wcount[0] >= size0:
                istate[FIT_OK] = -1
                # the fit stages the enabled tests use, once (the rare events add the covariance)
                fit_ok = icfg[FIT_NEED] > 0 and _ensure_fit_inline(
                    icfg[FIT_NEED], istate, fstate, 0, size0, R, r, yy, Rzp, rz, Rzz, fit_theta, fit_cov, fit_inv, work, d)
                failed = -1
                head = wcount[0] % size0  # ring index of the oldest sample of window 0
                have_eps = False
                for ti in range(ntests):
                    test = tests[ti]
                    ok = True
                    if (test == WHITENESS or test == MEAN) and not have_eps:
                        for t in range(size0 - head):
                            eps_t[t] = weps[off0 + head + t]
                        for t in range(head):
                            eps_t[size0 - head + t] = weps[off0 + t]
                        have_eps = True
                    if test == WHITENESS:
                        r0 = _dot(eps_t, eps_t, size0)
                        if r0 > 0:
                            for tau in range(1, lags + 1):
                                rt = _dot(eps_t[tau:], eps_t, size0 - tau)
                                if not (abs(rt) / r0 * sqrt_n0 <= fcfg[WHITE_Z]):
                                    ok = False
                                    break
                    elif test == MEAN:
                        acc = eps_t[0]
                        for t in range(1, size0):
                            acc += eps_t[t]
                        mean = acc / size0
                        dev = eps_t[0] - mean
                        acc = dev * dev
                        for t in range(1, size0):
                            dev = eps_t[t] - mean
                            acc += dev * dev
                        sd = np.sqrt(acc / (size0 - 1))
                        if sd <= 0:
                            for t in range(size0):
                                if eps_t[t] != 0.0:
                                    ok = False
                        else:
                            ok = sqrt_n0 * abs(mean) / sd <= fcfg[MEAN_Z]
                    elif test == ENERGY:
                        en = _ring_sumsq(weps, off0, head, size0)
                        if icfg[ENERGY_ABS] == 1:
                            ok = en < fcfg[ENERGY_THR]
                        else:
                            ok = fit_ok and en < fstate[0] * fcfg[ENERGY_FACTOR]
                    elif test == TRACE:
                        if icfg[TRACE_ABS] == 1:
                            thr = fcfg[TRACE_THR]
                        elif fit_ok:
                            thr = _trace(fit_inv, d)
                        else:
                            thr = -np.inf
                        ok = _trace(P, d) < thr
                    else:  # parameter
                        if not fit_ok:
                            ok = False
                        elif _statistic(theta, fit_theta, fstate[0], Rzp[0], Rzz[0], diff, xw, xs,
                                        solve_work, d) > fthr[0]:
                            ok = False
                        elif istate[STATE] == 1:
                            for s in range(1, nscales):
                                if wcount[s] >= sizes[s]:
                                    nv = _estimate(s, sizes[s], R, r, yy, Rzp, rz, wtheta, solve_work, xv_work, d)
                                    if (nv == -1.0 or _statistic(theta, wtheta, nv, Rzp[s], Rzz[s], diff, xw, xs,
                                                                 solve_work, d) > fthr[s]):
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
                      and _ensure_fit(3, istate, fstate, 0, size0, R, r, yy, Rzp, rz, Rzz,
                                      fit_theta, fit_cov, fit_inv, work, d)):
                    code = STUCK  # ZoneTracker.stuck: the reference refreshes the estimator
                if code != BLOCK_END:
                    _ensure_fit(3, istate, fstate, 0, size0, R, r, yy, Rzp, rz, Rzz,
                                fit_theta, fit_cov, fit_inv, work, d)
                elif istate[STATE] == 1 and (k + 1 - istate[TILE_ORIGIN]) % n_win == 0:
                    if _ensure_fit(3, istate, fstate, 0, size0, R, r, yy, Rzp, rz, Rzz,
                                   fit_theta, fit_cov, fit_inv, work, d):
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
