"""Disturbance detectors for attitude aiding: rest, acceleration, magnetic field, consistency.

Each detector is a small object with preallocated state, updated once per
sample (or per aiding epoch) with floats or 3-vectors and allocation-free
after construction (scalar arithmetic on Python floats only; tested with
tracemalloc in tests/test_disturbance.py). They decide *whether* a sensor may
aid the filter; the filter (:class:`flight.nav.mekf.Mekf`) then fuses or coasts.
Used by the bench mode (:mod:`hil.loop.offline`).

* :class:`RestDetector`: the device is at rest when the low-passed gyro norm
  and the deviation of the specific force from its low-pass stay below
  thresholds for ``min_duration_s`` (the rest test of Laidig & Seel, "VQF:
  Highly accurate IMU orientation estimation with bias estimation and
  magnetic disturbance rejection", Information Fusion 91, 2023, sec. 3.4,
  with first-order low-passes in place of its second-order ones).
* :class:`GravityGate`: the accelerometer is a gravity reference only when
  the low-passed specific force is within ``g_tolerance_m_s2`` of 1 g and
  steady (its low-passed deviation below ``steady_tolerance_m_s2``); the
  direction to fuse is the low-passed one and ``sigma_m_s2`` grows with the
  measured deviation (a vibrating or accelerating device gets a weak
  reference, not a wrong strong one). A steady turn about an axis at a
  distance ``r`` from the sensor adds the centripetal ``|omega|^2 r`` to the
  specific force (1.5 m/s^2, 8.5 deg of false tilt, for a robot tool at
  0.8 m/s and 105 deg/s): it is steady in the body and near 1 g in norm, so
  neither test sees it. With ``lever_arm_max_m`` (the largest distance of the
  sensor from any axis the carrier turns about: a property of the rig or
  vehicle) the sigma adds ``|omega|^2 lever_arm_max_m`` per axis (Titterton &
  Weston, *Strapdown Inertial Navigation Technology*, 2nd ed., 2004, sec. 3.5:
  the lever-arm specific force ``omega x (omega x r) + omega_dot x r``; the
  angular-acceleration term is left to the steadiness test).
* :class:`MagDisturbance`: a field sample is disturbed when its norm or its
  dip angle (against the filter's down direction) differs from the reference
  by more than a tolerance.
* :class:`ConsistencyMonitor`: the running mean of normalised innovations
  squared per degree of freedom over the last ``window`` updates; above
  ``limit`` the filter is inconsistent with its measurements (diverged, or
  overconfident): Bar-Shalom, Li & Kirubarajan, *Estimation with
  Applications to Tracking and Navigation*, 2001, sec. 5.4.2 (the
  time-average NIS test).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RestDetector", "GravityGate", "MagDisturbance", "ConsistencyMonitor",
           "G_NOMINAL_M_S2"]

G_NOMINAL_M_S2 = 9.80665
"""Standard gravity (m/s^2), CGPM 1901."""


def _alpha(tau_s: float, dt_s: float) -> float:
    """First-order low-pass gain ``1 - exp(-dt / tau)`` (exact discretisation)."""
    if not (tau_s > 0.0 and dt_s > 0.0 and math.isfinite(tau_s + dt_s)):
        raise ValueError(f"tau_s and dt_s must be finite and > 0, got {tau_s!r}, {dt_s!r}")
    return 1.0 - math.exp(-dt_s / tau_s)


def _blend(fl: np.ndarray, a: float, f0: float, f1: float, f2: float, dev_lp: float) -> float:
    """Low-pass ``fl`` (3,) toward ``f`` in place; return the low-passed deviation ``|f - fl|``."""
    fl[0] += a * (f0 - fl[0])
    fl[1] += a * (f1 - fl[1])
    fl[2] += a * (f2 - fl[2])
    d0, d1, d2 = f0 - fl[0], f1 - fl[1], f2 - fl[2]
    return dev_lp + a * (math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - dev_lp)


class RestDetector:
    """Rest from gyro and accelerometer (see the module docstring).

    ``update(omega_rad_s, f_m_s2)`` once per sample returns True at rest.
    ``rest_s``: how long the current rest has lasted (s).
    """

    def __init__(self, rate_hz: float, *, gyro_rad_s: float = math.radians(2.0),
                 accel_m_s2: float = 0.5, tau_s: float = 0.5, min_duration_s: float = 1.0):
        self.dt = 1.0 / float(rate_hz)
        self.a = _alpha(tau_s, self.dt)
        self.gyro_thr = float(gyro_rad_s)
        self.acc_thr = float(accel_m_s2)
        self.min_s = float(min_duration_s)
        self.f_lp = np.zeros(3)
        self.w_lp = 0.0
        self.dev_lp = 0.0
        self.rest_s = 0.0
        self.at_rest = False
        self._init = False

    def update(self, omega, f) -> bool:
        w0, w1, w2 = float(omega[0]), float(omega[1]), float(omega[2])
        f0, f1, f2 = float(f[0]), float(f[1]), float(f[2])
        fl = self.f_lp
        if not self._init:
            fl[0], fl[1], fl[2] = f0, f1, f2
            self.w_lp = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            self._init = True
        a = self.a
        self.dev_lp = _blend(fl, a, f0, f1, f2, self.dev_lp)
        self.w_lp += a * (math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) - self.w_lp)
        still = self.w_lp <= self.gyro_thr and self.dev_lp <= self.acc_thr
        self.rest_s = self.rest_s + self.dt if still else 0.0
        self.at_rest = self.rest_s >= self.min_s
        return self.at_rest


class GravityGate:
    """Accelerometer as a gravity reference only when near 1 g and steady (module docstring).

    ``update(f_m_s2, omega_rad_s)`` once per sample returns True when usable;
    then ``f_lp`` (m/s^2, body) is the direction to fuse and :meth:`sigma_m_s2`
    its per-axis error. The low-pass is carried with the body rotation
    (``f_lp -= (omega x f_lp) dt`` before blending: a fixed vector seen from a
    turning body), so it does not lag during a turn (as VQF low-passes in an
    inertial frame, Laidig & Seel 2023 sec. 3.2).
    """

    def __init__(self, rate_hz: float, *, tau_s: float = 0.1, g_tolerance_m_s2: float = 0.6,
                 steady_tolerance_m_s2: float = 0.8, sigma_m_s2: float = 0.05,
                 lever_arm_max_m: float = 0.0):
        self.dt = 1.0 / float(rate_hz)
        self.lever_m = float(lever_arm_max_m)
        if not (math.isfinite(self.lever_m) and self.lever_m >= 0.0):
            raise ValueError(f"lever_arm_max_m must be finite and >= 0, got {lever_arm_max_m!r}")
        self.centripetal_m_s2 = 0.0
        self.a = _alpha(tau_s, self.dt)
        self.g_tol = float(g_tolerance_m_s2)
        self.steady_tol = float(steady_tolerance_m_s2)
        self.sigma0 = float(sigma_m_s2)
        self.f_lp = np.zeros(3)
        self.dev_lp = 0.0
        self.norm_lp = 0.0
        self.usable = False
        self._init = False

    def update(self, f, omega) -> bool:
        f0, f1, f2 = float(f[0]), float(f[1]), float(f[2])
        fl = self.f_lp
        if not (math.isfinite(f0) and math.isfinite(f1) and math.isfinite(f2)):
            self.usable = False
            return False
        if not self._init:
            fl[0], fl[1], fl[2] = f0, f1, f2
            self._init = True
        w0, w1, w2 = float(omega[0]) * self.dt, float(omega[1]) * self.dt, float(omega[2]) * self.dt
        if not math.isfinite(w0 + w1 + w2) and self.lever_m > 0.0:
            # no rate, no centripetal bound: the last one (taken at rest, say) would
            # claim a sigma the sample may not have; unusable until a finite rate
            self.centripetal_m_s2 = math.inf
            self.usable = False
            return False
        if math.isfinite(w0 + w1 + w2):
            self.centripetal_m_s2 = (w0 * w0 + w1 * w1 + w2 * w2) / (self.dt * self.dt) * self.lever_m
            l0, l1, l2 = float(fl[0]), float(fl[1]), float(fl[2])
            fl[0] = l0 - (w1 * l2 - w2 * l1)
            fl[1] = l1 - (w2 * l0 - w0 * l2)
            fl[2] = l2 - (w0 * l1 - w1 * l0)
        self.dev_lp = _blend(fl, self.a, f0, f1, f2, self.dev_lp)
        self.norm_lp = math.sqrt(fl[0] * fl[0] + fl[1] * fl[1] + fl[2] * fl[2])
        self.usable = (abs(self.norm_lp - G_NOMINAL_M_S2) <= self.g_tol
                       and abs(math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) - G_NOMINAL_M_S2)
                       <= 2.0 * self.g_tol
                       and self.dev_lp <= self.steady_tol)
        return self.usable

    def sigma_m_s2(self) -> float:
        """Per-axis error of ``f_lp`` as gravity: the floor, the 1 g misfit, the deviation
        and the centripetal bound ``|omega|^2 lever_arm_max_m`` (module docstring)."""
        e = abs(self.norm_lp - G_NOMINAL_M_S2)
        c = self.centripetal_m_s2
        return math.sqrt(self.sigma0 * self.sigma0 + e * e + self.dev_lp * self.dev_lp + c * c)


NORM = 1
DIP = 2


class MagDisturbance:
    """Field-norm and dip-angle test of one magnetometer sample against the reference.

    ``check(m_body, down_body)`` returns 0, or the bits :data:`NORM` / :data:`DIP`.
    ``b_ref_ned_nt``: the reference field; ``down_body``: the filter's down
    direction in the body (unit); the dip of ``m`` is ``asin(m.down / |m|)``.
    """

    def __init__(self, b_ref_ned_nt, *, norm_tolerance: float = 0.08,
                 dip_tolerance_deg: float = 4.0):
        b = [float(x) for x in b_ref_ned_nt]
        self.norm_ref = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
        if not (self.norm_ref > 0.0 and math.isfinite(self.norm_ref)):
            raise ValueError(f"b_ref_ned_nt must be finite and non-zero, got {b_ref_ned_nt!r}")
        self.dip_ref = math.atan2(b[2], math.hypot(b[0], b[1]))
        self.norm_tol = float(norm_tolerance)
        self.dip_tol = math.radians(float(dip_tolerance_deg))
        self.norm_ratio = 1.0
        self.dip_error_rad = 0.0

    def check(self, m, down) -> int:
        m0, m1, m2 = float(m[0]), float(m[1]), float(m[2])
        mn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if not (mn > 0.0 and math.isfinite(mn)):
            return NORM
        st = 0
        self.norm_ratio = mn / self.norm_ref
        if abs(self.norm_ratio - 1.0) > self.norm_tol:
            st |= NORM
        s = (m0 * float(down[0]) + m1 * float(down[1]) + m2 * float(down[2])) / mn
        self.dip_error_rad = math.asin(max(-1.0, min(1.0, s))) - self.dip_ref
        if abs(self.dip_error_rad) > self.dip_tol:
            st |= DIP
        return st


class ConsistencyMonitor:
    """Time-average NIS per degree of freedom over the last ``window`` updates.

    ``add(nis, dim)`` after each update (fused or gated); ``inconsistent``
    when the window is full and its mean exceeds ``limit`` (an expected value
    of 1 for a consistent filter; the bound for a window of ``n`` updates at
    ``dim`` each is ``chi2_{n dim}(0.999) / (n dim)``, about 1.6 for n dim = 40).
    :meth:`reset` after a re-initialisation.
    """

    def __init__(self, window: int = 20, limit: float = 4.0):
        if window < 1 or not (limit > 0.0):
            raise ValueError(f"window must be >= 1 and limit > 0, got {window!r}, {limit!r}")
        self.buf = np.zeros(int(window))
        self.limit = float(limit)
        self.i = 0
        self.n = 0
        self.total = 0.0
        self.mean = 0.0

    def add(self, nis: float, dim: int) -> bool:
        v = float(nis) / max(1, int(dim))
        if not math.isfinite(v):
            v = 1.0e6
        b = self.buf
        w = b.shape[0]
        if self.n == w:
            self.total -= float(b[self.i])
        else:
            self.n += 1
        b[self.i] = v
        self.total += v
        self.i = (self.i + 1) % w
        self.mean = self.total / self.n
        return self.inconsistent

    @property
    def inconsistent(self) -> bool:
        return self.n == self.buf.shape[0] and self.mean > self.limit

    def reset(self) -> None:
        self.buf[:] = 0.0
        self.i = self.n = 0
        self.total = self.mean = 0.0
