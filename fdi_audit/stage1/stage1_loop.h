/* Stage 1's per-sample loop: estimator update (rls, iv/sriv/auto, els on its extended
   regressor, kalman as P + q I then the RLS update), moving-window sums and
   the enabled window tests, sample by sample, over a block of (u, y), on the numeric state of
   a ZoneTracker packed into flat arrays (fdi_audit/kernel/tracker.py). It returns at the first
   sample where something rare happens (the zone state changes, a zone is stuck for another
   4 N samples, the tile or trace buffer is full) or at the end of the block. With icfg[TRACE_EVERY]
   > 0 it also records the plots' trace every that many samples.

   Every operation follows the order of the reference (pipeline.ZoneTracker with MovingWindow,
   ZoneDetector and the estimators' *_step kernels, whose sums are those of
   fdi_audit/sequential.py), so the results are the same to the last bit (kalman: to rounding,
   the reference's filterpy uses BLAS and the Joseph form; its decisions, hence its patterns,
   which are window fits of the data, are the same on the tests' logs): compile without FMA
   contraction (-ffp-contract=off) or fast-math. No allocation, no BLAS, no Python: the caller
   (_stage1.c) checks every length once per call. Matrices are row-major, d x d. */
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t i64;
enum { BLOCK_END, CONVERGED, ENTERED, TILES_FULL, STUCK, TRACE_FULL };
enum { WHITENESS, MEAN, ENERGY, TRACE, PARAMETER };
enum { K, STATE, TILE_ORIGIN, RAW_COUNT, HAS_AUX, EVENT_K, FAILED, NTILES, FIT_OK, FIT_LEVEL, RESET_AT, NTRACE, TRACE_PENDING };
enum { NA, NB, NK, FIRST, KIND, PREFILTER, WINDOW, LAGS, NSCALES, ENERGY_ABS, TRACE_ABS, NTESTS, TILE_CAP, FIT_NEED, NC, TRACE_EVERY };
enum { FORGET, WHITE_Z, MEAN_Z, ENERGY_THR, TRACE_THR, ENERGY_FACTOR, PROCESS_NOISE };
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

INLINE void matvec(const double *A, const double *x, double *out, int d) {
    for (int i = 0; i < d; i++) {
        double acc = A[i * d] * x[0];
        for (int j = 1; j < d; j++) acc += A[i * d + j] * x[j];
        out[i] = acc;
    }
}

INLINE void vecmat(const double *x, const double *A, double *out, int d) {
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

INLINE int solve(const double *M, const double *b, double *x, int d) {
    double W[DMAX * (DMAX + 1)];
    int cols = d + 1;
    for (int i = 0; i < d; i++) {
        for (int j = 0; j < d; j++) W[i * cols + j] = M[i * d + j];
        W[i * cols + d] = b[i];
    }
    for (int c = 0; c < d; c++) {
        if (!pivot(W, c, d, cols)) return 0;
        for (int i = c + 1; i < d; i++) {
            double f = W[i * cols + c] / W[c * cols + c];
            for (int j = c; j < cols; j++) W[i * cols + j] = W[i * cols + j] - f * W[c * cols + j];
        }
    }
    for (int i = d - 1; i >= 0; i--) {
        double acc = 0.0;
        if (i + 1 < d) {
            acc = W[i * cols + i + 1] * x[i + 1];
            for (int j = i + 2; j < d; j++) acc += W[i * cols + j] * x[j];
        }
        x[i] = (W[i * cols + d] - acc) / W[i * cols + i];
    }
    return 1;
}

INLINE int fit_inverse(const double *Rzp, const double *rz, double *theta, double *A, int d) {
    if (!inverse(Rzp, A, d)) return 0;
    matvec(A, rz, theta, d);
    for (int i = 0; i < d; i++)
        if (!isfinite(theta[i])) return 0;
    return 1;
}

INLINE double fit_noise(i64 size, const double *R, const double *r, double yy, const double *theta, int d) {
    double v[DMAX];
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

INLINE double statistic(const double *theta, const double *theta_w, double nv, const double *Rzp,
                        const double *Rzz, int d) {
    double diff[DMAX], w[DMAX], x[DMAX];
    if (!(nv > 0.0)) return INFINITY;
    for (int i = 0; i < d; i++) diff[i] = theta[i] - theta_w[i];
    matvec(Rzp, diff, w, d);
    if (!solve(Rzz, w, x, d)) return INFINITY;
    return dot(w, x, d) / (nv * d);
}

/* MovingWindow.estimate: theta by one solve; its noise variance, or -1 for None */
INLINE double estimate(i64 size, const double *R, const double *r, double yy, const double *Rzp,
                       const double *rz, double *theta, int d) {
    if (!solve(Rzp, rz, theta, d)) return -1.0;
    for (int i = 0; i < d; i++)
        if (!isfinite(theta[i])) return -1.0;
    return fit_noise(size, R, r, yy, theta, d);
}

/* MovingWindow.update of window s; zphi (a constant where this is inlined): z is phi in every
   sample, so Rzp, rz, Rzz are R, r, R and only those are kept */
INLINE void window_update(
        int s, i64 off, i64 size, i64 *wcount, double *wphi, double *wz, double *wy, double *weps,
        double *R, double *r, double *yy, double *Rzp, double *rz, double *Rzz, const double *phi,
        const double *z, double yv, double eps, int d, const int zphi) {
    i64 c = wcount[s], i = c % size, row = off + i;
    double *Rs = R + s * d * d, *Rzps = Rzp + s * d * d, *Rzzs = Rzz + s * d * d;
    double *rs = r + s * d, *rzs = rz + s * d;
    if (i != size - 1) {  /* else the sums are recomputed below, overwriting any update */
        if (c >= size) {
            double py = wy[row];
            for (int a = 0; a < d; a++) {
                double pa = wphi[row * d + a], za = wz[row * d + a];
                for (int b = 0; b < d; b++) {
                    Rs[a * d + b] += -1.0 * (pa * wphi[row * d + b]);
                    if (!zphi) {
                        Rzps[a * d + b] += -1.0 * (za * wphi[row * d + b]);
                        Rzzs[a * d + b] += -1.0 * (za * wz[row * d + b]);
                    }
                }
                rs[a] += (-1.0 * pa) * py;
                if (!zphi) rzs[a] += (-1.0 * za) * py;
            }
            yy[s] += (-1.0 * py) * py;
        }
        for (int a = 0; a < d; a++) {
            for (int b = 0; b < d; b++) {
                Rs[a * d + b] += 1.0 * (phi[a] * phi[b]);
                if (!zphi) {
                    Rzps[a * d + b] += 1.0 * (z[a] * phi[b]);
                    Rzzs[a * d + b] += 1.0 * (z[a] * z[b]);
                }
            }
            rs[a] += (1.0 * phi[a]) * yv;
            if (!zphi) rzs[a] += (1.0 * z[a]) * yv;
        }
        yy[s] += (1.0 * yv) * yv;
    }
    for (int a = 0; a < d; a++) {
        wphi[row * d + a] = phi[a];
        wz[row * d + a] = z[a];
    }
    wy[row] = yv;
    weps[row] = eps;
    wcount[s] = c + 1;
    if (i == size - 1) {
        for (int a = 0; a < d; a++) {
            for (int b = 0; b < d; b++) {
                double acc_r = wphi[off * d + a] * wphi[off * d + b];
                double acc_zp = wz[off * d + a] * wphi[off * d + b];
                double acc_zz = wz[off * d + a] * wz[off * d + b];
                for (i64 t = off + 1; t < off + size; t++) {
                    acc_r += wphi[t * d + a] * wphi[t * d + b];
                    if (!zphi) {
                        acc_zp += wz[t * d + a] * wphi[t * d + b];
                        acc_zz += wz[t * d + a] * wz[t * d + b];
                    }
                }
                Rs[a * d + b] = acc_r;
                if (!zphi) {
                    Rzps[a * d + b] = acc_zp;
                    Rzzs[a * d + b] = acc_zz;
                }
            }
            double acc_r = wphi[off * d + a] * wy[off], acc_z = wz[off * d + a] * wy[off];
            for (i64 t = off + 1; t < off + size; t++) {
                acc_r += wphi[t * d + a] * wy[t];
                if (!zphi) acc_z += wz[t * d + a] * wy[t];
            }
            rs[a] = acc_r;
            if (!zphi) rzs[a] = acc_z;
        }
        yy[s] = dot(wy + off, wy + off, size);
    }
}

/* sequential dot(e, e) of the ring x[off .. off + n) read in time order from head */
INLINE double ring_sumsq(const double *x, i64 off, i64 head, i64 n) {
    double acc = x[off + head] * x[off + head];
    for (i64 t = off + head + 1; t < off + n; t++) acc += x[t] * x[t];
    for (i64 t = off; t < off + head; t++) acc += x[t] * x[t];
    return acc;
}

typedef struct {
    i64 *istate; double *fstate; i64 size0; double *R, *r, *yy, *Rzp, *rz, *Rzz;
    double *fit_theta, *fit_cov, *fit_inv; int d;
} Fit;

INLINE int ensure_fit(int level, Fit *f) {
    i64 *st = f->istate;
    int d = f->d;
    if (st[FIT_OK] < 0) {
        st[FIT_OK] = fit_inverse(f->Rzp, f->rz, f->fit_theta, f->fit_inv, d) ? 1 : 0;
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

/* The state arrays (CompiledZoneTracker.state_arrays) and their lengths. */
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
} State;

/* Append the trace row of sample k (theta, window energy, parameter statistic, converged) */
INLINE void record_trace(const State *st, Fit *fit, i64 k, int d) {
    i64 *istate = st->istate, size0 = st->sizes[0], nt = istate[NTRACE];
    double *row = st->trace_val + nt * (d + 3), energy = NAN, stat = NAN;
    memcpy(row, st->theta, d * sizeof(double));
    if (st->wcount[0] >= size0) {
        energy = ring_sumsq(st->weps, st->offsets[0], st->wcount[0] % size0, size0);
        if (ensure_fit(2, fit)) stat = statistic(st->theta, st->fit_theta, st->fstate[0], fit->Rzp, fit->Rzz, d);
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
    Fit fit = {istate, fstate, size0, R, r, yy, Rzp, rz, Rzz, fit_theta, fit_cov, fit_inv, d};
    if (istate[TRACE_PENDING] == 1) {  /* the row of the last call's event */
        istate[TRACE_PENDING] = 0;
        record_trace(st, &fit, istate[EVENT_K], d);
        if (istate[NTRACE] >= st->trace_cap) {
            *code_out = TRACE_FULL;
            return start;
        }
    }
    for (i64 idx = start; idx < n; idx++) {
        double uk = u[idx], yk = y[idx];
        i64 k = istate[K];
        for (i64 j = nu - 1; j > 0; j--) u_hist[j] = u_hist[j - 1];
        u_hist[0] = uk;
        i64 rc = istate[RAW_COUNT];
        raw[(rc % raw_size) * 2] = yk;
        raw[(rc % raw_size) * 2 + 1] = uk;
        istate[RAW_COUNT] = rc + 1;
        i64 code = BLOCK_END;
        if (k >= first) {
            for (i64 j = 0; j < na; j++) phi[j] = y_hist[j];
            for (i64 j = 0; j < nb; j++) phi[na + j] = u_hist[nk + j];
            double yw = yk;
            if (kind == KIND_ELS) {  /* estimation/els.py: rls_step on [phi, e^], P its (d, d) block */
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
                   (the reference's Joseph form rounds differently) */
                if (kind == KIND_KALMAN)
                    for (int a = 0; a < d; a++) P[a * d + a] = P[a * d + a] + process_noise;
                matvec(P, z, g, d);
                double den = forget + dot(phi_w, g, d);
                eps = yw - dot(phi_w, theta, d);
                double q = eps / den;
                for (int a = 0; a < d; a++) theta[a] = theta[a] + g[a] * q;
                if (kind != KIND_IV) {
                    for (int a = 0; a < d; a++)
                        for (int b = 0; b < d; b++) P[a * d + b] = (P[a * d + b] - (g[a] * g[b]) / den) / forget;
                } else {
                    vecmat(phi_w, P, h, d);
                    for (int a = 0; a < d; a++)
                        for (int b = 0; b < d; b++) P[a * d + b] = (P[a * d + b] - (g[a] * h[b]) / den) / forget;
                }
            }
            for (int s = 0; s < nscales; s++)
                window_update(s, offsets[s], sizes[s], wcount, wphi, wz, wy, weps, R, r, yy, Rzp, rz, Rzz,
                              phi_w, z, yw, eps, d, zphi);
            if (wcount[0] >= size0) {
                istate[FIT_OK] = -1;
                int fit_ok = icfg[FIT_NEED] > 0 && ensure_fit((int)icfg[FIT_NEED], &fit);
                i64 failed = -1, head = wcount[0] % size0;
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
                        double en = ring_sumsq(weps, off0, head, size0);
                        if (icfg[ENERGY_ABS] == 1) ok = en < fcfg[ENERGY_THR];
                        else ok = fit_ok && en < fstate[0] * fcfg[ENERGY_FACTOR];
                    } else if (test == TRACE) {
                        double thr;
                        if (icfg[TRACE_ABS] == 1) thr = fcfg[TRACE_THR];
                        else if (fit_ok) thr = trace(fit_inv, d);
                        else thr = -INFINITY;
                        ok = trace(P, d) < thr;
                    } else {
                        if (!fit_ok) ok = 0;
                        else if (statistic(theta, fit_theta, fstate[0], Rzp, Rzz, d) > fthr[0]) ok = 0;
                        else if (istate[STATE] == 1)
                            for (i64 s = 1; s < nscales; s++)
                                if (wcount[s] >= sizes[s]) {
                                    double nv = estimate(sizes[s], R + s * d * d, r + s * d, yy[s], Rzp + s * d * d,
                                                         rz + s * d, wtheta, d);
                                    if (nv == -1.0 || statistic(theta, wtheta, nv, Rzp + s * d * d, Rzz + s * d * d, d) > fthr[s]) {
                                        ok = 0;
                                        break;
                                    }
                                }
                    }
                    if (!ok) { failed = ti; break; }
                }
                if (istate[STATE] == 0 && failed < 0) {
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
                } else if (istate[STATE] == 1 && (k + 1 - istate[TILE_ORIGIN]) % n_win == 0) {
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


/* stage1.advance: the d = 4 copy (the presets' na = nb = 2) has its small loops unrolled */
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
