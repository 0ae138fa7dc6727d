"""Scalar and template kernels for the MEKF hot path (:mod:`flight.nav.mekf`).

Why this module exists: at 42 states the filter's arithmetic is tiny and the
cost is the interpreter. A numpy call costs about 1 us whatever its size at
this scale, and reading or writing one numpy element about 80 ns, while a
Python float operation costs about 30 ns. So the hot path

* does small-vector and quaternion work on Python floats (the functions
  below take and return floats, one fused routine instead of ``to_dcm`` +
  ``from_rotvec`` + ``multiply`` + ``normalize``), touching numpy only where a
  matrix product needs the numbers;
* builds the transition matrix with a handful of large matrix products from
  constant "template" matrices (:func:`transition_template`) applied to a
  7-vector ``[f, omega, 1]``, instead of element-by-element writes;
* proves positive definiteness with LAPACK's Cholesky through numpy's own
  gufunc with a preallocated output (:func:`cholesky_into`).

Conventions are those of :mod:`flight.math.quat` (JPL, ``[x, y, z, w]``,
``A(q)`` inertial -> body, ``A(p (x) q) = A(p) A(q)``); the tests check these
kernels against :mod:`flight.math.quat` and scipy.
"""

from __future__ import annotations

import math

import numpy as np

# The scalar kernels shared with the numpy-free core (MicroPython) live there, once.
from flight.core.kernels import (bias_jacobian, dcm, inverse_spd3, quat_mul_unit,
                                 rotvec_quat, specific_force_mid_step)
from flight.nav.imu_model import SENSITIVITY_MAP

__all__ = ["dcm", "bias_jacobian", "rotvec_quat", "quat_mul_unit", "specific_force_mid_step", "inverse_spd",
           "transition_template", "sensitivity_templates", "cholesky_into", "HAVE_LAPACK_CHOLESKY"]

def inverse_spd(s: list, m: int):
    """Inverse of a symmetric positive definite 1x1..3x3 matrix given as nested lists.

    Uses the symmetric part ``(s + s^T)/2``; returns a flat row-major tuple of
    ``m*m`` floats, or None when the matrix is not positive definite
    (Sylvester's criterion on the leading minors) or the result is not finite.
    """
    if m == 1:
        a = s[0][0]
        return (1.0 / a,) if a > 0.0 and math.isfinite(a) else None
    if m == 2:
        a, b, d = s[0][0], 0.5 * (s[0][1] + s[1][0]), s[1][1]
        det = a * d - b * b
        if not (a > 0.0 and det > 0.0 and math.isfinite(det)):
            return None
        inv = 1.0 / det
        return d * inv, -b * inv, -b * inv, a * inv
    return inverse_spd3(s[0][0], 0.5 * (s[0][1] + s[1][0]), 0.5 * (s[0][2] + s[2][0]),
                        s[1][1], 0.5 * (s[1][2] + s[2][1]), s[2][2])


def _skew_map() -> np.ndarray:
    """(9, 3) constant ``S`` with ``S x = vec([x x])`` (row-major)."""
    s = np.zeros((3, 3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        s[:, :, k] = [[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]]
    return s.reshape(9, 3)


def transition_template(h: float) -> np.ndarray:
    """Template (54, 7) of ``R`` for a step of ``h`` seconds (see :meth:`flight.nav.mekf.Mekf._build_phi`).

    With ``u = [f_hat, omega_hat, 1]`` (body, m/s^2 and rad/s), ``T u`` is,
    as a (2, 3, 9) stack,
    ``R = [[-h^2/2 [f x], -h^2/2 I, h^3/6 [f x]], [-h [f x], -h I, h^2/2 [f x]]]``,
    so that ``A^T R`` gives the r and v rows of the transition factor ``D``
    (attitude, accelerometer, gyro columns). Built at construction and when
    the step length changes (coasting).
    """
    sk = _skew_map().reshape(3, 3, 3)
    t = np.zeros((2, 3, 9, 7))
    coef = ((-0.5 * h * h, -0.5 * h * h, h ** 3 / 6.0), (-h, -h, 0.5 * h * h))
    for rb in range(2):
        ca, cacc, cg = coef[rb]
        t[rb, :, 0:3, 0:3] = ca * sk
        t[rb, :, 3:6, 6] = cacc * np.eye(3)
        t[rb, :, 6:9, 0:3] = cg * sk
    return t.reshape(54, 7)


def sensitivity_templates() -> np.ndarray:
    """Templates (2, 3, 84) of ``[I, diag(x), J(x)]`` (3 x 12) over ``u = [f, omega, 1]``.

    ``(E[0] reshaped (3, 12, 7)) u = [I, diag f, J(f)]``, likewise ``E[1]`` with
    omega: the bracket of :func:`flight.nav.imu_model.sensitivity`, so that
    ``K^-1 E`` (one product when K changes) is the template of the IMU
    blocks of the transition factor X.
    """
    e = np.zeros((2, 3, 12, 7))
    for k in range(2):
        e[k, :, 0:3, 6] = np.eye(3)
        e[k, :, 3:12, 3 * k:3 * k + 3] = SENSITIVITY_MAP.reshape(3, 9, 3)
    return e.reshape(2, 3, 84)


try:  # numpy's own LAPACK Cholesky gufunc: accepts out=, so no result array is allocated
    from numpy.linalg import _umath_linalg as _ul

    _CHOL = _ul.cholesky_lo
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _CHOL = None

HAVE_LAPACK_CHOLESKY = _CHOL is not None
"""True when :func:`cholesky_into` uses LAPACK (dpotrf); else the caller's fallback."""


def cholesky_into(a: np.ndarray, out: np.ndarray) -> bool:
    """Lower Cholesky factor of ``a`` into ``out``; False if ``a`` is not positive definite.

    LAPACK dpotrf through ``numpy.linalg``'s gufunc (reads the lower
    triangle); on failure numpy fills ``out`` with NaN, which is what is
    tested (the last diagonal element depends on every earlier column). Only
    call when :data:`HAVE_LAPACK_CHOLESKY`.
    """
    with np.errstate(invalid="ignore"):
        _CHOL(a, out=out)
    d = out[-1, -1]
    return d > 0.0 and math.isfinite(d)
