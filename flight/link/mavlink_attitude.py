"""The filter's attitude in MAVLink's conventions: quaternion, Euler angles, Euler covariance.

The filter's JPL ``[x, y, z, w]`` quaternion with ``A(q)`` mapping the reference frame to
body becomes MAVLink's scalar-first Hamilton quaternion (rotating body vectors into the
reference frame) in one place, :func:`q_mavlink_from_jpl`; :func:`euler_zyx` gives the
ATTITUDE message's roll, pitch, yaw of it and :func:`euler_cov_from_body_cov` the
ATTITUDE_QUATERNION_COV covariance. Angles in rad, covariances in rad^2.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["q_mavlink_from_jpl", "euler_zyx", "euler_cov_from_body_cov"]


def q_mavlink_from_jpl(q_jpl: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Filter quaternion -> MAVLink quaternion of the same attitude.

    ``q_jpl = [x, y, z, w]`` (JPL, ``A(q)`` maps the reference frame - GCRF or
    NED - to body; Trawny and Roumeliotis 2005, eq. 78). MAVLink wants
    ``[w, x, y, z]`` Hamilton, rotating body vectors into the reference frame
    (common.xml ATTITUDE_QUATERNION: "body frame to NED", i.e. its rotation
    matrix is ``R_ref_body = A(q)^T``). The Hamilton rotation matrix of
    ``[w, e]`` is ``(w^2 - |e|^2) I + 2 e e^T + 2 w [e x]``, exactly the
    transpose of the JPL ``A`` of the same four numbers, so the conversion is
    a reorder; the sign is chosen so ``w >= 0``. Returns float64 ``[w, x, y, z]``.
    """
    if out is None:
        out = np.empty(4)
    s = -1.0 if q_jpl[3] < 0.0 else 1.0
    out[0] = s * q_jpl[3]
    out[1] = s * q_jpl[0]
    out[2] = s * q_jpl[1]
    out[3] = s * q_jpl[2]
    return out


def euler_zyx(qm: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, aerospace z-y-x) of a MAVLink quaternion [w, x, y, z].

    Standard formulas for R_ned_body = Rz(yaw) Ry(pitch) Rx(roll) (e.g.
    Diebel, "Representing Attitude", 2006, eq. 290 in Hamilton form).
    """
    w, x, y, z = float(qm[0]), float(qm[1]), float(qm[2]), float(qm[3])
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_cov_from_body_cov(roll: float, pitch: float, p_body: np.ndarray,
                            out: np.ndarray | None = None) -> np.ndarray:
    """Covariance of (roll, pitch, yaw) from the body-frame attitude error covariance.

    The filter's error ``delta_alpha`` is a small rotation of the body frame,
    ``A_true = (I - [delta_alpha x]) A_est``, the same relation as
    ``omega dt`` in the attitude kinematics; for z-y-x Euler angles
    ``omega_body = B [roll', pitch', yaw']`` with (Diebel 2006, eq. 290)::

        B = [[1, 0, -sin(pitch)], [0, cos(roll), sin(roll) cos(pitch)],
             [0, -sin(roll), cos(roll) cos(pitch)]]

    so ``d(euler) = B^-1 delta_alpha`` and ``P_euler = B^-1 P B^-T``. At
    ``|cos(pitch)| < 1e-6`` (gimbal lock) the Euler covariance does not exist
    and ``out[0, 0]`` is NaN, MAVLink's "unknown" marker. Units: rad^2.
    """
    if out is None:
        out = np.empty((3, 3))
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    if abs(cp) < 1e-6:
        out[...] = np.nan
        return out
    # B^-1 in closed form (Diebel 2006, eq. 289 arranged for rates from omega).
    tp = sp / cp
    binv = ((1.0, sr * tp, cr * tp), (0.0, cr, -sr), (0.0, sr / cp, cr / cp))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                bik = binv[i][k]
                if bik == 0.0:
                    continue
                for m in range(3):
                    acc += bik * float(p_body[k, m]) * binv[j][m]
            out[i, j] = acc
    return out
