"""Scalar quaternion and small-matrix kernels on floats (numpy-free; CPython and MicroPython).

Conventions are those of :mod:`flight.math.quat` (JPL, ``[x, y, z, w]``, scalar
last; ``A(q)`` maps inertial to body; ``A(p (x) q) = A(p) A(q)``; Trawny and
Roumeliotis 2005, eqs. 8 and 78). Every function takes and returns floats or
tuples of floats, so that the scalar filter (:mod:`flight.core.mekf`) does its
vector work without building arrays. The same formulas, in the same order of
operations, as the numpy filter's hot path, which imports them from here, so the two
filters agree to rounding; ``tests/test_micropython.py`` checks them against
:mod:`flight.math.quat` and against finite differences.
"""

import math

SMALL_ANGLE = 1e-6
"""rad; below this the series of sin(t/2)/t and of the logarithm are exact to double precision."""


def dcm(x, y, z, w):
    """``A(q)`` row-major as 9 floats (Trawny and Roumeliotis 2005, eq. 78)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy + wz), 2.0 * (xz - wy),
            2.0 * (xy - wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz + wx),
            2.0 * (xz + wy), 2.0 * (yz - wx), 1.0 - 2.0 * (xx + yy))


def rotvec_quat(tx, ty, tz):
    """Exponential map ``[sin(t/2) theta/t ; cos(t/2)]``, series below 1e-6 rad.

    A non-finite angle gives NaN (never raises), which the filter's invariant
    check reports as a divergence.
    """
    t2 = tx * tx + ty * ty + tz * tz
    if not t2 < math.inf:
        return math.nan, math.nan, math.nan, math.nan
    t = math.sqrt(t2)
    s = 0.5 - t2 / 48.0 if t < SMALL_ANGLE else math.sin(0.5 * t) / t
    return s * tx, s * ty, s * tz, math.cos(0.5 * t)


def quat_mul_unit(px, py, pz, pw, qx, qy, qz, qw):
    """``normalize(p (x) q)`` (Trawny eq. 8); a zero or non-finite product is returned as is."""
    x = pw * qx + qw * px - (py * qz - pz * qy)
    y = pw * qy + qw * py - (pz * qx - px * qz)
    z = pw * qz + qw * pz - (px * qy - py * qx)
    w = pw * qw - (px * qx + py * qy + pz * qz)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n > 0.0 and math.isfinite(n):
        inv = 1.0 / n
        return x * inv, y * inv, z * inv, w * inv
    return x, y, z, w



def specific_force_mid_step(a00, a01, a02, a10, a11, a12, a20, a21, a22, f0, f1, f2, th0, th1, th2):
    """Specific force (m/s^2) in the inertial frame at the middle of a strapdown step:
    ``A(q_mid)^T f ~ A(q-)^T (f + theta/2 x f)``, ``A(q-)`` row-major, ``f`` in the body,
    ``theta`` the step's rotation vector (rad). First order in theta, as in Savage 1998,
    "Strapdown inertial navigation integration algorithm design, part 2: velocity and
    position algorithms", J. Guid. Control Dyn. 21(2), the rotation compensation term."""
    t0, t1, t2 = 0.5 * th0, 0.5 * th1, 0.5 * th2
    fm0 = f0 + (t1 * f2 - t2 * f1)
    fm1 = f1 + (t2 * f0 - t0 * f2)
    fm2 = f2 + (t0 * f1 - t1 * f0)
    return (a00 * fm0 + a10 * fm1 + a20 * fm2,
            a01 * fm0 + a11 * fm1 + a21 * fm2,
            a02 * fm0 + a12 * fm1 + a22 * fm2)

def quat_log(ex, ey, ez, w):
    """Logarithm map of a unit quaternion: rotation vector (rad), ``|theta| <= pi``.

    ``t = 2 atan2(|e|, |w|)`` on the ``w >= 0`` representative (as :func:`flight.math.quat.to_rotvec`).
    """
    if w < 0.0:
        ex, ey, ez, w = -ex, -ey, -ez, -w
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    if s < 0.5 * SMALL_ANGLE:
        k = 2.0 / w if w > 0.0 else 2.0
    else:
        k = 2.0 * math.atan2(s, w) / s
    return k * ex, k * ey, k * ez


def bias_jacobian(x, y, z):
    """``d log(exp(b + db) (x) exp(-b)) / d db`` at ``b = (x, y, z)``, row-major 9 floats.

    ``I - c1 [b x] + c2 [b x]^2`` with ``c1 = (1 - cos t)/t^2``,
    ``c2 = (t - sin t)/t^3`` (the SO(3) left Jacobian, Barfoot 2017 eq. 7.77,
    with the sign of the odd term for the JPL frame-rotation convention);
    series ``1/2 - t^2/24`` and ``1/6 - t^2/120`` below 1e-4 rad.
    """
    t2 = x * x + y * y + z * z
    if not t2 < math.inf:
        return (math.nan,) * 9
    if t2 < 1e-8:
        c1 = 0.5 - t2 / 24.0
        c2 = 1.0 / 6.0 - t2 / 120.0
    else:
        t = math.sqrt(t2)
        c1 = (1.0 - math.cos(t)) / t2
        c2 = (t - math.sin(t)) / (t2 * t)
    return (1.0 + c2 * (x * x - t2), c1 * z + c2 * x * y, -c1 * y + c2 * x * z,
            -c1 * z + c2 * y * x, 1.0 + c2 * (y * y - t2), c1 * x + c2 * y * z,
            c1 * y + c2 * z * x, -c1 * x + c2 * z * y, 1.0 + c2 * (z * z - t2))


def inverse_spd3(a, b, c, d, e, f):
    """Inverse of the symmetric 3x3 ``[[a, b, c], [b, d, e], [c, e, f]]`` (row-major 9 floats).

    None when it is not positive definite (Sylvester's criterion on the leading
    minors) or the result is not finite.
    """
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not (a > 0.0 and a * d - b * b > 0.0 and det > 0.0 and math.isfinite(det)):
        return None
    inv = 1.0 / det
    i00, i01, i02 = c00 * inv, c01 * inv, c02 * inv
    i11 = (a * f - c * c) * inv
    i12 = (b * c - a * e) * inv
    i22 = (a * d - b * b) * inv
    return i00, i01, i02, i01, i11, i12, i02, i12, i22
