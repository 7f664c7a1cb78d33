/* fdi_audit.stage1._stage1: stage 1's per-sample loop (stage1_loop.h) as a CPython extension,
   built when the package is installed (hatch_build.py).

   advance(u, y, start, state) takes the arrays through the buffer protocol, checks their
   types and every length once per call (a wrong state is a ValueError, never a write out of
   bounds), and runs the loop without the GIL: stage 2 runs in another thread meanwhile. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "stage1_loop.h"

#ifndef SOURCE_SHA256  /* hatch_build.py: the sha256 of _stage1.c and stage1_loop.h, for tracker.py */
#define SOURCE_SHA256 ""
#endif

/* the state tuple (ZoneTracker.arrays): name, 'f' float64 or 'i' int64, written */
enum {
    ICFG, FCFG, TESTS, FTHR, ISTATE, FSTATE, THETA, PMAT, U_HIST, Y_HIST, AUX, X_HIST, XF_HIST,
    YF_HIST, UF_HIST, RAW, OFFSETS, SIZES, WCOUNT, WPHI, WZ, WY, WEPS, RSUM, RVEC, YY, RZP, RZ, RZZ,
    FIT_THETA, FIT_COV, FIT_INV, TILE_END, TILE_THETA, TILE_COV, THETA_EXT, P_EXT, RESID, TRACE_K, TRACE_VAL, AINV, ZINV, AOK, ZOK, ESUM, NSTATE
};
static const struct { const char *name; char kind; int written; } SLOTS[NSTATE] = {
    {"icfg", 'i', 0}, {"fcfg", 'f', 0}, {"tests", 'i', 0}, {"fthr", 'f', 0}, {"istate", 'i', 1},
    {"fstate", 'f', 1}, {"theta", 'f', 1}, {"P", 'f', 1}, {"u_hist", 'f', 1}, {"y_hist", 'f', 1},
    {"aux", 'f', 0}, {"x_hist", 'f', 1}, {"xf_hist", 'f', 1}, {"yf_hist", 'f', 1}, {"uf_hist", 'f', 1},
    {"raw", 'f', 1}, {"offsets", 'i', 0}, {"sizes", 'i', 0}, {"wcount", 'i', 1}, {"wphi", 'f', 1},
    {"wz", 'f', 1}, {"wy", 'f', 1}, {"weps", 'f', 1}, {"R", 'f', 1}, {"r", 'f', 1}, {"yy", 'f', 1},
    {"Rzp", 'f', 1}, {"rz", 'f', 1}, {"Rzz", 'f', 1}, {"fit_theta", 'f', 1}, {"fit_cov", 'f', 1},
    {"fit_inv", 'f', 1}, {"tile_end", 'i', 1}, {"tile_theta", 'f', 1}, {"tile_cov", 'f', 1},
    {"theta_ext", 'f', 1}, {"P_ext", 'f', 1}, {"resid", 'f', 1},
    {"trace_k", 'i', 1}, {"trace_val", 'f', 1},
    {"Ainv", 'f', 1}, {"Zinv", 'f', 1}, {"aok", 'i', 1}, {"zok", 'i', 1}, {"esum", 'f', 1},
};

/* a C-contiguous buffer of 8-byte float64 ('f') or int64 ('i') items */
static int get_array(PyObject *obj, Py_buffer *view, char kind, int written, const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (written ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Format(PyExc_ValueError, "stage-1 %s: not a C-contiguous%s array", name, written ? " writable" : "");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    int ok = view->itemsize == 8 && (kind == 'f' ? strcmp(f, "d") == 0
                                                 : strcmp(f, "l") == 0 || strcmp(f, "q") == 0);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "stage-1 %s: must be %s, not format '%s'", name,
                     kind == 'f' ? "float64" : "int64", f);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

#define LEN(i) ((i64)(v[i].len / 8))
#define F64(i) ((double *)v[i].buf)
#define I64(i) ((i64 *)v[i].buf)
#define NEED(cond, what)                                                              \
    do {                                                                              \
        if (!(cond)) {                                                                \
            PyErr_SetString(PyExc_ValueError, "stage-1 state does not fit: " what);   \
            goto done;                                                                \
        }                                                                             \
    } while (0)

static PyObject *py_advance(PyObject *self, PyObject *args) {
    PyObject *u_obj, *y_obj, *state, *result = NULL;
    Py_ssize_t start;
    if (!PyArg_ParseTuple(args, "OOnO!:advance", &u_obj, &y_obj, &start, &PyTuple_Type, &state)) return NULL;
    if (PyTuple_GET_SIZE(state) != NSTATE)
        return PyErr_Format(PyExc_ValueError, "stage-1 state: %d arrays, not %zd", NSTATE, PyTuple_GET_SIZE(state));
    Py_buffer v[NSTATE], bu, by;
    int got = 0, got_u = 0, got_y = 0;
    double *eps_t = NULL;
    i64 *wpos = NULL;
    for (; got < NSTATE; got++)
        if (get_array(PyTuple_GET_ITEM(state, got), &v[got], SLOTS[got].kind, SLOTS[got].written, SLOTS[got].name) < 0)
            goto done;
    if (get_array(u_obj, &bu, 'f', 0, "u") < 0) goto done;
    got_u = 1;
    if (get_array(y_obj, &by, 'f', 0, "y") < 0) goto done;
    got_y = 1;

    i64 n = (i64)(bu.len / 8), d = LEN(THETA);
    NEED((i64)(by.len / 8) == n && 0 <= start && start <= n, "u and y differ in length or start is outside them");
    NEED(1 <= d && d <= DMAX, "theta must hold 1 to 20 parameters");
    NEED(LEN(ICFG) == 17 && LEN(FCFG) == 8 && LEN(ISTATE) == 15 && LEN(FSTATE) == FS_PREV + d + d * d + QCAP,
         "icfg, fcfg, istate, fstate");
    const i64 *icfg = I64(ICFG), *istate = I64(ISTATE);
    i64 na = icfg[NA], nb = icfg[NB], nk = icfg[NK], S = icfg[NSCALES], cap = icfg[TILE_CAP], nc = icfg[NC];
    NEED(na >= 0 && nb >= 0 && nk >= 0 && na + nb == d, "na + nb must be the number of parameters");
    NEED(LEN(PMAT) == d * d && LEN(FIT_COV) == d * d && LEN(FIT_INV) == d * d && LEN(FIT_THETA) == d &&
         LEN(AUX) == d, "P, fit_cov, fit_inv, fit_theta, aux");
    NEED(0 <= icfg[KIND] && icfg[KIND] <= KIND_KALMAN, "kind");
    NEED(0 <= nc && nc <= NCMAX && (icfg[KIND] == KIND_ELS || nc == 0) && LEN(THETA_EXT) == d + nc &&
         LEN(P_EXT) == (d + nc) * (d + nc) && LEN(RESID) == nc, "nc, theta_ext, P_ext, resid");
    NEED(LEN(U_HIST) >= 1 && LEN(U_HIST) >= nk + nb && LEN(Y_HIST) >= 1 && LEN(Y_HIST) >= na, "u_hist, y_hist");
    NEED(LEN(X_HIST) >= na && LEN(XF_HIST) >= na && LEN(YF_HIST) >= na && LEN(UF_HIST) >= na &&
         LEN(UF_HIST) >= nb, "x_hist, xf_hist, yf_hist, uf_hist");
    NEED(LEN(RAW) >= 2 && LEN(RAW) % 2 == 0 && istate[RAW_COUNT] >= 0, "raw");
    NEED(S >= 1 && LEN(OFFSETS) == S && LEN(SIZES) == S && LEN(WCOUNT) == S && LEN(FTHR) == S && LEN(YY) == S &&
         LEN(RSUM) == S * d * d && LEN(RZP) == S * d * d && LEN(RZZ) == S * d * d && LEN(RVEC) == S * d &&
         LEN(RZ) == S * d && LEN(AINV) == S * d * d && LEN(ZINV) == S * d * d && LEN(AOK) == S &&
         LEN(ZOK) == S && LEN(ESUM) == S, "the window sums");
    i64 total = LEN(WY);
    NEED(LEN(WEPS) == total && LEN(WPHI) == total * d && LEN(WZ) == total * d, "the window rows");
    for (i64 s = 0; s < S; s++)
        NEED(I64(SIZES)[s] >= 1 && I64(OFFSETS)[s] >= 0 && I64(OFFSETS)[s] <= total - I64(SIZES)[s] &&
             I64(WCOUNT)[s] >= 0, "a window outside the window rows");
    NEED(LEN(TESTS) == icfg[NTESTS], "tests");
    NEED(icfg[WINDOW] >= 1 && 0 <= icfg[LAGS] && icfg[LAGS] < I64(SIZES)[0], "window, lags");
    NEED(cap >= 1 && LEN(TILE_END) == cap && LEN(TILE_THETA) == cap * d && LEN(TILE_COV) == cap * d * d &&
         0 <= istate[NTILES] && istate[NTILES] < cap, "the tile buffer");

    i64 tcap = LEN(TRACE_K);
    NEED(icfg[TRACE_EVERY] >= 0 && LEN(TRACE_VAL) == tcap * (d + 3) &&
         (icfg[TRACE_EVERY] == 0 || (0 <= istate[NTRACE] && istate[NTRACE] < tcap)), "the trace buffer");

    eps_t = PyMem_RawMalloc((size_t)I64(SIZES)[0] * sizeof(double));
    wpos = PyMem_RawMalloc((size_t)S * sizeof(i64));
    if (eps_t == NULL || wpos == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    State st = {
        I64(ICFG), F64(FCFG), I64(TESTS), F64(FTHR), I64(ISTATE), F64(FSTATE), F64(THETA), F64(PMAT),
        F64(U_HIST), LEN(U_HIST), F64(Y_HIST), LEN(Y_HIST), F64(AUX), F64(X_HIST), F64(XF_HIST), F64(YF_HIST),
        F64(UF_HIST), LEN(UF_HIST), F64(THETA_EXT), F64(P_EXT), F64(RESID), F64(RAW), LEN(RAW) / 2, I64(OFFSETS), I64(SIZES), I64(WCOUNT), F64(WPHI),
        F64(WZ), F64(WY), F64(WEPS), F64(RSUM), F64(RVEC), F64(YY), F64(RZP), F64(RZ), F64(RZZ), F64(FIT_THETA),
        F64(FIT_COV), F64(FIT_INV), I64(TILE_END), F64(TILE_THETA), F64(TILE_COV), I64(TRACE_K), F64(TRACE_VAL), tcap,
        F64(AINV), F64(ZINV), I64(AOK), I64(ZOK), F64(ESUM), wpos,
    };
    i64 next, code;
    Py_BEGIN_ALLOW_THREADS
    next = advance_state((const double *)bu.buf, (const double *)by.buf, n, start, &st, eps_t, total, S, (int)d, &code);
    Py_END_ALLOW_THREADS
    result = Py_BuildValue("(LL)", (long long)next, (long long)code);
done:
    PyMem_RawFree(eps_t);
    PyMem_RawFree(wpos);
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    if (got_u) PyBuffer_Release(&bu);
    if (got_y) PyBuffer_Release(&by);
    return result;
}

/* lfilter(b, a, x) -> y: the IIR filter y = B(q)/A(q) x with a[0] = 1, in direct form II
   transposed with the order of operations of scipy.signal.lfilter (so the same doubles): for
   refine.py's short records, where importing scipy.signal would cost 0.8 s and 50 MB. */
static PyObject *py_lfilter(PyObject *self, PyObject *args) {
    PyObject *b_obj, *a_obj, *x_obj, *out = NULL;
    if (!PyArg_ParseTuple(args, "OOO:lfilter", &b_obj, &a_obj, &x_obj)) return NULL;
    Py_buffer vb, va, vx;
    if (get_array(b_obj, &vb, 'f', 0, "lfilter b") < 0) return NULL;
    if (get_array(a_obj, &va, 'f', 0, "lfilter a") < 0) { PyBuffer_Release(&vb); return NULL; }
    if (get_array(x_obj, &vx, 'f', 0, "lfilter x") < 0) { PyBuffer_Release(&vb); PyBuffer_Release(&va); return NULL; }
    i64 nb = (i64)(vb.len / 8), na = (i64)(va.len / 8), n = (i64)(vx.len / 8), order = nb > na ? nb : na;
    const double *b = vb.buf, *a = va.buf, *x = vx.buf;
    double z[2 * DMAX + 2] = {0}, bb[2 * DMAX + 2] = {0}, aa[2 * DMAX + 2] = {0};
    if (nb < 1 || na < 1 || order > 2 * DMAX + 2 || a[0] != 1.0) {
        PyErr_SetString(PyExc_ValueError, "lfilter: 1 to 42 coefficients each, a[0] = 1");
        goto done;
    }
    memcpy(bb, b, nb * sizeof(double));
    memcpy(aa, a, na * sizeof(double));
    out = PyByteArray_FromStringAndSize(NULL, n * (Py_ssize_t)sizeof(double));
    if (out == NULL) goto done;
    double *y = (double *)PyByteArray_AS_STRING(out);
    for (i64 k = 0; k < n; k++) {
        double xn = x[k];
        if (order > 1) {
            double yn = z[0] + bb[0] * xn;
            for (i64 j = 0; j < order - 2; j++) z[j] = z[j + 1] + xn * bb[j + 1] - yn * aa[j + 1];
            z[order - 2] = xn * bb[order - 1] - yn * aa[order - 1];
            y[k] = yn;
        } else
            y[k] = xn * bb[0];
    }
done:
    PyBuffer_Release(&vb);
    PyBuffer_Release(&va);
    PyBuffer_Release(&vx);
    return out;
}

static PyMethodDef methods[] = {
    {"advance", py_advance, METH_VARARGS,
     "advance(u, y, start, state) -> (next index, return code)\n\n"
     "Run stage 1 from sample index start of the block (u, y) (float64, shape (n,)) to the next\n"
     "event or the end of the block, updating state (the tuple of arrays of\n"
     "ZoneTracker.arrays) in place: estimator, window sums and fits, tests, tiles, trace\n"
     "(see stage1_loop.h). Releases the GIL."},
    {"lfilter", py_lfilter, METH_VARARGS,
     "lfilter(b, a, x) -> bytearray of float64 y, as scipy.signal.lfilter(b, a, x) for a[0] = 1"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_stage1",
                                    "Stage 1's per-sample loop in C; the slot and return-code constants "
                                    "of its state arrays.", -1, methods};

PyMODINIT_FUNC PyInit__stage1(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    static const struct { const char *name; long value; } constants[] = {
        {"BLOCK_END", BLOCK_END}, {"CONVERGED", CONVERGED}, {"ENTERED", ENTERED}, {"TILES_FULL", TILES_FULL},
        {"STUCK", STUCK}, {"TRACE_FULL", TRACE_FULL}, {"NTRACE", NTRACE}, {"TRACE_PENDING", TRACE_PENDING}, {"TRACE_EVERY", TRACE_EVERY}, {"K", K}, {"STATE", STATE}, {"TILE_ORIGIN", TILE_ORIGIN}, {"RAW_COUNT", RAW_COUNT},
        {"HAS_AUX", HAS_AUX}, {"EVENT_K", EVENT_K}, {"FAILED", FAILED}, {"NTILES", NTILES}, {"FIT_OK", FIT_OK},
        {"FIT_LEVEL", FIT_LEVEL}, {"RESET_AT", RESET_AT}, {"NA", NA}, {"NB", NB}, {"NK", NK}, {"FIRST", FIRST},
        {"KIND", KIND}, {"PREFILTER", PREFILTER}, {"WINDOW", WINDOW}, {"LAGS", LAGS}, {"NSCALES", NSCALES},
        {"ENERGY_ABS", ENERGY_ABS}, {"TRACE_ABS", TRACE_ABS}, {"NTESTS", NTESTS}, {"TILE_CAP", TILE_CAP},
        {"FIT_NEED", FIT_NEED}, {"NC", NC}, {"PROCESS_NOISE", PROCESS_NOISE},
        {"KIND_RLS", KIND_RLS}, {"KIND_IV", KIND_IV}, {"KIND_ELS", KIND_ELS}, {"KIND_KALMAN", KIND_KALMAN}, {"FORGET", FORGET}, {"WHITE_Z", WHITE_Z}, {"MEAN_Z", MEAN_Z},
        {"ENERGY_THR", ENERGY_THR}, {"TRACE_THR", TRACE_THR}, {"ENERGY_FACTOR", ENERGY_FACTOR},
        {"MAX_DIM", DMAX}, {"QCOUNT", QCOUNT}, {"PREV_END", PREV_END}, {"SPREAD", SPREAD}, {"QMED", QMED},
        {"QCAP", QCAP}, {"FS_KAPPA", FS_KAPPA}, {"FS_PREV", FS_PREV},
    };
    for (size_t i = 0; i < sizeof constants / sizeof constants[0]; i++)
        if (PyModule_AddIntConstant(m, constants[i].name, constants[i].value) < 0) {
            Py_DECREF(m);
            return NULL;
        }
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
