"""The one place where halfsat's quaternion convention is converted to others'.

halfsat: JPL / Shuster, ``[x, y, z, w]``, ``A(q)`` maps inertial -> body,
``A(p (x) q) = A(p) A(q)``.

* scipy ``Rotation``: scalar last, active Hamilton. The same four numbers
  give ``Rotation.from_quat(q).as_matrix() == A(q).T``, and the halfsat product
  ``p (x) q`` equals scipy's ``Rotation(q) * Rotation(p)``.
* ahrs: scalar first, Hamilton; its DCM of ``[w, x, y, z]`` is the active
  rotation matrix, i.e. ``A(q).T`` for the same attitude numbers.
* MAVLink: scalar-first Hamilton body->NED; conversion lives in flight.link.mavlink_attitude.
"""

import numpy as np


def to_scipy(q_jpl):
    """halfsat quaternion -> scipy Rotation with matrix A(q)^T (active body->inertial)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q_jpl, dtype=float))


def from_scipy(rot):
    """scipy Rotation R -> halfsat quaternion q with A(q) = R.as_matrix().T."""
    return np.asarray(rot.as_quat(), dtype=float)


def to_ahrs_wxyz(q_jpl):
    """halfsat [x, y, z, w] -> ahrs [w, x, y, z] of the same rotation (ahrs DCM = A(q)^T)."""
    q = np.asarray(q_jpl, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def from_ahrs_wxyz(q_wxyz):
    """ahrs [w, x, y, z] -> halfsat [x, y, z, w]."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def same_attitude(p, q, tol=1e-12):
    """True when p and q are the same attitude (q and -q equal)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    return min(np.max(np.abs(p - q)), np.max(np.abs(p + q))) <= tol


def from_ahrs_estimator_wxyz(q_wxyz):
    """Quaternion output of an ahrs attitude estimator (TRIAD, QUEST, Davenport...) -> halfsat.

    ahrs estimators return ``[w, x, y, z]`` whose ahrs DCM (active Hamilton
    matrix) equals the estimated matrix ``A`` mapping reference -> body. The
    halfsat quaternion with ``A(q) = A`` is therefore the conjugate of the
    same numbers reordered (``A(q_jpl) = R_hamilton(q)^T``).
    """
    q = from_ahrs_wxyz(q_wxyz)
    q[..., :3] *= -1.0
    return q
