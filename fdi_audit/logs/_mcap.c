/* fdi_audit.logs._mcap: the loops of the MCAP walk (mcap_walk, mcap_layout), built when
   the package is installed (hatch_build.py).

   walk_records finds the records of a decompressed chunk; first_mismatch and gather check and
   extract the fixed-offset numbers of ROS 2 CDR payloads; json_template and json_match find
   the number tokens of JSON messages of one shape and convert them as json.loads does (ints
   exactly, floats correctly rounded by Eisel-Lemire). Every function takes its arrays through
   the buffer protocol, checks their item sizes, lengths and every offset it reads (a bad
   argument is a ValueError, never a read out of bounds) and runs its loop without the GIL.
   Payloads are [start, end) byte ranges into buf. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#ifndef SOURCE_SHA256 /* hatch_build.py: the sha256 of this file, for mcap_layout.py */
#define SOURCE_SHA256 ""
#endif

typedef int64_t i64;
typedef uint64_t u64;

enum { OP_SCHEMA = 3, OP_CHANNEL = 4, OP_MESSAGE = 5 };
enum { INT = 0, FLOAT = 1, UNSUPPORTED = 2 };  /* kind of a JSON number token */
enum { MAX_DIGITS = 19, MAX_INT_DIGITS = 18, MAX_EXP_DIGITS = 4, Q_MIN = -342, Q_MAX = 308 };
#define NPOW5 (Q_MAX - Q_MIN + 1)
#define EXP_LIMIT ((i64)1 << 50) /* a saturated exponent still gives 0 or inf as the true one */

/* ---- arguments ------------------------------------------------------------------------ */

typedef struct {
    Py_buffer view[10];
    int n;
} Args;

/* a C-contiguous buffer of items of `size` bytes (1: any bytes-like object), at least `min`
   items; `name` names it in the error */
static void *get(Args *a, PyObject *obj, Py_ssize_t size, int writable, Py_ssize_t min,
                 Py_ssize_t *len, const char *name) {
    Py_buffer *v = &a->view[a->n];
    if (PyObject_GetBuffer(obj, v, PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Format(PyExc_ValueError, "%s: not a C-contiguous%s buffer", name, writable ? " writable" : "");
        return NULL;
    }
    a->n++;
    if (v->itemsize != size && !(size == 1 && v->itemsize >= 1)) {
        PyErr_Format(PyExc_ValueError, "%s: items of %zd bytes, not %zd", name, v->itemsize, size);
        return NULL;
    }
    Py_ssize_t n = v->len / size;
    if (n < min) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items, fewer than %zd", name, n, min);
        return NULL;
    }
    if (len) *len = n;
    return v->buf;
}

static PyObject *release(Args *a, PyObject *result) {
    for (int i = 0; i < a->n; i++) PyBuffer_Release(&a->view[i]);
    if (PyErr_Occurred()) Py_CLEAR(result);
    return result;
}

/* the ranges [start[i], end[i]) all lie in [0, n) */
static int in_bounds(const i64 *start, const i64 *end, Py_ssize_t m, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < m; i++)
        if (start[i] < 0 || end[i] < start[i] || end[i] > n) {
            PyErr_SetString(PyExc_ValueError, "a payload range lies outside buf");
            return 0;
        }
    return 1;
}

/* the little-endian uint64 at p */
static inline u64 le64(const uint8_t *p) {
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
    u64 v;
    memcpy(&v, p, 8);
    return v;
#else
    u64 v = 0;
    for (int k = 0; k < 8; k++) v |= (u64)p[k] << (8 * k);
    return v;
#endif
}

/* ---- records -------------------------------------------------------------------------- */

static PyObject *py_walk_records(PyObject *self, PyObject *args) {
    PyObject *b, *o;
    Py_ssize_t pos, n, m;
    int last;
    Args a = {.n = 0};
    if (!PyArg_ParseTuple(args, "OnpO:walk_records", &b, &pos, &last, &o)) return NULL;
    const uint8_t *buf = get(&a, b, 1, 0, 0, &n, "buf");
    i64 *out = buf ? get(&a, o, 8, 1, 0, &m, "out") : NULL;
    if (!out) return release(&a, NULL);
    m /= 6;
    if (pos < 0 || pos > n) {
        PyErr_SetString(PyExc_ValueError, "pos lies outside buf");
        return release(&a, NULL);
    }
    i64 *op = out, *cid = out + m, *log = out + 2 * m, *pub = out + 3 * m, *start = out + 4 * m,
        *end = out + 5 * m, k = 0;
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    while (pos < n && k < m) {
        u64 length = n - pos >= 9 ? le64(buf + pos + 1) : 0;
        if (n - pos < 9 || length > (u64)(n - pos - 9)) {
            bad = last;
            break;
        }
        i64 body = pos + 9, stop = body + (i64)length;
        op[k] = buf[pos], start[k] = body, end[k] = stop, cid[k] = -1, log[k] = pub[k] = 0;
        if (op[k] == OP_MESSAGE) {
            if (length < 22) {
                bad = 1;
                break;
            }
            cid[k] = buf[body] | (i64)buf[body + 1] << 8;
            log[k] = (i64)le64(buf + body + 6);
            pub[k] = (i64)le64(buf + body + 14);
            start[k] = body + 22;
        }
        k++;
        pos = stop;
    }
    Py_END_ALLOW_THREADS
    return release(&a, Py_BuildValue("(Lni)", (long long)k, pos, bad));
}

/* ---- CDR ------------------------------------------------------------------------------ */

static PyObject *py_first_mismatch(PyObject *self, PyObject *args) {
    PyObject *b, *s, *e, *p, *x;
    Py_ssize_t size, n, m, np_;
    Args a = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOnOO:first_mismatch", &b, &s, &e, &size, &p, &x)) return NULL;
    const uint8_t *buf = get(&a, b, 1, 0, 0, &n, "buf");
    const i64 *start = buf ? get(&a, s, 8, 0, 0, &m, "start") : NULL;
    const i64 *end = start ? get(&a, e, 8, 0, m, NULL, "end") : NULL;
    const i64 *positions = end ? get(&a, p, 8, 0, 0, &np_, "positions") : NULL;
    const uint8_t *expected = positions ? get(&a, x, 1, 0, np_, NULL, "expected") : NULL;
    if (!expected || !in_bounds(start, end, m, n)) return release(&a, NULL);
    for (Py_ssize_t j = 0; j < np_; j++)
        if (positions[j] < 0 || positions[j] >= size) {
            PyErr_SetString(PyExc_ValueError, "a position lies outside the payload size");
            return release(&a, NULL);
        }
    Py_ssize_t found = -1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < m && found < 0; i++) {
        const uint8_t *q = buf + start[i];
        if (end[i] - start[i] != size) found = i;
        for (Py_ssize_t j = 0; j < np_ && found < 0; j++)
            if (q[positions[j]] != expected[j]) found = i;
    }
    Py_END_ALLOW_THREADS
    return release(&a, PyLong_FromSsize_t(found));
}

static PyObject *py_gather(PyObject *self, PyObject *args) {
    PyObject *b, *s, *o;
    Py_ssize_t offset, n, m, w;
    Args a = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOnO:gather", &b, &s, &offset, &o)) return NULL;
    const uint8_t *buf = get(&a, b, 1, 0, 0, &n, "buf");
    const i64 *start = buf ? get(&a, s, 8, 0, 0, &m, "start") : NULL;
    uint8_t *out = start ? get(&a, o, 1, 1, 0, &w, "out") : NULL;
    if (!out) return release(&a, NULL);
    w = m ? w / m : 0;
    for (Py_ssize_t i = 0; i < m; i++)
        if (start[i] + offset < 0 || start[i] + offset + w > n) {
            PyErr_SetString(PyExc_ValueError, "a field lies outside buf");
            return release(&a, NULL);
        }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < m; i++) memcpy(out + i * w, buf + start[i] + offset, (size_t)w);
    Py_END_ALLOW_THREADS
    return release(&a, Py_NewRef(Py_None));
}

/* ---- JSON numbers ------------------------------------------------------------------------ */

/* The double nearest to (-1)**negative * w * 10**q, round half to even like float(text):
   Eisel-Lemire (Lemire, "Number parsing at a gigabyte per second", 2021) on a <= 19-digit w,
   needing no fallback (Mushtak & Lemire 2023); pow5: the 128-bit truncated powers of five
   5**q, q = Q_MIN..Q_MAX, high words then low words. Returns the bits of the double. */
static u64 eisel_lemire(u64 w, i64 q, int negative, const u64 *pow5) {
    u64 bits;
    if (w == 0 || q < Q_MIN) {
        bits = 0;
    } else if (q > Q_MAX) {
        bits = (u64)0x7FF << 52;
    } else {
        const u64 precision_mask = 0xFFFFFFFFFFFFFFFFull >> 55; /* 52 mantissa bits + 3 */
        i64 lz = __builtin_clzll(w);
        w <<= lz;
        i64 i = q - Q_MIN;
        unsigned __int128 p = (unsigned __int128)w * pow5[i];
        u64 high = (u64)(p >> 64), low = (u64)p;
        if ((high & precision_mask) == precision_mask) {
            u64 high2 = (u64)(((unsigned __int128)w * pow5[NPOW5 + i]) >> 64);
            low += high2;
            if (high2 > low) high++;
        }
        i64 upper = (i64)(high >> 63);
        int shift = (int)(upper + 64 - 52 - 3);
        u64 mantissa = high >> shift;
        i64 power2 = (((152170 + 65536) * q) >> 16) + 63 + upper - lz + 1023;
        if (power2 <= 0) { /* subnormal */
            if (-power2 + 1 >= 64) {
                mantissa = 0;
                power2 = 0;
            } else {
                mantissa >>= -power2 + 1;
                mantissa = (mantissa + (mantissa & 1)) >> 1;
                power2 = mantissa < ((u64)1 << 52) ? 0 : 1;
            }
            bits = ((u64)power2 << 52) | (mantissa & (((u64)1 << 52) - 1));
        } else {
            if (low <= 1 && -4 <= q && q <= 23 && (mantissa & 3) == 1 && (mantissa << shift) == high)
                mantissa &= ~(u64)1; /* exactly halfway: round to even, down */
            mantissa = (mantissa + (mantissa & 1)) >> 1;
            if (mantissa >= ((u64)2 << 52)) {
                mantissa = (u64)1 << 52;
                power2++;
            }
            mantissa &= ~((u64)1 << 52);
            if (power2 >= 0x7FF) {
                power2 = 0x7FF;
                mantissa = 0;
            }
            bits = ((u64)power2 << 52) | mantissa;
        }
    }
    return negative ? bits | ((u64)1 << 63) : bits;
}

static inline int is_digit(uint8_t c) { return c >= '0' && c <= '9'; }

/* the digits from *i on into significand *w that holds *digits significant digits: zeros
   before the first significant one do not count, the first MAX_DIGITS go into *w, later
   ones only count; returns the number of digits read */
static i64 significant_digits(const uint8_t *buf, i64 *i, i64 end, u64 *w, i64 *digits) {
    i64 start = *i;
    if (*digits == 0)
        while (*i < end && buf[*i] == '0') ++*i;
    for (; *i < end && *digits < MAX_DIGITS && is_digit(buf[*i]); ++*i, ++*digits) *w = *w * 10 + (buf[*i] - '0');
    for (; *i < end && is_digit(buf[*i]); ++*i) ++*digits;
    return *i - start;
}

typedef struct {
    i64 stop; /* -1: no number starts here */
    int kind;
    i64 ival;
    u64 fbits;
} Number;

/* the JSON number token at p (the json module's regex, longest match) */
static Number number(const uint8_t *buf, i64 p, i64 end, const u64 *pow5) {
    Number r = {-1, UNSUPPORTED, 0, 0};
    int neg = buf[p] == '-';
    i64 i = neg ? p + 1 : p, digits = 0, frac = 0, exp = 0;
    u64 w = 0;
    if (i >= end || !is_digit(buf[i])) return r;
    r.kind = INT;
    if (buf[i] == '0')
        i++;
    else
        significant_digits(buf, &i, end, &w, &digits);
    if (i + 1 < end && buf[i] == '.' && is_digit(buf[i + 1])) {
        r.kind = FLOAT;
        i++;
        frac = significant_digits(buf, &i, end, &w, &digits);
    }
    if (i < end && (buf[i] == 'e' || buf[i] == 'E')) {
        i64 j = i + 1;
        int eneg = j < end && buf[j] == '-';
        if (j < end && (buf[j] == '+' || buf[j] == '-')) j++;
        if (j < end && is_digit(buf[j])) {
            i64 first = j;
            r.kind = FLOAT;
            for (; j < end && is_digit(buf[j]); j++)
                if (exp < EXP_LIMIT) exp = exp * 10 + (buf[j] - '0');
            if (j - first > MAX_EXP_DIGITS) digits = MAX_DIGITS + 1;
            if (eneg) exp = -exp;
            i = j;
        }
    }
    r.stop = i;
    if (r.kind == INT) {
        if (digits > MAX_INT_DIGITS) r.kind = UNSUPPORTED;
        else r.ival = neg ? -(i64)w : (i64)w;
    } else if (digits > MAX_DIGITS) {
        r.kind = UNSUPPORTED;
    } else {
        r.fbits = eisel_lemire(w, exp - frac, neg, pow5);
    }
    return r;
}

/* (inside a string, after a backslash) once byte c, not part of a number, is read */
static inline void string_state(uint8_t c, int *in_str, int *esc) {
    if (!*in_str) {
        *in_str = c == '"';
        *esc = 0;
    } else if (*esc) {
        *esc = 0;
    } else {
        *in_str = c != '"';
        *esc = c == '\\';
    }
}

static int get_pow5(Args *a, PyObject *obj, const u64 **pow5) {
    *pow5 = get(a, obj, 8, 0, 2 * NPOW5, NULL, "pow5");
    return *pow5 != NULL;
}

static PyObject *py_json_template(PyObject *self, PyObject *args) {
    PyObject *b, *t, *s, *p5;
    Py_ssize_t start, end, n, nt, ns;
    const u64 *pow5;
    Args a = {.n = 0};
    if (!PyArg_ParseTuple(args, "OnnOOO:json_template", &b, &start, &end, &t, &s, &p5)) return NULL;
    const uint8_t *buf = get(&a, b, 1, 0, 0, &n, "buf");
    uint8_t *template = buf ? get(&a, t, 1, 1, end - start, &nt, "template") : NULL;
    i64 *slots = template ? get(&a, s, 8, 1, end - start, &ns, "slots") : NULL;
    if (!slots || !get_pow5(&a, p5, &pow5)) return release(&a, NULL);
    if (start < 0 || end < start || end > n) {
        PyErr_SetString(PyExc_ValueError, "the message lies outside buf");
        return release(&a, NULL);
    }
    i64 j = 0, k = 0, i = start;
    int in_str = 0, esc = 0;
    Py_BEGIN_ALLOW_THREADS
    while (i < end) {
        uint8_t c = buf[i];
        if (!in_str && (c == '-' || is_digit(c))) {
            Number r = number(buf, i, end, pow5);
            if (r.stop < 0) {
                j = k = -1;
                break;
            }
            slots[k++] = j;
            i = r.stop;
            continue;
        }
        string_state(c, &in_str, &esc);
        template[j++] = c;
        i++;
    }
    Py_END_ALLOW_THREADS
    return release(&a, Py_BuildValue("(LL)", (long long)j, (long long)k));
}

static PyObject *py_json_match(PyObject *self, PyObject *args) {
    PyObject *b, *s, *e, *t, *sl, *wt, *iv, *fb, *kd, *p5;
    Py_ssize_t n, m, nt, ns, nw;
    const u64 *pow5;
    Args a = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO:json_match", &b, &s, &e, &t, &sl, &wt, &iv, &fb, &kd, &p5))
        return NULL;
    const uint8_t *buf = get(&a, b, 1, 0, 0, &n, "buf");
    const i64 *start = buf ? get(&a, s, 8, 0, 0, &m, "start") : NULL;
    const i64 *end = start ? get(&a, e, 8, 0, m, NULL, "end") : NULL;
    const uint8_t *template = end ? get(&a, t, 1, 0, 0, &nt, "template") : NULL;
    const i64 *slots = template ? get(&a, sl, 8, 0, 0, &ns, "slots") : NULL;
    const i64 *want = slots ? get(&a, wt, 8, 0, 0, &nw, "want") : NULL;
    i64 *ival = want ? get(&a, iv, 8, 1, m * nw, NULL, "ival") : NULL;
    u64 *fbits = ival ? get(&a, fb, 8, 1, m * nw, NULL, "fbits") : NULL;
    i64 *kind = fbits ? get(&a, kd, 8, 1, m * nw, NULL, "kind") : NULL;
    if (!kind || !get_pow5(&a, p5, &pow5) || !in_bounds(start, end, m, n)) return release(&a, NULL);
    i64 *col = PyMem_Malloc((size_t)(ns + 1) * sizeof(i64)); /* token -> output column, -1 */
    if (!col) return release(&a, PyErr_NoMemory());
    for (Py_ssize_t k = 0; k < ns; k++) col[k] = -1;
    for (Py_ssize_t c = 0; c < nw; c++) {
        if (want[c] < 0 || want[c] >= ns) {
            PyMem_Free(col);
            PyErr_SetString(PyExc_ValueError, "want names a token the template does not have");
            return release(&a, NULL);
        }
        col[want[c]] = c;
    }
    Py_ssize_t found = -1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t msg = 0; msg < m && found < 0; msg++) {
        i64 i = start[msg], stop = end[msg], j = 0, k = 0;
        int in_str = 0, esc = 0;
        while (i < stop) {
            uint8_t c = buf[i];
            if (!in_str && (c == '-' || is_digit(c))) {
                if (k >= ns || slots[k] != j) break;
                Number r = number(buf, i, stop, pow5);
                if (r.stop < 0 || r.kind == UNSUPPORTED) break; /* json.loads may refuse a huge int */
                if (col[k] >= 0) {
                    i64 at = msg * nw + col[k];
                    ival[at] = r.ival, fbits[at] = r.fbits, kind[at] = r.kind;
                }
                k++;
                i = r.stop;
                continue;
            }
            if (j >= nt || c != template[j]) break;
            string_state(c, &in_str, &esc);
            j++;
            i++;
        }
        if (i < stop || j != nt || k != ns) found = msg;
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(col);
    return release(&a, PyLong_FromSsize_t(found));
}

/* ---- module --------------------------------------------------------------------------- */

static PyMethodDef methods[] = {
    {"walk_records", py_walk_records, METH_VARARGS,
     "walk_records(buf, pos, last, out) -> (records, next pos, malformed)\n\n"
     "The records of chunk bytes buf from byte pos on, into out (int64, shape (6, m): at most m\n"
     "records; rows opcode, channel id (-1: not a message), log_time and publish_time (uint64\n"
     "bits), start, end of the body (of the payload for messages)). Returns (record count, byte\n"
     "where the next record starts, 1 if that record is malformed else 0). A record that does\n"
     "not end inside buf is malformed if buf is the last part of its chunk, else the walk stops\n"
     "before it; a message shorter than its header is malformed."},
    {"first_mismatch", py_first_mismatch, METH_VARARGS,
     "first_mismatch(buf, start, end, size, positions, expected) -> int\n\n"
     "Index of the first payload whose length is not size or whose bytes at positions (offsets\n"
     "into the payload, int64) differ from expected (uint8); -1 if none."},
    {"gather", py_gather, METH_VARARGS,
     "gather(buf, start, offset, out) -> None\n\n"
     "Bytes [offset, offset + w) of every payload into out (uint8, shape (n, w))."},
    {"json_template", py_json_template, METH_VARARGS,
     "json_template(buf, start, end, template, slots, pow5) -> (template length, tokens)\n\n"
     "Split the JSON message buf[start:end] into its bytes outside number tokens (template,\n"
     "uint8) and the template position of each number token (slots, int64); both have at least\n"
     "end - start items. (-1, -1) if a token is not a plain number (e.g. -Infinity)."},
    {"json_match", py_json_match, METH_VARARGS,
     "json_match(buf, start, end, template, slots, want, ival, fbits, kind, pow5) -> int\n\n"
     "For every message [start[i], end[i]): check it has the template with number tokens at\n"
     "slots, and write token want[c] into column c of ival (int64) / fbits (float64 bits as\n"
     "uint64) / kind (int64: INT, FLOAT), each (n, len(want)). Returns the index of the first\n"
     "message that does not match or has a token json.loads might refuse, -1 if all match."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_mcap",
                                    "The loops of the bulk MCAP path in C.", -1, methods};

PyMODINIT_FUNC PyInit__mcap(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    static const struct { const char *name; long value; } constants[] = {
        {"OP_SCHEMA", OP_SCHEMA}, {"OP_CHANNEL", OP_CHANNEL}, {"OP_MESSAGE", OP_MESSAGE},
        {"INT", INT}, {"FLOAT", FLOAT}, {"Q_MIN", Q_MIN}, {"Q_MAX", Q_MAX},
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
