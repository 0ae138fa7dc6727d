/* flight.fsw._guard_core: the compiled checks of the MEKF upset guard (flight/fsw/param_guard.py).
 *
 * Why this exists: the guard seals the filter's state and covariance (~14 kB)
 * at the exit of each filter operation and verifies the seal at the next entry
 * and at the frame start (issue 18: about three seals and three verifies per
 * 100 Hz frame), packs and checks the sealed scalars, and checks the covariance's
 * symmetry at 10 Hz. With zlib's CRC-32, struct and numpy that was the largest
 * part of the App frame (docs/app.md "Where the 100 Hz frame goes").
 * Here:
 *
 * crc32c(buffer, crc=0) -> int
 *     CRC-32C (Castagnoli: reflected polynomial 0x82F63B78, initial and final
 *     XOR 0xFFFFFFFF; RFC 3720 section 12.1 and its appendix B.4 test
 *     vectors; check value 0xE3069283 for b"123456789") of any contiguous
 *     buffer, continuing from ``crc`` (the value returned for the data before,
 *     as with zlib.crc32). The x86-64 SSE4.2 ``crc32`` instruction where the
 *     CPU has it (checked at run time; from 3 kB on in three interleaved streams
 *     joined by GF(2) multiplication, ~2.5x faster on the 14 kB covariance), else a
 *     slicing-by-8 table; all give the same value. Like every CRC-32 it detects every error burst of up to
 *     32 bits and every odd number of flipped bits; CRC-32C has Hamming
 *     distance 4 to ~2^31 bits (Koopman 2002), more than zlib's polynomial.
 * crc32c_table(buffer, crc=0) -> int
 *     The same on the table path always (to test the two against each other).
 * hardware() -> bool
 *     Whether crc32c uses the CPU instruction.
 * crc32c_many(buffers, crc=0) -> int
 *     crc32c over the buffers of a tuple in order, continuing from ``crc``: the
 *     value of ``crc32c(b_n, ... crc32c(b_1, crc32c(b_0, crc)))`` in one call (the
 *     state seal: state, quaternion, covariance and working arrays; the parameter
 *     CRC: the packed scalars and the parameter arrays).
 * pack_scalars(obj, paths, kinds, out) -> None
 *     The attributes of ``obj`` named by ``paths`` (a tuple of tuples of str: a dotted
 *     name split, each element an attribute of the previous object) packed into the
 *     writable buffer ``out`` as ``struct.pack_into("=" + kinds, out, 0, *values)``
 *     would: ``kinds`` a bytes of 'd' (float64, PyFloat_Pack8 in native order), 'q'
 *     (int64 of the value's __index__) and '?' (one byte 0/1, the value's truth),
 *     byte for byte the same (flight/fsw/scalar_seal.py keeps struct as the
 *     reference). A value of the wrong type raises TypeError, an int beyond 64 bits
 *     OverflowError (where struct raises struct.error), an attribute missing
 *     AttributeError; ``out`` of another size than the kinds need ValueError.
 * covariance_symmetry(P, tol) -> int
 *     0 if every ``|P_ij - P_ji| <= tol sqrt(|P_ii|) sqrt(|P_jj|)``; 1 if any
 *     such difference or any sqrt(|P_ii|) is not finite (NaN, Inf); 2 if P is
 *     finite but asymmetric beyond ``tol``. One pass over the upper triangle
 *     of a C-contiguous square float64 P; the numpy formulation it replaces
 *     is kept beside the call in flight/fsw/param_guard.py.
 *
 * unit_norm(q, tol) -> bool
 *     ``abs(q0 q0 + q1 q1 + q2 q2 + q3 q3 - 1) <= tol`` for a float64 buffer of 4 (False
 *     for NaN), summed in this order as the Python reference in param_guard.py.
 * motion_ok(rv0, rv1, dt, a) -> bool
 *     ParamGuard.motion_plausible's bound on two float64 buffers of 6 (r then v, before
 *     and after a propagate): ``|v1 - v0|^2 <= (2 a dt + 1e-6)^2`` and
 *     ``|r1 - r0 - v0 dt|^2 <= (a dt dt + 1e-6)^2``, each operation in the Python
 *     reference's order (the module is built with -ffp-contract=off: no fused
 *     multiply-adds, so every rounding is the reference's and so is each decision).
 * Misuse (wrong type, shape, not contiguous) raises TypeError/ValueError.
 * Nothing is allocated but the returned integer (pack_scalars: the transient
 * references of a dotted path's intermediate objects, none kept).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define HALFSAT_X86_CRC 1
#include <nmmintrin.h>
#endif

static uint32_t table[8][256];
static uint32_t x2k[32]; /* x^(2^k) mod P, k = 0..31 (table_init) */
static uint32_t mulmodp(uint32_t a, uint32_t b);
static int have_hw = 0;

static void table_init(void)
{
    for (uint32_t n = 0; n < 256; n++) {
        uint32_t c = n;
        for (int k = 0; k < 8; k++)
            c = (c & 1u) ? (c >> 1) ^ 0x82F63B78u : c >> 1;
        table[0][n] = c;
    }
    for (uint32_t n = 0; n < 256; n++)
        for (int t = 1; t < 8; t++)
            table[t][n] = (table[t - 1][n] >> 8) ^ table[0][table[t - 1][n] & 0xFFu];
    x2k[0] = 1u << 30; /* x^1 */
    for (int k = 1; k < 32; k++)
        x2k[k] = mulmodp(x2k[k - 1], x2k[k - 1]);
}

/* slicing-by-8 (Kounavis & Berry, Intel 2005) on the reflected CRC register */
static uint32_t crc_table(uint32_t crc, const unsigned char *p, size_t n)
{
    while (n && ((uintptr_t)p & 7u)) {
        crc = (crc >> 8) ^ table[0][(crc ^ *p++) & 0xFFu];
        n--;
    }
    while (n >= 8) {
        uint32_t lo, hi;
        memcpy(&lo, p, 4);
        memcpy(&hi, p + 4, 4);
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
        lo = __builtin_bswap32(lo);
        hi = __builtin_bswap32(hi);
#endif
        lo ^= crc;
        crc = table[7][lo & 0xFFu] ^ table[6][(lo >> 8) & 0xFFu]
            ^ table[5][(lo >> 16) & 0xFFu] ^ table[4][lo >> 24]
            ^ table[3][hi & 0xFFu] ^ table[2][(hi >> 8) & 0xFFu]
            ^ table[1][(hi >> 16) & 0xFFu] ^ table[0][hi >> 24];
        p += 8;
        n -= 8;
    }
    while (n--)
        crc = (crc >> 8) ^ table[0][(crc ^ *p++) & 0xFFu];
    return crc;
}

/* GF(2) arithmetic modulo the CRC polynomial, reflected (bit 31 is x^0): a register
 * advanced over n zero bytes is the register times x^(8 n) mod P, which joins the CRCs of
 * consecutive pieces computed independently (CRC linearity; the method of zlib's
 * crc32_combine, written here for CRC-32C) */
static uint32_t mulmodp(uint32_t a, uint32_t b)
{
    uint32_t prod = 0;
    for (uint32_t m = 1u << 31; m; m >>= 1) {
        if (a & m)
            prod ^= b;
        b = (b & 1u) ? (b >> 1) ^ 0x82F63B78u : b >> 1;
    }
    return prod;
}

/* x^(8 n) mod P */
static uint32_t x8n(size_t n)
{
    uint32_t p = 1u << 31; /* x^0 */
    for (unsigned k = 3; n; n >>= 1, k++)
        if (n & 1u)
            p = mulmodp(x2k[k & 31u], p);
    return p;
}

#ifdef HALFSAT_X86_CRC
/* One CRC instruction per 8 bytes has a latency of 3 cycles and a throughput of 1: a
 * buffer of at least STREAMS_MIN bytes is run as three interleaved streams (three
 * registers), joined with x8n (cached for the last stream length: the seal's buffers
 * repeat). The same value as the serial loop (tests/test_guard_core.py). */
#define STREAMS_MIN 3072

__attribute__((target("sse4.2")))
static uint32_t crc_hw(uint32_t crc, const unsigned char *p, size_t n)
{
    static size_t cached_len = 0;
    static uint32_t cached_x1 = 0, cached_x2 = 0;
    while (n && ((uintptr_t)p & 7u)) {
        crc = _mm_crc32_u8(crc, *p++);
        n--;
    }
    uint64_t c = crc;
    if (n >= STREAMS_MIN) {
        const size_t len = (n / 24) * 8; /* bytes per stream */
        const unsigned char *pb = p + len, *pc = p + 2 * len;
        uint64_t cb = 0, cc = 0;
        for (size_t i = 0; i < len; i += 8) {
            uint64_t wa, wb, wc;
            memcpy(&wa, p + i, 8);
            memcpy(&wb, pb + i, 8);
            memcpy(&wc, pc + i, 8);
            c = _mm_crc32_u64(c, wa);
            cb = _mm_crc32_u64(cb, wb);
            cc = _mm_crc32_u64(cc, wc);
        }
        if (len != cached_len) {
            cached_x1 = x8n(len);
            cached_x2 = x8n(2 * len);
            cached_len = len;
        }
        c = mulmodp(cached_x2, (uint32_t)c) ^ mulmodp(cached_x1, (uint32_t)cb) ^ (uint32_t)cc;
        p += 3 * len;
        n -= 3 * len;
    }
    while (n >= 8) {
        uint64_t w;
        memcpy(&w, p, 8);
        c = _mm_crc32_u64(c, w);
        p += 8;
        n -= 8;
    }
    crc = (uint32_t)c;
    while (n--)
        crc = _mm_crc32_u8(crc, *p++);
    return crc;
}
#endif

/* (data, crc=0): the optional ``crc`` argument args[1] (0 when absent); -1 with the
 * exception set (``usage`` names the call) */
static int crc_start(PyObject *const *args, Py_ssize_t nargs, const char *usage, uint32_t *crc)
{
    if (nargs < 1 || nargs > 2) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    *crc = 0;
    if (nargs == 2) {
        unsigned long v = PyLong_AsUnsignedLongMask(args[1]);
        if (v == (unsigned long)-1 && PyErr_Occurred())
            return -1;
        *crc = (uint32_t)v;
    }
    return 0;
}

/* the register ``*c`` (pre-inverted) advanced over a contiguous buffer; -1 on error */
static int crc_update(PyObject *obj, uint32_t *c, int force_table)
{
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS) < 0)
        return -1;
#ifdef HALFSAT_X86_CRC
    if (have_hw && !force_table)
        *c = crc_hw(*c, (const unsigned char *)view.buf, (size_t)view.len);
    else
#endif
        *c = crc_table(*c, (const unsigned char *)view.buf, (size_t)view.len);
    (void)force_table;
    PyBuffer_Release(&view);
    return 0;
}

static PyObject *crc_common(PyObject *const *args, Py_ssize_t nargs, int force_table)
{
    uint32_t crc;
    if (crc_start(args, nargs, "crc32c(buffer, crc=0)", &crc) < 0)
        return NULL;
    uint32_t c = ~crc;
    if (crc_update(args[0], &c, force_table) < 0)
        return NULL;
    return PyLong_FromUnsignedLong(~c);
}

static PyObject *py_crc32c(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    return crc_common(args, nargs, 0);
}

static PyObject *py_crc32c_table(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    return crc_common(args, nargs, 1);
}

static PyObject *py_hardware(PyObject *self, PyObject *unused)
{
    return PyBool_FromLong(have_hw);
}

static PyObject *py_covariance_symmetry(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "covariance_symmetry(P, tol)");
        return NULL;
    }
    double tol = PyFloat_AsDouble(args[1]);
    if (tol == -1.0 && PyErr_Occurred())
        return NULL;
    Py_buffer v;
    if (PyObject_GetBuffer(args[0], &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    if (v.itemsize != 8 || v.format == NULL || strcmp(v.format, "d") != 0 || v.ndim != 2
        || v.shape[0] != v.shape[1] || v.shape[0] > 256) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_ValueError,
                        "covariance_symmetry: P must be a square float64 array (n <= 256)");
        return NULL;
    }
    const double *p = (const double *)v.buf;
    const Py_ssize_t n = v.shape[0];
    double sd[256];
    int nonfinite = 0, asym = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        sd[i] = sqrt(fabs(p[i * n + i]));
        if (!isfinite(sd[i]))
            nonfinite = 1;
    }
    for (Py_ssize_t i = 0; i < n && !nonfinite; i++) {
        const double *row = p + i * n;
        for (Py_ssize_t j = i + 1; j < n; j++) {
            const double d = fabs(row[j] - p[j * n + i]);
            if (!isfinite(d)) {
                nonfinite = 1;
                break;
            }
            if (d > (sd[i] * sd[j]) * tol)
                asym = 1;
        }
    }
    PyBuffer_Release(&v);
    return PyLong_FromLong(nonfinite ? 1 : (asym ? 2 : 0));
}


static PyObject *py_crc32c_many(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t crc;
    if (crc_start(args, nargs, "crc32c_many(buffers: tuple, crc=0)", &crc) < 0)
        return NULL;
    if (!PyTuple_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "crc32c_many: buffers must be a tuple");
        return NULL;
    }
    uint32_t c = ~crc;
    const Py_ssize_t n = PyTuple_GET_SIZE(args[0]);
    for (Py_ssize_t i = 0; i < n; i++)
        if (crc_update(PyTuple_GET_ITEM(args[0], i), &c, 0) < 0)
            return NULL;
    return PyLong_FromUnsignedLong(~c);
}

/* obj.<path[0]>.<path[1]>... as a new reference (NULL with the exception set) */
static PyObject *get_path(PyObject *obj, PyObject *path)
{
    if (!PyTuple_Check(path) || PyTuple_GET_SIZE(path) < 1) {
        PyErr_SetString(PyExc_TypeError, "pack_scalars: each path is a non-empty tuple of str");
        return NULL;
    }
    Py_INCREF(obj);
    for (Py_ssize_t k = 0; k < PyTuple_GET_SIZE(path); k++) {
        PyObject *next = PyObject_GetAttr(obj, PyTuple_GET_ITEM(path, k));
        Py_DECREF(obj);
        if (next == NULL)
            return NULL;
        obj = next;
    }
    return obj;
}

static PyObject *py_pack_scalars(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4 || !PyTuple_Check(args[1]) || !PyBytes_Check(args[2])) {
        PyErr_SetString(PyExc_TypeError,
                        "pack_scalars(obj, paths: tuple, kinds: bytes, out: writable buffer)");
        return NULL;
    }
    PyObject *obj = args[0], *paths = args[1];
    const char *kinds = PyBytes_AS_STRING(args[2]);
    const Py_ssize_t n = PyBytes_GET_SIZE(args[2]);
    if (PyTuple_GET_SIZE(paths) != n) {
        PyErr_SetString(PyExc_ValueError, "pack_scalars: one kind per path");
        return NULL;
    }
    Py_ssize_t need = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (kinds[i] == 'd' || kinds[i] == 'q')
            need += 8;
        else if (kinds[i] == '?')
            need += 1;
        else {
            PyErr_SetString(PyExc_ValueError, "pack_scalars: kinds are 'd', 'q' or '?'");
            return NULL;
        }
    }
    Py_buffer out;
    if (PyObject_GetBuffer(args[3], &out, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    if (out.len != need) {
        PyBuffer_Release(&out);
        PyErr_SetString(PyExc_ValueError, "pack_scalars: out is not the size the kinds need");
        return NULL;
    }
    unsigned char *p = (unsigned char *)out.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = get_path(obj, PyTuple_GET_ITEM(paths, i));
        if (v == NULL)
            goto fail;
        int err = 0;
        if (kinds[i] == 'd') {
            double x = PyFloat_AsDouble(v);
            if (x == -1.0 && PyErr_Occurred())
                err = 1;
            else
                err = PyFloat_Pack8(x, (char *)p, PY_LITTLE_ENDIAN) < 0;
            p += 8;
        } else if (kinds[i] == 'q') {
            /* struct: an int or an object with __index__, else an error */
            PyObject *ix = PyLong_Check(v) ? (Py_INCREF(v), v)
                         : (PyIndex_Check(v) ? PyNumber_Index(v) : NULL);
            if (ix == NULL) {
                if (!PyErr_Occurred())
                    PyErr_SetString(PyExc_TypeError, "pack_scalars: not an integer");
                err = 1;
            } else {
                long long x = PyLong_AsLongLong(ix);
                Py_DECREF(ix);
                if (x == -1 && PyErr_Occurred())
                    err = 1;
                else
                    memcpy(p, &x, 8);
            }
            p += 8;
        } else {
            int t = PyObject_IsTrue(v);
            if (t < 0)
                err = 1;
            else
                *p = (unsigned char)t;
            p += 1;
        }
        Py_DECREF(v);
        if (err)
            goto fail;
    }
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
fail:
    PyBuffer_Release(&out);
    return NULL;
}

/* a C-contiguous float64 buffer of exactly ``n`` elements; -1 with the exception set */
static int get_doubles(PyObject *obj, Py_buffer *v, Py_ssize_t n, const char *what)
{
    if (PyObject_GetBuffer(obj, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    if (v->itemsize != 8 || v->format == NULL || strcmp(v->format, "d") != 0
        || v->len != 8 * n) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_ValueError, "%s: a float64 buffer of %zd", what, n);
        return -1;
    }
    return 0;
}

static PyObject *py_unit_norm(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "unit_norm(q, tol)");
        return NULL;
    }
    double tol = PyFloat_AsDouble(args[1]);
    if (tol == -1.0 && PyErr_Occurred())
        return NULL;
    Py_buffer v;
    if (get_doubles(args[0], &v, 4, "unit_norm") < 0)
        return NULL;
    const double *q = (const double *)v.buf;
    const double n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    PyBuffer_Release(&v);
    return PyBool_FromLong(fabs(n2 - 1.0) <= tol);
}

static PyObject *py_motion_ok(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "motion_ok(rv0, rv1, dt, a)");
        return NULL;
    }
    const double dt = PyFloat_AsDouble(args[2]);
    if (dt == -1.0 && PyErr_Occurred())
        return NULL;
    const double a = PyFloat_AsDouble(args[3]);
    if (a == -1.0 && PyErr_Occurred())
        return NULL;
    Py_buffer b0, b1;
    if (get_doubles(args[0], &b0, 6, "motion_ok") < 0)
        return NULL;
    if (get_doubles(args[1], &b1, 6, "motion_ok") < 0) {
        PyBuffer_Release(&b0);
        return NULL;
    }
    const double *x0 = (const double *)b0.buf, *x1 = (const double *)b1.buf;
    const double lv = 2.0 * a * dt + 1e-6, lr = a * dt * dt + 1e-6;
    double d[3], e[3];
    for (int i = 0; i < 3; i++) {
        d[i] = x1[3 + i] - x0[3 + i];
        e[i] = x1[i] - x0[i] - x0[3 + i] * dt;
    }
    PyBuffer_Release(&b0);
    PyBuffer_Release(&b1);
    return PyBool_FromLong(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= lv * lv
                           && e[0] * e[0] + e[1] * e[1] + e[2] * e[2] <= lr * lr);
}

static PyMethodDef methods[] = {
    {"crc32c", (PyCFunction)(void (*)(void))py_crc32c, METH_FASTCALL,
     "crc32c(buffer, crc=0) -> int: CRC-32C of a contiguous buffer, continuing from crc."},
    {"crc32c_table", (PyCFunction)(void (*)(void))py_crc32c_table, METH_FASTCALL,
     "crc32c_table(buffer, crc=0) -> int: the same, always on the table path."},
    {"hardware", py_hardware, METH_NOARGS,
     "hardware() -> bool: crc32c uses the CPU's CRC-32C instruction."},
    {"crc32c_many", (PyCFunction)(void (*)(void))py_crc32c_many, METH_FASTCALL,
     "crc32c_many(buffers, crc=0) -> int: crc32c over a tuple of buffers in order."},
    {"pack_scalars", (PyCFunction)(void (*)(void))py_pack_scalars, METH_FASTCALL,
     "pack_scalars(obj, paths, kinds, out): attributes packed as struct '=' + kinds."},
    {"unit_norm", (PyCFunction)(void (*)(void))py_unit_norm, METH_FASTCALL,
     "unit_norm(q, tol) -> bool: | |q|^2 - 1 | <= tol for 4 float64."},
    {"motion_ok", (PyCFunction)(void (*)(void))py_motion_ok, METH_FASTCALL,
     "motion_ok(rv0, rv1, dt, a) -> bool: ParamGuard.motion_plausible's kinematic bound."},
    {"covariance_symmetry", (PyCFunction)(void (*)(void))py_covariance_symmetry, METH_FASTCALL,
     "covariance_symmetry(P, tol) -> 0 symmetric, 1 not finite, 2 asymmetric beyond tol."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "flight.fsw._guard_core",
                                       "Compiled checks of the MEKF upset guard "
                                       "(see flight/fsw/param_guard.py).",
                                       -1, methods};

PyMODINIT_FUNC PyInit__guard_core(void)
{
    table_init();
#ifdef HALFSAT_X86_CRC
    __builtin_cpu_init();
    have_hw = __builtin_cpu_supports("sse4.2");
#endif
    return PyModule_Create(&moduledef);
}
