/* drivers._imu_core: the ICM-20948 burst decoded in one call (drivers/icm20948.py).
 *
 * Why this exists: the App reads the IMU every 100 Hz frame; decoding the
 * 23-byte burst in Python (two struct unpacks, three VectorMonitor updates,
 * three signed-permutation scalings into the sample's arrays, the magnetometer's
 * new-sample test) cost ~40k instructions of the ~490k of a frame
 * (bench/app_loop.py --callgrind). Here, one pass:
 *
 * icm20948_decode(burst, sample, plan, has_mag, mag_seen) -> int
 *     ``burst``: the 23 (14 without the magnetometer) bytes read from
 *     ACCEL_XOUT_H: accel, gyro, temperature as big-endian int16 (datasheet
 *     section 8), then the AK09916's ST1, HXL..HZH (little-endian int16), TMPS,
 *     ST2 copied by SLV0. ``sample``: a drivers.types.ImuSample; its gyro_rad_s,
 *     accel_m_s2 and mag_nt (float64, 3) are written in place and temp_c set.
 *     ``plan``: (gyro_monitor, accel_monitor, mag_monitor, mag_last, perms, scales)
 *     built once by the driver: the three drivers.imu_common.VectorMonitor, the
 *     list of the last delivered raw field, a tuple of 9 ints (each vector's
 *     permutation) and a tuple of 9 floats (sign for each case axis) and 3 floats
 *     (LSB scales of gyro, accel, field). Returns the sample's SampleFlags bits as
 *     an int, with bit 16 set when a new magnetometer vector was taken (the
 *     driver's ``_mag_seen`` becomes true).
 *
 * The Python decode in drivers/icm20948.py is the reference (and the fallback
 * where the extension is not built): the monitors' counters and last vectors,
 * the flags and every float are the same (tests/test_icm20948.py compares the
 * two on random bursts); the scaling keeps its operation order,
 * ``(sign * raw) * scale``, and the module is built with -ffp-contract=off.
 * Misuse (wrong types, sizes) raises TypeError/ValueError.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

/* drivers.types.SampleFlags bits used here */
#define F_MAG_SATURATED (1L << 2)
#define F_MAG_STALE (1L << 6)
#define F_MAG_TAKEN (1L << 16)

static PyObject *s_limit, *s_stuck_count, *s_last, *s_repeats, *s_sat_total, *s_stuck_total,
    *s_bits, *s_gyro, *s_accel, *s_mag, *s_temp;

/* an int attribute of a monitor; -1 with the exception set */
static int get_long(PyObject *o, PyObject *name, long *out)
{
    PyObject *v = PyObject_GetAttr(o, name);
    if (v == NULL)
        return -1;
    *out = PyLong_AsLong(v);
    Py_DECREF(v);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

static int set_long(PyObject *o, PyObject *name, long value)
{
    PyObject *v = PyLong_FromLong(value);
    if (v == NULL)
        return -1;
    int r = PyObject_SetAttr(o, name, v);
    Py_DECREF(v);
    return r;
}

/* whether list item ``i`` is the int ``x`` (None, the start value, is not) */
static int same_int(PyObject *list, Py_ssize_t i, long x)
{
    PyObject *v = PyList_GET_ITEM(list, i);
    if (!PyLong_CheckExact(v))
        return 0;
    long y = PyLong_AsLong(v);
    return y == x && !PyErr_Occurred();
}

static int set_item(PyObject *list, Py_ssize_t i, long x)
{
    PyObject *v = PyLong_FromLong(x);
    if (v == NULL)
        return -1;
    return PyList_SetItem(list, i, v); /* steals v */
}

/* VectorMonitor.update_index (drivers/imu_common.py) on the monitor object itself:
 * its flag bits for the raw triple, or -1 with the exception set */
static long monitor_update(PyObject *m, long x, long y, long z)
{
    long lim, stuck_count, repeats, k = 0;
    if (get_long(m, s_limit, &lim) < 0 || get_long(m, s_stuck_count, &stuck_count) < 0
        || get_long(m, s_repeats, &repeats) < 0)
        return -1;
    if (x >= lim || x <= -lim || y >= lim || y <= -lim || z >= lim || z <= -lim) {
        long total;
        if (get_long(m, s_sat_total, &total) < 0 || set_long(m, s_sat_total, total + 1) < 0)
            return -1;
        k = 1;
    }
    PyObject *last = PyObject_GetAttr(m, s_last);
    if (last == NULL)
        return -1;
    if (!PyList_CheckExact(last) || PyList_GET_SIZE(last) != 3) {
        Py_DECREF(last);
        PyErr_SetString(PyExc_TypeError, "icm20948_decode: a monitor's _last is a 3-list");
        return -1;
    }
    int err = 0;
    if (same_int(last, 0, x) && same_int(last, 1, y) && same_int(last, 2, z))
        repeats += 1;
    else {
        err = set_item(last, 0, x) < 0 || set_item(last, 1, y) < 0 || set_item(last, 2, z) < 0;
        repeats = 1;
    }
    Py_DECREF(last);
    if (err || set_long(m, s_repeats, repeats) < 0)
        return -1;
    if (stuck_count > 0 && repeats >= stuck_count) {
        long total;
        if (get_long(m, s_stuck_total, &total) < 0 || set_long(m, s_stuck_total, total + 1) < 0)
            return -1;
        k += 2;
    }
    PyObject *bits = PyObject_GetAttr(m, s_bits);
    if (bits == NULL)
        return -1;
    long out = -1;
    if (PyTuple_CheckExact(bits) && PyTuple_GET_SIZE(bits) == 4)
        out = PyLong_AsLong(PyTuple_GET_ITEM(bits, k));
    else
        PyErr_SetString(PyExc_TypeError, "icm20948_decode: a monitor's bits is a 4-tuple");
    Py_DECREF(bits);
    return out;
}

/* ``out = (sign * raw) * scale`` per case axis, into sample.<name> (float64, 3) */
static int scale_into(PyObject *sample, PyObject *name, const long raw[3], PyObject *perms,
                      PyObject *signs, Py_ssize_t base, double scale)
{
    PyObject *arr = PyObject_GetAttr(sample, name);
    if (arr == NULL)
        return -1;
    Py_buffer v;
    int r = PyObject_GetBuffer(arr, &v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT);
    Py_DECREF(arr);
    if (r < 0)
        return -1;
    if (v.len != 24 || v.format == NULL || strcmp(v.format, "d") != 0) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_ValueError, "icm20948_decode: sample vectors are float64 (3,)");
        return -1;
    }
    double *out = (double *)v.buf;
    for (Py_ssize_t i = 0; i < 3; i++) {
        long p = PyLong_AsLong(PyTuple_GET_ITEM(perms, base + i));
        double s = PyFloat_AsDouble(PyTuple_GET_ITEM(signs, base + i));
        if ((p == -1 || s == -1.0) && PyErr_Occurred()) {
            PyBuffer_Release(&v);
            return -1;
        }
        if (p < 0 || p > 2) {
            PyBuffer_Release(&v);
            PyErr_SetString(PyExc_ValueError, "icm20948_decode: a permutation index is 0..2");
            return -1;
        }
        out[i] = (s * (double)raw[p]) * scale;
    }
    PyBuffer_Release(&v);
    return 0;
}

static long be16(const unsigned char *b) { return (int16_t)(uint16_t)((b[0] << 8) | b[1]); }
static long le16(const unsigned char *b) { return (int16_t)(uint16_t)((b[1] << 8) | b[0]); }

static PyObject *py_icm20948_decode(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5 || !PyTuple_CheckExact(args[2]) || PyTuple_GET_SIZE(args[2]) != 6) {
        PyErr_SetString(PyExc_TypeError,
                        "icm20948_decode(burst, sample, plan: 6-tuple, has_mag, mag_seen)");
        return NULL;
    }
    PyObject *sample = args[1], *plan = args[2];
    PyObject *perms = PyTuple_GET_ITEM(plan, 4), *scales = PyTuple_GET_ITEM(plan, 5);
    PyObject *mag_last = PyTuple_GET_ITEM(plan, 3);
    if (!PyTuple_CheckExact(perms) || PyTuple_GET_SIZE(perms) != 9 || !PyTuple_CheckExact(scales)
        || PyTuple_GET_SIZE(scales) != 12 || !PyList_CheckExact(mag_last)
        || PyList_GET_SIZE(mag_last) != 3) {
        PyErr_SetString(PyExc_TypeError, "icm20948_decode: plan is (gyro_monitor, accel_monitor, "
                                         "mag_monitor, mag_last: 3-list, perms: 9 ints, "
                                         "scales: 12 floats)");
        return NULL;
    }
    int has_mag = PyObject_IsTrue(args[3]), mag_seen = PyObject_IsTrue(args[4]);
    if (has_mag < 0 || mag_seen < 0)
        return NULL;
    Py_buffer bv;
    if (PyObject_GetBuffer(args[0], &bv, PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    if (bv.len < (has_mag ? 23 : 14)) {
        PyBuffer_Release(&bv);
        PyErr_SetString(PyExc_ValueError, "icm20948_decode: burst too short");
        return NULL;
    }
    unsigned char b[23];
    memcpy(b, bv.buf, has_mag ? 23 : 14);
    PyBuffer_Release(&bv);

    const long acc[3] = {be16(b), be16(b + 2), be16(b + 4)};
    const long gyr[3] = {be16(b + 6), be16(b + 8), be16(b + 10)};
    const long t = be16(b + 12);
    long fg = monitor_update(PyTuple_GET_ITEM(plan, 0), gyr[0], gyr[1], gyr[2]);
    if (fg < 0)
        return NULL;
    long fa = monitor_update(PyTuple_GET_ITEM(plan, 1), acc[0], acc[1], acc[2]);
    if (fa < 0)
        return NULL;
    long flags = fg | fa;
    double sc[3];
    for (int i = 0; i < 3; i++) {
        sc[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(scales, 9 + i));
        if (sc[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    if (scale_into(sample, s_gyro, gyr, perms, scales, 0, sc[0]) < 0
        || scale_into(sample, s_accel, acc, perms, scales, 3, sc[1]) < 0)
        return NULL;
    /* TEMP_degC = raw / 333.87 + 21 (the driver's TEMP_LSB_PER_C, TEMP_ROOM_C) */
    PyObject *temp = PyFloat_FromDouble((double)t / 333.87 + 21.0);
    if (temp == NULL)
        return NULL;
    int r = PyObject_SetAttr(sample, s_temp, temp);
    Py_DECREF(temp);
    if (r < 0)
        return NULL;
    if (has_mag) {
        const long mag[3] = {le16(b + 15), le16(b + 17), le16(b + 19)};
        const int drdy = b[14] & 0x01;
        const int changed = !(same_int(mag_last, 0, mag[0]) && same_int(mag_last, 1, mag[1])
                              && same_int(mag_last, 2, mag[2]));
        if (!(drdy || (mag_seen && changed)))
            flags |= F_MAG_STALE;
        else {
            if (set_item(mag_last, 0, mag[0]) < 0 || set_item(mag_last, 1, mag[1]) < 0
                || set_item(mag_last, 2, mag[2]) < 0)
                return NULL;
            long fm = monitor_update(PyTuple_GET_ITEM(plan, 2), mag[0], mag[1], mag[2]);
            if (fm < 0)
                return NULL;
            if (b[22] & 0x08) /* ST2.HOFL */
                fm |= F_MAG_SATURATED;
            if (scale_into(sample, s_mag, mag, perms, scales, 6, sc[2]) < 0)
                return NULL;
            flags |= fm | F_MAG_TAKEN;
        }
    }
    return PyLong_FromLong(flags);
}

static PyMethodDef methods[] = {
    {"icm20948_decode", (PyCFunction)(void (*)(void))py_icm20948_decode, METH_FASTCALL,
     "icm20948_decode(burst, sample, plan, has_mag, mag_seen) -> SampleFlags bits "
     "(| 1 << 16 when a new magnetometer vector was taken)."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "drivers._imu_core",
                                       "The ICM-20948 burst decoded in one call "
                                       "(see drivers/icm20948.py).",
                                       -1, methods};

PyMODINIT_FUNC PyInit__imu_core(void)
{
    const char *names[] = {"limit", "stuck_count", "_last", "_repeats", "saturated_total",
                           "stuck_total", "bits", "gyro_rad_s", "accel_m_s2", "mag_nt", "temp_c"};
    PyObject **slots[] = {&s_limit, &s_stuck_count, &s_last, &s_repeats, &s_sat_total,
                          &s_stuck_total, &s_bits, &s_gyro, &s_accel, &s_mag, &s_temp};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        *slots[i] = PyUnicode_InternFromString(names[i]);
        if (*slots[i] == NULL)
            return NULL;
    }
    return PyModule_Create(&moduledef);
}
