/* fdi_audit.stage2._ddc: the d x d linear algebra of decision-directed clustering
   (ddc.py, paper eq. 8-11) as a CPython extension, built when the package is installed
   (hatch_build.py). numpy.linalg costs some microseconds of call overhead per small matrix,
   several calls per pattern; here a pattern's distances or a join are one call.

   The arrays come through the buffer protocol (C-contiguous float64; the mask uint8 or bool),
   every length is checked against d once per call (a ValueError, never a read or write out of
   bounds), and the arithmetic runs without the GIL (stage 2 runs beside stage 1's kernel).

   distances(d, xs, covs, means, covariances, r0s, missing, out) -> failures
       Eq. 8: out[p, k] = Q of pattern p (xs (P, d), covs (P, d, d)) to cluster k (means (K, d),
       covariances (K, d, d), R0s r0s (K, d, d)). The metric is covariances[k], plus
       excess(covs[p], r0s[k]) where missing[p, k] (P, K) is true. A singular metric or an
       R0 that is not positive definite gives NaN, counted in the returned failures.
   join(d, x, cov, row, count, floor, track_r0, means, covariances, r0s) -> status
       Eq. 11 of pattern (x (d,), cov (d, d)) into cluster row ``row`` (count members before),
       in place; R0 follows the members' mean covariance if track_r0; then the floor. Status
       1: that R0 is not positive definite (the cluster is then left half updated).
   raise_in_metric(d, M, r0, low, out) -> status
       out = M (d, d) with its eigenvalues in the metric of r0 raised to at least low; if none
       is below low, (M + M') / 2. Status 1: r0 not positive definite.

   Cholesky factor, triangular and LU solves and a cyclic Jacobi eigensolver, for d <= MAXD.
   Built with -ffp-contract=off (hatch_build.py): eq. 11 rounds as numpy's expressions did. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifndef SOURCE_SHA256 /* hatch_build.py: the sha256 of _ddc.c, for ddc.py */
#define SOURCE_SHA256 ""
#endif

#define MAXD 32
#define JACOBI_SWEEPS 60

/* ---- d x d linear algebra, row-major, d <= MAXD --------------------------------------------- */

/* L (lower, zeros above) with L L' = A (symmetric; its lower triangle is read); 0, or 1 if A
   is not positive definite (a pivot not > 0, or NaN) */
static int cholesky(int d, const double *A, double *L) {
    for (int j = 0; j < d; j++) {
        double s = A[j * d + j];
        for (int k = 0; k < j; k++) s -= L[j * d + k] * L[j * d + k];
        if (!(s > 0.0)) return 1;
        double ljj = sqrt(s);
        L[j * d + j] = ljj;
        for (int i = j + 1; i < d; i++) {
            double t = A[i * d + j];
            for (int k = 0; k < j; k++) t -= L[i * d + k] * L[j * d + k];
            L[i * d + j] = t / ljj;
        }
        for (int k = j + 1; k < d; k++) L[j * d + k] = 0.0;
    }
    return 0;
}

/* W = L^-1 M L^-T, symmetrised, by two triangular solves (L lower triangular, nonsingular) */
static void whiten(int d, const double *L, const double *M, double *W) {
    double X[MAXD * MAXD];
    for (int c = 0; c < d; c++) /* X = L^-1 M, column by column */
        for (int i = 0; i < d; i++) {
            double t = M[i * d + c];
            for (int k = 0; k < i; k++) t -= L[i * d + k] * X[k * d + c];
            X[i * d + c] = t / L[i * d + i];
        }
    for (int r = 0; r < d; r++) /* W' = L^-1 X' (W = X L^-T), row r of X at a time */
        for (int i = 0; i < d; i++) {
            double t = X[r * d + i];
            for (int k = 0; k < i; k++) t -= L[i * d + k] * W[r * d + k];
            W[r * d + i] = t / L[i * d + i];
        }
    for (int i = 0; i < d; i++)
        for (int j = i + 1; j < d; j++) W[i * d + j] = W[j * d + i] = (W[i * d + j] + W[j * d + i]) / 2;
}

/* eigenvalues w (d,) and orthonormal eigenvectors, the columns of V, of the symmetric A (d, d;
   destroyed) by cyclic Jacobi rotations: an off-diagonal element is dropped once it is below
   the rounding of the two diagonal elements it couples (which keeps small eigenvalues
   accurate relative to themselves) */
static void jacobi(int d, double *A, double *w, double *V) {
    for (int i = 0; i < d; i++)
        for (int j = 0; j < d; j++) V[i * d + j] = i == j;
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (int p = 0; p < d - 1; p++)
            for (int q = p + 1; q < d; q++) {
                double apq = A[p * d + q], app = A[p * d + p], aqq = A[q * d + q];
                if (apq == 0.0) continue;
                if (fabs(apq) <= 0.5 * DBL_EPSILON * sqrt(fabs(app) * fabs(aqq))) {
                    A[p * d + q] = A[q * d + p] = 0.0;
                    continue;
                }
                double tau = (aqq - app) / (2.0 * apq), t;
                if (fabs(tau) > 1e150) t = 0.5 / tau;
                else t = (tau >= 0.0 ? 1.0 : -1.0) / (fabs(tau) + sqrt(1.0 + tau * tau));
                double c = 1.0 / sqrt(1.0 + t * t), s = t * c;
                for (int k = 0; k < d; k++) { /* columns p, q of A and V: A J, V J */
                    double x = A[k * d + p], y = A[k * d + q];
                    A[k * d + p] = c * x - s * y;
                    A[k * d + q] = s * x + c * y;
                    x = V[k * d + p], y = V[k * d + q];
                    V[k * d + p] = c * x - s * y;
                    V[k * d + q] = s * x + c * y;
                }
                for (int k = 0; k < d; k++) { /* rows p, q: J' (A J) */
                    double x = A[p * d + k], y = A[q * d + k];
                    A[p * d + k] = c * x - s * y;
                    A[q * d + k] = s * x + c * y;
                }
                A[p * d + q] = A[q * d + p] = 0.0;
                rotated = 1;
            }
        if (!rotated) break;
    }
    for (int i = 0; i < d; i++) w[i] = A[i * d + i];
}

/* out = M with its eigenvalues in the metric L L' raised to at least low, or (M + M') / 2 if
   none is below low (see raise_in_metric above) */
static void raise_with(int d, const double *L, const double *M, double low, double *out) {
    double W[MAXD * MAXD], V[MAXD * MAXD], w[MAXD], S[MAXD * MAXD], X[MAXD * MAXD];
    whiten(d, L, M, W);
    jacobi(d, W, w, V);
    double wmin = w[0];
    for (int i = 1; i < d; i++) wmin = w[i] < wmin ? w[i] : wmin;
    if (wmin >= low) {
        for (int i = 0; i < d; i++)
            for (int j = 0; j < d; j++) out[i * d + j] = (M[i * d + j] + M[j * d + i]) / 2;
        return;
    }
    for (int k = 0; k < d; k++) w[k] = w[k] > low ? w[k] : low; /* a NaN stays */
    for (int i = 0; i < d; i++) /* S = V diag(w) V' */
        for (int j = i; j < d; j++) {
            double t = 0.0;
            for (int k = 0; k < d; k++) t += V[i * d + k] * w[k] * V[j * d + k];
            S[i * d + j] = S[j * d + i] = t;
        }
    for (int i = 0; i < d; i++) /* X = L S (L lower) */
        for (int j = 0; j < d; j++) {
            double t = 0.0;
            for (int k = 0; k <= i; k++) t += L[i * d + k] * S[k * d + j];
            X[i * d + j] = t;
        }
    for (int i = 0; i < d; i++) /* out = X L', symmetric: the upper triangle mirrored */
        for (int j = i; j < d; j++) {
            double t = 0.0;
            for (int k = 0; k <= j; k++) t += X[i * d + k] * L[j * d + k];
            out[i * d + j] = out[j * d + i] = t;
        }
}

/* Q = b' A^-1 b by LU with partial pivoting (A (d, d) copied); 0, or 1 if a pivot is zero */
static int quadratic(int d, const double *A, const double *b, double *q) {
    double U[MAXD * MAXD], y[MAXD];
    memcpy(U, A, sizeof(double) * d * d);
    memcpy(y, b, sizeof(double) * d);
    for (int j = 0; j < d; j++) {
        int piv = j;
        for (int i = j + 1; i < d; i++)
            if (fabs(U[i * d + j]) > fabs(U[piv * d + j])) piv = i;
        if (U[piv * d + j] == 0.0) return 1;
        if (piv != j) {
            for (int k = 0; k < d; k++) {
                double t = U[j * d + k];
                U[j * d + k] = U[piv * d + k];
                U[piv * d + k] = t;
            }
            double t = y[j];
            y[j] = y[piv];
            y[piv] = t;
        }
        for (int i = j + 1; i < d; i++) {
            double f = U[i * d + j] / U[j * d + j];
            for (int k = j + 1; k < d; k++) U[i * d + k] -= f * U[j * d + k];
            y[i] -= f * y[j];
        }
    }
    for (int i = d - 1; i >= 0; i--) {
        double t = y[i];
        for (int k = i + 1; k < d; k++) t -= U[i * d + k] * y[k];
        y[i] = t / U[i * d + i];
    }
    double s = 0.0;
    for (int i = 0; i < d; i++) s += b[i] * y[i];
    *q = s;
    return 0;
}

/* ---- the module ----------------------------------------------------------------------------- */

/* a C-contiguous buffer of float64 ('f') or one-byte bool/uint8 ('b') items, n of them (any
   number if n < 0) */
static int get_array(PyObject *obj, Py_buffer *view, char kind, int written, Py_ssize_t n, const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (written ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Format(PyExc_ValueError, "ddc %s: not a C-contiguous%s array", name, written ? " writable" : "");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    int ok = kind == 'f' ? view->itemsize == 8 && strcmp(f, "d") == 0
                         : view->itemsize == 1 && (strcmp(f, "?") == 0 || strcmp(f, "B") == 0);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "ddc %s: must be %s, not format '%s'", name,
                     kind == 'f' ? "float64" : "bool or uint8", f);
    } else if (n >= 0 && view->len / view->itemsize != n) {
        PyErr_Format(PyExc_ValueError, "ddc %s: %zd items, not %zd", name, view->len / view->itemsize, n);
        ok = 0;
    }
    if (!ok) PyBuffer_Release(view);
    return ok ? 0 : -1;
}

static int check_dim(int d) {
    if (d < 1 || d > MAXD) {
        PyErr_Format(PyExc_ValueError, "ddc: dimension %d outside 1..%d", d, MAXD);
        return -1;
    }
    return 0;
}

/* the number of float64 items of a buffer (to size the others by), or -1 with an error */
static Py_ssize_t items(PyObject *obj, const char *name) {
    Py_buffer v;
    if (get_array(obj, &v, 'f', 0, -1, name) < 0) return -1;
    Py_ssize_t n = v.len / 8;
    PyBuffer_Release(&v);
    return n;
}

static PyObject *py_distances(PyObject *self, PyObject *args) {
    int d;
    PyObject *o[7];
    if (!PyArg_ParseTuple(args, "iOOOOOOO:distances", &d, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6]))
        return NULL;
    if (check_dim(d) < 0) return NULL;
    Py_ssize_t nx = items(o[0], "xs"), nm = items(o[2], "means");
    if (nx < 0 || nm < 0) return NULL;
    if (nx % d || nm % d) return PyErr_Format(PyExc_ValueError, "ddc: xs and means must hold rows of %d", d);
    Py_ssize_t P = nx / d, K = nm / d, dd = (Py_ssize_t)d * d;
    static const char *names[7] = {"xs", "covs", "means", "covariances", "r0s", "missing", "out"};
    Py_ssize_t sizes[7] = {P * d, P * dd, K * d, K * dd, K * dd, P * K, P * K};
    Py_buffer v[7];
    int got = 0;
    for (; got < 7; got++)
        if (get_array(o[got], &v[got], got == 5 ? 'b' : 'f', got == 6, sizes[got], names[got]) < 0) break;
    long failures = -1;
    double *factors = NULL;
    unsigned char *factored = NULL;
    if (got == 7) {
        factors = malloc(sizeof(double) * (K * dd + 1));
        factored = calloc(K + 1, 1); /* per cluster: 0 not yet, 1 L in factors, 2 not PD */
        if (!factors || !factored) PyErr_NoMemory();
    }
    if (got == 7 && factors && factored) {
        const double *xs = v[0].buf, *covs = v[1].buf, *means = v[2].buf, *covars = v[3].buf, *r0s = v[4].buf;
        const unsigned char *missing = v[5].buf;
        double *out = v[6].buf;
        failures = 0;
        Py_BEGIN_ALLOW_THREADS
        double R[MAXD * MAXD], E[MAXD * MAXD], M[MAXD * MAXD], diff[MAXD];
        for (Py_ssize_t p = 0; p < P; p++)
            for (Py_ssize_t k = 0; k < K; k++) {
                const double *metric = covars + k * dd;
                for (int i = 0; i < d; i++) diff[i] = xs[p * d + i] - means[k * d + i];
                double q = NAN;
                int failed = 0;
                if (missing[p * K + k]) {
                    if (!factored[k]) factored[k] = 1 + cholesky(d, r0s + k * dd, factors + k * dd);
                    if (factored[k] == 2) failed = 1;
                    else {
                        for (Py_ssize_t i = 0; i < dd; i++) M[i] = covs[p * dd + i] - r0s[k * dd + i];
                        raise_with(d, factors + k * dd, M, 0.0, E);
                        for (Py_ssize_t i = 0; i < dd; i++) R[i] = metric[i] + E[i];
                        metric = R;
                    }
                }
                if (!failed) failed = quadratic(d, metric, diff, &q);
                out[p * K + k] = failed ? NAN : q;
                failures += failed;
            }
        Py_END_ALLOW_THREADS
    }
    free(factors);
    free(factored);
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    return failures < 0 ? NULL : PyLong_FromLong(failures);
}

static PyObject *py_join(PyObject *self, PyObject *args) {
    int d, track;
    Py_ssize_t row, count;
    double floor_;
    PyObject *o[5];
    if (!PyArg_ParseTuple(args, "iOOnndpOOO:join", &d, &o[0], &o[1], &row, &count, &floor_, &track, &o[2], &o[3], &o[4]))
        return NULL;
    if (check_dim(d) < 0) return NULL;
    Py_ssize_t nm = items(o[2], "means");
    if (nm < 0) return NULL;
    Py_ssize_t K = nm / d, dd = (Py_ssize_t)d * d;
    if (row < 0 || row >= K || count < 1) return PyErr_Format(PyExc_ValueError, "ddc join: row %zd of %zd, count %zd", row, K, count);
    static const char *names[5] = {"x", "cov", "means", "covariances", "r0s"};
    Py_ssize_t sizes[5] = {d, dd, K * d, K * dd, K * dd};
    Py_buffer v[5];
    int got = 0, status = -1;
    for (; got < 5; got++)
        if (get_array(o[got], &v[got], 'f', got >= 2, sizes[got], names[got]) < 0) break;
    if (got == 5) {
        const double *x = v[0].buf, *cov = v[1].buf;
        double *m = (double *)v[2].buf + row * d, *C = (double *)v[3].buf + row * dd, *r0 = (double *)v[4].buf + row * dd;
        Py_BEGIN_ALLOW_THREADS
        double diff[MAXD], R[MAXD * MAXD], L[MAXD * MAXD];
        double n = (double)count, n1 = (double)(count + 1), f = n / n1;
        for (int i = 0; i < d; i++) diff[i] = x[i] - m[i];
        for (int i = 0; i < d; i++) /* eq. 11 with the old n and m, rounded as ddc.py's numpy did */
            for (int j = 0; j < d; j++) R[i * d + j] = C[i * d + j] + (f * (diff[i] * diff[j]) - C[i * d + j]) / n1;
        for (int i = 0; i < d; i++) m[i] = m[i] + diff[i] / n1;
        if (track)
            for (Py_ssize_t i = 0; i < dd; i++) r0[i] = r0[i] + (cov[i] - r0[i]) / n1;
        status = cholesky(d, r0, L);
        if (status == 0) raise_with(d, L, R, floor_, C);
        Py_END_ALLOW_THREADS
    }
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    return status < 0 ? NULL : PyLong_FromLong(status);
}

static PyObject *py_raise_in_metric(PyObject *self, PyObject *args) {
    int d;
    double low;
    PyObject *o[3];
    if (!PyArg_ParseTuple(args, "iOOdO:raise_in_metric", &d, &o[0], &o[1], &low, &o[2])) return NULL;
    if (check_dim(d) < 0) return NULL;
    Py_ssize_t dd = (Py_ssize_t)d * d;
    static const char *names[3] = {"M", "r0", "out"};
    Py_buffer v[3];
    int got = 0, status = -1;
    for (; got < 3; got++)
        if (get_array(o[got], &v[got], 'f', got == 2, dd, names[got]) < 0) break;
    if (got == 3) {
        Py_BEGIN_ALLOW_THREADS
        double L[MAXD * MAXD], M[MAXD * MAXD];
        memcpy(M, v[0].buf, sizeof(double) * dd); /* out may be M */
        status = cholesky(d, v[1].buf, L);
        if (status == 0) raise_with(d, L, M, low, v[2].buf);
        Py_END_ALLOW_THREADS
    }
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    return status < 0 ? NULL : PyLong_FromLong(status);
}

static PyMethodDef methods[] = {
    {"distances", py_distances, METH_VARARGS, "Q of eq. 8 of each pattern to each cluster (see the module source)."},
    {"join", py_join, METH_VARARGS, "Eq. 11 and the floor, in place (see the module source)."},
    {"raise_in_metric", py_raise_in_metric, METH_VARARGS, "Eigenvalues in the metric of r0 raised (see the module source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ddc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__ddc(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && (PyModule_AddStringConstant(m, "SOURCE_SHA256", SOURCE_SHA256) < 0 ||
              PyModule_AddIntConstant(m, "MAXD", MAXD) < 0)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
