/* Stage 1's per-sample loop: estimator update (rls, iv/sriv/auto, els on its extended
   regressor, kalman as P + q I then the RLS update), moving-window sums and
   the enabled window tests, sample by sample, over a block of (u, y), on the numeric state of
   the ZoneTracker's flat arrays (fdi_audit/stage1/tracker.py). It returns at the first
   sample where something rare happens (the zone state changes, a zone is stuck for another
   4 N samples, the tile or trace buffer is full) or at the end of the block. With icfg[TRACE_EVERY]
   > 0 it also records the plots' trace every that many samples (an event's row at the start
   of the next call, after the tracker's zone logic).

   Every operation follows the frozen numpy oracle (tests/oracle: its ZoneTracker, MovingWindow,
   ZoneDetector and the estimators' *_step kernels, whose sums are those of its sequential.py), except
   the window fits: each full window keeps the inverse of its Z'Phi (and, for IV, of Z'Z) up to
   date by Sherman-Morrison rank-one updates, O(d^2) a sample, where the oracle inverts or
   solves, O(d^3); and the energy test reads a running sum of eps^2. Both are recomputed exactly
   (Gauss-Jordan, a sequential sum) with the window sums every `size` samples; an inverse also
   every SM_EXACT samples and after an update whose denominator is not finite or is small
   against its terms (a near-singular window), so rounding never accumulates for long. The
   results therefore equal the oracle's to rounding (not bit for bit), its decisions the same
   but for genuine near-ties; the estimator and the window sums are still the oracle's bit
   for bit, so no FMA contraction (-ffp-contract=off) or fast-math. No allocation, no BLAS, no
   Python: the caller (_stage1.c) checks every length once per call. Matrices are row-major,
   d x d. */
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t i64;
enum { BLOCK_END, CONVERGED, ENTERED, TILES_FULL, STUCK, TRACE_FULL };
enum { WHITENESS, MEAN, ENERGY, TRACE, PARAMETER };
enum { K, STATE, TILE_ORIGIN, RAW_COUNT, HAS_AUX, EVENT_K, FAILED, NTILES, FIT_OK, FIT_LEVEL, RESET_AT, NTRACE, TRACE_PENDING,
       QCOUNT, PREV_END };
enum { NA, NB, NK, FIRST, KIND, PREFILTER, WINDOW, LAGS, NSCALES, ENERGY_ABS, TRACE_ABS, NTESTS, TILE_CAP, FIT_NEED, NC, TRACE_EVERY,
       SPREAD };
enum { FORGET, WHITE_Z, MEAN_Z, ENERGY_THR, TRACE_THR, ENERGY_FACTOR, PROCESS_NOISE, QMED };
/* fstate: the N window fit's noise variance, kappa, then the spread's state (spread_update) */
enum { FS_NV, FS_KAPPA, FS_PREV };
#define QCAP 31  /* kappa: the median of the last QCAP spreads */
#define QMIN 3   /* ... once there are QMIN */
enum { KIND_RLS, KIND_IV, KIND_ELS, KIND_KALMAN };  /* icfg[KIND] */
#define DMAX 20  /* config.ModelConfig: na + nb <= 20 */
#define NCMAX 10  /* config.EstimatorConfig: els nc <= 10 */
/* every helper inlined, so the d = 4 copy of the loop has them unrolled (as numba's) */
#define INLINE static inline __attribute__((always_inline))

INLINE double dot(const double *a, const double *b, i64 n) {
    if (n == 0) return 0.0;
    double acc = a[0] * b[0];
    for (i64 i = 1; i < n; i++) acc += a[i] * b[i];
    return acc;
}

/* d = 4 (the presets' na = nb = 2): a row of a 4 x 4 matrix is one vector of 4 doubles (GCC's
   vector extensions: AVX2 in advance's avx2 clone, two SSE2 halves in its default one). Every
   element goes through the same operations in the same order as in the scalar loops beside,
   so the doubles are the same bit for bit: these are the loops' d = 4 form, not other code. */
typedef double v4 __attribute__((vector_size(32)));
/* a v4 passed by value changes the ABI without AVX: these helpers are all inlined, no ABI */
#pragma GCC diagnostic ignored "-Wpsabi"
#define UNROLL4 _Pragma("GCC unroll 4")  /* -O2 keeps these loops: their vectors spill */
#ifdef __clang__
#define SHUFFLE(a, b, i, j, k, l) __builtin_shufflevector(a, b, i, j, k, l)
#else
typedef long long v4i __attribute__((vector_size(32)));
#define SHUFFLE(a, b, i, j, k, l) __builtin_shuffle(a, b, (v4i){i, j, k, l})
#endif
INLINE v4 ld4(const double *p) { v4 x; memcpy(&x, p, sizeof x); return x; }
INLINE void st4(double *p, v4 x) { memcpy(p, &x, sizeof x); }
INLINE v4 bc4(double a) { return (v4){a, a, a, a}; }
/* the columns of the row-major 4 x 4 M */
INLINE void cols4(const double *M, v4 *c) {
    v4 r0 = ld4(M), r1 = ld4(M + 4), r2 = ld4(M + 8), r3 = ld4(M + 12);
    v4 t0 = SHUFFLE(r0, r1, 0, 4, 2, 6), t1 = SHUFFLE(r0, r1, 1, 5, 3, 7);
    v4 t2 = SHUFFLE(r2, r3, 0, 4, 2, 6), t3 = SHUFFLE(r2, r3, 1, 5, 3, 7);
    c[0] = SHUFFLE(t0, t2, 0, 1, 4, 5);
    c[1] = SHUFFLE(t1, t3, 0, 1, 4, 5);
    c[2] = SHUFFLE(t0, t2, 2, 3, 6, 7);
    c[3] = SHUFFLE(t1, t3, 2, 3, 6, 7);
}
/* A x and x' A of matvec and vecmat below, for d = 4 */
INLINE v4 matvec4(const double *A, const double *x) {
    v4 c[4];
    cols4(A, c);
    v4 acc = c[0] * bc4(x[0]);
    acc = acc + c[1] * bc4(x[1]);
    acc = acc + c[2] * bc4(x[2]);
    return acc + c[3] * bc4(x[3]);
}
/* dot(a, b, 4) of the products p = a b */
INLINE double hsum4(v4 p) { return ((p[0] + p[1]) + p[2]) + p[3]; }
INLINE v4 vecmat4(const double *x, const double *A) {
    v4 acc = bc4(x[0]) * ld4(A);
    acc = acc + bc4(x[1]) * ld4(A + 4);
    acc = acc + bc4(x[2]) * ld4(A + 8);
    return acc + bc4(x[3]) * ld4(A + 12);
}

INLINE void matvec(const double *A, const double *x, double *out, int d) {
    if (d == 4) { st4(out, matvec4(A, x)); return; }
    for (int i = 0; i < d; i++) {
        double acc = A[i * d] * x[0];
        for (int j = 1; j < d; j++) acc += A[i * d + j] * x[j];
        out[i] = acc;
    }
}

INLINE void vecmat(const double *x, const double *A, double *out, int d) {
    if (d == 4) { st4(out, vecmat4(x, A)); return; }
    for (int j = 0; j < d; j++) {
        double acc = x[0] * A[j];
        for (int i = 1; i < d; i++) acc += x[i] * A[i * d + j];
        out[j] = acc;
    }
}

/* out = A B, or A B' when bt */
INLINE void matmul(const double *A, const double *B, double *out, int d, int bt) {
    for (int i = 0; i < d; i++)
        for (int j = 0; j < d; j++) {
            double acc = A[i * d] * (bt ? B[j * d] : B[j]);
            for (int k = 1; k < d; k++) acc += A[i * d + k] * (bt ? B[j * d + k] : B[k * d + j]);
            out[i * d + j] = acc;
        }
}

INLINE double trace(const double *P, int d) {
    double acc = P[0];
    for (int i = 1; i < d; i++) acc += P[i * d + i];
    return acc;
}

INLINE int pivot(double *W, int c, int d, int cols) {
    int p = c;
    double best = fabs(W[c * cols + c]);
    if (!isnan(best))
        for (int i = c + 1; i < d; i++) {
            double v = fabs(W[i * cols + c]);
            if (isnan(v)) { p = i; break; }
            if (v > best) { best = v; p = i; }
        }
    double piv = W[p * cols + c];
    if (piv == 0.0 || !isfinite(piv)) return 0;
    if (p != c)
        for (int j = 0; j < cols; j++) {
            double t = W[c * cols + j];
            W[c * cols + j] = W[p * cols + j];
            W[p * cols + j] = t;
        }
    return 1;
}

INLINE int inverse(const double *M, double *out, int d) {
    double W[DMAX * 2 * DMAX];
    int cols = 2 * d;
    for (int i = 0; i < d; i++)
        for (int j = 0; j < d; j++) {
            W[i * cols + j] = M[i * d + j];
            W[i * cols + d + j] = i == j ? 1.0 : 0.0;
        }
    for (int c = 0; c < d; c++) {
        if (!pivot(W, c, d, cols)) return 0;
        double piv = W[c * cols + c];
        for (int j = 0; j < cols; j++) W[c * cols + j] = W[c * cols + j] / piv;
        for (int i = 0; i < d; i++)
            if (i != c) {
                double f = W[i * cols + c];
                for (int j = 0; j < cols; j++) W[i * cols + j] = W[i * cols + j] - f * W[c * cols + j];
            }
    }
    for (int i = 0; i < d; i++)
        for (int j = 0; j < d; j++) out[i * d + j] = W[i * cols + d + j];
    return 1;
}

INLINE double fit_noise(i64 size, const double *R, const double *r, double yy, const double *theta, int d) {
    if (d == 4) {  /* the lines below in registers */
        v4 th = ld4(theta);
        double rss = yy - hsum4((bc4(2.0) * th) * ld4(r)) + hsum4(vecmat4(theta, R) * th);
        if (rss < 0.0) rss = 0.0;
        return rss / (double)(size - 4);
    }
    double v[DMAX] = {0};  /* GCC cannot see that d >= 1 */
    double two_r = (2 * theta[0]) * r[0];
    for (int i = 1; i < d; i++) two_r += (2 * theta[i]) * r[i];
    vecmat(theta, R, v, d);
    double rss = yy - two_r + dot(v, theta, d);
    if (rss < 0.0) rss = 0.0;
    return rss / (double)(size - d);
}

INLINE void window_cov(double nv, const double *Rzz, const double *A, double *cov, int d) {
    double T[DMAX * DMAX], C[DMAX * DMAX];
    matmul(A, Rzz, T, d, 0);
    matmul(T, A, C, d, 1);
    for (int i = 0; i < d * d; i++) C[i] = nv * C[i];
    for (int i = 0; i < d; i++)
        for (int j = 0; j < d; j++) cov[i * d + j] = (C[i * d + j] + C[j * d + i]) / 2;
}

/* Sherman-Morrison: A (d x d) = inverse(M) becomes inverse(M + sign u v'); 0 (A then
   unusable) when the denominator 1 + sign v'A u is not finite or below SM_TOL of its terms: the
   update would amplify rounding by about their ratio (a window near singular). sym: v = u and A
   symmetric, kept so. */
#define SM_TOL 1e-6
/* every SM_EXACT samples of a ring the inverses are dropped and the next use inverts the sums
   exactly (Gauss-Jordan, a few % of the time): the updates' drift, which grows with the
   window's condition number, stays that of SM_EXACT steps (SRIV at 30 dB, cond(Z'Phi) ~ 5e5:
   window thetas 2e-10 from the oracle's, 2e-9 with a window's 150 steps) */
#define SM_EXACT 32
INLINE int sm_update(double *A, const double *u, const double *v, double sign, int d, const int sym) {
    if (d == 4) {  /* the loops below in registers */
        v4 au = sym ? vecmat4(u, A) : matvec4(A, u), va = sym ? au : vecmat4(v, A);
        double s = sign * hsum4(ld4(v) * au), den = 1.0 + s;
        if (!isfinite(den) || !(fabs(den) > SM_TOL * (1.0 + fabs(s)))) return 0;
        double f = sign / den;
        v4 g = au * bc4(f);
        UNROLL4
        for (int a = 0; a < 4; a++)
            st4(A + 4 * a, sym ? ld4(A + 4 * a) - bc4(f) * (bc4(au[a]) * au) : ld4(A + 4 * a) - bc4(g[a]) * va);
        return 1;
    }
    double Au[DMAX], vA[DMAX];
    if (sym) vecmat(u, A, Au, d);  /* A u, without a transpose: A is symmetric to the last bit */
    else {
        matvec(A, u, Au, d);
        vecmat(v, A, vA, d);
    }
    double s = sign * dot(v, Au, d), den = 1.0 + s;
    if (!isfinite(den) || !(fabs(den) > SM_TOL * (1.0 + fabs(s)))) return 0;
    double f = sign / den;
    for (int a = 0; a < d; a++)
        if (sym)  /* symmetric as A: Au[a] Au[b] commutes */
            for (int b = 0; b < d; b++) A[a * d + b] = A[a * d + b] - f * (Au[a] * Au[b]);
        else {
            double ga = Au[a] * f;
            for (int b = 0; b < d; b++) A[a * d + b] = A[a * d + b] - ga * vA[b];
        }
    return 1;
}

/* A = inverse(M) by Gauss-Jordan, symmetrised when sym (M symmetric): 1, or 0 if singular */
INLINE int exact_inverse(const double *M, double *A, int d, const int sym) {
    if (!inverse(M, A, d)) return 0;
    if (sym)
        for (int a = 0; a < d; a++)
            for (int b = a + 1; b < d; b++) A[b * d + a] = A[a * d + b] = (A[a * d + b] + A[b * d + a]) / 2;
    return 1;
}

/* the inverse A of M kept by window_update: exact when *ok is not 1 */
INLINE int have_inverse(const double *M, double *A, i64 *ok, int d, const int sym) {
    if (*ok != 1) *ok = exact_inverse(M, A, d, sym);
    return *ok == 1;
}

/* The parameter test's F statistic diff' Rzp' inv(Rzz) Rzp diff / (nv d), diff = theta - theta_w:
   diff' R diff for least squares (zphi), else w' inv(Rzz) w with w = Rzp diff; inf when nv is not
   positive or Rzz is singular */
INLINE double statistic(const double *theta, const double *theta_w, double nv, const double *Rzp,
                        const double *Rzz, double *Zinv, i64 *zok, int d, const int zphi) {
    if (!(nv > 0.0)) return INFINITY;
    if (d == 4) {  /* the lines below in registers */
        double diff4[4], w4[4];
        v4 dv = ld4(theta) - ld4(theta_w);
        st4(diff4, dv);
        v4 wv = zphi ? vecmat4(diff4, Rzp) : matvec4(Rzp, diff4);  /* Rzp = R is symmetric when zphi */
        if (zphi) return hsum4(wv * dv) / (nv * 4);
        if (!have_inverse(Rzz, Zinv, zok, 4, 1)) return INFINITY;
        st4(w4, wv);
        return hsum4(wv * vecmat4(w4, Zinv)) / (nv * 4);
    }
    double diff[DMAX], w[DMAX] = {0}, x[DMAX] = {0};  /* {0}: GCC cannot see that d >= 1 */
    for (int i = 0; i < d; i++) diff[i] = theta[i] - theta_w[i];
    if (zphi) vecmat(diff, Rzp, w, d);  /* Rzp = R, symmetric to the last bit */
    else matvec(Rzp, diff, w, d);
    if (zphi) return dot(w, diff, d) / (nv * d);
    if (!have_inverse(Rzz, Zinv, zok, d, 1)) return INFINITY;
    vecmat(w, Zinv, x, d);  /* Zinv w: Zinv is symmetric to the last bit */
    return dot(w, x, d) / (nv * d);
}

/* the oracle's MovingWindow.estimate: theta = inv(Rzp) rz; its noise variance, or -1 for None */
INLINE double estimate(i64 size, const double *R, const double *r, double yy, const double *Rzp,
                       const double *rz, double *Ainv, i64 *aok, double *theta, int d, const int zphi) {
    if (!have_inverse(Rzp, Ainv, aok, d, zphi)) return -1.0;
    matvec(Ainv, rz, theta, d);
    for (int i = 0; i < d; i++)
        if (!isfinite(theta[i])) return -1.0;
    return fit_noise(size, R, r, yy, theta, d);
}

/* the window sums with the row (p, q, yv) of Phi, Z, y added (sign 1) or removed (-1) */
INLINE void window_row(double *Rs, double *Rzps, double *Rzzs, double *rs, double *rzs, double *yys,
                       const double *p, const double *q, double yv, double sign, int d, const int zphi) {
    for (int a = 0; a < d; a++) {
        for (int b = a; b < d; b++) {
            Rs[b * d + a] = Rs[a * d + b] += sign * (p[a] * p[b]);
            if (!zphi) Rzzs[b * d + a] = Rzzs[a * d + b] += sign * (q[a] * q[b]);
        }
        if (!zphi)
            for (int b = 0; b < d; b++) Rzps[a * d + b] += sign * (q[a] * p[b]);
        rs[a] += (sign * p[a]) * yv;
        if (!zphi) rzs[a] += (sign * q[a]) * yv;
    }
    *yys += (sign * yv) * yv;
}

/* the window sums with the oldest row (op, oz, py) removed when old, then (p, q, yv) added */
INLINE void window_rows(double *Rs, double *Rzps, double *Rzzs, double *rs, double *rzs, double *yys,
                        int old, const double *op, const double *oz, double py,
                        const double *p, const double *q, double yv, int d, const int zphi) {
    if (d != 4) {
        if (old) window_row(Rs, Rzps, Rzzs, rs, rzs, yys, op, oz, py, -1.0, d, zphi);
        window_row(Rs, Rzps, Rzzs, rs, rzs, yys, p, q, yv, 1.0, d, zphi);
        return;
    }
    /* window_row's operations, each element in the same order (x + -1 y is x - y), by whole rows
       in one pass: R and Rzz are symmetric, and p[b] p[a] is p[a] p[b] */
    v4 pv = ld4(p), qv = ld4(q), opv = old ? ld4(op) : pv, ozv = old ? ld4(oz) : qv;
    UNROLL4
    for (int a = 0; a < 4; a++) {
        v4 R4 = ld4(Rs + 4 * a);
        if (old) R4 = R4 - bc4(op[a]) * opv;
        st4(Rs + 4 * a, R4 + bc4(p[a]) * pv);
        if (!zphi) {
            v4 Z4 = ld4(Rzzs + 4 * a), P4 = ld4(Rzps + 4 * a);
            if (old) { Z4 = Z4 - bc4(oz[a]) * ozv; P4 = P4 - bc4(oz[a]) * opv; }
            st4(Rzzs + 4 * a, Z4 + bc4(q[a]) * qv);
            st4(Rzps + 4 * a, P4 + bc4(q[a]) * pv);
        }
    }
    v4 r4 = ld4(rs);
    if (old) r4 = r4 - opv * bc4(py);
    st4(rs, r4 + pv * bc4(yv));
    if (!zphi) {
        v4 z4 = ld4(rzs);
        if (old) z4 = z4 - ozv * bc4(py);
        st4(rzs, z4 + qv * bc4(yv));
    }
    if (old) *yys -= py * py;
    *yys += yv * yv;
}

/* window_update's rank-one steps of every window's inverses (before window_update, which
   overwrites the oldest row): add the new row to all, then remove the oldest from all, so that
   the steps, each a chain of latency (a product, a sum, a division), are independent side by
   side. The flags: see window_update. */
INLINE void window_inverses(i64 nscales, const i64 *offsets, const i64 *sizes, const i64 *wcount, const i64 *wpos,
                            const double *wphi, const double *wz, double *Ainv, double *Zinv, i64 *aok, i64 *zok,
                            const double *phi, const double *z, int d, const int zphi) {
    for (i64 s = 0; s < nscales; s++) {
        i64 c = wcount[s], i = wpos[s], size = sizes[s];
        if (zphi || c < size) zok[s] = 0;
        if (c < size) aok[s] = 0;
        if (c < size || i == size - 1) continue;  /* filling, or recomputed exactly now */
        if (i % SM_EXACT == 0) aok[s] = zok[s] = 0;  /* the next use inverts the sums afresh */
        if (aok[s] == 1) aok[s] = sm_update(Ainv + s * d * d, z, phi, 1.0, d, zphi);
        if (zok[s] == 1) zok[s] = sm_update(Zinv + s * d * d, z, z, 1.0, d, 1);
    }
    for (i64 s = 0; s < nscales; s++) {
        i64 c = wcount[s], i = wpos[s], size = sizes[s], row = offsets[s] + i;
        if (c < size || i == size - 1) continue;
        const double *op = wphi + row * d, *oz = wz + row * d;
        if (aok[s] == 1) aok[s] = sm_update(Ainv + s * d * d, oz, op, -1.0, d, zphi);
        if (zok[s] == 1) zok[s] = sm_update(Zinv + s * d * d, oz, oz, -1.0, d, 1);
    }
}

/* the oracle's MovingWindow.update of window s; zphi (a constant where this is inlined): z is phi in every
   sample, so Rzp, rz, Rzz are R, r, R and only those are kept. R and Rzz are symmetric (their
   upper triangle computed, mirrored: the same doubles, a product commutes). Besides the sums:
   esum[s] = sum eps^2, and, while the window is full, Ainv (inverse of Rzp, valid when
   aok[s] == 1) and for IV Zinv (of Rzz, zok[s]), by rank-one updates (add the new row, then
   remove the oldest: the window of size + 1 rows between is the better conditioned). A window
   becomes full at i == size - 1, where everything is recomputed exactly, so a window Python
   clears (count 0) needs no notice: its flags drop to 0 while it fills. A flag at 0 (a failed
   update, a singular window, SM_EXACT) makes the next use invert the sums exactly. */
INLINE void window_update(
        int s, i64 off, i64 size, i64 *wcount, double *wphi, double *wz, double *wy, double *weps,
        double *R, double *r, double *yy, double *Rzp, double *rz, double *Rzz, double *Ainv, double *Zinv,
        i64 *aok, i64 *zok, double *esum, i64 *wpos, const double *phi,
        const double *z, double yv, double eps, int d, const int zphi) {
    i64 c = wcount[s], i = wpos[s], row = off + i;  /* i = c % size */
    wpos[s] = i + 1 == size ? 0 : i + 1;
    double *Rs = R + s * d * d, *Rzps = Rzp + s * d * d, *Rzzs = Rzz + s * d * d;
    double *rs = r + s * d, *rzs = rz + s * d, *As = Ainv + s * d * d, *Zs = Zinv + s * d * d;
    if (i != size - 1) {  /* else the sums are recomputed below, overwriting any update */
        const double *op = wphi + row * d, *oz = wz + row * d;  /* the oldest row, when full */
        double py = wy[row];
        if (c >= size) {
            double pe = weps[row];
            esum[s] += -1.0 * (pe * pe);
        }
        window_rows(Rs, Rzps, Rzzs, rs, rzs, yy + s, c >= size, op, oz, py, phi, z, yv, d, zphi);
        esum[s] += eps * eps;
    }
    for (int a = 0; a < d; a++) {
        wphi[row * d + a] = phi[a];
        wz[row * d + a] = z[a];
    }
    wy[row] = yv;
    weps[row] = eps;
    wcount[s] = c + 1;
    if (i == size - 1) {
        /* each sum in time order (the ring starts at off now), the sums interleaved */
        const double *p0 = wphi + off * d, *z0 = wz + off * d;
        double ayy = wy[off] * wy[off], ae = weps[off] * weps[off];
        if (d == 4) {  /* the loops below by whole rows (window_row's) */
            v4 aR[4], aZP[4], aZZ[4], pv = ld4(p0), zv = ld4(z0), yv0 = bc4(wy[off]);
            UNROLL4
            for (int a = 0; a < 4; a++) {
                aR[a] = bc4(p0[a]) * pv;
                if (!zphi) { aZZ[a] = bc4(z0[a]) * zv; aZP[a] = bc4(z0[a]) * pv; }
            }
            v4 ar = pv * yv0, az = zv * yv0;
            for (i64 t = off + 1; t < off + size; t++) {
                const double *pt = wphi + t * 4, *zt = wz + t * 4;
                v4 pt4 = ld4(pt), zt4 = ld4(zt), yt = bc4(wy[t]);
                UNROLL4
                for (int a = 0; a < 4; a++) {
                    aR[a] = aR[a] + bc4(pt[a]) * pt4;
                    if (!zphi) {
                        aZZ[a] = aZZ[a] + bc4(zt[a]) * zt4;
                        aZP[a] = aZP[a] + bc4(zt[a]) * pt4;
                    }
                }
                ar = ar + pt4 * yt;
                if (!zphi) az = az + zt4 * yt;
                ayy += wy[t] * wy[t];
                ae += weps[t] * weps[t];
            }
            UNROLL4
            for (int a = 0; a < 4; a++) {
                st4(Rs + 4 * a, aR[a]);
                if (!zphi) { st4(Rzzs + 4 * a, aZZ[a]); st4(Rzps + 4 * a, aZP[a]); }
            }
            st4(rs, ar);
            if (!zphi) st4(rzs, az);
        } else {
        double aR[DMAX * DMAX], aZP[DMAX * DMAX], aZZ[DMAX * DMAX], ar[DMAX], az[DMAX];
        for (int a = 0; a < d; a++) {
            for (int b = a; b < d; b++) {
                aR[a * d + b] = p0[a] * p0[b];
                if (!zphi) aZZ[a * d + b] = z0[a] * z0[b];
            }
            if (!zphi)
                for (int b = 0; b < d; b++) aZP[a * d + b] = z0[a] * p0[b];
            ar[a] = p0[a] * wy[off];
            if (!zphi) az[a] = z0[a] * wy[off];
        }
        for (i64 t = off + 1; t < off + size; t++) {
            const double *pt = wphi + t * d, *zt = wz + t * d;
            for (int a = 0; a < d; a++) {
                for (int b = a; b < d; b++) {
                    aR[a * d + b] += pt[a] * pt[b];
                    if (!zphi) aZZ[a * d + b] += zt[a] * zt[b];
                }
                if (!zphi)
                    for (int b = 0; b < d; b++) aZP[a * d + b] += zt[a] * pt[b];
                ar[a] += pt[a] * wy[t];
                if (!zphi) az[a] += zt[a] * wy[t];
            }
            ayy += wy[t] * wy[t];
            ae += weps[t] * weps[t];
        }
        for (int a = 0; a < d; a++) {
            for (int b = a; b < d; b++) {
                Rs[b * d + a] = Rs[a * d + b] = aR[a * d + b];
                if (!zphi) Rzzs[b * d + a] = Rzzs[a * d + b] = aZZ[a * d + b];
            }
            if (!zphi)
                for (int b = 0; b < d; b++) Rzps[a * d + b] = aZP[a * d + b];
            rs[a] = ar[a];
            if (!zphi) rzs[a] = az[a];
        }
        }
        yy[s] = ayy;
        esum[s] = ae;
        aok[s] = exact_inverse(Rzps, As, d, zphi);
        if (!zphi) zok[s] = exact_inverse(Rzzs, Zs, d, 1);
    }
}

typedef struct {
    i64 *istate; double *fstate; i64 size0; double *R, *r, *yy, *Rzp, *rz, *Rzz;
    double *fit_theta, *fit_cov, *fit_inv, *Ainv; i64 *aok; int d, zphi;
} Fit;

/* window 0's fit up to level 1 (theta, inv(Rzp) in fit_inv), 2 (its noise variance in
   fstate[0]), 3 (its covariance); 0 if Rzp is singular or theta not finite */
INLINE int ensure_fit(int level, Fit *f) {
    i64 *st = f->istate;
    int d = f->d;
    if (st[FIT_OK] < 0) {
        int ok = have_inverse(f->Rzp, f->Ainv, f->aok, d, f->zphi);
        if (ok) {
            memcpy(f->fit_inv, f->Ainv, (size_t)(d * d) * sizeof(double));
            matvec(f->Ainv, f->rz, f->fit_theta, d);
            for (int i = 0; i < d; i++)
                if (!isfinite(f->fit_theta[i])) ok = 0;
        }
        st[FIT_OK] = ok;
        st[FIT_LEVEL] = 1;
    }
    if (st[FIT_OK] != 1) return 0;
    if (level >= 2 && st[FIT_LEVEL] < 2) {
        f->fstate[0] = fit_noise(f->size0, f->R, f->r, f->yy[0], f->fit_theta, d);
        st[FIT_LEVEL] = 2;
    }
    if (level >= 3 && st[FIT_LEVEL] < 3) {
        window_cov(f->fstate[0], f->Rzz, f->fit_inv, f->fit_cov, d);
        st[FIT_LEVEL] = 3;
    }
    return 1;
}

/* The spread of the window estimates (``[detection] spread = "tiles"``). Every N samples while
   the window is full (whatever the zones), the fit theta_w (d,), cov (d, d) against the one N
   samples before (disjoint windows of one regression; the tracker forgets it when it clears
   the windows): q = diff' inv(cov + cov_prev) diff / d, about 1 on average when the formula's
   covariances are honest, and far from it when the residuals are coloured or the model does
   not fit (the formula assumes white residuals around an exact ARX model). kappa = an upper
   confidence bound of the median of the last QCAP q over the median of chi2(d) / d, once there
   are QMIN: a median, so the few q that straddle a change do not move it; never below 1, a
   window is not trusted beyond its formula (from a few spreads kappa fell to 0.2 and the test
   fired on noise). The start-up zone waits for it. The parameter test's thresholds are scaled
   by kappa; the tiles keep the formula's covariance (stage 2 learns each cluster's spread). */
INLINE void spread_update(i64 *istate, double *fstate, double qmed, const double *theta_w,
                          const double *cov, i64 k, i64 n_win, int d) {
    double *prev_theta = fstate + FS_PREV, *prev_cov = prev_theta + d, *ring = prev_cov + d * d;
    if (istate[PREV_END] == k + 1 - n_win) {
        double S[DMAX * DMAX], Sinv[DMAX * DMAX], diff[DMAX], w[DMAX];
        for (int i = 0; i < d * d; i++) S[i] = cov[i] + prev_cov[i];
        for (int i = 0; i < d; i++) diff[i] = theta_w[i] - prev_theta[i];
        if (exact_inverse(S, Sinv, d, 1)) {
            matvec(Sinv, diff, w, d);
            double q = dot(diff, w, d) / d;
            if (isfinite(q) && q >= 0.0) {
                i64 c = istate[QCOUNT], m = c + 1 < QCAP ? c + 1 : QCAP;
                ring[c % QCAP] = q;
                istate[QCOUNT] = c + 1;
                if (c + 1 >= QMIN) {
                    double sorted[QCAP];
                    for (i64 i = 0; i < m; i++) {  /* insertion sort of at most QCAP */
                        i64 j = i;
                        for (; j > 0 && sorted[j - 1] > ring[i]; j--) sorted[j] = sorted[j - 1];
                        sorted[j] = ring[i];
                    }
                    /* an upper confidence bound of the median (about 84 %, distribution-free):
                       the order statistic of rank m / 2 + sqrt(m) / 2, so few spreads err wide */
                    i64 rank = (i64)ceil(0.5 * (double)m + 0.5 * sqrt((double)m));
                    double kappa = sorted[(rank < m ? rank : m) - 1] / qmed;
                    fstate[FS_KAPPA] = kappa < 1.0 ? 1.0 : kappa > 1e6 ? 1e6 : kappa;
                }
            }
        }
    }
    memcpy(prev_theta, theta_w, (size_t)d * sizeof(double));
    memcpy(prev_cov, cov, (size_t)(d * d) * sizeof(double));
    istate[PREV_END] = k + 1;
}

/* The state arrays (ZoneTracker.arrays) and their lengths. */
typedef struct {
    const i64 *icfg; const double *fcfg; const i64 *tests; const double *fthr;
    i64 *istate; double *fstate; double *theta, *P;
    double *u_hist; i64 nu; double *y_hist; i64 ny;
    const double *aux; double *x_hist, *xf_hist, *yf_hist, *uf_hist; i64 nuf;
    double *theta_ext, *P_ext, *resid;  /* ELS: [a, b, c] (d + nc,), (d + nc)^2, e^(t-1..t-nc) */
    double *raw; i64 raw_size;  /* (raw_size, 2): (y, u) */
    const i64 *offsets, *sizes; i64 *wcount;
    double *wphi, *wz, *wy, *weps, *R, *r, *yy, *Rzp, *rz, *Rzz;
    double *fit_theta, *fit_cov, *fit_inv; i64 *tile_end; double *tile_theta, *tile_cov;
    i64 *trace_k; double *trace_val; i64 trace_cap;  /* (trace_cap,), (trace_cap, d + 3) */
    double *Ainv, *Zinv; i64 *aok, *zok; double *esum;  /* window_update's, per window */
    i64 *wpos;  /* work: nscales i64, wcount % sizes (a division a sample costs more than the sums) */
} State;

/* Append the trace row of sample k (theta, window energy, parameter statistic, converged) */
INLINE void record_trace(const State *st, Fit *fit, i64 k, int d) {
    i64 *istate = st->istate, size0 = st->sizes[0], nt = istate[NTRACE];
    double *row = st->trace_val + nt * (d + 3), energy = NAN, stat = NAN;
    memcpy(row, st->theta, d * sizeof(double));
    if (st->wcount[0] >= size0) {
        energy = st->esum[0];
        if (ensure_fit(2, fit))
            stat = statistic(st->theta, st->fit_theta, st->fstate[0], fit->Rzp, fit->Rzz, st->Zinv, st->zok, d, fit->zphi)
                   / st->fstate[FS_KAPPA];
    }
    row[d] = energy;
    row[d + 1] = stat;
    row[d + 2] = (double)istate[STATE];
    st->trace_k[nt] = k;
    istate[NTRACE] = nt + 1;
}

/* Advance from sample index start of (u, y) (n samples each); returns the next index and sets
   *code_out (BLOCK_END at the end of the block). eps_t: sizes[0] doubles of work. zphi (a
   constant where this is inlined): z is phi in every sample, and the caller passes R, r, R for
   Rzp, rz, Rzz. d is a constant in the d = 4 copy. */
INLINE i64 advance_impl(const double *u, const double *y, i64 n, i64 start, const State *st, double *eps_t,
                        int d, i64 *code_out, const int zphi) {
    const i64 *icfg = st->icfg, *tests = st->tests, *offsets = st->offsets, *sizes = st->sizes;
    const double *fcfg = st->fcfg, *fthr = st->fthr, *aux = st->aux;
    i64 *istate = st->istate, *wcount = st->wcount, *tile_end = st->tile_end;
    i64 nu = st->nu, ny = st->ny, nuf = st->nuf, raw_size = st->raw_size;
    double *fstate = st->fstate, *theta = st->theta, *P = st->P, *u_hist = st->u_hist, *y_hist = st->y_hist;
    double *x_hist = st->x_hist, *xf_hist = st->xf_hist, *yf_hist = st->yf_hist, *uf_hist = st->uf_hist;
    double *raw = st->raw, *wphi = st->wphi, *wz = st->wz, *wy = st->wy, *weps = st->weps;
    double *R = st->R, *r = st->r, *yy = st->yy, *Rzp = st->Rzp, *rz = st->rz, *Rzz = st->Rzz;
    double *fit_theta = st->fit_theta, *fit_cov = st->fit_cov, *fit_inv = st->fit_inv;
    double *theta_ext = st->theta_ext, *P_ext = st->P_ext, *resid = st->resid;
    double *tile_theta = st->tile_theta, *tile_cov = st->tile_cov;
    i64 every = icfg[TRACE_EVERY];
    double *Ainv = st->Ainv, *Zinv = st->Zinv, *esum = st->esum;
    i64 *aok = st->aok, *zok = st->zok, *wpos = st->wpos;
    i64 na = icfg[NA], nb = icfg[NB], nk = icfg[NK], first = icfg[FIRST];
    i64 kind = icfg[KIND], prefilter = icfg[PREFILTER], n_win = icfg[WINDOW], lags = icfg[LAGS];
    i64 nscales = icfg[NSCALES], ntests = icfg[NTESTS], cap = icfg[TILE_CAP];
    double forget = fcfg[FORGET], process_noise = fcfg[PROCESS_NOISE];
    i64 nc = icfg[NC];
    int de = d + (int)nc;
    double phi_e[DMAX + NCMAX], g_e[DMAX + NCMAX];
    double phi[DMAX], z[DMAX], phi_w[DMAX], g[DMAX], h[DMAX], wtheta[DMAX];
    i64 size0 = sizes[0], off0 = offsets[0];
    double sqrt_n0 = sqrt((double)size0);
    Fit fit = {istate, fstate, size0, R, r, yy, Rzp, rz, Rzz, fit_theta, fit_cov, fit_inv, Ainv, aok, d, zphi};
    if (istate[TRACE_PENDING] == 1) {  /* the row of the last call's event */
        istate[TRACE_PENDING] = 0;
        record_trace(st, &fit, istate[EVENT_K], d);
        if (istate[NTRACE] >= st->trace_cap) {
            *code_out = TRACE_FULL;
            return start;
        }
    }
    /* the rings' positions and the tile phase, counted instead of divided per sample */
    for (i64 s = 0; s < nscales; s++) wpos[s] = wcount[s] % sizes[s];
    i64 rpos = istate[RAW_COUNT] % raw_size;
    i64 tphase = (istate[K] + 1 - istate[TILE_ORIGIN]) % n_win;  /* (k + 1 - TILE_ORIGIN) % N */
    if (tphase < 0) tphase += n_win;
    for (i64 idx = start; idx < n; idx++, rpos = rpos + 1 == raw_size ? 0 : rpos + 1,
                                      tphase = tphase + 1 == n_win ? 0 : tphase + 1) {
        double uk = u[idx], yk = y[idx];
        i64 k = istate[K];
        for (i64 j = nu - 1; j > 0; j--) u_hist[j] = u_hist[j - 1];
        u_hist[0] = uk;
        i64 rc = istate[RAW_COUNT];
        raw[rpos * 2] = yk;
        raw[rpos * 2 + 1] = uk;
        istate[RAW_COUNT] = rc + 1;
        i64 code = BLOCK_END;
        if (k >= first) {
            for (i64 j = 0; j < na; j++) phi[j] = y_hist[j];
            for (i64 j = 0; j < nb; j++) phi[na + j] = u_hist[nk + j];
            double yw = yk;
            if (kind == KIND_ELS) {  /* the oracle's ELS: rls_step on [phi, e^], P its (d, d) block */
                for (int j = 0; j < d; j++) { phi_w[j] = phi[j]; z[j] = phi[j]; phi_e[j] = phi[j]; }
                for (i64 j = 0; j < nc; j++) phi_e[d + j] = resid[j];
                yw = yk - dot(theta_ext + d, resid, nc);
            } else if (kind == KIND_IV && istate[HAS_AUX] == 1) {
                double val = phi[na];
                if (prefilter == 1) val = val + dot(aux, uf_hist, na);
                for (i64 j = nuf - 1; j > 0; j--) uf_hist[j] = uf_hist[j - 1];
                if (nuf > 0) uf_hist[0] = val;
                if (prefilter == 1) {
                    for (i64 j = 0; j < na; j++) phi_w[j] = yf_hist[j];
                    for (i64 j = 0; j < nb; j++) phi_w[na + j] = uf_hist[j];
                } else
                    for (int j = 0; j < d; j++) phi_w[j] = phi[j];
                for (i64 j = 0; j < na; j++) z[j] = xf_hist[j];
                for (i64 j = 0; j < nb; j++) z[na + j] = prefilter == 1 ? uf_hist[j] : phi[na + j];
                if (prefilter == 1) yw = yk + dot(aux, yf_hist, na);
                double xv = dot(aux, x_hist, na) + dot(aux + na, phi + na, nb);
                double xfv = xv;
                if (prefilter == 1) xfv = xv + dot(aux, xf_hist, na);
                for (i64 j = na - 1; j > 0; j--) {
                    xf_hist[j] = xf_hist[j - 1];
                    x_hist[j] = x_hist[j - 1];
                    yf_hist[j] = yf_hist[j - 1];
                }
                if (na > 0) { xf_hist[0] = xfv; x_hist[0] = xv; yf_hist[0] = yw; }
            } else
                for (int j = 0; j < d; j++) { phi_w[j] = phi[j]; z[j] = phi[j]; }
            double eps;
            if (kind == KIND_ELS) {
                matvec(P_ext, phi_e, g_e, de);
                double den = forget + dot(phi_e, g_e, de);
                eps = yk - dot(phi_e, theta_ext, de);
                double q = eps / den;
                for (int a = 0; a < de; a++) theta_ext[a] = theta_ext[a] + g_e[a] * q;
                if (forget == 1.0)
                    for (int a = 0; a < de; a++)
                        for (int b = 0; b < de; b++) P_ext[a * de + b] = P_ext[a * de + b] - (g_e[a] * g_e[b]) / den;
                else
                    for (int a = 0; a < de; a++)
                        for (int b = 0; b < de; b++)
                            P_ext[a * de + b] = (P_ext[a * de + b] - (g_e[a] * g_e[b]) / den) / forget;
                double post = yk - dot(phi_e, theta_ext, de);
                for (i64 j = nc - 1; j > 0; j--) resid[j] = resid[j - 1];
                if (nc > 0) resid[0] = post;
                for (int a = 0; a < d; a++) {
                    theta[a] = theta_ext[a];
                    for (int b = 0; b < d; b++) P[a * d + b] = P_ext[a * de + b];
                }
            } else {
                /* kalman (filterpy, F = I, R = 1): the prediction P + q I, then the RLS update
                   (the oracle's filterpy Joseph form rounds differently) */
                if (kind == KIND_KALMAN)
                    for (int a = 0; a < d; a++) P[a * d + a] = P[a * d + a] + process_noise;
                matvec(P, z, g, d);
                double den = forget + dot(phi_w, g, d);
                eps = yw - dot(phi_w, theta, d);
                double q = eps / den;
                for (int a = 0; a < d; a++) theta[a] = theta[a] + g[a] * q;
                if (kind != KIND_IV)
                    for (int a = 0; a < d; a++) h[a] = g[a];
                else
                    vecmat(phi_w, P, h, d);
                if (forget == 1.0 && d == 4) {  /* the loop below by whole rows */
                    v4 hv = ld4(h), dv = bc4(den);
                    UNROLL4
                    for (int a = 0; a < 4; a++) st4(P + 4 * a, ld4(P + 4 * a) - (bc4(g[a]) * hv) / dv);
                } else if (forget == 1.0)  /* x / 1.0 is x: the oracle's doubles, without 16 divisions */
                    for (int a = 0; a < d; a++)
                        for (int b = 0; b < d; b++) P[a * d + b] = P[a * d + b] - (g[a] * h[b]) / den;
                else
                    for (int a = 0; a < d; a++)
                        for (int b = 0; b < d; b++) P[a * d + b] = (P[a * d + b] - (g[a] * h[b]) / den) / forget;
            }
            window_inverses(nscales, offsets, sizes, wcount, wpos, wphi, wz, Ainv, Zinv, aok, zok, phi_w, z, d, zphi);
            for (int s = 0; s < nscales; s++)
                window_update(s, offsets[s], sizes[s], wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz, Rzz,
                              Ainv, Zinv, aok, zok, esum, wpos, phi_w, z, yw, eps, d, zphi);
            if (wcount[0] >= size0) {
                istate[FIT_OK] = -1;
                int fit_ok = icfg[FIT_NEED] > 0 && ensure_fit((int)icfg[FIT_NEED], &fit);
                i64 failed = -1, head = wpos[0];
                double kappa = fstate[FS_KAPPA];
                int have_eps = 0;
                for (i64 ti = 0; ti < ntests; ti++) {
                    i64 test = tests[ti];
                    int ok = 1;
                    if ((test == WHITENESS || test == MEAN) && !have_eps) {
                        for (i64 t = 0; t < size0 - head; t++) eps_t[t] = weps[off0 + head + t];
                        for (i64 t = 0; t < head; t++) eps_t[size0 - head + t] = weps[off0 + t];
                        have_eps = 1;
                    }
                    if (test == WHITENESS) {
                        double r0 = dot(eps_t, eps_t, size0);
                        if (r0 > 0)
                            for (i64 tau = 1; tau <= lags; tau++) {
                                double rt = dot(eps_t + tau, eps_t, size0 - tau);
                                if (!(fabs(rt) / r0 * sqrt_n0 <= fcfg[WHITE_Z])) { ok = 0; break; }
                            }
                    } else if (test == MEAN) {
                        double acc = eps_t[0];
                        for (i64 t = 1; t < size0; t++) acc += eps_t[t];
                        double mean = acc / size0, dev = eps_t[0] - mean;
                        acc = dev * dev;
                        for (i64 t = 1; t < size0; t++) { dev = eps_t[t] - mean; acc += dev * dev; }
                        double sd = sqrt(acc / (size0 - 1));
                        if (sd <= 0) {
                            for (i64 t = 0; t < size0; t++) if (eps_t[t] != 0.0) ok = 0;
                        } else
                            ok = sqrt_n0 * fabs(mean) / sd <= fcfg[MEAN_Z];
                    } else if (test == ENERGY) {
                        double en = esum[0];
                        if (icfg[ENERGY_ABS] == 1) ok = en < fcfg[ENERGY_THR];
                        else ok = fit_ok && en < fstate[0] * fcfg[ENERGY_FACTOR];
                    } else if (test == TRACE) {
                        double thr;
                        if (icfg[TRACE_ABS] == 1) thr = fcfg[TRACE_THR];
                        else if (fit_ok) thr = trace(fit_inv, d);
                        else thr = -INFINITY;
                        /* the paper's rule: it gates the end of a zone only, a residual test opens
                           one (an IV estimate's P can jump for a sample right after converging) */
                        ok = istate[STATE] == 1 || trace(P, d) < thr;
                    } else {
                        if (!fit_ok) ok = 0;
                        else if (statistic(theta, fit_theta, fstate[0], Rzp, Rzz, Zinv, zok, d, zphi) > fthr[0] * kappa) ok = 0;
                        else if (istate[STATE] == 1)
                            for (i64 s = 1; s < nscales; s++)  /* once it holds only samples since the reset */
                                if (wcount[s] >= sizes[s] && k - istate[RESET_AT] >= sizes[s]) {
                                    i64 dd = s * d * d;
                                    double nv = estimate(sizes[s], R + dd, r + s * d, yy[s], Rzp + dd, rz + s * d,
                                                         Ainv + dd, aok + s, wtheta, d, zphi);
                                    if (nv == -1.0 || statistic(theta, wtheta, nv, Rzp + dd, Rzz + dd, Zinv + dd,
                                                                zok + s, d, zphi) > fthr[s] * kappa) {
                                        ok = 0;
                                        break;
                                    }
                                }
                    }
                    if (!ok) { failed = ti; break; }
                }
                if (icfg[SPREAD] == 1 && (istate[PREV_END] < 0 || k + 1 - istate[PREV_END] >= n_win) &&
                    ensure_fit(3, &fit))
                    spread_update(istate, fstate, fcfg[QMED], fit_theta, fit_cov, k, n_win, d);
                if (istate[STATE] == 0 && failed < 0 && (icfg[SPREAD] == 0 || istate[QCOUNT] >= QMIN)) {
                    istate[STATE] = 1;
                    code = CONVERGED;
                } else if (istate[STATE] == 1 && failed >= 0) {
                    istate[STATE] = 0;
                    istate[FAILED] = failed;
                    code = ENTERED;
                } else if (istate[STATE] == 0 && k + 1 > istate[RESET_AT] + n_win &&
                           (k + 1 - istate[RESET_AT]) % (4 * n_win) == 0 && ensure_fit(3, &fit)) {
                    code = STUCK;
                }
                if (code != BLOCK_END) {
                    ensure_fit(3, &fit);
                } else if (istate[STATE] == 1 && tphase == 0) {
                    if (ensure_fit(3, &fit)) {
                        i64 nt = istate[NTILES];
                        tile_end[nt] = k + 1;
                        memcpy(tile_theta + nt * d, fit_theta, d * sizeof(double));
                        memcpy(tile_cov + nt * d * d, fit_cov, d * d * sizeof(double));
                        istate[NTILES] = nt + 1;
                        if (nt + 1 >= cap) code = TILES_FULL;
                    }
                }
            } else
                istate[FIT_OK] = 0;
            /* the plots' trace row of sample k; at an event, after the tracker's zone logic (it may
               reset the covariance, clear the windows or move theta): at the next call's start */
            if (every > 0 && k % every == 0) {
                if (code == BLOCK_END || code == TILES_FULL) {
                    record_trace(st, &fit, k, d);
                    if (istate[NTRACE] >= st->trace_cap && code == BLOCK_END) code = TRACE_FULL;
                } else
                    istate[TRACE_PENDING] = 1;
            }
        }
        for (i64 j = ny - 1; j > 0; j--) y_hist[j] = y_hist[j - 1];
        y_hist[0] = yk;
        istate[K] = k + 1;
        if (code != BLOCK_END) {
            istate[EVENT_K] = k;
            *code_out = code;
            return idx + 1;
        }
    }
    *code_out = BLOCK_END;
    return n;
}


/* stage1.advance: the d = 4 copy (the presets' na = nb = 2) has its small loops unrolled and
   its rows in vectors (v4). Cloned: AVX2 where the CPU has it (chosen when the module loads),
   SSE2 elsewhere, so one build serves every x86-64 machine (never -march=native: a venv may be
   shared by different machines); the doubles are the same in both. */
#if defined(__x86_64__) && defined(__GNUC__)
__attribute__((target_clones("avx2", "default")))
#endif
static i64 advance(const double *u, const double *y, i64 n, i64 start, const State *st, double *eps_t,
                   int d, i64 *code_out, int zphi) {
    if (d == 4)
        return zphi ? advance_impl(u, y, n, start, st, eps_t, 4, code_out, 1)
                    : advance_impl(u, y, n, start, st, eps_t, 4, code_out, 0);
    return zphi ? advance_impl(u, y, n, start, st, eps_t, d, code_out, 1)
                : advance_impl(u, y, n, start, st, eps_t, d, code_out, 0);
}

/* a[:n] and b[:n] hold the same doubles, bit for bit (a nan is never the same) */
static int same_bits(const double *a, const double *b, i64 n) {
    for (i64 i = 0; i < n; i++)
        if (!(a[i] == b[i] && signbit(a[i]) == signbit(b[i]))) return 0;
    return 1;
}

/* True when z is phi in every sample of the windows and will be in this call (least squares,
   ELS, kalman, or IV before its auxiliary model, which only Python sets between calls): then Rzp = Rzz = R
   and rz = r bit for bit, and the loop may keep one set of sums. total: the window rows. */
static int least_squares(const State *st, i64 total, i64 scales, int d) {
    i64 dd = scales * d * d;
    return (st->icfg[KIND] != KIND_IV || st->istate[HAS_AUX] == 0) && same_bits(st->wz, st->wphi, total * d) &&
           same_bits(st->Rzp, st->R, dd) && same_bits(st->Rzz, st->R, dd) && same_bits(st->rz, st->r, scales * d);
}

/* advance on one set of sums when least_squares holds (copied into Rzp, rz, Rzz after) */
static i64 advance_state(const double *u, const double *y, i64 n, i64 start, State *st, double *eps_t,
                         i64 total, i64 scales, int d, i64 *code_out) {
    if (!least_squares(st, total, scales, d)) return advance(u, y, n, start, st, eps_t, d, code_out, 0);
    State one = *st;
    one.Rzp = one.Rzz = st->R;
    one.rz = st->r;
    i64 next = advance(u, y, n, start, &one, eps_t, d, code_out, 1);
    size_t dd = (size_t)(scales * d * d) * sizeof(double);
    memcpy(st->Rzp, st->R, dd);
    memcpy(st->Rzz, st->R, dd);
    memcpy(st->rz, st->r, (size_t)(scales * d) * sizeof(double));
    return next;
}
