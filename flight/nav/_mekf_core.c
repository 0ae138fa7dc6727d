/* flight.nav._mekf_core: the compiled hot path of the halfsat MEKF (flight/nav/mekf/).
 *
 * Why this exists: at 42 error states one filter cycle is ~40k multiply-adds,
 * a few microseconds of arithmetic, but in CPython + numpy each call costs
 * ~1 us whatever its size, and the numpy formulation of a cycle needs ~60 of
 * them (docs/mekf.md, bench/mekf.py). These kernels do the same arithmetic,
 * in the same order of operations where that matters, on the filter's own
 * preallocated numpy arrays (buffer protocol, no numpy C API, nothing
 * allocated): one call per strapdown step, one per covariance transition,
 * one per measurement update. The Workspace type (end of the file) holds the
 * buffers of one filter's arrays so that a whole IMU step or a whole 3-row
 * update is one call with scalar arguments, reusing the same *_core
 * functions as the per-kernel entry points.
 *
 * The filter's per-call logic (Workspace.propagate, .gps, .quaternion, near the end)
 * runs the nominal public call whole: input conversion, the checks, time, counters,
 * status bits, innovation statistics, the Earth rotation and the 10 Hz integrity check,
 * on the filter's own attributes; every other call goes back to the Python methods,
 * which stay the reference (tests/test_mekf_whole.py flies both, bit for bit).
 *
 * Why one file: the per-call logic, the Workspace and the kernels share the array
 * type, the *_core functions and their static inlining, and the per-kernel entry
 * points exist for the step-by-step path and its tests; a split would put the same
 * static helpers behind a header in two translation units for no reader's gain. The
 * sections below are in dependency order: arrays, scalar kernels, gravity, strapdown,
 * transition, update, correction, measurement models, IMU correction, integrity,
 * Workspace, the per-call logic, the module.
 *
 * Each kernel has a reference implementation in numpy in flight/nav/mekf/ (the
 * "numpy" backend, used when this module is not built); tests/test_mekf_core.py
 * checks every kernel against it and against independent formulas, and runs
 * the filter on both backends.
 *
 * Conventions (flight/math/quat.py): JPL quaternions [x, y, z, w], A(q) maps
 * inertial to body, A(p (x) q) = A(p) A(q). Matrices are float64; any
 * strides are accepted, P must be C-contiguous and square.
 *
 * Every kernel validates shapes and raises ValueError/TypeError on misuse
 * (a programming error); numerical trouble (non-finite values, a matrix that
 * is not positive definite) is reported through the return value, never by
 * raising, so the filter's integrity logic decides what to do.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* ------------------------------------------------------------------ arrays */

typedef struct {
    double *p;
    Py_ssize_t n0, n1; /* shape (n1 = 1 for vectors) */
    Py_ssize_t s0, s1; /* strides in elements */
    Py_buffer view;
    int held;
} Arr;

#define AT(a, i, j) ((a).p[(i) * (a).s0 + (j) * (a).s1])
#define AV(a, i) ((a).p[(i) * (a).s0])

/* Acquire a float64 buffer of ndim 1 or 2 with the given shape (-1: any). */
static int arr_get(PyObject *o, Arr *a, int ndim, Py_ssize_t n0, Py_ssize_t n1,
                   int writable, const char *name)
{
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    a->held = 0;
    if (PyObject_GetBuffer(o, &a->view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a %sfloat64 array", name,
                     writable ? "writeable " : "");
        return -1;
    }
    a->held = 1;
    Py_buffer *v = &a->view;
    if (v->itemsize != 8 || v->format == NULL || strcmp(v->format, "d") != 0
        || v->ndim != ndim) {
        PyErr_Format(PyExc_TypeError, "%s: expected a %d-d float64 array", name, ndim);
        return -1;
    }
    a->p = (double *)v->buf;
    a->n0 = v->shape[0];
    a->s0 = v->strides[0] / 8;
    a->n1 = ndim == 2 ? v->shape[1] : 1;
    a->s1 = ndim == 2 ? v->strides[1] / 8 : 0;
    if (v->strides[0] % 8 || (ndim == 2 && v->strides[1] % 8)) {
        PyErr_Format(PyExc_ValueError, "%s: strides not a multiple of 8", name);
        return -1;
    }
    if ((n0 >= 0 && a->n0 != n0) || (ndim == 2 && n1 >= 0 && a->n1 != n1)) {
        PyErr_Format(PyExc_ValueError, "%s: shape (%zd, %zd), expected (%zd, %zd)", name,
                     a->n0, a->n1, n0, n1);
        return -1;
    }
    return 0;
}

static void arr_release(Arr *a, int count)
{
    for (int i = 0; i < count; i++)
        if (a[i].held) {
            PyBuffer_Release(&a[i].view);
            a[i].held = 0;
        }
}

static int square_contiguous(Arr *a, const char *name)
{
    if (a->n0 != a->n1 || a->s1 != 1 || a->s0 != a->n1) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous square matrix", name);
        return -1;
    }
    return 0;
}

static int check_nargs(Py_ssize_t nargs, Py_ssize_t want, const char *fn)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", fn, want, nargs);
        return -1;
    }
    return 0;
}

/* Dot product of two length-n float64 rows. With GCC/Clang vector extensions it keeps
 * four partial sums in two 2-wide registers (SSE2 / NEON); the summation order differs
 * from a plain loop only by rounding. */
#if defined(__GNUC__)
typedef double v2d __attribute__((vector_size(16), aligned(8)));
static inline double dot(const double *a, const double *b, Py_ssize_t n)
{
    v2d s0 = {0.0, 0.0}, s1 = {0.0, 0.0};
    Py_ssize_t k = 0;
    for (; k + 4 <= n; k += 4) {
        s0 += *(const v2d *)(a + k) * *(const v2d *)(b + k);
        s1 += *(const v2d *)(a + k + 2) * *(const v2d *)(b + k + 2);
    }
    v2d t = s0 + s1;
    double r = t[0] + t[1];
    for (; k < n; k++)
        r += a[k] * b[k];
    return r;
}
#else
static inline double dot(const double *a, const double *b, Py_ssize_t n)
{
    double d0 = 0.0, d1 = 0.0, d2 = 0.0, d3 = 0.0;
    Py_ssize_t k = 0;
    for (; k + 4 <= n; k += 4) {
        d0 += a[k] * b[k];
        d1 += a[k + 1] * b[k + 1];
        d2 += a[k + 2] * b[k + 2];
        d3 += a[k + 3] * b[k + 3];
    }
    for (; k < n; k++)
        d0 += a[k] * b[k];
    return (d0 + d1) + (d2 + d3);
}
#endif

/* ------------------------------------------------------------------ scalar kernels
 * The same formulas as flight/nav/mekf_kernels.py (dcm, rotvec_quat, quat_mul_unit). */

static void dcm(const double q[4], double a[9])
{
    double x = q[0], y = q[1], z = q[2], w = q[3];
    double xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
    double wx = w * x, wy = w * y, wz = w * z;
    a[0] = 1.0 - 2.0 * (yy + zz); a[1] = 2.0 * (xy + wz); a[2] = 2.0 * (xz - wy);
    a[3] = 2.0 * (xy - wz); a[4] = 1.0 - 2.0 * (xx + zz); a[5] = 2.0 * (yz + wx);
    a[6] = 2.0 * (xz + wy); a[7] = 2.0 * (yz - wx); a[8] = 1.0 - 2.0 * (xx + yy);
}

static void rotvec_quat(double tx, double ty, double tz, double q[4])
{
    double t2 = tx * tx + ty * ty + tz * tz;
    if (!(t2 < INFINITY)) {
        q[0] = q[1] = q[2] = q[3] = NAN;
        return;
    }
    double t = sqrt(t2);
    double s = t < 1e-6 ? 0.5 - t2 / 48.0 : sin(0.5 * t) / t;
    q[0] = s * tx; q[1] = s * ty; q[2] = s * tz; q[3] = cos(0.5 * t);
}

static void quat_mul_unit(const double p[4], const double q[4], double out[4])
{
    double x = p[3] * q[0] + q[3] * p[0] - (p[1] * q[2] - p[2] * q[1]);
    double y = p[3] * q[1] + q[3] * p[1] - (p[2] * q[0] - p[0] * q[2]);
    double z = p[3] * q[2] + q[3] * p[2] - (p[0] * q[1] - p[1] * q[0]);
    double w = p[3] * q[3] - (p[0] * q[0] + p[1] * q[1] + p[2] * q[2]);
    double n = sqrt(x * x + y * y + z * z + w * w);
    if (n > 0.0 && isfinite(n)) {
        double inv = 1.0 / n;
        x *= inv; y *= inv; z *= inv; w *= inv;
    }
    out[0] = x; out[1] = y; out[2] = z; out[3] = w;
}

/* ------------------------------------------------------------------ gravity */

/* Zonal gravity (m/s^2) as flight.env.gravity._accel_into, with the constants passed in
 * gc = [GM (m^3/s^2), a (m), r_min (m), J_0 .. J_6] (built once from flight.env.gravity,
 * so the numbers live in one place): the Legendre sums S_F = sum J_n s^n P'_{n+1},
 * S_G = sum J_n s^n P'_n (s = a / |r|, u = pole . r / |r|) and
 * g = -mu/r^3 ((1 - S_F) r + |r| S_G pole). NaN below r_min or for non-finite r. */
static void gravity_accel(const double *gc, int degree, const double r[3], const double p[3],
                          double out[3])
{
    double rho2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    if (!(rho2 >= gc[2] * gc[2] && isfinite(rho2))) {
        out[0] = out[1] = out[2] = NAN;
        return;
    }
    double rho = sqrt(rho2);
    double u = (p[0] * r[0] + p[1] * r[1] + p[2] * r[2]) / rho;
    double s = gc[1] / rho, sn = s;
    double p_prev = 1.0, p_k = u, d_prev = 0.0, d_k = 1.0, sf = 0.0, sg = 0.0;
    for (int k = 1; k <= degree; k++) {
        int c = 2 * k + 1;
        double p_next = (c * u * p_k - k * p_prev) / (k + 1);
        double d_next = d_prev + c * p_k;
        if (k >= 2) {
            double w = gc[3 + k] * sn;
            sf += w * d_next;
            sg += w * d_k;
        }
        sn *= s;
        p_prev = p_k;
        p_k = p_next;
        d_prev = d_k;
        d_k = d_next;
    }
    double mu_r3 = gc[0] / (rho2 * rho);
    double f = -mu_r3 * (1.0 - sf), g = -mu_r3 * rho * sg;
    for (int i = 0; i < 3; i++)
        out[i] = f * r[i] + g * p[i];
}

/* ------------------------------------------------------------------ strapdown */

/* The arithmetic of strapdown() on its ten validated arrays (xs, q, u7, omega_prev,
 * g_eci, a_t, dfac, acc, pole, grav). */
enum { SD_XS, SD_Q, SD_U7, SD_WP, SD_G, SD_ATR, SD_DF, SD_ACC, SD_POLE, SD_GRAV };
static void strapdown_core(Arr *a, double h, int have_prev, int degree)
{
    double f[3], om[3], th[3], qm[4], A[9];
    for (int i = 0; i < 3; i++) {
        f[i] = AV(a[SD_U7], i);
        om[i] = AV(a[SD_U7], 3 + i);
    }
    for (int i = 0; i < 3; i++)
        th[i] = have_prev ? 0.5 * (om[i] + AV(a[SD_WP], i)) * h : om[i] * h;
    for (int i = 0; i < 4; i++)
        qm[i] = AV(a[SD_Q], i);
    dcm(qm, A); /* A(q-) */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            AT(a[SD_ATR], i, j) = A[3 * j + i];
    /* specific force at mid-step, inertial */
    double t0 = 0.5 * th[0], t1 = 0.5 * th[1], t2 = 0.5 * th[2];
    double fm0 = f[0] + (t1 * f[2] - t2 * f[1]);
    double fm1 = f[1] + (t2 * f[0] - t0 * f[2]);
    double fm2 = f[2] + (t0 * f[1] - t1 * f[0]);
    double fi0 = A[0] * fm0 + A[3] * fm1 + A[6] * fm2;
    double fi1 = A[1] * fm0 + A[4] * fm1 + A[7] * fm2;
    double fi2 = A[2] * fm0 + A[5] * fm1 + A[8] * fm2;
    /* attitude */
    double dq[4], qp[4], adq[9];
    rotvec_quat(th[0], th[1], th[2], dq);
    quat_mul_unit(dq, qm, qp);
    for (int i = 0; i < 4; i++)
        AV(a[SD_Q], i) = qp[i];
    dcm(dq, adq);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            AT(a[SD_DF], 6 + i, j) = adq[3 * i + j];
    /* translation, gravity at r- */
    double rm[3] = {AV(a[SD_XS], 0), AV(a[SD_XS], 1), AV(a[SD_XS], 2)}, pole[3], gc[10], g[3];
    for (int i = 0; i < 3; i++)
        pole[i] = AV(a[SD_POLE], i);
    for (int i = 0; i < 10; i++)
        gc[i] = AV(a[SD_GRAV], i);
    gravity_accel(gc, degree, rm, pole, g);
    for (int i = 0; i < 3; i++)
        AV(a[SD_G], i) = g[i];
    double acc[3] = {fi0 + g[0], fi1 + g[1], fi2 + g[2]};
    double hh = 0.5 * h * h;
    for (int i = 0; i < 3; i++) {
        double r = AV(a[SD_XS], i), v = AV(a[SD_XS], 3 + i);
        AV(a[SD_XS], i) = r + v * h + acc[i] * hh;
        AV(a[SD_XS], 3 + i) = v + acc[i] * h;
        AV(a[SD_ACC], i) = acc[i];
        AV(a[SD_WP], i) = om[i]; /* the rate of this sample, for the next trapezoid */
    }
}

PyDoc_STRVAR(strapdown_doc,
"strapdown(xs, q, u7, omega_prev, g_eci, a_t, dfac, acc, h, have_prev, pole, grav, degree)\n"
"\n"
"One strapdown step of length h (s), in place: the same formulas as the numpy\n"
"backend of Mekf._step. u7 = [f_hat (m/s^2), omega_hat (rad/s), 1] (body);\n"
"theta is the trapezoidal rate over the step when have_prev, else omega h;\n"
"q <- normalize(q(theta) (x) q) (JPL); specific force rotated at mid-step,\n"
"A(q_mid)^T f ~ A^T (f + theta/2 x f); r, v in GCRF with the zonal gravity at\n"
"r- (see gravity_accel; pole = ITRF z in GCRF, grav = [GM, a, r_min, J_0..J_6],\n"
"degree 0..6), written to g_eci. Writes a_t = A(q-)^T, the attitude\n"
"block A(dq) into dfac[6:9, 0:3], the inertial acceleration into acc and\n"
"omega_hat into omega_prev (for the next step's trapezoid).");

static PyObject *py_strapdown(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[10] = {0};
    enum { XS, Q, U7, WP, G, ATR, DF, ACC, POLE, GRAV };
    if (check_nargs(nargs, 13, "strapdown") < 0)
        return NULL;
    double h = PyFloat_AsDouble(args[8]);
    int have_prev = PyObject_IsTrue(args[9]);
    long degree = PyLong_AsLong(args[12]);
    if (PyErr_Occurred() || have_prev < 0)
        return NULL;
    if (degree < 0 || degree > 6) {
        PyErr_SetString(PyExc_ValueError, "strapdown: degree must be 0..6");
        return NULL;
    }
    if (arr_get(args[0], &a[XS], 1, -1, 1, 1, "xs") < 0 || a[XS].n0 < 6
        || arr_get(args[1], &a[Q], 1, 4, 1, 1, "q") < 0
        || arr_get(args[2], &a[U7], 1, 7, 1, 0, "u7") < 0
        || arr_get(args[3], &a[WP], 1, 3, 1, 1, "omega_prev") < 0
        || arr_get(args[4], &a[G], 1, 3, 1, 1, "g_eci") < 0
        || arr_get(args[5], &a[ATR], 2, 3, 3, 1, "a_t") < 0
        || arr_get(args[6], &a[DF], 2, 9, 9, 1, "dfac") < 0
        || arr_get(args[7], &a[ACC], 1, 3, 1, 1, "acc") < 0
        || arr_get(args[10], &a[POLE], 1, 3, 1, 0, "pole") < 0
        || arr_get(args[11], &a[GRAV], 1, 10, 1, 0, "grav") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "xs: expected at least 6 elements");
        arr_release(a, 10);
        return NULL;
    }
    strapdown_core(a, h, have_prev, (int)degree);
    arr_release(a, 10);
    Py_RETURN_NONE;
}

/* The arithmetic of imu_sample() on its five validated arrays; y = [w, f]. */
static void imu_sample_core(Arr *a, const double y[6])
{
    double df[3], dw[3];
    for (int i = 0; i < 3; i++) {
        dw[i] = y[i] - AV(a[4], i);
        df[i] = y[3 + i] - AV(a[3], i);
    }
    for (int i = 0; i < 3; i++) {
        AV(a[0], i) = AT(a[1], i, 0) * df[0] + AT(a[1], i, 1) * df[1] + AT(a[1], i, 2) * df[2];
        AV(a[0], 3 + i) = AT(a[2], i, 0) * dw[0] + AT(a[2], i, 1) * dw[1]
                          + AT(a[2], i, 2) * dw[2];
    }
}

PyDoc_STRVAR(imu_sample_doc,
"imu_sample(u7, k_a_inv, k_g_inv, b_a, b_g, w0, w1, w2, f0, f1, f2)\n"
"\n"
"Corrected IMU sample (flight.nav.imu_model): u7[0:3] = K_a^-1 (f - b_a) (m/s^2),\n"
"u7[3:6] = K_g^-1 (w - b_g) (rad/s), from the raw gyro w and accelerometer f.");

static PyObject *py_imu_sample(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[5] = {0};
    if (check_nargs(nargs, 11, "imu_sample") < 0)
        return NULL;
    double y[6];
    for (int i = 0; i < 6; i++)
        y[i] = PyFloat_AsDouble(args[5 + i]);
    if (PyErr_Occurred())
        return NULL;
    if (arr_get(args[0], &a[0], 1, 7, 1, 1, "u7") < 0
        || arr_get(args[1], &a[1], 2, 3, 3, 0, "k_a_inv") < 0
        || arr_get(args[2], &a[2], 2, 3, 3, 0, "k_g_inv") < 0
        || arr_get(args[3], &a[3], 1, 3, 1, 0, "b_a") < 0
        || arr_get(args[4], &a[4], 1, 3, 1, 0, "b_g") < 0) {
        arr_release(a, 5);
        return NULL;
    }
    imu_sample_core(a, y);
    arr_release(a, 5);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ transition factor */

/* The arithmetic of build_phi() on its six validated arrays (tpl, u7, tpl_out
 * contiguous, a_t, dfac, phi_out). */
enum { BP_TPL, BP_U7, BP_TO, BP_ATR, BP_DF, BP_PO };
static void build_phi_core(Arr *a)
{
    double u[7];
    for (int k = 0; k < 7; k++)
        u[k] = AV(a[BP_U7], k);
    for (Py_ssize_t i = 0; i < 378; i++) {
        double s = 0.0;
        for (int k = 0; k < 7; k++)
            s += AT(a[BP_TPL], i, k) * u[k];
        AV(a[BP_TO], i) = s;
    }
    const double *rr = a[BP_TO].p; /* contiguous (checked by the callers) */
    for (int rb = 0; rb < 2; rb++)
        for (int i = 0; i < 3; i++)
            for (int c = 0; c < 9; c++) {
                double s = 0.0;
                for (int k = 0; k < 3; k++)
                    s += AT(a[BP_ATR], i, k) * rr[27 * rb + 9 * k + c];
                AT(a[BP_DF], 3 * rb + i, c) = s;
            }
    const double *x = rr + 54; /* 9 x 36, row-major */
    for (int i = 0; i < 9; i++)
        for (int j = 0; j < 36; j++) {
            double s = 0.0;
            for (int k = 0; k < 9; k++)
                s += AT(a[BP_DF], i, k) * x[36 * k + j];
            AT(a[BP_PO], i, j) = s;
        }
}

/* build_phi_core restricted to the active dense columns (Workspace.step of a reduced
 * layout): the template rows of R (54) and of X's active columns only, then D X for
 * those columns, written straight into phi_top's state columns. Each element is the
 * same sum in the same order as in build_phi_core (bit-identical); the template
 * output of inactive columns is left stale (only this function and build_phi read it,
 * and build_phi rewrites all of it). */
static void build_phi_active(Arr *a, const int *dcol, const int *scol, int nc, Arr *PT)
{
    double u[7];
    for (int k = 0; k < 7; k++)
        u[k] = AV(a[BP_U7], k);
    double *to = a[BP_TO].p; /* contiguous (checked by the callers) */
    for (Py_ssize_t i = 0; i < 54; i++) {
        double s = 0.0;
        for (int k = 0; k < 7; k++)
            s += AT(a[BP_TPL], i, k) * u[k];
        to[i] = s;
    }
    for (int r = 0; r < 9; r++)
        for (int ci = 0; ci < nc; ci++) {
            const Py_ssize_t i = 54 + 36 * r + dcol[ci];
            double s = 0.0;
            for (int k = 0; k < 7; k++)
                s += AT(a[BP_TPL], i, k) * u[k];
            to[i] = s;
        }
    for (int rb = 0; rb < 2; rb++)
        for (int i = 0; i < 3; i++)
            for (int c = 0; c < 9; c++) {
                double s = 0.0;
                for (int k = 0; k < 3; k++)
                    s += AT(a[BP_ATR], i, k) * to[27 * rb + 9 * k + c];
                AT(a[BP_DF], 3 * rb + i, c) = s;
            }
    const double *x = to + 54;
    for (int i = 0; i < 9; i++)
        for (int ci = 0; ci < nc; ci++) {
            const int j = dcol[ci];
            double s = 0.0;
            for (int k = 0; k < 9; k++)
                s += AT(a[BP_DF], i, k) * x[36 * k + j];
            AT(*PT, i, scol[ci]) = s;
        }
}

PyDoc_STRVAR(build_phi_doc,
"build_phi(tpl, u7, tpl_out, a_t, dfac, phi_out)\n"
"\n"
"The attitude and IMU columns of Phi_top as in Mekf._build_phi: tpl_out = tpl u7\n"
"(378); rows 0..5 of the factor D are A^T R with R = tpl_out[:54] as (2, 3, 9);\n"
"phi_out (9 x 36, any strides) = D X with X = tpl_out[54:] as (9, 36). Rows\n"
"6..8 of D (A(dq), 0, -h I) are left as the caller set them.");

static PyObject *py_build_phi(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[6] = {0};
    enum { TPL, U7, TO, ATR, DF, PO };
    if (check_nargs(nargs, 6, "build_phi") < 0)
        return NULL;
    if (arr_get(args[0], &a[TPL], 2, 378, 7, 0, "tpl") < 0
        || arr_get(args[1], &a[U7], 1, 7, 1, 0, "u7") < 0
        || arr_get(args[2], &a[TO], 1, 378, 1, 1, "tpl_out") < 0
        || arr_get(args[3], &a[ATR], 2, 3, 3, 0, "a_t") < 0
        || arr_get(args[4], &a[DF], 2, 9, 9, 1, "dfac") < 0
        || arr_get(args[5], &a[PO], 2, 9, 36, 1, "phi_out") < 0) {
        arr_release(a, 6);
        return NULL;
    }
    if (a[TO].s0 != 1) {
        PyErr_SetString(PyExc_ValueError, "tpl_out: expected a contiguous vector");
        arr_release(a, 6);
        return NULL;
    }
    build_phi_core(a);
    arr_release(a, 6);
    Py_RETURN_NONE;
}

/* The arithmetic of attitude_block() on validated arrays. */
static void attitude_block_core(Arr *df, const Arr *w, double h)
{
    double dq[4], adq[9];
    rotvec_quat(AV((*w), 0) * h, AV((*w), 1) * h, AV((*w), 2) * h, dq);
    dcm(dq, adq);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            AT((*df), 6 + i, j) = adq[3 * i + j];
}

PyDoc_STRVAR(attitude_block_doc,
"attitude_block(dfac, w, h)\n"
"\n"
"dfac[6:9, 0:3] = A(q(theta)) = exp(-[theta x]) with theta = w h: the attitude\n"
"rows of the transition factor at the rate w (3, rad/s) instead of the\n"
"strapdown's sample (Mekf._build_phi, filter.rate_linearisation_tau_s).");

static PyObject *py_attitude_block(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[2] = {0};
    if (check_nargs(nargs, 3, "attitude_block") < 0)
        return NULL;
    double h = PyFloat_AsDouble(args[2]);
    if (PyErr_Occurred())
        return NULL;
    if (arr_get(args[0], &a[0], 2, 9, 9, 1, "dfac") < 0
        || arr_get(args[1], &a[1], 1, 3, 1, 0, "w") < 0) {
        arr_release(a, 2);
        return NULL;
    }
    attitude_block_core(&a[0], &a[1], h);
    arr_release(a, 2);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ covariance transition */

/* P <- Phi P Phi^T + Q (see transition_doc); n <= 64. T = phi_top P is computed
 * row by row in blocks of 8 columns held in registers while the non-zero entries of
 * the phi row are summed in order (the same additions, in the same order, as a
 * row-streaming loop: bit-identical, fewer loads and stores). */
static void transition_core(double *p, Py_ssize_t n, const Arr *PHI, const Arr *QD, Arr *T)
{
    int cols[64];
    int nc = 0;
    for (Py_ssize_t k = 0; k < n; k++) {
        int nz = 0;
        for (int i = 0; i < 9 && !nz; i++)
            nz = AT(*PHI, i, k) != 0.0;
        if (nz)
            cols[nc++] = (int)k;
    }
    double t[9][64], phi[9][64];
    for (int i = 0; i < 9; i++)
        for (int c = 0; c < nc; c++)
            phi[i][c] = AT(*PHI, i, cols[c]);
    for (int i = 0; i < 9; i++) {
        double fl[64];
        const double *rows[64];
        int nl = 0;
        for (int c = 0; c < nc; c++)
            if (phi[i][c] != 0.0) {
                fl[nl] = phi[i][c];
                rows[nl++] = p + cols[c] * n;
            }
        double *ti = t[i];
        Py_ssize_t j0 = 0;
        for (; j0 + 8 <= n; j0 += 8) {
#if defined(__GNUC__)
            v2d c0 = {0.0, 0.0}, c1 = {0.0, 0.0}, c2 = {0.0, 0.0}, c3 = {0.0, 0.0};
            for (int l = 0; l < nl; l++) {
                const double *pr = rows[l] + j0;
                const v2d f = {fl[l], fl[l]};
                c0 += f * *(const v2d *)pr;
                c1 += f * *(const v2d *)(pr + 2);
                c2 += f * *(const v2d *)(pr + 4);
                c3 += f * *(const v2d *)(pr + 6);
            }
            *(v2d *)(ti + j0) = c0;
            *(v2d *)(ti + j0 + 2) = c1;
            *(v2d *)(ti + j0 + 4) = c2;
            *(v2d *)(ti + j0 + 6) = c3;
#else
            double acc[8] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
            for (int l = 0; l < nl; l++) {
                const double f = fl[l], *pr = rows[l] + j0;
                for (int jj = 0; jj < 8; jj++)
                    acc[jj] += f * pr[jj];
            }
            for (int jj = 0; jj < 8; jj++)
                ti[j0 + jj] = acc[jj];
#endif
        }
        for (Py_ssize_t j = j0; j < n; j++) {
            double acc = 0.0;
            for (int l = 0; l < nl; l++)
                acc += fl[l] * rows[l][j];
            ti[j] = acc;
        }
        for (Py_ssize_t j = 0; j < n; j++)
            AT(*T, i, j) = ti[j];
    }
    /* P_dd = T phi_top^T + qd (upper triangle, mirrored) */
    for (int i = 0; i < 9; i++)
        for (int j = i; j < 9; j++) {
            double s = 0.0;
            for (int c = 0; c < nc; c++)
                s += t[i][cols[c]] * phi[j][c];
            s += 0.5 * (AT(*QD, i, j) + AT(*QD, j, i));
            p[i * n + j] = s;
            p[j * n + i] = s;
        }
    for (int i = 0; i < 9; i++)
        for (Py_ssize_t j = 9; j < n; j++) {
            double v = t[i][j];
            p[i * n + j] = v;
            p[j * n + i] = v;
        }
}

PyDoc_STRVAR(transition_doc,
"transition(P, phi_top, qd, t9n)\n"
"\n"
"P <- Phi P Phi^T + Q for Phi = [[phi_top], [0, I]] (phi_top 9 x n) and Q\n"
"non-zero only in its leading 9 x 9 block qd: T = phi_top P (into t9n),\n"
"P_dd = T phi_top^T + qd, P_dc = T[:, 9:], P_cd = P_dc^T; P_cc is untouched.\n"
"Columns of phi_top that are zero in every row are skipped (the measurement-\n"
"bias blocks). The result is exactly symmetric.");

static PyObject *py_transition(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[4] = {0};
    enum { P, PHI, QD, T };
    if (check_nargs(nargs, 4, "transition") < 0)
        return NULL;
    if (arr_get(args[0], &a[P], 2, -1, -1, 1, "P") < 0 || square_contiguous(&a[P], "P") < 0
        || arr_get(args[1], &a[PHI], 2, 9, a[P].n0, 0, "phi_top") < 0
        || arr_get(args[2], &a[QD], 2, 9, 9, 0, "qd") < 0
        || arr_get(args[3], &a[T], 2, 9, a[P].n0, 1, "t9n") < 0) {
        arr_release(a, 4);
        return NULL;
    }
    const Py_ssize_t n = a[P].n0;
    if (n < 9 || n > 64) {
        PyErr_SetString(PyExc_ValueError, "transition: n must be 9..64");
        arr_release(a, 4);
        return NULL;
    }
    transition_core(a[P].p, n, &a[PHI], &a[QD], &a[T]);
    arr_release(a, 4);
    Py_RETURN_NONE;
}

/* The arithmetic of accumulate() on validated arrays (n = columns, 9..64). */
static void accumulate_core(const Arr *PHIa, Arr *ACCa, Arr *QAa, const Arr *QDa, Py_ssize_t n)
{
    double dd[9][9], acc[9][64], q[9][9], t[9][9];
    for (int i = 0; i < 9; i++)
        for (int k = 0; k < 9; k++) {
            dd[i][k] = AT((*PHIa), i, k);
            q[i][k] = AT((*QAa), i, k);
        }
    for (int k = 0; k < 9; k++)
        for (Py_ssize_t j = 0; j < n; j++)
            acc[k][j] = AT((*ACCa), k, j);
    for (int i = 0; i < 9; i++) {
        double row[64];
        for (Py_ssize_t j = 0; j < n; j++)
            row[j] = j < 9 ? 0.0 : AT((*PHIa), i, j);
        for (int k = 0; k < 9; k++) {
            double f = dd[i][k];
            if (f == 0.0)
                continue;
            for (Py_ssize_t j = 0; j < n; j++)
                row[j] += f * acc[k][j];
        }
        for (Py_ssize_t j = 0; j < n; j++)
            AT((*ACCa), i, j) = row[j];
    }
    for (int i = 0; i < 9; i++) /* t = Phi_dd q */
        for (int j = 0; j < 9; j++) {
            double v = 0.0;
            for (int k = 0; k < 9; k++)
                v += dd[i][k] * q[k][j];
            t[i][j] = v;
        }
    for (int i = 0; i < 9; i++) /* q_acc = t Phi_dd^T + qd */
        for (int j = i; j < 9; j++) {
            double v = 0.5 * (AT((*QDa), i, j) + AT((*QDa), j, i));
            for (int k = 0; k < 9; k++)
                v += t[i][k] * dd[j][k];
            AT((*QAa), i, j) = v;
            AT((*QAa), j, i) = v;
        }
}

PyDoc_STRVAR(accumulate_doc,
"accumulate(phi_top, phi_acc, q_acc, qd)\n"
"\n"
"The accumulated covariance mode of Mekf._propagate_covariance: with\n"
"Phi_k = [[phi_top], [0, I]] and the running product Phi_acc = [[phi_acc], [0, I]],\n"
"phi_acc <- phi_top[:, :9] phi_acc + [0 | phi_top[:, 9:]] and\n"
"q_acc <- Phi_dd q_acc Phi_dd^T + qd (Phi_dd = phi_top[:, :9]; result symmetric).");

static PyObject *py_accumulate(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[4] = {0};
    enum { PHI, ACC, QA, QD };
    if (check_nargs(nargs, 4, "accumulate") < 0)
        return NULL;
    if (arr_get(args[0], &a[PHI], 2, 9, -1, 0, "phi_top") < 0
        || arr_get(args[1], &a[ACC], 2, 9, a[PHI].n1, 1, "phi_acc") < 0
        || arr_get(args[2], &a[QA], 2, 9, 9, 1, "q_acc") < 0
        || arr_get(args[3], &a[QD], 2, 9, 9, 0, "qd") < 0) {
        arr_release(a, 4);
        return NULL;
    }
    const Py_ssize_t n = a[PHI].n1;
    if (n < 9 || n > 64) {
        PyErr_SetString(PyExc_ValueError, "accumulate: n must be 9..64");
        arr_release(a, 4);
        return NULL;
    }
    accumulate_core(&a[PHI], &a[ACC], &a[QA], &a[QD], n);
    arr_release(a, 4);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ measurement update */

/* Inverse of a symmetric positive definite m x m (m <= 3), symmetric part used;
 * Sylvester's criterion as flight.nav.mekf_kernels.inverse_spd. 0 on success. */
static int inverse_spd(const double *s, int m, double *inv)
{
    if (m == 1) {
        double a = s[0];
        if (!(a > 0.0 && isfinite(a)))
            return -1;
        inv[0] = 1.0 / a;
        return 0;
    }
    if (m == 2) {
        double a = s[0], b = 0.5 * (s[1] + s[2]), d = s[3];
        double det = a * d - b * b;
        if (!(a > 0.0 && det > 0.0 && isfinite(det)))
            return -1;
        double r = 1.0 / det;
        inv[0] = d * r; inv[1] = -b * r; inv[2] = -b * r; inv[3] = a * r;
        return 0;
    }
    double a = s[0], d = s[4], f = s[8];
    double b = 0.5 * (s[1] + s[3]), c = 0.5 * (s[2] + s[6]), e = 0.5 * (s[5] + s[7]);
    double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
    double det = a * c00 + b * c01 + c * c02;
    if (!(a > 0.0 && a * d - b * b > 0.0 && det > 0.0 && isfinite(det)))
        return -1;
    double r = 1.0 / det;
    inv[0] = c00 * r; inv[1] = c01 * r; inv[2] = c02 * r;
    inv[3] = c01 * r; inv[4] = (a * f - c * c) * r; inv[5] = (b * c - a * e) * r;
    inv[6] = c02 * r; inv[7] = inv[5]; inv[8] = (a * d - b * b) * r;
    return 0;
}

/* The arithmetic of fuse() (see fuse_doc) on validated arrays: m = rows of H (1..3),
 * n <= 64, P C-contiguous n x n. keep: NULL, or n flags (0.0: a consider state, whose
 * gain row is zeroed: the Schmidt-Kalman update, exact in the Joseph form for any gain).
 * Returns nis, or NaN when S is not positive definite or not finite (nothing written
 * to P). */
static double fuse_core(double *p, Py_ssize_t n, const Arr *Ha, const Arr *Ra, const Arr *Ya,
                        double thr, int apply, Arr *CTa, Arr *Sa, Arr *SIa, Arr *KTa, Arr *DXa,
                        Arr *INa, Arr *SGa, const Arr *KEEPa)
{
    const int m = (int)Ha->n0;
    /* non-zero columns of H */
    int cols[64];
    int nc = 0;
    for (Py_ssize_t k = 0; k < n; k++) {
        int nz = 0;
        for (int i = 0; i < m && !nz; i++)
            nz = AT(*Ha, i, k) != 0.0;
        if (nz)
            cols[nc++] = (int)k;
    }
    /* C^T = H P */
    double ct[3][64];
    for (int i = 0; i < m; i++) {
        for (Py_ssize_t j = 0; j < n; j++)
            ct[i][j] = 0.0;
        for (int c = 0; c < nc; c++) {
            int k = cols[c];
            double hk = AT(*Ha, i, k);
            const double *prow = p + k * n;
            for (Py_ssize_t j = 0; j < n; j++)
                ct[i][j] += hk * prow[j];
        }
        for (Py_ssize_t j = 0; j < n; j++)
            AT(*CTa, i, j) = ct[i][j];
    }
    /* S = C^T H^T + R */
    double s[9], si[9];
    for (int i = 0; i < m; i++)
        for (int j = 0; j < m; j++) {
            double v = AT(*Ra, i, j);
            for (int c = 0; c < nc; c++)
                v += ct[i][cols[c]] * AT(*Ha, j, cols[c]);
            s[i * m + j] = v;
            AT(*Sa, i, j) = v;
        }
    double y[3];
    for (int i = 0; i < m; i++)
        y[i] = AV(*Ya, i);
    if (inverse_spd(s, m, si) < 0)
        return NAN;
    double nis = 0.0;
    for (int i = 0; i < m; i++) {
        double acc = 0.0;
        for (int j = 0; j < m; j++)
            acc += si[i * m + j] * y[j];
        nis += y[i] * acc;
    }
    for (int i = 0; i < m; i++)
        for (int j = 0; j < m; j++)
            AT(*SIa, i, j) = si[i * m + j];
    for (int i = 0; i < 3; i++) {
        AV(*INa, i) = i < m ? y[i] : 0.0;
        AV(*SGa, i) = i < m ? sqrt(s[i * m + i] > 0.0 ? s[i * m + i] : 0.0) : 0.0;
    }
    if (!(nis <= thr) || !apply)
        return nis;
    /* K^T = S^-1 C^T ; dx = K y ; W = S K^T - C^T */
    double kt[3][64], w[3][64];
    for (int i = 0; i < m; i++)
        for (Py_ssize_t j = 0; j < n; j++) {
            double v = 0.0;
            for (int k = 0; k < m; k++)
                v += si[i * m + k] * ct[k][j];
            if (KEEPa != NULL && AV(*KEEPa, j) == 0.0)
                v = 0.0; /* consider state: zero gain */
            kt[i][j] = v;
            AT(*KTa, i, j) = v;
        }
    for (Py_ssize_t j = 0; j < n; j++) {
        double v = 0.0;
        for (int i = 0; i < m; i++)
            v += y[i] * kt[i][j];
        AV(*DXa, j) = v;
    }
    for (int i = 0; i < m; i++)
        for (Py_ssize_t j = 0; j < n; j++) {
            double v = -ct[i][j];
            for (int k = 0; k < m; k++)
                v += s[i * m + k] * kt[k][j];
            w[i][j] = v;
        }
    /* P += W^T K^T - K C^T  (= -K C^T - C K^T + K S K^T), upper triangle mirrored. One
     * pass over each row of P for all m terms (added in the order k = 0, 1, 2, as m
     * separate passes would: the same rounding, a third of the loads and stores); the
     * inner loop runs along contiguous rows (vectorised). */
    if (m == 3) {
        const double *k0 = kt[0], *k1 = kt[1], *k2 = kt[2];
        const double *c0 = ct[0], *c1 = ct[1], *c2 = ct[2];
        for (Py_ssize_t i = 0; i < n; i++) {
            double *prow = p + i * n;
            const double w0 = w[0][i], w1 = w[1][i], w2 = w[2][i];
            const double a0 = k0[i], a1 = k1[i], a2 = k2[i];
            for (Py_ssize_t j = i; j < n; j++) {
                double v = prow[j];
                v += w0 * k0[j] - a0 * c0[j];
                v += w1 * k1[j] - a1 * c1[j];
                v += w2 * k2[j] - a2 * c2[j];
                prow[j] = v;
            }
        }
    } else {
        for (Py_ssize_t i = 0; i < n; i++) {
            double *prow = p + i * n;
            for (int k = 0; k < m; k++) {
                const double wi = w[k][i], ki = kt[k][i];
                const double *ktk = kt[k], *ctk = ct[k];
                for (Py_ssize_t j = i; j < n; j++)
                    prow[j] += wi * ktk[j] - ki * ctk[j];
            }
        }
    }
    for (Py_ssize_t i = 1; i < n; i++)
        for (Py_ssize_t j = 0; j < i; j++)
            p[i * n + j] = p[j * n + i];
    return nis;
}

PyDoc_STRVAR(fuse_doc,
"fuse(P, H, R, y, threshold, apply, ct, s, s_inv, kt, dx, innov, sigma[, keep]) -> nis\n"
"\n"
"Innovation test and, when nis <= threshold and apply, the Joseph-form update\n"
"of Mekf._fuse (m = rows of H, 1..3): C^T = H P (into ct, m x n), S = C^T H^T + R\n"
"(into s), S^-1 (into s_inv, Sylvester-checked), nis = y^T S^-1 y; then\n"
"K^T = S^-1 C^T (into kt), dx = K y (into dx) and\n"
"P <- P - K C^T - C K^T + K S K^T (expanded Joseph form, exact for any gain;\n"
"upper triangle computed and mirrored). Returns nis, or NaN when S is not\n"
"positive definite or not finite (nothing is then written to P). When S is\n"
"valid, innov (3) and sigma (3) receive y and sqrt(diag S), zero-padded.\n"
"keep (n, optional): 0.0 marks a consider state, whose gain row is set to zero\n"
"(Schmidt-Kalman; the Joseph form above holds for any gain).");

static PyObject *py_fuse(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[12] = {0};
    enum { P, H, R, Y, CT, S, SI, KT, DX, IN, SG, KEEP };
    if (nargs != 14 && check_nargs(nargs, 13, "fuse") < 0)
        return NULL;
    double thr = PyFloat_AsDouble(args[4]);
    int apply = PyObject_IsTrue(args[5]);
    if ((thr == -1.0 && PyErr_Occurred()) || apply < 0)
        return NULL;
    if (arr_get(args[0], &a[P], 2, -1, -1, 1, "P") < 0 || square_contiguous(&a[P], "P") < 0
        || arr_get(args[1], &a[H], 2, -1, a[P].n0, 0, "H") < 0) {
        arr_release(a, 11);
        return NULL;
    }
    const Py_ssize_t n = a[P].n0;
    const int m = (int)a[H].n0;
    if (m < 1 || m > 3 || n > 64) {
        PyErr_SetString(PyExc_ValueError, "fuse: H must have 1..3 rows and n <= 64");
        arr_release(a, 11);
        return NULL;
    }
    if (arr_get(args[2], &a[R], 2, m, m, 0, "R") < 0
        || arr_get(args[3], &a[Y], 1, m, 1, 0, "y") < 0
        || arr_get(args[6], &a[CT], 2, m, n, 1, "ct") < 0
        || arr_get(args[7], &a[S], 2, m, m, 1, "s") < 0
        || arr_get(args[8], &a[SI], 2, m, m, 1, "s_inv") < 0
        || arr_get(args[9], &a[KT], 2, m, n, 1, "kt") < 0
        || arr_get(args[10], &a[DX], 1, n, 1, 1, "dx") < 0
        || arr_get(args[11], &a[IN], 1, 3, 1, 1, "innov") < 0
        || arr_get(args[12], &a[SG], 1, 3, 1, 1, "sigma") < 0
        || (nargs == 14 && arr_get(args[13], &a[KEEP], 1, n, 1, 0, "keep") < 0)) {
        arr_release(a, 12);
        return NULL;
    }
    double nis = fuse_core(a[P].p, n, &a[H], &a[R], &a[Y], thr, apply, &a[CT], &a[S], &a[SI],
                           &a[KT], &a[DX], &a[IN], &a[SG], nargs == 14 ? &a[KEEP] : NULL);
    arr_release(a, 12);
    return PyFloat_FromDouble(nis);
}

/* ------------------------------------------------------------------ correction */

static void reset_rows_cols(double *p, Py_ssize_t n, Py_ssize_t i0, double h0, double h1,
                            double h2)
{
    const double g[9] = {1.0, h2, -h1, -h2, 1.0, h0, h1, -h0, 1.0};
    for (Py_ssize_t j = 0; j < n; j++) { /* rows: G P_att,* */
        double c0 = p[i0 * n + j], c1 = p[(i0 + 1) * n + j], c2 = p[(i0 + 2) * n + j];
        for (int i = 0; i < 3; i++)
            p[(i0 + i) * n + j] = g[3 * i] * c0 + g[3 * i + 1] * c1 + g[3 * i + 2] * c2;
    }
    for (Py_ssize_t j = 0; j < n; j++) { /* columns: P_*,att G^T */
        double *row = p + j * n + i0;
        double c0 = row[0], c1 = row[1], c2 = row[2];
        for (int i = 0; i < 3; i++)
            row[i] = c0 * g[3 * i] + c1 * g[3 * i + 1] + c2 * g[3 * i + 2];
    }
}

/* The arithmetic of correct() (see correct_doc) on validated arrays; when att_corr is
 * not NULL the attitude correction dx[i0:i0+3] is added to it first (the rate estimate's
 * attitude corrections, Mekf._apply_correction). */
static void correct_core(Arr *xs, const Arr *dx, Arr *qa, double *p, Py_ssize_t n,
                         Py_ssize_t i0, int exact, Arr *att_corr)
{
    if (att_corr != NULL)
        for (int i = 0; i < 3; i++)
            AV(*att_corr, i) += AV(*dx, i0 + i);
    for (Py_ssize_t j = 0; j < n; j++)
        AV(*xs, j) += AV(*dx, j);
    double h0 = 0.5 * AV(*xs, i0), h1 = 0.5 * AV(*xs, i0 + 1), h2 = 0.5 * AV(*xs, i0 + 2);
    AV(*xs, i0) = AV(*xs, i0 + 1) = AV(*xs, i0 + 2) = 0.0;
    double e = 1.0 / sqrt(1.0 + h0 * h0 + h1 * h1 + h2 * h2);
    double dq[4] = {h0 * e, h1 * e, h2 * e, e}, q[4], out[4];
    for (int i = 0; i < 4; i++)
        q[i] = AV(*qa, i);
    quat_mul_unit(dq, q, out);
    for (int i = 0; i < 4; i++)
        AV(*qa, i) = out[i];
    if (exact)
        reset_rows_cols(p, n, i0, h0, h1, h2);
}

PyDoc_STRVAR(correct_doc,
"correct(xs, dx, q, P, i_att[, jacobian=True])\n"
"\n"
"Mekf._apply_correction in one call: xs += dx (r, v and every estimated\n"
"block; the attitude slot i_att..i_att+2 is scratch and zeroed); the attitude\n"
"reset of the paper's eq. 1, q <- normalize([dalpha/2; 1] (x) q); and, when\n"
"jacobian is true, the covariance reset Jacobian G = I - [dalpha/2 x] on the\n"
"attitude rows and columns of P (see attitude_reset); else P is untouched.");

static PyObject *py_correct(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[4] = {0};
    enum { XS, DX, Q, P };
    if (nargs != 6 && check_nargs(nargs, 5, "correct") < 0)
        return NULL;
    int exact = nargs == 6 ? PyObject_IsTrue(args[5]) : 1;
    if (exact < 0)
        return NULL;
    Py_ssize_t i0 = PyLong_AsSsize_t(args[4]);
    if (i0 == -1 && PyErr_Occurred())
        return NULL;
    if (arr_get(args[3], &a[P], 2, -1, -1, 1, "P") < 0 || square_contiguous(&a[P], "P") < 0
        || arr_get(args[0], &a[XS], 1, a[P].n0, 1, 1, "xs") < 0
        || arr_get(args[1], &a[DX], 1, a[P].n0, 1, 0, "dx") < 0
        || arr_get(args[2], &a[Q], 1, 4, 1, 1, "q") < 0) {
        arr_release(a, 4);
        return NULL;
    }
    const Py_ssize_t n = a[P].n0;
    if (i0 < 0 || i0 + 3 > n) {
        PyErr_SetString(PyExc_ValueError, "correct: i_att out of range");
        arr_release(a, 4);
        return NULL;
    }
    correct_core(&a[XS], &a[DX], &a[Q], a[P].p, n, i0, exact, NULL);
    arr_release(a, 4);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ attitude reset */

PyDoc_STRVAR(attitude_reset_doc,
"attitude_reset(P, i0, hx, hy, hz)\n"
"\n"
"Covariance reset Jacobian of Mekf._apply_correction on the attitude rows and\n"
"columns i0..i0+2: P_att,* <- G P_att,*, then P_*,att <- P_*,att G^T, with\n"
"G = I - [h x], h = dalpha_hat / 2 (rad).");

static PyObject *py_attitude_reset(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[1] = {0};
    if (check_nargs(nargs, 5, "attitude_reset") < 0)
        return NULL;
    Py_ssize_t i0 = PyLong_AsSsize_t(args[1]);
    double h0 = PyFloat_AsDouble(args[2]), h1 = PyFloat_AsDouble(args[3]),
           h2 = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred())
        return NULL;
    if (arr_get(args[0], &a[0], 2, -1, -1, 1, "P") < 0 || square_contiguous(&a[0], "P") < 0) {
        arr_release(a, 1);
        return NULL;
    }
    const Py_ssize_t n = a[0].n0;
    if (i0 < 0 || i0 + 3 > n) {
        PyErr_SetString(PyExc_ValueError, "attitude_reset: i0 out of range");
        arr_release(a, 1);
        return NULL;
    }
    reset_rows_cols(a[0].p, n, i0, h0, h1, h2);
    arr_release(a, 1);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ quaternion measurement */

/* d log(exp(b + db) (x) exp(-b)) / d db, as flight.nav.mekf_kernels.bias_jacobian. */
static void bias_jacobian(double x, double y, double z, double j[9])
{
    double t2 = x * x + y * y + z * z, c1, c2;
    if (!(t2 < INFINITY)) {
        for (int i = 0; i < 9; i++)
            j[i] = NAN;
        return;
    }
    if (t2 < 1e-8) {
        c1 = 0.5 - t2 / 24.0;
        c2 = 1.0 / 6.0 - t2 / 120.0;
    } else {
        double t = sqrt(t2);
        c1 = (1.0 - cos(t)) / t2;
        c2 = (t - sin(t)) / (t2 * t);
    }
    j[0] = 1.0 + c2 * (x * x - t2); j[1] = c1 * z + c2 * x * y; j[2] = -c1 * y + c2 * x * z;
    j[3] = -c1 * z + c2 * y * x; j[4] = 1.0 + c2 * (y * y - t2); j[5] = c1 * x + c2 * y * z;
    j[6] = c1 * y + c2 * z * x; j[7] = -c1 * x + c2 * z * y; j[8] = 1.0 + c2 * (z * z - t2);
}

/* Rotation vector of a unit quaternion, as flight.math.quat.to_rotvec (w >= 0 representative). */
static void to_rotvec(const double q[4], double out[3])
{
    double ex = q[0], ey = q[1], ez = q[2], w = q[3];
    if (w < 0.0) {
        ex = -ex; ey = -ey; ez = -ez; w = -w;
    }
    double s = sqrt(ex * ex + ey * ey + ez * ez);
    double k = s < 0.5e-6 ? (w > 0.0 ? 2.0 / w : 2.0) : 2.0 * atan2(s, w) / s;
    out[0] = k * ex; out[1] = k * ey; out[2] = k * ez;
}

/* The arithmetic of quaternion_model() (see its doc) on validated arrays; b = b_q
 * (read only when ib >= 0). */
static void quaternion_core(const double q[4], const double b[3], const double qm[4],
                            Arr *H, Py_ssize_t ia, Py_ssize_t ib, Arr *Y, Arr *R,
                            double r_var)
{
    double h[4], e[4], ab[9], jb[9];
    if (r_var > 0.0)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                AT((*R), i, j) = i == j ? r_var : 0.0;
    if (ib >= 0) {
        double b0 = b[0], b1 = b[1], b2 = b[2];
        rotvec_quat(b0, b1, b2, e);
        quat_mul_unit(e, q, h);
        dcm(e, ab);
        bias_jacobian(b0, b1, b2, jb);
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++) {
                AT((*H), r, ia + c) = ab[3 * r + c];
                AT((*H), r, ib + c) = jb[3 * r + c];
            }
        double rm[9], t[9];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                rm[3 * i + j] = AT((*R), i, j);
        for (int i = 0; i < 3; i++) /* t = J R */
            for (int j = 0; j < 3; j++)
                t[3 * i + j] = jb[3 * i] * rm[j] + jb[3 * i + 1] * rm[3 + j]
                               + jb[3 * i + 2] * rm[6 + j];
        for (int i = 0; i < 3; i++) /* R = t J^T */
            for (int j = 0; j < 3; j++)
                AT((*R), i, j) = t[3 * i] * jb[3 * j] + t[3 * i + 1] * jb[3 * j + 1]
                                 + t[3 * i + 2] * jb[3 * j + 2];
    } else {
        for (int i = 0; i < 4; i++)
            h[i] = q[i];
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                AT((*H), r, ia + c) = r == c ? 1.0 : 0.0;
    }
    double hinv[4] = {-h[0], -h[1], -h[2], h[3]}, d[4], yv[3];
    quat_mul_unit(qm, hinv, d);
    to_rotvec(d, yv);
    for (int i = 0; i < 3; i++)
        AV((*Y), i) = yv[i];
}

PyDoc_STRVAR(quaternion_model_doc,
"quaternion_model(q, b_q, q_meas, H, i_att, i_bq, y, R, r_var)\n"
"\n"
"Derived-quaternion measurement model of Mekf.update_quaternion (paper eq. 2,\n"
"q_meas = exp(b_q + eta) (x) q_true), linearised at the estimate: prediction\n"
"h = exp(b_q) (x) q, innovation y = log(q_meas (x) h^-1) (rad), H[:, i_att:+3] =\n"
"A(exp(b_q)), H[:, i_bq:+3] = J(b_q) (the SO(3) left Jacobian of\n"
"flight.nav.mekf_kernels.bias_jacobian) and R <- J R J^T. With i_bq < 0 (no b_q\n"
"block) h = q and H_att = I. r_var > 0 first sets R = r_var I; otherwise R holds\n"
"the caller's 3 x 3 covariance.");

static PyObject *py_quaternion_model(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[6] = {0};
    enum { Q, BQ, QM, H, Y, R };
    if (check_nargs(nargs, 9, "quaternion_model") < 0)
        return NULL;
    Py_ssize_t ia = PyLong_AsSsize_t(args[4]), ib = PyLong_AsSsize_t(args[5]);
    double r_var = PyFloat_AsDouble(args[8]);
    if (PyErr_Occurred())
        return NULL;
    if (arr_get(args[0], &a[Q], 1, 4, 1, 0, "q") < 0
        || arr_get(args[1], &a[BQ], 1, 3, 1, 0, "b_q") < 0
        || arr_get(args[2], &a[QM], 1, 4, 1, 0, "q_meas") < 0
        || arr_get(args[3], &a[H], 2, 3, -1, 1, "H") < 0
        || arr_get(args[6], &a[Y], 1, 3, 1, 1, "y") < 0
        || arr_get(args[7], &a[R], 2, 3, 3, 1, "R") < 0) {
        arr_release(a, 6);
        return NULL;
    }
    if (ia < 0 || ia + 3 > a[H].n1 || ib + 3 > a[H].n1) {
        PyErr_SetString(PyExc_ValueError, "quaternion_model: block index out of range");
        arr_release(a, 6);
        return NULL;
    }
    double q[4], qm[4], b[3] = {0.0, 0.0, 0.0};
    for (int i = 0; i < 4; i++) {
        q[i] = AV(a[Q], i);
        qm[i] = AV(a[QM], i);
    }
    if (ib >= 0)
        for (int i = 0; i < 3; i++)
            b[i] = AV(a[BQ], i);
    quaternion_core(q, b, qm, &a[H], ia, ib, &a[Y], &a[R], r_var);
    arr_release(a, 6);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ GPS measurements */

/* r and v carried back by lag >= 0 along the last acceleration (Mekf._rv_at). */
static void rv_at(const Arr *xs, const Arr *acc, double lag, double r[3], double v[3])
{
    for (int i = 0; i < 3; i++) {
        r[i] = AV(*xs, i);
        v[i] = AV(*xs, 3 + i);
    }
    if (lag > 0.0) {
        double hl = 0.5 * lag * lag;
        for (int i = 0; i < 3; i++) {
            double a = AV(*acc, i);
            r[i] = r[i] - v[i] * lag + a * hl;
            v[i] = v[i] - a * lag;
        }
    }
}

static void fill_diag3(Arr *r, double var)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            AT(*r, i, j) = i == j ? var : 0.0;
}

/* Both GPS models take (xs, acc, lag, rot, aux_a, aux_b, flag, i_bias, H, y, R, r_var,
 * z0, z1, z2); aux_a, aux_b and flag are model-specific. */
typedef struct {
    Arr a[7]; /* xs, acc, rot, aux_a, aux_b, H, y; R is a[7] below */
    Arr r;
    double lag, r_var, z[3];
    int flag;
    Py_ssize_t ib;
} GpsArgs;

static void gps_release(GpsArgs *g)
{
    arr_release(g->a, 7);
    arr_release(&g->r, 1);
}

static int gps_args(PyObject *const *args, Py_ssize_t nargs, const char *fn, int aux_a_ndim,
                    Py_ssize_t aux_a_n, int aux_b_ndim, GpsArgs *g)
{
    memset(g, 0, sizeof(*g));
    if (check_nargs(nargs, 15, fn) < 0)
        return -1;
    g->lag = PyFloat_AsDouble(args[2]);
    g->flag = PyObject_IsTrue(args[6]);
    g->ib = PyLong_AsSsize_t(args[7]);
    g->r_var = PyFloat_AsDouble(args[11]);
    for (int i = 0; i < 3; i++)
        g->z[i] = PyFloat_AsDouble(args[12 + i]);
    if (PyErr_Occurred() || g->flag < 0)
        return -1;
    Arr *a = g->a;
    if (arr_get(args[0], &a[0], 1, -1, 1, 0, "xs") < 0
        || arr_get(args[1], &a[1], 1, 3, 1, 0, "acc") < 0
        || arr_get(args[3], &a[2], 2, 3, 3, 0, "rot") < 0
        || arr_get(args[4], &a[3], aux_a_ndim, aux_a_n, 3, 0, "aux_a") < 0
        || arr_get(args[5], &a[4], aux_b_ndim, 3, 3, 0, "aux_b") < 0
        || arr_get(args[8], &a[5], 2, 3, a[0].n0, 1, "H") < 0
        || arr_get(args[9], &a[6], 1, 3, 1, 1, "y") < 0
        || arr_get(args[10], &g->r, 2, 3, 3, 1, "R") < 0) {
        gps_release(g);
        return -1;
    }
    if (a[0].n0 < 9 || g->ib + 3 > a[0].n0) {
        PyErr_Format(PyExc_ValueError, "%s: bad state size or bias index", fn);
        gps_release(g);
        return -1;
    }
    return 0;
}

/* y = z - (R^T u + b), b = xs[ib:ib+3] when ib >= 0: the ECEF innovation of both GPS models */
static void ecef_innovation(const GpsArgs *g, const double u[3])
{
    const Arr *xs = &g->a[0], *rot = &g->a[2];
    for (int i = 0; i < 3; i++) {
        double e = AT(*rot, 0, i) * u[0] + AT(*rot, 1, i) * u[1] + AT(*rot, 2, i) * u[2];
        if (g->ib >= 0)
            e += AV(*xs, g->ib + i);
        AV(g->a[6], i) = g->z[i] - e;
    }
}

/* The arithmetic of gps_position_model() on validated arrays. */
static void gps_position_core(GpsArgs *gp)
{
    const Arr *rot = &gp->a[2], *qa = &gp->a[3], *lev = &gp->a[4];
    Arr *H = &gp->a[5];
    double r[3], v[3], A[9];
    double lag = gp->lag;
    rv_at(&gp->a[0], &gp->a[1], lag, r, v);
    if (lag < 0.0)
        lag = 0.0;
    if (gp->flag) {
        double q[4] = {AV(*qa, 0), AV(*qa, 1), AV(*qa, 2), AV(*qa, 3)};
        dcm(q, A);
        for (int i = 0; i < 3; i++) /* + A^T l */
            r[i] += A[i] * AV(*lev, 0) + A[3 + i] * AV(*lev, 1) + A[6 + i] * AV(*lev, 2);
    }
    ecef_innovation(gp, r);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            AT(*H, i, j) = AT(*rot, j, i);
            AT(*H, i, 3 + j) = -lag * AT(*rot, j, i);
        }
    if (gp->flag) { /* -R^T A^T [l x] */
        double lb0 = AV(*lev, 0), lb1 = AV(*lev, 1), lb2 = AV(*lev, 2);
        const double lx[9] = {0.0, -lb2, lb1, lb2, 0.0, -lb0, -lb1, lb0, 0.0};
        double m[9];
        for (int i = 0; i < 3; i++) /* m = A^T [l x] */
            for (int j = 0; j < 3; j++)
                m[3 * i + j] = A[i] * lx[j] + A[3 + i] * lx[3 + j] + A[6 + i] * lx[6 + j];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                AT(*H, i, 6 + j) = -(AT(*rot, 0, i) * m[j] + AT(*rot, 1, i) * m[3 + j]
                                     + AT(*rot, 2, i) * m[6 + j]);
    }
    fill_diag3(&gp->r, gp->r_var);
}

PyDoc_STRVAR(gps_position_model_doc,
"gps_position_model(xs, acc, lag, rot, q, lever_body, use_lever, i_bp, H, y, R, r_var, z0, z1, z2)\n"
"\n"
"GPS position model of Mekf.update_gps_position at the measurement time\n"
"t - lag: z = R^T (r(t - lag) + A(q)^T l) + b_p, with r(t - lag) = r - v lag +\n"
"a lag^2 / 2 (a = acc, the inertial acceleration of the last step), R = rot\n"
"(ECEF -> GCRF). Writes y = z - prediction, H[:, 0:3] = R^T, H[:, 3:6] =\n"
"-lag R^T, H[:, 6:9] = -R^T A^T [l x] when use_lever (the b_p block of H is\n"
"constant and set by the caller), R = r_var I. i_bp < 0: no b_p block.");

static PyObject *py_gps_position_model(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    GpsArgs g;
    if (gps_args(args, nargs, "gps_position_model", 1, 4, 1, &g) < 0)
        return NULL;
    gps_position_core(&g);
    gps_release(&g);
    Py_RETURN_NONE;
}

/* The arithmetic of gps_velocity_model() on validated arrays. */

static void gps_velocity_core(GpsArgs *gp)
{
    const Arr *rot = &gp->a[2], *w = &gp->a[3], *nrw = &gp->a[4];
    Arr *H = &gp->a[5];
    double r[3], v[3];
    rv_at(&gp->a[0], &gp->a[1], gp->lag, r, v);
    double w0 = AV(*w, 0), w1 = AV(*w, 1), w2 = AV(*w, 2);
    double q[3] = {v[0] - (w1 * r[2] - w2 * r[1]), v[1] - (w2 * r[0] - w0 * r[2]),
                   v[2] - (w0 * r[1] - w1 * r[0])};
    ecef_innovation(gp, q);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            AT(*H, i, j) = AT(*nrw, i, j);
            AT(*H, i, 3 + j) = AT(*rot, j, i);
        }
    fill_diag3(&gp->r, gp->r_var);
}

PyDoc_STRVAR(gps_velocity_model_doc,
"gps_velocity_model(xs, acc, lag, rot, omega_e, neg_rt_wx, unused, i_bv, H, y, R, r_var, z0, z1, z2)\n"
"\n"
"GPS velocity model of Mekf.update_gps_velocity at the measurement time: z =\n"
"R^T (v - omega_E x r) + b_v with r, v carried back by lag as in\n"
"gps_position_model. Writes y, H[:, 0:3] = -R^T [omega_E x] (neg_rt_wx),\n"
"H[:, 3:6] = R^T and R = r_var I (the b_v block of H is set by the caller).");

static PyObject *py_gps_velocity_model(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    GpsArgs g;
    if (gps_args(args, nargs, "gps_velocity_model", 1, 3, 2, &g) < 0)
        return NULL;
    gps_velocity_core(&g);
    gps_release(&g);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ vector measurement */

PyDoc_STRVAR(vector_model_doc,
"vector_model(q, H, i_att, y, R, E, var, b0, b1, b2, r0, r1, r2)\n"
"\n"
"Direction measurement model of Mekf.update_vector: u_body = A(q_true) u_ref + n\n"
"with u_body = b / |b|, u_ref = r / |r| (both non-zero, checked by the caller).\n"
"With the prediction h = A(q) u_ref and the tangent basis e1 = normalize(h x c)\n"
"(c the axis least aligned with h), e2 = h x e1: y = [e1 . u_body, e2 . u_body],\n"
"H = E [h x] on the attitude columns (zero elsewhere), R = var I (2 x 2); the\n"
"basis rows e1, e2 are written to E (2 x 3).");

static PyObject *py_vector_model(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[5] = {0};
    enum { Q, H, Y, R, E };
    if (check_nargs(nargs, 13, "vector_model") < 0)
        return NULL;
    Py_ssize_t ia = PyLong_AsSsize_t(args[2]);
    double var = PyFloat_AsDouble(args[6]);
    double b[3], u[3];
    for (int i = 0; i < 3; i++) {
        b[i] = PyFloat_AsDouble(args[7 + i]);
        u[i] = PyFloat_AsDouble(args[10 + i]);
    }
    if (PyErr_Occurred())
        return NULL;
    if (arr_get(args[0], &a[Q], 1, 4, 1, 0, "q") < 0
        || arr_get(args[1], &a[H], 2, 2, -1, 1, "H") < 0
        || arr_get(args[3], &a[Y], 1, 2, 1, 1, "y") < 0
        || arr_get(args[4], &a[R], 2, 2, 2, 1, "R") < 0
        || arr_get(args[5], &a[E], 2, 2, 3, 1, "E") < 0) {
        arr_release(a, 5);
        return NULL;
    }
    if (ia < 0 || ia + 3 > a[H].n1) {
        PyErr_SetString(PyExc_ValueError, "vector_model: i_att out of range");
        arr_release(a, 5);
        return NULL;
    }
    double nb = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
    double nr = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    double q[4] = {AV(a[Q], 0), AV(a[Q], 1), AV(a[Q], 2), AV(a[Q], 3)}, A[9], hp[3];
    dcm(q, A);
    for (int i = 0; i < 3; i++) {
        b[i] /= nb;
        u[i] /= nr;
    }
    for (int i = 0; i < 3; i++)
        hp[i] = A[3 * i] * u[0] + A[3 * i + 1] * u[1] + A[3 * i + 2] * u[2];
    double x0 = fabs(hp[0]), x1 = fabs(hp[1]), x2 = fabs(hp[2]);
    int ax = (x0 <= x1 && x0 <= x2) ? 0 : (x1 <= x2 ? 1 : 2);
    double c[3] = {ax == 0, ax == 1, ax == 2};
    double e0[3] = {hp[1] * c[2] - hp[2] * c[1], hp[2] * c[0] - hp[0] * c[2],
                    hp[0] * c[1] - hp[1] * c[0]};
    double ne = sqrt(e0[0] * e0[0] + e0[1] * e0[1] + e0[2] * e0[2]);
    for (int i = 0; i < 3; i++)
        e0[i] /= ne;
    double e1[3] = {hp[1] * e0[2] - hp[2] * e0[1], hp[2] * e0[0] - hp[0] * e0[2],
                    hp[0] * e0[1] - hp[1] * e0[0]};
    AV(a[Y], 0) = e0[0] * b[0] + e0[1] * b[1] + e0[2] * b[2];
    AV(a[Y], 1) = e1[0] * b[0] + e1[1] * b[1] + e1[2] * b[2];
    const double hx[9] = {0.0, -hp[2], hp[1], hp[2], 0.0, -hp[0], -hp[1], hp[0], 0.0};
    for (int r = 0; r < 2; r++) {
        const double *e = r == 0 ? e0 : e1;
        for (Py_ssize_t j = 0; j < a[H].n1; j++)
            AT(a[H], r, j) = 0.0;
        for (int j = 0; j < 3; j++) {
            AT(a[H], r, ia + j) = e[0] * hx[j] + e[1] * hx[3 + j] + e[2] * hx[6 + j];
            AT(a[E], r, j) = e[j];
        }
    }
    AT(a[R], 0, 0) = AT(a[R], 1, 1) = var;
    AT(a[R], 0, 1) = AT(a[R], 1, 0) = 0.0;
    arr_release(a, 5);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ IMU correction */

PyDoc_STRVAR(imu_refresh_doc,
"imu_refresh(s_a, gamma_a, s_g, gamma_g, k_a_inv, k_g_inv, sens_a, sens_g, tpl_a, tpl_g) -> bool\n"
"\n"
"Mekf._refresh_imu_correction: K = I + diag(s) - [mu x] + N(nu) for both sensors\n"
"(flight.nav.imu_model.error_tuple), K^-1 by cofactors into k_a_inv / k_g_inv, and\n"
"the IMU part of the transition template tpl = K^-1 sens (3 x 84 each). False\n"
"when a K is singular (that K^-1 is then the identity).");

static int kinv_from(const Arr *s, const Arr *g, double inv[9])
{
    double s0 = AV(*s, 0), s1 = AV(*s, 1), s2 = AV(*s, 2);
    double mx = AV(*g, 0), my = AV(*g, 1), mz = AV(*g, 2);
    double nx = AV(*g, 3), ny = AV(*g, 4), nz = AV(*g, 5);
    double a00 = 1.0 + s0, a01 = mz + nz, a02 = -my + ny;
    double a10 = -mz + nz, a11 = 1.0 + s1, a12 = mx + nx;
    double a20 = my + ny, a21 = -mx + nx, a22 = 1.0 + s2;
    double c00 = a11 * a22 - a12 * a21, c01 = a12 * a20 - a10 * a22, c02 = a10 * a21 - a11 * a20;
    double det = a00 * c00 + a01 * c01 + a02 * c02;
    if (!(fabs(det) > 1e-300)) {
        for (int i = 0; i < 9; i++)
            inv[i] = (i % 4 == 0) ? 1.0 : 0.0;
        return 0;
    }
    double r = 1.0 / det;
    inv[0] = c00 * r; inv[1] = (a02 * a21 - a01 * a22) * r; inv[2] = (a01 * a12 - a02 * a11) * r;
    inv[3] = c01 * r; inv[4] = (a00 * a22 - a02 * a20) * r; inv[5] = (a02 * a10 - a00 * a12) * r;
    inv[6] = c02 * r; inv[7] = (a01 * a20 - a00 * a21) * r; inv[8] = (a00 * a11 - a01 * a10) * r;
    return 1;
}

/* The arithmetic of imu_refresh() on its ten validated arrays, in its argument order. */
static int imu_refresh_core(Arr *a)
{
    int ok = 1;
    for (int k = 0; k < 2; k++) {
        double inv[9];
        ok &= kinv_from(&a[2 * k], &a[2 * k + 1], inv);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                AT(a[4 + k], i, j) = inv[3 * i + j];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 84; j++)
                AT(a[8 + k], i, j) = inv[3 * i] * AT(a[6 + k], 0, j)
                                     + inv[3 * i + 1] * AT(a[6 + k], 1, j)
                                     + inv[3 * i + 2] * AT(a[6 + k], 2, j);
    }
    return ok;
}

static PyObject *py_imu_refresh(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[10] = {0};
    if (check_nargs(nargs, 10, "imu_refresh") < 0)
        return NULL;
    if (arr_get(args[0], &a[0], 1, 3, 1, 0, "s_a") < 0
        || arr_get(args[1], &a[1], 1, 6, 1, 0, "gamma_a") < 0
        || arr_get(args[2], &a[2], 1, 3, 1, 0, "s_g") < 0
        || arr_get(args[3], &a[3], 1, 6, 1, 0, "gamma_g") < 0
        || arr_get(args[4], &a[4], 2, 3, 3, 1, "k_a_inv") < 0
        || arr_get(args[5], &a[5], 2, 3, 3, 1, "k_g_inv") < 0
        || arr_get(args[6], &a[6], 2, 3, 84, 0, "sens_a") < 0
        || arr_get(args[7], &a[7], 2, 3, 84, 0, "sens_g") < 0
        || arr_get(args[8], &a[8], 2, 3, 84, 1, "tpl_a") < 0
        || arr_get(args[9], &a[9], 2, 3, 84, 1, "tpl_g") < 0) {
        arr_release(a, 10);
        return NULL;
    }
    int ok = imu_refresh_core(a);
    arr_release(a, 10);
    return PyBool_FromLong(ok);
}

/* ------------------------------------------------------------------ integrity */

static void symmetrize_core(double *p, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = i + 1; j < n; j++) {
            double v = 0.5 * (p[i * n + j] + p[j * n + i]);
            p[i * n + j] = v;
            p[j * n + i] = v;
        }
}

PyDoc_STRVAR(symmetrize_doc,
"symmetrize(P)\n\nP <- (P + P^T) / 2 in place.");

static PyObject *py_symmetrize(PyObject *self, PyObject *arg)
{
    Arr a[1] = {0};
    if (arr_get(arg, &a[0], 2, -1, -1, 1, "P") < 0 || square_contiguous(&a[0], "P") < 0) {
        arr_release(a, 1);
        return NULL;
    }
    symmetrize_core(a[0].p, a[0].n0);
    arr_release(a, 1);
    Py_RETURN_NONE;
}

/* Cholesky factorisation P = U^T U in place on the upper triangle of u (row-major,
 * n x n; the strict lower triangle is neither read nor written). Right-looking
 * (outer-product) form: after pivot j, row j is scaled and its outer product is
 * subtracted from the trailing rows, so every inner loop runs along a contiguous row
 * (vectorised; Golub and Van Loan, Matrix Computations, 4th ed., alg. 4.2.2 on the
 * transpose). Returns 1 when every pivot is positive and finite, i.e. P is positive
 * definite (a NaN or Inf anywhere in the triangle reaches a later pivot), else 0. */
static void chol_pivot_rows(double *u, Py_ssize_t n, Py_ssize_t j0, Py_ssize_t j1, int *ok)
{
    /* pivots j0..j1-1 unblocked: each scales its row and updates the rows up to j1 - 1 */
    for (Py_ssize_t j = j0; j < j1 && *ok; j++) {
        double *uj = u + j * n;
        double d = uj[j];
        if (!(d > 0.0 && isfinite(d))) {
            *ok = 0;
            return;
        }
        d = sqrt(d);
        uj[j] = d;
        const double r = 1.0 / d; /* one division per pivot: divisions are slow */
        for (Py_ssize_t k = j + 1; k < n; k++)
            uj[k] *= r;
        for (Py_ssize_t i = j + 1; i < j1; i++) {
            const double a = uj[i];
            double *ui = u + i * n;
            for (Py_ssize_t k = i; k < n; k++)
                ui[k] -= a * uj[k];
        }
    }
}

static int chol_upper(double *restrict u, Py_ssize_t n)
{
    /* Blocked by four pivots: the rows of a block of four are factored against each other
     * (chol_pivot_rows), then their four outer products are subtracted from each trailing
     * row in one pass, in pivot order: the same subtractions in the same order as the
     * unblocked algorithm (bit-identical), with a quarter of the passes over the rows. */
    int ok = 1;
    Py_ssize_t j = 0;
    for (; j + 4 <= n; j += 4) {
        chol_pivot_rows(u, n, j, j + 4, &ok);
        if (!ok)
            return 0;
        const double *r0 = u + j * n, *r1 = r0 + n, *r2 = r1 + n, *r3 = r2 + n;
        for (Py_ssize_t i = j + 4; i < n; i++) {
            const double a0 = r0[i], a1 = r1[i], a2 = r2[i], a3 = r3[i];
            double *ui = u + i * n;
            for (Py_ssize_t k = i; k < n; k++) {
                double v = ui[k];
                v -= a0 * r0[k];
                v -= a1 * r1[k];
                v -= a2 * r2[k];
                v -= a3 * r3[k];
                ui[k] = v;
            }
        }
    }
    chol_pivot_rows(u, n, j, n, &ok);
    return ok;
}

/* u := the upper triangle of P (from_lower 1: transposed from its lower triangle; 0:
 * copied row by row, the same for a symmetric P; 2: P is symmetrised in place first,
 * P <- (P + P^T) / 2 as symmetrize(), and its upper triangle copied), with identity rows
 * and columns for the states j with skip[j] != 0 and P[j, j] == 0; then chol_upper. The
 * skip test reads P's diagonal, which symmetrising does not change. */
static int chol_prepare_and_factor(double *p, double *u, Py_ssize_t n, const Arr *skipa,
                                   int from_lower)
{
    int skip[64], any_skip = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        skip[i] = AV(*skipa, i) != 0.0 && p[i * n + i] == 0.0;
        any_skip |= skip[i];
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double *ui = u + i * n;
        if (from_lower == 1)
            for (Py_ssize_t j = i; j < n; j++)
                ui[j] = p[j * n + i];
        else if (from_lower == 2) { /* P <- (P + P^T) / 2 on the way (symmetrize) */
            double *pw = p;
            ui[i] = pw[i * n + i];
            for (Py_ssize_t j = i + 1; j < n; j++) {
                double v = 0.5 * (pw[i * n + j] + pw[j * n + i]);
                pw[i * n + j] = v;
                pw[j * n + i] = v;
                ui[j] = v;
            }
        } else
            memcpy(ui + i, p + i * n + i, (size_t)(n - i) * sizeof(double));
        if (any_skip)
            for (Py_ssize_t j = i; j < n; j++)
                if (skip[i] || skip[j])
                    ui[j] = (i == j) ? 1.0 : 0.0;
    }
    return chol_upper(u, n);
}

PyDoc_STRVAR(cholesky_ok_doc,
"cholesky_ok(P, L, skip) -> bool\n"
"\n"
"True when P (symmetric, lower triangle read) is positive definite: its lower\n"
"Cholesky factor is computed into L (right-looking outer-product form on the\n"
"transpose; Golub and Van Loan, Matrix Computations, 4th ed., sec. 4.2) and\n"
"every pivot is positive and finite. Indices j with skip[j] != 0\n"
"and P[j, j] == 0 (states known exactly) are factored as the identity's.");

/* U := lower triangle of P, transposed (identity rows/columns for the skipped states);
 * factor P = U^T U in place; L = U^T. 1 when P is positive definite. */
static int cholesky_ok_core(const double *p, double *l, Py_ssize_t n, const Arr *skip)
{
    int ok = chol_prepare_and_factor((double *)p, l, n, skip, 1); /* (P only read) */
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = i + 1; j < n; j++) {
            l[j * n + i] = l[i * n + j];
            l[i * n + j] = 0.0;
        }
    return ok;
}

static PyObject *py_cholesky_ok(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Arr a[3] = {0};
    if (check_nargs(nargs, 3, "cholesky_ok") < 0)
        return NULL;
    if (arr_get(args[0], &a[0], 2, -1, -1, 0, "P") < 0 || square_contiguous(&a[0], "P") < 0
        || arr_get(args[1], &a[1], 2, a[0].n0, a[0].n0, 1, "L") < 0
        || square_contiguous(&a[1], "L") < 0
        || arr_get(args[2], &a[2], 1, a[0].n0, 1, 0, "skip") < 0) {
        arr_release(a, 3);
        return NULL;
    }
    const Py_ssize_t n = a[0].n0;
    double *p = a[0].p; /* read only (from_lower = 1) */
    double *l = a[1].p;
    if (n > 64) {
        PyErr_SetString(PyExc_ValueError, "cholesky_ok: n must be <= 64");
        arr_release(a, 3);
        return NULL;
    }
    int ok = cholesky_ok_core(p, l, n, &a[2]);
    arr_release(a, 3);
    return PyBool_FromLong(ok);
}

/* ------------------------------------------------------------------ workspace */

/* A Workspace holds the buffers of one filter's preallocated arrays (acquired once at
 * construction, shapes checked once), so that the per-update calls pass only scalars:
 * acquiring a numpy buffer costs ~0.1 us, and a 3-row update touches ~20 arrays. The
 * arrays must never be rebound by the filter (they are filled in place); the Earth
 * rotation is passed per call because EarthOrientation objects are replaced. */

enum {
    W_P, W_L, W_SKIP, W_PHIACC, W_QACC, W_T9N, W_XS, W_Q, W_DX, W_ATTCORR, W_ACC, W_LEVER,
    W_OMEGAE, W_NRW, W_Y, W_R, W_CT, W_S, W_SI, W_KT, W_HPOS, W_HVEL, W_HQUAT,
    W_IN0, W_IN1, W_IN2, W_SG0, W_SG1, W_SG2,
    W_SA, W_GA, W_SG, W_GG, W_KAI, W_KGI, W_SENSA, W_SENSG, W_TPLA, W_TPLG, /* imu_refresh's */
    W_U7, W_WPREV, W_GECI, W_AT, W_DFAC, W_POLE, W_GRAV, W_TPL, W_UPHI, W_TPLOUT, W_PHIOUT,
    W_OMLIN, W_PHITOP, W_QD, W_BA, W_BG, /* the strapdown and transition step's */
    W_KEEP, /* gain mask: 0.0 at consider states */
    W_COLMAP, /* reduced layout: dense column of phi_out for each state column, or -1 */
    W_NARR
};

/* update() flags (flight/nav/mekf/ has the same values) */
#define WF_PREPARE 1  /* first gain of the filter step: flush, symmetrise, Cholesky proof */
#define WF_PENDING 2  /* an accumulated transition is pending (accumulated mode) */
#define WF_APPLY 4    /* apply an accepted update (not while re-initialising) */
#define WF_JACOBIAN 8 /* covariance reset Jacobian of the attitude reset */
#define WF_ATTCORR 16 /* add the attitude correction to att_corr (rate estimate) */
#define WF_LEVER 32   /* GPS position: the lever arm is non-zero */

typedef struct {
    PyObject_HEAD
    Arr a[W_NARR];
    Py_ssize_t n, i_att, i_bq, i_bp, i_bv;
    double omega_e; /* Earth rate (rad/s) of -R^T [omega_E x] */
    int consider;   /* some keep flag is 0.0: mask the gain */
    int reduced;    /* phi_out is not phi_top's columns 6..41: copy through colmap */
    int ncols;      /* active dense columns of the transition factor (colmap >= 0) */
    int dcol[36];   /* ... their dense column (0..35) */
    int scol[36];   /* ... and their state column in phi_top */
    /* bind(): what the per-call entry points (propagate, gps, quaternion) need besides the
     * filter's own attributes; none of these refers back to the filter (no cycle) */
    int bound;
    Arr thr[3];           /* InnovationStats.threshold of position, velocity, quaternion */
    Arr rate[3];          /* the rate linearisation point's u7_lin, rate_fast, rate_slow */
    Arr plausible;        /* Health's bound of a plausible estimate per error state */
    Py_ssize_t i_bg, i_ba; /* first state of b_g and b_a, or -1 */
    PyObject *stats;      /* the filter's InnovationStats tuple */
    PyObject *status_cache, *status_fn; /* layout._STATUS_CACHE and layout._status_word */
    PyObject *rej_gate, *rej_invalid, *rej_none; /* Reject.GATE, .INVALID, .NONE */
} Workspace;

static void ws_dealloc(Workspace *w)
{
    arr_release(w->a, W_NARR);
    arr_release(w->thr, 3);
    arr_release(w->rate, 3);
    arr_release(&w->plausible, 1);
    Py_XDECREF(w->stats);
    Py_XDECREF(w->status_cache);
    Py_XDECREF(w->status_fn);
    Py_XDECREF(w->rej_gate);
    Py_XDECREF(w->rej_invalid);
    Py_XDECREF(w->rej_none);
    Py_TYPE(w)->tp_free((PyObject *)w);
}

static PyObject *ws_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    PyObject *arrays;
    Py_ssize_t i_att, i_bq, i_bp, i_bv;
    if (kw != NULL && PyDict_GET_SIZE(kw) != 0) {
        PyErr_SetString(PyExc_TypeError, "Workspace() takes no keyword arguments");
        return NULL;
    }
    double omega_e;
    if (!PyArg_ParseTuple(args, "O!nnnnd", &PyTuple_Type, &arrays, &i_att, &i_bq, &i_bp, &i_bv,
                          &omega_e))
        return NULL;
    if (PyTuple_GET_SIZE(arrays) != W_NARR) {
        PyErr_Format(PyExc_ValueError, "Workspace: expected %d arrays", (int)W_NARR);
        return NULL;
    }
    Workspace *w = (Workspace *)type->tp_alloc(type, 0);
    if (w == NULL)
        return NULL;
    memset(w->a, 0, sizeof(w->a));
    memset(w->thr, 0, sizeof(w->thr));
    memset(w->rate, 0, sizeof(w->rate));
    memset(&w->plausible, 0, sizeof(w->plausible));
    w->bound = 0;
    w->i_bg = w->i_ba = -1;
    w->stats = w->status_cache = w->status_fn = NULL;
    w->rej_gate = w->rej_invalid = w->rej_none = NULL;
    Arr *a = w->a;
#define G(i, nd, s0, s1, wr, name) arr_get(PyTuple_GET_ITEM(arrays, i), &a[i], nd, s0, s1, wr, name) < 0
    if (G(W_P, 2, -1, -1, 1, "P") || square_contiguous(&a[W_P], "P") < 0) {
        Py_DECREF(w);
        return NULL;
    }
    const Py_ssize_t n = a[W_P].n0;
    w->n = n;
    if (n < 9 || n > 64 || i_att < 0 || i_att + 3 > n || i_bq + 3 > n || i_bp + 3 > n
        || i_bv + 3 > n) {
        PyErr_SetString(PyExc_ValueError, "Workspace: n must be 9..64 and the indices in range");
        Py_DECREF(w);
        return NULL;
    }
    if (G(W_L, 2, n, n, 1, "L") || square_contiguous(&a[W_L], "L") < 0
        || G(W_SKIP, 1, n, 1, 0, "skip") || G(W_PHIACC, 2, 9, n, 1, "phi_acc")
        || G(W_QACC, 2, 9, 9, 1, "q_acc") || G(W_T9N, 2, 9, n, 1, "t9n")
        || G(W_XS, 1, n, 1, 1, "xs") || G(W_Q, 1, 4, 1, 1, "q") || G(W_DX, 1, n, 1, 1, "dx")
        || G(W_ATTCORR, 1, 3, 1, 1, "att_corr") || G(W_ACC, 1, 3, 1, 0, "acc")
        || G(W_LEVER, 1, 3, 1, 0, "lever") || G(W_OMEGAE, 1, 3, 1, 0, "omega_e")
        || G(W_NRW, 2, 3, 3, 1, "neg_rt_wx") || G(W_Y, 1, 3, 1, 1, "y")
        || G(W_R, 2, 3, 3, 1, "R") || G(W_CT, 2, 3, n, 1, "ct") || G(W_S, 2, 3, 3, 1, "s")
        || G(W_SI, 2, 3, 3, 1, "s_inv") || G(W_KT, 2, 3, n, 1, "kt")
        || G(W_HPOS, 2, 3, n, 1, "h_pos") || G(W_HVEL, 2, 3, n, 1, "h_vel")
        || G(W_HQUAT, 2, 3, n, 1, "h_quat") || G(W_IN0, 1, 3, 1, 1, "innov0")
        || G(W_IN1, 1, 3, 1, 1, "innov1") || G(W_IN2, 1, 3, 1, 1, "innov2")
        || G(W_SG0, 1, 3, 1, 1, "sigma0") || G(W_SG1, 1, 3, 1, 1, "sigma1")
        || G(W_SG2, 1, 3, 1, 1, "sigma2") || G(W_SA, 1, 3, 1, 0, "s_a")
        || G(W_GA, 1, 6, 1, 0, "gamma_a") || G(W_SG, 1, 3, 1, 0, "s_g")
        || G(W_GG, 1, 6, 1, 0, "gamma_g") || G(W_KAI, 2, 3, 3, 1, "k_a_inv")
        || G(W_KGI, 2, 3, 3, 1, "k_g_inv") || G(W_SENSA, 2, 3, 84, 0, "sens_a")
        || G(W_SENSG, 2, 3, 84, 0, "sens_g") || G(W_TPLA, 2, 3, 84, 1, "tpl_a")
        || G(W_TPLG, 2, 3, 84, 1, "tpl_g") || G(W_U7, 1, 7, 1, 1, "u7")
        || G(W_WPREV, 1, 3, 1, 1, "omega_prev") || G(W_GECI, 1, 3, 1, 1, "g_eci")
        || G(W_AT, 2, 3, 3, 1, "a_t") || G(W_DFAC, 2, 9, 9, 1, "dfac")
        || G(W_POLE, 1, 3, 1, 0, "pole") || G(W_GRAV, 1, 10, 1, 0, "grav")
        || G(W_TPL, 2, 378, 7, 0, "tpl") || G(W_UPHI, 1, 7, 1, 0, "u_phi")
        || G(W_TPLOUT, 1, 378, 1, 1, "tpl_out") || G(W_PHIOUT, 2, 9, 36, 1, "phi_out")
        || G(W_OMLIN, 1, 3, 1, 0, "omega_lin") || G(W_PHITOP, 2, 9, n, 1, "phi_top")
        || G(W_QD, 2, 9, 9, 0, "qd") || G(W_BA, 1, 3, 1, 0, "b_a")
        || G(W_BG, 1, 3, 1, 0, "b_g") || G(W_KEEP, 1, n, 1, 0, "keep")
        || G(W_COLMAP, 1, n, 1, 0, "colmap")) {
        Py_DECREF(w);
        return NULL;
    }
#undef G
    w->i_att = i_att;
    w->i_bq = i_bq;
    w->i_bp = i_bp;
    if (a[W_TPLOUT].s0 != 1) {
        PyErr_SetString(PyExc_ValueError, "Workspace: tpl_out must be contiguous");
        Py_DECREF(w);
        return NULL;
    }
    w->i_bv = i_bv;
    w->omega_e = omega_e;
    w->consider = 0;
    w->reduced = 0;
    w->ncols = 0;
    for (Py_ssize_t j = 0; j < n; j++) {
        if (AV(a[W_KEEP], j) == 0.0)
            w->consider = 1;
        const double c = AV(a[W_COLMAP], j);
        if (!(c == -1.0 || (c >= 0.0 && c < 36.0 && c == (double)(int)c))) {
            PyErr_SetString(PyExc_ValueError, "Workspace: colmap entries must be -1 or 0..35");
            Py_DECREF(w);
            return NULL;
        }
        if (c != (j >= 6 && n == 42 ? (double)(j - 6) : -1.0))
            w->reduced = 1;
        if (c >= 0.0 && w->ncols < 36) {
            w->dcol[w->ncols] = (int)c;
            w->scol[w->ncols] = (int)j;
            w->ncols++;
        }
    }
    if (n == 42 && w->reduced == 0 && a[W_PHIOUT].p != a[W_PHITOP].p + 6)
        w->reduced = 1; /* full layout but phi_out elsewhere: copy too */
    return (PyObject *)w;
}

static void ws_flush(Workspace *w)
{
    Arr *a = w->a;
    const Py_ssize_t n = w->n;
    transition_core(a[W_P].p, n, &a[W_PHIACC], &a[W_QACC], &a[W_T9N]);
    for (int i = 0; i < 9; i++) {
        for (Py_ssize_t j = 0; j < n; j++)
            AT(a[W_PHIACC], i, j) = i == j ? 1.0 : 0.0;
        for (int j = 0; j < 9; j++)
            AT(a[W_QACC], i, j) = 0.0;
    }
}

/* flush when pending, symmetrise, Cholesky proof: 1 when P is positive definite */
static int ws_prepare(Workspace *w, int pending)
{
    if (pending)
        ws_flush(w);
    return chol_prepare_and_factor(w->a[W_P].p, w->a[W_L].p, w->n, &w->a[W_SKIP], 2);
}

PyDoc_STRVAR(ws_flush_doc,
"flush()\n\nMekf._flush: P <- Phi_acc P Phi_acc^T + Q_acc (transition), then phi_acc = [I 0]\n"
"and q_acc = 0.");

static PyObject *py_ws_flush(Workspace *w, PyObject *unused)
{
    ws_flush(w);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(ws_prepare_doc,
"prepare(pending) -> bool\n\nBefore the first gain of a filter step: flush() when pending,\n"
"P <- (P + P^T) / 2, and the Cholesky proof that P is positive definite (as\n"
"cholesky_ok with P's upper triangle; L receives the upper factor U = L^T).");

static PyObject *py_ws_prepare(Workspace *w, PyObject *arg)
{
    int pending = PyObject_IsTrue(arg);
    if (pending < 0)
        return NULL;
    return PyBool_FromLong(ws_prepare(w, pending));
}

PyDoc_STRVAR(ws_update_doc,
"update(kind, flags, threshold, var, lag, z0, z1, z2, z3, rot) -> nis\n"
"\n"
"One 3-row measurement update of Mekf in one call, on the held arrays:\n"
"kind 0: gps_position_model (z = ECEF position, lever arm when flags & 32, H = h_pos,\n"
"rot = ECEF -> GCRF); kind 1: gps_velocity_model (3-d, H = h_vel); kind 2:\n"
"quaternion_model (z0..z3 = the unit q_meas; var > 0 sets R = var I, else R holds the\n"
"caller's covariance; H = h_quat; rot unused, may be None). Then, when flags & 1\n"
"(first gain of the filter step), prepare(flags & 2); if P is not positive definite\n"
"returns -inf with nothing fused. Else fuse (innovation statistics into innov/sigma\n"
"of kind; K^T, C^T, S, S^-1 into kt, ct, s, s_inv) and, when nis <= threshold and\n"
"flags & 4, correct (flags & 8: reset Jacobian; flags & 16: dalpha added to att_corr).\n"
"Returns nis (NaN when S is not positive definite or not finite).");

/* The arithmetic of update() (see its doc); *err set (and a Python error raised) when rot
 * does not fit. Returns nis (-inf: P not positive definite, nothing fused). */
static double ws_update_core(Workspace *w, long kind, long flags, double thr, double var,
                             double lag, const double z[4], PyObject *rot, int *err)
{
    *err = 0;
    Arr *a = w->a;
    const Py_ssize_t n = w->n;
    Arr *H;
    if (kind == 2) {
        double q[4], b[3] = {0.0, 0.0, 0.0};
        for (int i = 0; i < 4; i++)
            q[i] = AV(a[W_Q], i);
        if (w->i_bq >= 0)
            for (int i = 0; i < 3; i++)
                b[i] = AV(a[W_XS], w->i_bq + i);
        H = &a[W_HQUAT];
        quaternion_core(q, b, z, H, w->i_att, w->i_bq, &a[W_Y], &a[W_R], var);
    } else {
        GpsArgs g; /* shallow copies of the held arrays: never released here */
        memset(&g, 0, sizeof(g));
        if (arr_get(rot, &g.a[2], 2, 3, 3, 0, "rot") < 0) {
            arr_release(&g.a[2], 1);
            *err = 1;
            return NAN;
        }
        g.a[0] = a[W_XS];
        g.a[1] = a[W_ACC];
        g.a[6] = a[W_Y];
        g.r = a[W_R];
        g.lag = lag;
        g.r_var = var;
        g.z[0] = z[0]; g.z[1] = z[1]; g.z[2] = z[2];
        if (kind == 0) {
            g.a[3] = a[W_Q];
            g.a[4] = a[W_LEVER];
            g.a[5] = a[W_HPOS];
            g.flag = (flags & WF_LEVER) != 0;
            g.ib = w->i_bp;
            gps_position_core(&g);
        } else {
            /* -R^T [omega_E x] = -omega_E [z x] R^T (the pole is the ITRF z axis; as
             * Mekf._update_earth): rows w (R^T)_1, -w (R^T)_0, 0 */
            const double we = w->omega_e;
            for (int j = 0; j < 3; j++) {
                AT(a[W_NRW], 0, j) = we * AT(g.a[2], j, 1);
                AT(a[W_NRW], 1, j) = -we * AT(g.a[2], j, 0);
                AT(a[W_NRW], 2, j) = 0.0;
            }
            g.a[3] = a[W_OMEGAE];
            g.a[4] = a[W_NRW];
            g.a[5] = a[W_HVEL];
            g.ib = w->i_bv;
            gps_velocity_core(&g);
        }
        H = kind == 0 ? &a[W_HPOS] : &a[W_HVEL];
        arr_release(&g.a[2], 1);
    }
    if ((flags & WF_PREPARE) && !ws_prepare(w, (flags & WF_PENDING) != 0))
        return -INFINITY;
    const int apply = (flags & WF_APPLY) != 0;
    double nis = fuse_core(a[W_P].p, n, H, &a[W_R], &a[W_Y], thr, apply, &a[W_CT], &a[W_S],
                           &a[W_SI], &a[W_KT], &a[W_DX], &a[W_IN0 + kind], &a[W_SG0 + kind],
                           w->consider ? &a[W_KEEP] : NULL);
    if (nis <= thr && apply)
        correct_core(&a[W_XS], &a[W_DX], &a[W_Q], a[W_P].p, n, w->i_att,
                     (flags & WF_JACOBIAN) != 0, (flags & WF_ATTCORR) ? &a[W_ATTCORR] : NULL);
    return nis;
}

static PyObject *py_ws_update(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 10, "update") < 0)
        return NULL;
    long kind = PyLong_AsLong(args[0]);
    long flags = PyLong_AsLong(args[1]);
    double thr = PyFloat_AsDouble(args[2]), var = PyFloat_AsDouble(args[3]);
    double lag = PyFloat_AsDouble(args[4]);
    double z[4];
    for (int i = 0; i < 4; i++)
        z[i] = PyFloat_AsDouble(args[5 + i]);
    if (PyErr_Occurred())
        return NULL;
    if (kind < 0 || kind > 2) {
        PyErr_SetString(PyExc_ValueError, "update: kind must be 0, 1 or 2");
        return NULL;
    }
    int err;
    double nis = ws_update_core(w, kind, flags, thr, var, lag, z, args[9], &err);
    if (err)
        return NULL;
    return PyFloat_FromDouble(nis);
}

PyDoc_STRVAR(ws_imu_refresh_doc,
"imu_refresh() -> bool\n\nimu_refresh() on the held arrays (Mekf._refresh_imu_correction).");

static PyObject *py_ws_imu_refresh(Workspace *w, PyObject *unused)
{
    return PyBool_FromLong(imu_refresh_core(&w->a[W_SA]));
}

PyDoc_STRVAR(ws_imu_sample_doc,
"imu_sample(w0, w1, w2, f0, f1, f2)\n\nimu_sample() on the held u7, k_a_inv, k_g_inv, b_a, b_g.");

static PyObject *py_ws_imu_sample(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 6, "imu_sample") < 0)
        return NULL;
    double y[6];
    for (int i = 0; i < 6; i++)
        y[i] = PyFloat_AsDouble(args[i]);
    if (PyErr_Occurred())
        return NULL;
    Arr *a = w->a, s[5] = {a[W_U7], a[W_KAI], a[W_KGI], a[W_BA], a[W_BG]};
    imu_sample_core(s, y);
    Py_RETURN_NONE;
}

/* step() flags (flight/nav/mekf/ has the same values) */
#define WS_COV 1  /* not re-initialising: transition factor and covariance */
#define WS_ACC 2  /* accumulated mode: accumulate instead of transition */
#define WS_RATE 4 /* the attitude block of D at omega_lin (rate_linearisation_tau_s > 0) */

PyDoc_STRVAR(ws_step_doc,
"step(h, h_phi, have_prev, degree, flags)\n"
"\n"
"One IMU step of Mekf._step in one call, on the held arrays: strapdown(h, have_prev,\n"
"degree); then, when flags & 1, attitude_block(dfac, omega_lin, h_phi) when flags & 4,\n"
"build_phi(tpl, u_phi, tpl_out, a_t, dfac, phi_out) and accumulate (flags & 2) or\n"
"transition. With the step length h_phi and the gravity block already in Phi (the\n"
"caller checks); in a reduced layout only the active columns of the factor are\n"
"computed, into phi_top's state columns through colmap (the values Mekf._build_phi\n"
"copies there, bit for bit).");

static void ws_step_core(Workspace *w, double h, double h_phi, int have_prev, int degree,
                         long flags);

static PyObject *py_ws_step(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "step") < 0)
        return NULL;
    double h = PyFloat_AsDouble(args[0]), h_phi = PyFloat_AsDouble(args[1]);
    int have_prev = PyObject_IsTrue(args[2]);
    long degree = PyLong_AsLong(args[3]), flags = PyLong_AsLong(args[4]);
    if (PyErr_Occurred() || have_prev < 0)
        return NULL;
    if (degree < 0 || degree > 6) {
        PyErr_SetString(PyExc_ValueError, "step: degree must be 0..6");
        return NULL;
    }
    ws_step_core(w, h, h_phi, have_prev, (int)degree, flags);
    Py_RETURN_NONE;
}

static void ws_step_core(Workspace *w, double h, double h_phi, int have_prev, int degree,
                         long flags)
{
    Arr *a = w->a;
    Arr sd[10] = {a[W_XS], a[W_Q], a[W_U7], a[W_WPREV], a[W_GECI], a[W_AT], a[W_DFAC],
                  a[W_ACC], a[W_POLE], a[W_GRAV]};
    strapdown_core(sd, h, have_prev, degree);
    if (!(flags & WS_COV))
        return;
    if (flags & WS_RATE)
        attitude_block_core(&a[W_DFAC], &a[W_OMLIN], h_phi);
    Arr bp[6] = {a[W_TPL], a[W_UPHI], a[W_TPLOUT], a[W_AT], a[W_DFAC], a[W_PHIOUT]};
    if (w->reduced) /* reduced layout: only the active columns, into phi_top (colmap) */
        build_phi_active(bp, w->dcol, w->scol, w->ncols, &a[W_PHITOP]);
    else
        build_phi_core(bp);
    if (flags & WS_ACC)
        accumulate_core(&a[W_PHITOP], &a[W_PHIACC], &a[W_QACC], &a[W_QD], w->n);
    else
        transition_core(a[W_P].p, w->n, &a[W_PHITOP], &a[W_QD], &a[W_T9N]);
}

/* ------------------------------------------------------------------ the filter's per-call logic */

/* Workspace.propagate / gps / quaternion: a public Mekf method of the compiled backend in
 * one call (flight/nav/mekf/compiled.py). They do what the Python of flight/nav/mekf/
 * does around the kernels (input conversion, the checks, time, counters, status bits,
 * innovation statistics, the Earth rotation) on the filter's own attributes, read from
 * and written to its instance dict, so both paths share one state and the Python methods
 * stay the reference for every rare path. Each entry point first decides whether the call
 * is the nominal one it implements; if not (non-float input, a check that rejects, a
 * coasted gap, a re-initialisation, the 1 Hz gravity-gradient refresh, the 60 s
 * precession-nutation refresh) it returns None having changed nothing, and the caller
 * runs the Python method. Rejections that are found only after the kernels ran (the
 * gate, a covariance that is not positive definite) call the filter's own Python
 * bookkeeping (_reject, _invalid_innovation, _declare_divergence), as do the periodic
 * integrity checks (_check_invariants): one definition of each status and counter. */

enum {
    K_ST, K_T, K_COUNTERS, K_IMU_DIRTY, K_DTN, K_MAX_GAP, K_MAX_W2, K_MAX_F2, K_PHI_H,
    K_GGRAD_T, K_HAVE_PREV, K_DEGREE, K_STEP_FLAGS, K_ACCUMULATE, K_INV_CHECK_T, K_ACC_PENDING,
    K_MAX_LAT, K_EARTH_T, K_NRW_T, K_JD_TT0, K_JD_UT10, K_EO, K_ECEF_TO_GCRF, K_EO_P, K_EO_S,
    K_EO_JD_SLOW, K_EO_REFRESH, K_EO_NSLOW, K_EARTH_SLOW, K_SANE_T, K_WS_FLAGS, K_LAST_M,
    K_IMU_SK, K_R_POS_VAR, K_R_VEL_VAR, K_R_QUAT_VAR, K_RATE_POINT, K_H, K_H_KIND, K_Y,
    K_IMU_SAMPLES, K_DIM, K_NIS, K_TEST_RATIO, K_ACCEPTED, K_CONSEC, K_LAST_REJECT,
    K_CHECK_INVARIANTS, K_DECLARE_DIVERGENCE, K_UPDATE_EARTH, K_INVALID_INNOVATION, K_REJECT,
    K_INERTIAL, K_RATE_TAU, K_RATE_QUIET_S, K_RATE_MEMORY, K_RATE_CHANGE, K_FREE_FALL, K_RATE_K,
    K_RATE_N, K_RATE_CHANGE_T, K_RATE_QUIET, K_PD_CHECK_T, K_Q_BG, K_Q_BA, K_NKEYS
};
static const char *const key_names[K_NKEYS] = {
    "_st", "t_s", "counters", "_imu_dirty", "dt_nominal_s", "max_gap_s", "_max_w2", "_max_f2",
    "_phi_h", "_ggrad_t", "_have_prev", "gravity_degree", "_step_flags", "accumulate",
    "_inv_check_t", "_acc_pending", "max_latency_s", "_earth_t", "_nrw_t", "_jd_tt0",
    "_jd_ut10", "eo", "ecef_to_gcrf", "_p", "_s", "_jd_tt_slow", "refresh_s", "n_slow_updates",
    "_earth_slow", "_sane_t", "_ws_flags", "_last_m", "_imu_sk", "r_pos_var", "r_vel_var",
    "r_quat_var", "_rate_point", "_h", "_h_kind", "_y", "imu_samples", "dim", "nis",
    "test_ratio", "accepted", "consecutive_gate", "last_reject", "_check_invariants",
    "_declare_divergence", "_update_earth", "_invalid_innovation", "_reject", "inertial",
    "rate_tau_s", "rate_quiet_s", "rate_memory_s", "_rate_change", "free_fall", "_rate_k",
    "_rate_n", "_rate_change_t", "_rate_quiet", "_pd_check_t", "q_gyro_bias", "q_accel_bias",
};
static PyObject *K[K_NKEYS]; /* interned at module initialisation */

/* Status bits and constants shared with flight/nav/mekf/layout.py (same values). */
#define ST_NOT_INIT 1
#define ST_IMU_INVALID 2
#define ST_TIME_BACKWARDS 4
#define ST_TIME_JUMP 8
#define ST_COASTED 16
#define ST_REINIT 2048
#define ST_STEP_FLAGS (ST_IMU_INVALID | ST_TIME_BACKWARDS | ST_COASTED | ST_TIME_JUMP)
static const long ST_MEAS_BIT[3] = {32, 64, 128};
#define INVARIANT_CHECK_INTERVAL_S 0.1
#define GRAVITY_GRADIENT_INTERVAL_S 1.0
#define PD_CHECK_INTERVAL_S 1.0

/* A float attribute of the filter (an int or bool is converted as Python would in
 * arithmetic); 0 when present, 1 when absent or of another type (the caller falls back). */
static int dget(PyObject *d, int k, double *out)
{
    PyObject *v = PyDict_GetItemWithError(d, K[k]);
    if (v == NULL)
        return 1;
    if (PyFloat_CheckExact(v)) {
        *out = PyFloat_AS_DOUBLE(v);
        return 0;
    }
    if (PyLong_Check(v)) { /* int or bool */
        *out = PyLong_AsDouble(v);
        return *out == -1.0 && PyErr_Occurred() ? 1 : 0;
    }
    return 1;
}

static int lget(PyObject *d, int k, long *out)
{
    PyObject *v = PyDict_GetItemWithError(d, K[k]);
    if (v == NULL || !PyLong_Check(v))
        return 1;
    *out = PyLong_AsLong(v);
    return *out == -1 && PyErr_Occurred() ? 1 : 0;
}

static int bget(PyObject *d, int k, int *out)
{
    PyObject *v = PyDict_GetItemWithError(d, K[k]);
    if (v == NULL)
        return 1;
    *out = PyObject_IsTrue(v);
    return *out < 0;
}

static int set_obj(PyObject *o, int k, PyObject *v) /* steals v; o a dict or an object */
{
    if (v == NULL)
        return -1;
    int r = PyDict_CheckExact(o) ? PyDict_SetItem(o, K[k], v) : PyObject_SetAttr(o, K[k], v);
    Py_DECREF(v);
    return r;
}
#define SET_D(o, k, x) set_obj(o, k, PyFloat_FromDouble(x))
#define SET_L(o, k, x) set_obj(o, k, PyLong_FromLong(x))
#define SET_B(o, k, x) set_obj(o, k, PyBool_FromLong(x))

/* The n elements of x as doubles when x is a float64 vector (buffer) or a list/tuple of
 * floats: 1; else 0 (the Python conversion, flight.nav.mekf.checks._floats3, decides). */
static int floats_of(PyObject *x, double *out, int n)
{
    if (PyList_CheckExact(x) || PyTuple_CheckExact(x)) {
        if (PySequence_Fast_GET_SIZE(x) != n)
            return 0;
        PyObject **it = PySequence_Fast_ITEMS(x);
        for (int i = 0; i < n; i++) {
            if (!PyFloat_CheckExact(it[i]))
                return 0;
            out[i] = PyFloat_AS_DOUBLE(it[i]);
        }
        return 1;
    }
    if (!PyObject_CheckBuffer(x))
        return 0;
    Py_buffer b;
    if (PyObject_GetBuffer(x, &b, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return 0;
    }
    int ok = b.ndim == 1 && b.shape[0] == n && b.itemsize == 8 && b.format != NULL
             && strcmp(b.format, "d") == 0;
    if (ok)
        for (int i = 0; i < n; i++)
            out[i] = *(const double *)((const char *)b.buf + i * b.strides[0]);
    PyBuffer_Release(&b);
    return ok;
}

/* a sigma argument: None -> the configured variance; a float -> sigma^2 (NaN when not
 * > 0, as checks._variance); 1 for anything else (Python converts it) */
static int variance_of(PyObject *sigma, PyObject *d, int k_default, double *var)
{
    if (sigma == Py_None)
        return dget(d, k_default, var);
    if (!PyFloat_CheckExact(sigma))
        return 1;
    const double s = PyFloat_AS_DOUBLE(sigma);
    *var = s > 0.0 ? s * s : NAN;
    return 0;
}

/* The status word object (layout._status_word) of the filter's _st. */
static PyObject *status_of(Workspace *w, PyObject *d)
{
    PyObject *st = PyDict_GetItemWithError(d, K[K_ST]);
    if (st == NULL) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "_st");
        return NULL;
    }
    PyObject *s = PyDict_GetItemWithError(w->status_cache, st);
    if (s != NULL) {
        Py_INCREF(s);
        return s;
    }
    if (PyErr_Occurred())
        return NULL;
    return PyObject_CallOneArg(w->status_fn, st);
}

static PyObject *call0(PyObject *m, int k)
{
    return PyObject_CallMethodNoArgs(m, K[k]);
}

/* the instance dict of the filter, or NULL (None returned: the caller falls back) */
static PyObject *filter_dict(Workspace *w, PyObject *m)
{
    if (!w->bound)
        return NULL;
    PyObject *d = PyObject_GenericGetDict(m, NULL);
    if (d == NULL)
        PyErr_Clear();
    return d;
}

/* None: the call is not the nominal one, the Python method takes it (nothing changed) */
static PyObject *hand_back(PyObject *d)
{
    Py_XDECREF(d);
    if (PyErr_Occurred())
        PyErr_Clear();
    Py_RETURN_NONE;
}

/* x % y of Python floats (CPython float_rem), y > 0 */
static double py_mod(double x, double y)
{
    double mod = fmod(x, y);
    if (mod != 0.0) {
        if ((y < 0.0) != (mod < 0.0))
            mod += y;
    } else {
        mod = copysign(0.0, y);
    }
    return mod;
}

/* Mekf._update_earth(t_s) (flight.math.frames.EarthOrientation.update): the Earth rotation
 * angle part in C; the precession-nutation refresh (every refresh_s) through the Python.
 * -1 on error. */
static int earth_python(PyObject *m, double t)
{
    if (PyErr_Occurred())
        return -1;
    PyObject *ta = PyFloat_FromDouble(t);
    if (ta == NULL)
        return -1;
    PyObject *o = PyObject_CallMethodOneArg(m, K[K_UPDATE_EARTH], ta);
    Py_DECREF(ta);
    if (o == NULL)
        return -1;
    Py_DECREF(o);
    return 0;
}

/* float and int attributes of the EarthOrientation; 1 when one is missing or not so */
static int eo_scalars(PyObject *eo, double *jd_slow, double *refresh, double *s, long *nslow)
{
    const int keys[3] = {K_EO_JD_SLOW, K_EO_REFRESH, K_EO_S};
    double *dst[3] = {jd_slow, refresh, s};
    for (int i = 0; i < 3; i++) {
        PyObject *o = PyObject_GetAttr(eo, K[keys[i]]);
        const int ok = o != NULL && PyFloat_CheckExact(o);
        if (ok)
            *dst[i] = PyFloat_AS_DOUBLE(o);
        Py_XDECREF(o);
        if (!ok)
            return 1;
    }
    PyObject *o = PyObject_GetAttr(eo, K[K_EO_NSLOW]);
    const int ok = o != NULL && PyLong_CheckExact(o);
    if (ok)
        *nslow = PyLong_AsLong(o);
    Py_XDECREF(o);
    return !ok;
}

/* Mekf._update_earth(t_s) (flight.math.frames.EarthOrientation.update): the Earth rotation
 * angle part in C; the precession-nutation refresh (every refresh_s) through the Python.
 * -1 on error. */
static int earth_update(PyObject *m, PyObject *d, double t)
{
    double earth_t, jd_tt0, jd_ut10, jd_slow, refresh, s;
    long nslow, earth_slow;
    if (dget(d, K_EARTH_T, &earth_t))
        return earth_python(m, t);
    if (t == earth_t)
        return 0;
    PyObject *eo = PyDict_GetItemWithError(d, K[K_EO]);
    if (eo == NULL || dget(d, K_JD_TT0, &jd_tt0) || dget(d, K_JD_UT10, &jd_ut10)
        || lget(d, K_EARTH_SLOW, &earth_slow) || eo_scalars(eo, &jd_slow, &refresh, &s, &nslow)) {
        PyErr_Clear();
        return earth_python(m, t);
    }
    const double jd_tt = jd_tt0 + t / 86400.0, jd_ut1 = jd_ut10 + t / 86400.0;
    if (fabs(jd_tt - jd_slow) * 86400.0 > refresh || nslow != earth_slow)
        return earth_python(m, t); /* the precession-nutation part is due */
    /* frames.earth_rotation_angle (IERS 2010 eq. 5.15), then m = p R3(-(ERA - s)) */
    const double tu = jd_ut1 - 2451545.0;
    const double frac = tu - floor(tu);
    const double two_pi = 2.0 * 3.141592653589793;
    const double era = py_mod(two_pi * (frac + 0.7790572732640 + 0.00273781191135448 * tu),
                              two_pi);
    const double theta = era - s;
    const double c = cos(theta), sn = sin(theta);
    PyObject *po = PyObject_GetAttr(eo, K[K_EO_P]);
    PyObject *mo = PyObject_GetAttr(eo, K[K_ECEF_TO_GCRF]);
    Arr pa, ma;
    pa.held = ma.held = 0;
    int r = -1;
    if (po != NULL && mo != NULL && arr_get(po, &pa, 2, 3, 3, 0, "eo._p") == 0
        && arr_get(mo, &ma, 2, 3, 3, 1, "eo.ecef_to_gcrf") == 0) {
        for (int i = 0; i < 3; i++) {
            const double p0 = AT(pa, i, 0), p1 = AT(pa, i, 1), p2 = AT(pa, i, 2);
            AT(ma, i, 0) = p0 * c + p1 * sn;
            AT(ma, i, 1) = p1 * c - p0 * sn;
            AT(ma, i, 2) = p2;
        }
        r = 0;
    }
    arr_release(&pa, 1);
    arr_release(&ma, 1);
    Py_XDECREF(po);
    Py_XDECREF(mo);
    if (r < 0)
        return -1;
    /* _nrw_t: -R^T [omega_E x] is formed by update() from R itself */
    if (SET_D(d, K_EARTH_T, t) < 0 || SET_D(d, K_NRW_T, NAN) < 0)
        return -1;
    return 0;
}

/* Mekf._update3 after its model inputs: first-gain flags, the one-call update, the gate
 * and the bookkeeping. Returns True / False (new reference) or NULL. */
static PyObject *finish3(Workspace *w, PyObject *m, PyObject *d, long kind, PyObject *t_obj,
                         double var, const double z[4], PyObject *rot)
{
    const double t_meas = PyFloat_AS_DOUBLE(t_obj);
    double t, sane_t;
    long flags;
    int pending, imu_sk;
    if (dget(d, K_T, &t) || dget(d, K_SANE_T, &sane_t) || lget(d, K_WS_FLAGS, &flags)
        || bget(d, K_ACC_PENDING, &pending) || bget(d, K_IMU_SK, &imu_sk)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: filter attributes missing");
        return NULL;
    }
    const double thr = AV(w->thr[kind], 3);
    if (sane_t != t || pending) { /* first gain of this filter step */
        if (SET_D(d, K_SANE_T, t) < 0)
            return NULL;
        flags |= pending ? (WF_PREPARE | WF_PENDING) : WF_PREPARE;
        if (SET_B(d, K_ACC_PENDING, 0) < 0)
            return NULL;
    }
    if (SET_L(d, K_LAST_M, 3) < 0)
        return NULL;
    PyObject *hl = PyDict_GetItemWithError(d, K[K_H]);
    PyObject *hk = PyDict_GetItemWithError(d, K[K_H_KIND]);
    if (hl == NULL || hk == NULL || !PyList_Check(hl) || PyList_GET_SIZE(hl) != 3
        || !PyTuple_Check(hk) || PyTuple_GET_SIZE(hk) != 3) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: _h / _h_kind");
        return NULL;
    }
    PyObject *hnew = PyTuple_GET_ITEM(hk, kind);
    Py_INCREF(hnew);
    PyList_SetItem(hl, 2, hnew); /* self._h[2] = self._h_kind[kind] */
    int err;
    const double nis = ws_update_core(w, kind, flags, thr, var, t - t_meas, z, rot, &err);
    if (err)
        return NULL;
    PyObject *k_obj = PyLong_FromLong(kind);
    if (k_obj == NULL)
        return NULL;
    PyObject *r = NULL;
    if (nis != nis) { /* S not positive definite or not finite, or y not finite */
        PyObject *yl = PyDict_GetItemWithError(d, K[K_Y]);
        if (yl != NULL && PyList_Check(yl) && PyList_GET_SIZE(yl) == 3)
            r = PyObject_CallMethodObjArgs(m, K[K_INVALID_INNOVATION], k_obj,
                                           PyList_GET_ITEM(yl, 2), NULL);
        else if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: _y");
        Py_DECREF(k_obj);
        return r;
    }
    if (nis == -INFINITY) { /* P not positive definite: nothing fused */
        PyObject *o = call0(m, K_DECLARE_DIVERGENCE);
        if (o != NULL) {
            Py_DECREF(o);
            o = PyObject_CallMethodObjArgs(m, K[K_REJECT], k_obj, w->rej_invalid, NULL);
        }
        Py_DECREF(k_obj);
        if (o == NULL)
            return NULL;
        Py_DECREF(o);
        Py_RETURN_FALSE;
    }
    /* Fusion._gated */
    PyObject *st = PyTuple_GET_ITEM(w->stats, kind);
    if (SET_L(st, K_DIM, 3) < 0 || SET_D(st, K_NIS, nis) < 0
        || PyObject_SetAttr(st, K[K_T], t_obj) < 0 || SET_D(st, K_TEST_RATIO, nis / thr) < 0) {
        Py_DECREF(k_obj);
        return NULL;
    }
    if (!(nis <= thr)) {
        PyObject *o = PyObject_CallMethodObjArgs(m, K[K_REJECT], k_obj, w->rej_gate, NULL);
        Py_DECREF(k_obj);
        if (o == NULL)
            return NULL;
        Py_DECREF(o);
        Py_RETURN_FALSE;
    }
    Py_DECREF(k_obj);
    /* Fusion._count_accepted (the correction was applied in the call) */
    PyObject *acc = PyObject_GetAttr(st, K[K_ACCEPTED]);
    if (acc == NULL)
        return NULL;
    const long n_acc = PyLong_AsLong(acc);
    Py_DECREF(acc);
    long st_word;
    if ((n_acc == -1 && PyErr_Occurred()) || SET_L(st, K_ACCEPTED, n_acc + 1) < 0
        || SET_L(st, K_CONSEC, 0) < 0 || PyObject_SetAttr(st, K[K_LAST_REJECT], w->rej_none) < 0
        || lget(d, K_ST, &st_word) || SET_L(d, K_ST, st_word & ~ST_MEAS_BIT[kind]) < 0)
        return NULL;
    if (imu_sk && SET_B(d, K_IMU_DIRTY, 1) < 0)
        return NULL;
    Py_RETURN_TRUE;
}

/* The checks of a 3-row update that Python would pass: 0 when this call is the nominal
 * one (not initialising or re-initialising, finite, the time within the window). */
static int update_window(PyObject *d, double t_meas, double sum, double var)
{
    long st;
    double t, max_lat, dtn;
    if (lget(d, K_ST, &st) || dget(d, K_T, &t) || dget(d, K_MAX_LAT, &max_lat)
        || dget(d, K_DTN, &dtn))
        return 1;
    if (st & (ST_NOT_INIT | ST_REINIT))
        return 1;
    if (!(isfinite(sum + var + t_meas) && var > 0.0))
        return 1;
    return !(t - max_lat <= t_meas && t_meas <= t + 1.5 * dtn);
}

/* Propagation._add_bias_walk(h): P_bg,bg += q_bg h I and P_ba,ba += q_ba h I on the
 * diagonal (the same additions in the same order as the Python); q_bg, q_ba the filter's
 * q_gyro_bias and q_accel_bias as read at this call (a parameter change applies at once). */
static void bias_walk(Workspace *w, double h, double q_bg, double q_ba)
{
    double *p = w->a[W_P].p;
    const Py_ssize_t n = w->n;
    double dq = q_bg * h;
    if (w->i_bg >= 0)
        for (Py_ssize_t j = w->i_bg; j < w->i_bg + 3; j++)
            p[j * (n + 1)] += dq;
    dq = q_ba * h;
    if (w->i_ba >= 0)
        for (Py_ssize_t j = w->i_ba; j < w->i_ba + 3; j++)
            p[j * (n + 1)] += dq;
}

/* GpsModels._remove_lever_arm_velocity: z <- z - R^T A^T (omega x l), omega the last
 * corrected gyro sample (u7[3:6]), A = A(q) as flight.core.kernels.dcm, R the ECEF ->
 * GCRF rotation at the measurement time; the Python's operations in its order. -1 on
 * error (rot does not fit). */
static int lever_velocity(Workspace *w, PyObject *rot, double z[3])
{
    Arr r;
    r.held = 0;
    if (arr_get(rot, &r, 2, 3, 3, 0, "rot") < 0) {
        arr_release(&r, 1);
        return -1;
    }
    const Arr *a = w->a;
    const double w0 = AV(a[W_U7], 3), w1 = AV(a[W_U7], 4), w2 = AV(a[W_U7], 5);
    const double l0 = AV(a[W_LEVER], 0), l1 = AV(a[W_LEVER], 1), l2 = AV(a[W_LEVER], 2);
    const double c0 = w1 * l2 - w2 * l1, c1 = w2 * l0 - w0 * l2, c2 = w0 * l1 - w1 * l0;
    const double x = AV(a[W_Q], 0), y = AV(a[W_Q], 1), zq = AV(a[W_Q], 2), qw = AV(a[W_Q], 3);
    const double xx = x * x, yy = y * y, zz = zq * zq;
    const double xy = x * y, xz = x * zq, yz = y * zq;
    const double wx = qw * x, wy = qw * y, wz = qw * zq;
    const double a00 = 1.0 - 2.0 * (yy + zz), a01 = 2.0 * (xy + wz), a02 = 2.0 * (xz - wy);
    const double a10 = 2.0 * (xy - wz), a11 = 1.0 - 2.0 * (xx + zz), a12 = 2.0 * (yz + wx);
    const double a20 = 2.0 * (xz + wy), a21 = 2.0 * (yz - wx), a22 = 1.0 - 2.0 * (xx + yy);
    const double g0 = a00 * c0 + a10 * c1 + a20 * c2; /* A^T c: GCRF */
    const double g1 = a01 * c0 + a11 * c1 + a21 * c2;
    const double g2 = a02 * c0 + a12 * c1 + a22 * c2;
    z[0] = z[0] - (AT(r, 0, 0) * g0 + AT(r, 1, 0) * g1 + AT(r, 2, 0) * g2);
    z[1] = z[1] - (AT(r, 0, 1) * g0 + AT(r, 1, 1) * g1 + AT(r, 2, 1) * g2);
    z[2] = z[2] - (AT(r, 0, 2) * g0 + AT(r, 1, 2) * g1 + AT(r, 2, 2) * g2);
    arr_release(&r, 1);
    return 0;
}

PyDoc_STRVAR(ws_gps_doc,
"gps(filter, kind, t_s, z_ecef, sigma) -> bool or None\n"
"\n"
"Mekf.update_gps_position (kind 0) or the 3-d update_gps_velocity (kind 1) in one call:\n"
"input conversion, pre-checks, Earth rotation at t_s, the velocity's lever-arm term\n"
"R^T A^T (omega x l) removed (kind 1, when the filter's _ws_flags has the lever bit),\n"
"update(), gate and bookkeeping on the filter's attributes. None (nothing changed): not\n"
"the nominal call, the Python method decides.");

static PyObject *py_ws_gps(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "gps") < 0)
        return NULL;
    PyObject *m = args[0];
    const long kind = PyLong_AsLong(args[1]);
    if (kind != 0 && kind != 1) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "gps: kind must be 0 or 1");
        return NULL;
    }
    double z[4] = {0.0, 0.0, 0.0, 0.0}, var;
    PyObject *d = NULL;
    if (!PyFloat_CheckExact(args[2]) || !floats_of(args[3], z, 3)
        || (d = filter_dict(w, m)) == NULL
        || variance_of(args[4], d, kind == 0 ? K_R_POS_VAR : K_R_VEL_VAR, &var)
        || update_window(d, PyFloat_AS_DOUBLE(args[2]), z[0] + z[1] + z[2], var))
        goto fallback;
    if (earth_update(m, d, PyFloat_AS_DOUBLE(args[2])) < 0) {
        Py_DECREF(d);
        return NULL;
    }
    PyObject *eo = PyDict_GetItemWithError(d, K[K_EO]);
    PyObject *rot = eo == NULL ? NULL : PyObject_GetAttr(eo, K[K_ECEF_TO_GCRF]);
    if (rot == NULL) {
        Py_DECREF(d);
        return NULL;
    }
    long wflags;
    if (kind == 1 && (lget(d, K_WS_FLAGS, &wflags) || ((wflags & WF_LEVER)
                                                       && lever_velocity(w, rot, z) < 0))) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: _ws_flags");
        Py_DECREF(rot);
        Py_DECREF(d);
        return NULL;
    }
    PyObject *r = finish3(w, m, d, kind, args[2], var, z, rot);
    Py_DECREF(rot);
    Py_DECREF(d);
    return r;
fallback:
    return hand_back(d);
}

PyDoc_STRVAR(ws_quaternion_doc,
"quaternion(filter, t_s, q_meas, frame, cov) -> bool or None\n"
"\n"
"Mekf.update_quaternion of an inertial attitude with the configured variance (cov None)\n"
"in one call; None (nothing changed) for every other call.");

static PyObject *py_ws_quaternion(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "quaternion") < 0)
        return NULL;
    PyObject *m = args[0];
    double q[4], var;
    PyObject *d = NULL;
    if (!PyFloat_CheckExact(args[1]) || args[4] != Py_None || !PyUnicode_CheckExact(args[3])
        || PyUnicode_Compare(args[3], K[K_INERTIAL]) != 0 || !floats_of(args[2], q, 4))
        goto fallback;
    const double nq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if (!(isfinite(nq) && fabs(nq - 1.0) < 1e-3) || (d = filter_dict(w, m)) == NULL
        || dget(d, K_R_QUAT_VAR, &var) || update_window(d, PyFloat_AS_DOUBLE(args[1]), 0.0, var))
        goto fallback;
    const double e = 1.0 / sqrt(nq); /* |q| within 1e-3 of 1 (checked above) */
    const double z[4] = {q[0] * e, q[1] * e, q[2] * e, q[3] * e};
    PyObject *r = finish3(w, m, d, 2, args[1], var, z, Py_None);
    Py_DECREF(d);
    return r;
fallback:
    return hand_back(d);
}

/* Propagation._update_linearisation_point(dt) on the held arrays and the filter's rate
 * estimator scalars (same operations in the same order; see its docstring for the
 * estimator). t0: the filter time before this sample. -1 on error. */
static int rate_point(Workspace *w, PyObject *d, double dt, double t0, int have_prev)
{
    double tau, quiet_s, memory_s, change, rk, rn, change_t, quiet;
    int free_fall;
    if (dget(d, K_RATE_TAU, &tau) || dget(d, K_RATE_QUIET_S, &quiet_s)
        || dget(d, K_RATE_MEMORY, &memory_s) || dget(d, K_RATE_CHANGE, &change)
        || dget(d, K_RATE_K, &rk) || dget(d, K_RATE_N, &rn) || dget(d, K_RATE_CHANGE_T, &change_t)
        || dget(d, K_RATE_QUIET, &quiet) || bget(d, K_FREE_FALL, &free_fall)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: rate estimator attributes");
        return -1;
    }
    Arr *u = &w->a[W_U7], *ul = &w->rate[0], *fa = &w->rate[1], *sa = &w->rate[2];
    const double w0 = AV(*u, 3), w1 = AV(*u, 4), w2 = AV(*u, 5);
    if (tau > 0.0) {
        const double t = t0 + dt; /* this sample's time */
        double f0, f1, f2, s0, s1, s2;
        if (have_prev && rk > 0.0) {
            const double k = rk = rk + 1.0;
            const double a1 = 1.0 / k, a2 = dt / (tau + dt);
            const double a = a2 > a1 ? a2 : a1;             /* max(1/k, dt/(tau+dt)) */
            const double nf2 = (2.0 - a) / a;
            const double n_f = nf2 < k ? nf2 : k;           /* min(k, (2-a)/a) */
            f0 = AV(*fa, 0), f1 = AV(*fa, 1), f2 = AV(*fa, 2);
            f0 = f0 + a * (w0 - f0), f1 = f1 + a * (w1 - f1), f2 = f2 + a * (w2 - f2);
            s0 = AV(*sa, 0), s1 = AV(*sa, 1), s2 = AV(*sa, 2);
            const double lim = change / sqrt(n_f * dt);
            if (fabs(f0 - s0) > lim || fabs(f1 - s1) > lim || fabs(f2 - s2) > lim) {
                s0 = f0, s1 = f1, s2 = f2;
                rn = n_f;
                change_t = t;
                quiet = 0.0;
            } else if (!quiet && t - change_t >= quiet_s) {
                s0 = f0, s1 = f1, s2 = f2; /* settled: the slow mean starts from it */
                rn = n_f;
                quiet = 1.0;
            } else {
                const double n1 = rn + 1.0, n2 = memory_s / dt;
                const double n = rn = n2 < n1 ? n2 : n1; /* min(n + 1, memory / dt) */
                const double b = 1.0 / n;
                const double c0 = AV(w->a[W_ATTCORR], 0), c1 = AV(w->a[W_ATTCORR], 1),
                             c2 = AV(w->a[W_ATTCORR], 2);
                const double e = 1.0 / dt;
                s0 += b * (w0 + c0 * e - s0);
                s1 += b * (w1 + c1 * e - s1);
                s2 += b * (w2 + c2 * e - s2);
            }
        } else {
            f0 = s0 = w0, f1 = s1 = w1, f2 = s2 = w2;
            rk = rn = 1.0;
            change_t = t;
            quiet = 0.0;
        }
        AV(*fa, 0) = f0, AV(*fa, 1) = f1, AV(*fa, 2) = f2;
        AV(*sa, 0) = s0, AV(*sa, 1) = s1, AV(*sa, 2) = s2;
        for (int i = 0; i < 3; i++)
            AV(w->a[W_ATTCORR], i) = 0.0;
        if (quiet) {
            AV(*ul, 3) = s0, AV(*ul, 4) = s1, AV(*ul, 5) = s2;
        } else {
            AV(*ul, 3) = f0, AV(*ul, 4) = f1, AV(*ul, 5) = f2;
        }
        if (SET_D(d, K_RATE_K, rk) < 0 || SET_D(d, K_RATE_N, rn) < 0
            || SET_D(d, K_RATE_CHANGE_T, change_t) < 0 || SET_D(d, K_RATE_QUIET, quiet) < 0)
            return -1;
    } else {
        AV(*ul, 3) = w0, AV(*ul, 4) = w1, AV(*ul, 5) = w2;
    }
    if (!free_fall)
        for (int i = 0; i < 3; i++)
            AV(*ul, i) = AV(*u, i);
    return 0;
}

/* Health._check_invariants(periodic=True) when everything is in order: q unit, the state
 * finite and plausible, the variances finite and positive; then P symmetrised and, once
 * per PD_CHECK_INTERVAL_S, the Cholesky proof (a failure: the filter's
 * _declare_divergence). 0 when done, 1 when something is out of order (nothing changed:
 * the Python method takes it, with its repairs), -1 on error. Elements beyond 1e300 go
 * to the Python too, so that the finiteness of a sum never depends on its order. */
static int invariants(Workspace *w, PyObject *m, PyObject *d, double t)
{
    Arr *a = w->a;
    const Py_ssize_t n = w->n;
    const double qx = AV(a[W_Q], 0), qy = AV(a[W_Q], 1), qz = AV(a[W_Q], 2),
                 qw = AV(a[W_Q], 3);
    const double nq = qx * qx + qy * qy + qz * qz + qw * qw;
    if (!(isfinite(nq) && fabs(nq - 1.0) < 1e-6))
        return 1;
    double *p = a[W_P].p;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double x = fabs(AV(a[W_XS], i)), v = p[i * n + i];
        if (!(x <= 1e300) || x > AV(w->plausible, i) || !(v > 0.0 && v <= 1e300))
            return 1;
    }
    symmetrize_core(p, n);
    double pd_t;
    if (dget(d, K_PD_CHECK_T, &pd_t)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_AttributeError, "Workspace: _pd_check_t");
        return -1;
    }
    if (t - pd_t < PD_CHECK_INTERVAL_S)
        return 0;
    if (SET_D(d, K_PD_CHECK_T, t) < 0)
        return -1;
    if (!cholesky_ok_core(p, a[W_L].p, n, &a[W_SKIP])) {
        PyObject *o = call0(m, K_DECLARE_DIVERGENCE);
        if (o == NULL)
            return -1;
        Py_DECREF(o);
    }
    return 0;
}

PyDoc_STRVAR(ws_propagate_doc,
"propagate(filter, t_s, omega_meas, f_meas) -> MekfStatus or None\n"
"\n"
"Mekf.propagate of one nominal IMU sample in one call: input conversion and checks,\n"
"counters, the IMU correction refresh, the rate linearisation point, imu_sample, the\n"
"gyro and accelerometer bias random walks (the filter's q_gyro_bias, q_accel_bias,\n"
"read at each call), step,\n"
"time and the 10 Hz integrity check (its repairs through the filter's _check_invariants).\n"
"None (nothing changed) for every other\n"
"sample (bad input, time backwards or jumping, a coasted gap, the 1 Hz gravity-gradient\n"
"refresh of Phi): the Python method decides.");

static PyObject *py_ws_propagate(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 4, "propagate") < 0)
        return NULL;
    PyObject *m = args[0], *t_obj = args[1], *d = NULL;
    double y[6], t0, max_gap, max_w2, max_f2, dtn, phi_h, ggrad_t, inv_check_t, q_bg, q_ba;
    long st, degree, step_flags;
    int use_rate_point, have_prev, dirty, accumulate;
    if (!PyFloat_CheckExact(t_obj) || !floats_of(args[2], y, 3) || !floats_of(args[3], y + 3, 3)
        || (d = filter_dict(w, m)) == NULL || lget(d, K_ST, &st) || dget(d, K_T, &t0)
        || dget(d, K_MAX_GAP, &max_gap) || dget(d, K_MAX_W2, &max_w2)
        || dget(d, K_MAX_F2, &max_f2) || dget(d, K_DTN, &dtn) || dget(d, K_PHI_H, &phi_h)
        || dget(d, K_GGRAD_T, &ggrad_t) || dget(d, K_INV_CHECK_T, &inv_check_t)
        || dget(d, K_Q_BG, &q_bg) || dget(d, K_Q_BA, &q_ba) || lget(d, K_DEGREE, &degree)
        || lget(d, K_STEP_FLAGS, &step_flags)
        || bget(d, K_RATE_POINT, &use_rate_point) || bget(d, K_HAVE_PREV, &have_prev)
        || bget(d, K_IMU_DIRTY, &dirty) || bget(d, K_ACCUMULATE, &accumulate)
        || degree < 0 || degree > 6)
        goto fallback;
    const double t = PyFloat_AS_DOUBLE(t_obj);
    st &= ~ST_STEP_FLAGS;
    /* Propagation.propagate: the checks, in its order (a failing one: its Python path) */
    if (st & ST_NOT_INIT)
        goto fallback;
    if (!(isfinite(t) && isfinite(y[0] + y[1] + y[2]) && isfinite(y[3] + y[4] + y[5])))
        goto fallback;
    if (y[0] * y[0] + y[1] * y[1] + y[2] * y[2] > max_w2
        || y[3] * y[3] + y[4] * y[4] + y[5] * y[5] > max_f2)
        goto fallback;
    const double dt = t - t0;
    if (dt <= 0.0 || dt > max_gap || dt > 1.5 * dtn)
        goto fallback;
    /* Propagation._step's one-call condition: Phi's step length and gravity block current */
    const double h = dt;
    double hp = h;
    if (fabs(h - dtn) <= 1e-9 * dtn)
        hp = dtn;
    if (!(hp == phi_h && t0 - ggrad_t < GRAVITY_GRADIENT_INTERVAL_S))
        goto fallback;
    /* the nominal sample: from here on the state changes */
    PyObject *counters = PyDict_GetItemWithError(d, K[K_COUNTERS]);
    PyObject *cnt = counters == NULL || !PyDict_CheckExact(counters) ? NULL
                    : PyDict_GetItemWithError(counters, K[K_IMU_SAMPLES]);
    if (cnt == NULL || !PyLong_CheckExact(cnt))
        goto fallback;
    const long n_samples = PyLong_AsLong(cnt);
    if ((n_samples == -1 && PyErr_Occurred())
        || set_obj(counters, K_IMU_SAMPLES, PyLong_FromLong(n_samples + 1)) < 0
        || SET_L(d, K_ST, st) < 0)
        goto error;
    if (dirty) { /* Propagation._refresh_imu_correction */
        if (SET_B(d, K_IMU_DIRTY, 0) < 0)
            goto error;
        if (!imu_refresh_core(&w->a[W_SA])) {
            PyObject *o = call0(m, K_DECLARE_DIVERGENCE);
            if (o == NULL)
                goto error;
            Py_DECREF(o);
        }
    }
    {
        Arr *a = w->a, s[5] = {a[W_U7], a[W_KAI], a[W_KGI], a[W_BA], a[W_BG]};
        const double yw[6] = {y[0], y[1], y[2], y[3], y[4], y[5]};
        imu_sample_core(s, yw);
    }
    if (use_rate_point && rate_point(w, d, dt, t0, have_prev) < 0)
        goto error;
    if (lget(d, K_ST, &st))
        goto error;
    if (q_bg > 0.0 || q_ba > 0.0) /* Propagation._step: the walks before the step */
        bias_walk(w, h, q_bg, q_ba);
    if (st & ST_REINIT) {
        ws_step_core(w, h, hp, have_prev, (int)degree, 0);
    } else {
        ws_step_core(w, h, hp, have_prev, (int)degree, step_flags);
        if (accumulate && SET_B(d, K_ACC_PENDING, 1) < 0)
            goto error;
    }
    if (PyDict_SetItem(d, K[K_T], t_obj) < 0 || SET_B(d, K_HAVE_PREV, 1) < 0)
        goto error;
    if (!(st & ST_REINIT) && t - inv_check_t >= INVARIANT_CHECK_INTERVAL_S) {
        if (PyDict_SetItem(d, K[K_INV_CHECK_T], t_obj) < 0)
            goto error;
        const int done = invariants(w, m, d, t);
        if (done < 0)
            goto error;
        if (done) {
            PyObject *o = PyObject_CallMethodOneArg(m, K[K_CHECK_INVARIANTS], Py_True);
            if (o == NULL)
                goto error;
            Py_DECREF(o);
        }
    }
    PyObject *r = status_of(w, d);
    Py_DECREF(d);
    return r;
fallback:
    return hand_back(d);
error:
    Py_XDECREF(d);
    return NULL;
}

PyDoc_STRVAR(ws_bind_doc,
"bind(thresholds, stats, status_cache, status_word, reject_gate, reject_invalid,\n"
"     reject_none, rate, plausible_lim, i_bg, i_ba)\n"
"\n"
"What propagate / gps / quaternion need besides the filter's attributes: the gate\n"
"thresholds by dimension of position, velocity and quaternion (three float64 (4,)\n"
"arrays), the InnovationStats tuple, layout._STATUS_CACHE and layout._status_word, and\n"
"the Reject members GATE, INVALID and NONE, and the rate linearisation point's arrays\n"
"(u7_lin, rate_fast, rate_slow), and Health's plausible_lim, and the first state of b_g\n"
"and b_a (-1: not estimated) for propagate's bias random walks (their densities are the\n"
"filter's q_gyro_bias and q_accel_bias, read at each call: a parameter change reaches\n"
"the compiled propagate at once). Once, by Mekf.__init__.");

static PyObject *py_ws_bind(Workspace *w, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 11, "bind") < 0)
        return NULL;
    if (w->bound) {
        PyErr_SetString(PyExc_RuntimeError, "bind: already bound");
        return NULL;
    }
    const Py_ssize_t i_bg = PyLong_AsSsize_t(args[9]), i_ba = PyLong_AsSsize_t(args[10]);
    if (PyErr_Occurred())
        return NULL;
    if (i_bg < -1 || i_bg + 3 > w->n || i_ba < -1 || i_ba + 3 > w->n) {
        PyErr_SetString(PyExc_ValueError, "bind: the first state of b_g and b_a must be -1 "
                                          "or within the state");
        return NULL;
    }
    PyObject *thr = args[0];
    if (!PyTuple_Check(thr) || PyTuple_GET_SIZE(thr) != 3 || !PyTuple_Check(args[1])
        || PyTuple_GET_SIZE(args[1]) < 3 || !PyDict_Check(args[2]) || !PyCallable_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "bind: (3 thresholds), stats tuple, dict, callable");
        return NULL;
    }
    PyObject *rate = args[7];
    if (!PyTuple_Check(rate) || PyTuple_GET_SIZE(rate) != 3) {
        PyErr_SetString(PyExc_TypeError, "bind: (u7_lin, rate_fast, rate_slow)");
        return NULL;
    }
    for (int k = 0; k < 3; k++)
        if (arr_get(PyTuple_GET_ITEM(thr, k), &w->thr[k], 1, 4, 1, 0, "threshold") < 0
            || arr_get(PyTuple_GET_ITEM(rate, k), &w->rate[k], 1, k == 0 ? 7 : 3, 1, 1,
                       "rate") < 0) {
            arr_release(w->thr, 3);
            arr_release(w->rate, 3);
            return NULL;
        }
    if (arr_get(args[8], &w->plausible, 1, w->n, 1, 0, "plausible_lim") < 0) {
        arr_release(w->thr, 3);
        arr_release(w->rate, 3);
        arr_release(&w->plausible, 1);
        return NULL;
    }
    PyObject **dst[6] = {&w->stats, &w->status_cache, &w->status_fn, &w->rej_gate,
                         &w->rej_invalid, &w->rej_none};
    for (int i = 0; i < 6; i++) {
        Py_INCREF(args[1 + i]);
        *dst[i] = args[1 + i];
    }
    w->i_bg = i_bg;
    w->i_ba = i_ba;
    w->bound = 1;
    Py_RETURN_NONE;
}

static int intern_keys(void)
{
    for (int i = 0; i < K_NKEYS; i++) {
        K[i] = PyUnicode_InternFromString(key_names[i]);
        if (K[i] == NULL)
            return -1;
    }
    return 0;
}

static PyMethodDef ws_methods[] = {
    {"imu_sample", (PyCFunction)(void (*)(void))py_ws_imu_sample, METH_FASTCALL,
     ws_imu_sample_doc},
    {"step", (PyCFunction)(void (*)(void))py_ws_step, METH_FASTCALL, ws_step_doc},
    {"imu_refresh", (PyCFunction)py_ws_imu_refresh, METH_NOARGS, ws_imu_refresh_doc},
    {"flush", (PyCFunction)py_ws_flush, METH_NOARGS, ws_flush_doc},
    {"prepare", (PyCFunction)py_ws_prepare, METH_O, ws_prepare_doc},
    {"update", (PyCFunction)(void (*)(void))py_ws_update, METH_FASTCALL, ws_update_doc},
    {"bind", (PyCFunction)(void (*)(void))py_ws_bind, METH_FASTCALL, ws_bind_doc},
    {"propagate", (PyCFunction)(void (*)(void))py_ws_propagate, METH_FASTCALL,
     ws_propagate_doc},
    {"gps", (PyCFunction)(void (*)(void))py_ws_gps, METH_FASTCALL, ws_gps_doc},
    {"quaternion", (PyCFunction)(void (*)(void))py_ws_quaternion, METH_FASTCALL,
     ws_quaternion_doc},
    {NULL, NULL, 0, NULL},
};

PyDoc_STRVAR(ws_doc,
"Workspace(arrays, i_att, i_bq, i_bp, i_bv, omega_earth)\n"
"\n"
"The buffers of one filter's arrays, held for the life of the object (Mekf builds\n"
"it in __init__; flight/nav/mekf/ lists the order): P, L, skip, phi_acc, q_acc, t9n,\n"
"xs, q, dx, att_corr, acc, lever, omega_e, neg_rt_wx, y, R, ct, s, s_inv, kt,\n"
"h_pos, h_vel, h_quat, innov[0..2], sigma[0..2], then imu_refresh's ten arrays\n"
"(s_a, gamma_a, s_g, gamma_g, k_a_inv, k_g_inv, sens_a, sens_g, tpl_a, tpl_g),\n"
"then the step's (u7, omega_prev, g_eci, a_t, dfac, pole, grav, tpl, u_phi, tpl_out,\n"
"phi_out, omega_lin, phi_top, qd, b_a, b_g).\n"
"i_bq, i_bp, i_bv < 0: block not estimated. omega_earth (rad/s): for the velocity\n"
"Jacobian -R^T [omega_E x], which update(kind=1) writes into neg_rt_wx.");

static PyTypeObject WorkspaceType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "flight.nav._mekf_core.Workspace",
    .tp_basicsize = sizeof(Workspace),
    .tp_dealloc = (destructor)ws_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = ws_doc,
    .tp_methods = ws_methods,
    .tp_new = ws_new,
};

/* ------------------------------------------------------------------ module */

static PyMethodDef methods[] = {
    {"strapdown", (PyCFunction)(void (*)(void))py_strapdown, METH_FASTCALL, strapdown_doc},
    {"imu_sample", (PyCFunction)(void (*)(void))py_imu_sample, METH_FASTCALL, imu_sample_doc},
    {"build_phi", (PyCFunction)(void (*)(void))py_build_phi, METH_FASTCALL, build_phi_doc},
    {"attitude_block", (PyCFunction)(void (*)(void))py_attitude_block, METH_FASTCALL,
     attitude_block_doc},
    {"transition", (PyCFunction)(void (*)(void))py_transition, METH_FASTCALL, transition_doc},
    {"accumulate", (PyCFunction)(void (*)(void))py_accumulate, METH_FASTCALL, accumulate_doc},
    {"fuse", (PyCFunction)(void (*)(void))py_fuse, METH_FASTCALL, fuse_doc},
    {"attitude_reset", (PyCFunction)(void (*)(void))py_attitude_reset, METH_FASTCALL,
     attitude_reset_doc},
    {"correct", (PyCFunction)(void (*)(void))py_correct, METH_FASTCALL, correct_doc},
    {"quaternion_model", (PyCFunction)(void (*)(void))py_quaternion_model, METH_FASTCALL,
     quaternion_model_doc},
    {"gps_position_model", (PyCFunction)(void (*)(void))py_gps_position_model, METH_FASTCALL,
     gps_position_model_doc},
    {"gps_velocity_model", (PyCFunction)(void (*)(void))py_gps_velocity_model, METH_FASTCALL,
     gps_velocity_model_doc},
    {"vector_model", (PyCFunction)(void (*)(void))py_vector_model, METH_FASTCALL,
     vector_model_doc},
    {"imu_refresh", (PyCFunction)(void (*)(void))py_imu_refresh, METH_FASTCALL,
     imu_refresh_doc},
    {"symmetrize", (PyCFunction)py_symmetrize, METH_O, symmetrize_doc},
    {"cholesky_ok", (PyCFunction)(void (*)(void))py_cholesky_ok, METH_FASTCALL,
     cholesky_ok_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "flight.nav._mekf_core",
    "Compiled hot path of the halfsat MEKF (see flight/nav/_mekf_core.c and flight/nav/mekf/).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__mekf_core(void)
{
    if (intern_keys() < 0 || PyType_Ready(&WorkspaceType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (m == NULL)
        return NULL;
    Py_INCREF(&WorkspaceType);
    if (PyModule_AddObject(m, "Workspace", (PyObject *)&WorkspaceType) < 0) {
        Py_DECREF(&WorkspaceType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
