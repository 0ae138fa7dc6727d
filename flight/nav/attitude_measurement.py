"""The derived attitude measurement: magnetometer + a second vector -> quaternion + covariance.

Given a calibrated magnetometer sample (body = IMU case frame, nT; apply
:class:`flight.nav.magcal.MagCorrection` first), the GPS position (ECEF, m), the
time (JD TT, JD UT1, decimal year) and one second-vector source, build

* ``q_ned``:  ``A(q_ned)`` maps NED (at the GPS position) -> body;
* ``q_gcrf``: ``A(q_gcrf)`` maps GCRF -> body, ``= A(q_ned) A_gcrf->ned``;
* ``P`` (3x3, rad^2): covariance of the attitude error ``dalpha`` in the body
  frame (flight/math/quat.py convention), the same for both quaternions (the
  frame transformations are known to far better than the measurement);

or a named :class:`MeasStatus` when no valid measurement exists.

Pairs (TRIAD, :mod:`flight.nav.triad`)
-----------------------------------
* Magnetometer: body ``b_body_nt`` against the model field in NED from
  ``model.field_ecef`` (:mod:`flight.env.wmm`). Direction sigma (rad) =
  ``sqrt(mag_sigma_nt^2 + mag_model_sigma_nt^2) / |B_model|``.
* ``gravity``: on the ground (bench, HIL) an accelerometer at rest measures
  the specific force ``f = a - g = -g``: it points **up**, ``f_ned = [0, 0,
  -|g|]``, so the reference direction is ``[0, 0, -1]`` in NED. Valid only when
  the last ``window_samples`` accelerometer samples (fed by
  :meth:`AttitudeMeasurement.push_accel`) span at most ``window_max_s``, the
  newest is at most ``max_age_s`` from the measurement time (either side: a
  magnetometer slower than the IMU is older than the newest samples), each has ``| |f| - g_nominal | <=
  g_tolerance`` and deviates from the window mean by at most
  ``steady_tolerance``. The window mean is the body vector; sigma =
  ``sigma_m_s2 / |f_mean|``, with ``sigma_m_s2`` the per-axis error of that
  mean (bias dominated: the paper's 0.08 m/s^2 accelerometer bias). The
  plumb line is taken as the ellipsoid normal (deflection of the vertical,
  ~10 arcsec, neglected). In orbit the accelerometer senses no gravity.
* ``sun``: the coarse sun sensor (:class:`flight.env.sun.CoarseSunSensor`)
  against the ephemeris Sun (:func:`flight.env.sun.sun_position_gcrf`) seen from
  the satellite, rotated GCRF -> ECEF -> NED. Not valid unless the
  :func:`flight.env.sun.illumination` fraction is at least ``min_illumination``.
  Sigma: the sensor's largest 1-sigma direction error.
  With ``sun.albedo > 0`` the Earth-albedo current of each panel
  (:meth:`flight.env.sun.CoarseSunSensor.albedo_correct`, uniform Lambertian
  Earth after Bhanderi and Bak, AIAA 2005-6465) is predicted from the nadir
  direction, which needs the attitude: the first TRIAD uses the raw currents,
  then ``albedo_iterations`` times the nadir is rotated into the body with the
  last TRIAD attitude, the predicted albedo removed and the fit and TRIAD
  redone (a contraction: the albedo term is at most ``albedo (R_E/r)^2`` ~0.27
  of the sun term, so each pass shrinks the albedo-induced error ~4x). The
  albedo's uncertainty ``albedo_sigma`` (clouds) enters the sun sigma in
  quadrature, ``albedo_sigma (R_E/r)^2 cos zeta |e - (e.s)s|`` (rad): a
  direction error along the nadir's component across the sun line.

Sensitivity to the sensors' constant errors
-------------------------------------------
For the filter's consider blocks (:data:`flight.nav.mekf_config.CONSIDER_BLOCK_NAMES`)
:attr:`AttitudeMeasurement.sensitivity` (3x9) holds, after an ``OK`` build with the
optimised TRIAD, the linear change of the measured attitude ``theta`` (the rotation of
``q_meas = exp(theta) (x) q_true``, body, rad) with each error: the optimised TRIAD is the
two-vector Wahba optimum, whose first-order error is
``theta = P sum_i sigma_i^-2 b_i x db_i`` (Shuster and Oh 1981, sec. IV, the QUEST error;
Markley and Crassidis, *Fundamentals of Spacecraft Attitude Determination and Control*,
2014, sec. 5.5), ``P`` the TRIAD covariance. A sensor misalignment ``phi_i`` (the measured
direction ``A(q(phi_i)) b_i``, so ``db_i = b_i x phi_i``) gives
``M_i = P sigma_i^-2 (I - b_i b_i^T)``, columns 0-2 (magnetometer) and 3-5 (sun sensor),
``M_mag + M_css = I`` (a common rotation rotates the attitude by itself). A field-model
error ``dB`` (true minus model, nT, NED) makes the model direction the true one less
``dr = (I - r r^T) dB / |B|``; in the Wahba cost that is the body direction moved by
``A dr``, so columns 6-8 are ``-P sigma_mag^-2 [b_mag x] A_ned->body / |B|``.
``tests/test_attitude_sensitivity.py`` checks all three against finite differences of
:class:`flight.nav.triad.TriadSolver`.

Optimised TRIAD (default) treats both pairs symmetrically (it is the
two-vector Wahba optimum); with ``method = "classic"``, ``anchor`` picks the
pair that is matched exactly.

Configuration: :data:`SCHEMA` (validated by :mod:`flight.config`), one
``[attitude_measurement]`` table; build with
:meth:`AttitudeMeasurement.from_config`.
"""

from __future__ import annotations

import dataclasses
import math
from enum import IntEnum

import numpy as np

from flight.math import frames, quat
from flight.config import ConfigError, Field, in_range, non_negative, one_of, positive
from flight.env.sun import (CSS_SCHEMA, EARTH_RADIUS_M, CoarseSunSensor, CssStatus, SunStatus,
                            illumination, sun_position_gcrf)
from flight.nav.triad import TriadSolver, TriadStatus

__all__ = ["MeasStatus", "AttitudeMeasurement", "SCHEMA"]

G_NOMINAL_M_S2 = 9.80665
"""Standard gravity (m/s^2), CGPM 1901."""


def _css_optional():
    """CSS_SCHEMA with the per-panel lists optional (required only for the sun source)."""
    lists = ("normals_body", "full_sun_current_a", "current_noise_a")
    return {k: dataclasses.replace(f, default=[]) if k in lists else f
            for k, f in CSS_SCHEMA.items()}


SCHEMA = {
    "second_vector": Field(str, "gravity", check=one_of("gravity", "sun"),
                           doc="second TRIAD vector: accelerometer gravity (ground) or sun"),
    "method": Field(str, "optimized", check=one_of("optimized", "classic")),
    "anchor": Field(str, "second", check=one_of("second", "magnetometer"),
                    doc="classic TRIAD only: the pair matched exactly"),
    "min_separation_deg": Field(float, 10.0, check=in_range(0.1, 80.0), unit="deg"),
    "max_mismatch_deg": Field(float, 10.0, check=positive, unit="deg",
                              doc="body vs reference separation disagreement -> INCONSISTENT"),
    "mag_sigma_nt": Field(float, 100.0, check=positive, unit="nT",
                          doc="per-axis magnetometer error after calibration"),
    "mag_model_sigma_nt": Field(float, 150.0, check=non_negative, unit="nT",
                                doc="per-axis magnetic model error (WMM error model order)"),
    "accept_model_status": Field(int, 0, check=non_negative,
                                 doc="model status bits tolerated (0: any bit invalidates)"),
    "gravity": {
        "g_nominal_m_s2": Field(float, G_NOMINAL_M_S2, check=positive, unit="m/s^2"),
        "g_tolerance_m_s2": Field(float, 0.3, check=positive, unit="m/s^2"),
        "window_samples": Field(int, 20, check=in_range(2, 1000)),
        "window_max_s": Field(float, 1.0, check=positive, unit="s"),
        "max_age_s": Field(float, 0.2, check=positive, unit="s"),
        "steady_tolerance_m_s2": Field(float, 0.15, check=positive, unit="m/s^2"),
        "sigma_m_s2": Field(float, 0.08, check=positive, unit="m/s^2"),
    },
    "sun": {
        "min_illumination": Field(float, 0.99, check=in_range(0.0, 1.0)),
        "albedo": Field(float, 0.0, check=in_range(0.0, 1.0),
                        doc="Bond albedo of the Earth-albedo correction (0: off; CERES ~0.29)"),
        "albedo_sigma": Field(float, 0.1, check=non_negative,
                              doc="1-sigma of the local albedo about `albedo` (clouds)"),
        "albedo_iterations": Field(int, 3, check=in_range(1, 10),
                                   doc="albedo-correct / TRIAD passes after the raw one"),
        "albedo_max_residual_sigma": Field(float, 6.0, check=positive,
                                           doc="worst panel residual (sigmas) of the converged "
                                               "albedo fit; above: SUN_SENSOR"),
        "conical": Field(bool, True),
        "css": _css_optional(),
    },
}
"""Schema of the ``[attitude_measurement]`` table (flight/config.py)."""


class MeasStatus(IntEnum):
    """Why a derived attitude measurement is (not) available; 0 = valid."""

    OK = 0
    MAG_INVALID = 1          # magnetometer sample NaN/Inf or zero
    TIME_INVALID = 2         # non-finite time, or outside the sun ephemeris range
    POSITION_INVALID = 3     # GPS position non-finite or not near the Earth
    MAG_MODEL = 4            # magnetic model status bits set (see .model_status)
    GRAVITY_NO_DATA = 5      # window not full, stale, or with gaps
    GRAVITY_NOT_1G = 6       # |f| outside g_nominal +/- g_tolerance
    GRAVITY_NOT_STEADY = 7   # samples deviate from the window mean
    SUN_ECLIPSE = 8          # illumination below min_illumination
    SUN_SENSOR = 9           # coarse sun sensor status (see .css_status)
    DEGENERATE = 10          # the two vectors within min_separation of (anti)parallel
    INCONSISTENT = 11        # body and reference separation angles disagree
    NO_SUN_DATA = 12         # sun source configured but no currents given


_TRIAD_TO_MEAS = {
    TriadStatus.DEGENERATE: MeasStatus.DEGENERATE,
    TriadStatus.INCONSISTENT: MeasStatus.INCONSISTENT,
    TriadStatus.ZERO_VECTOR: MeasStatus.MAG_INVALID,
    TriadStatus.NON_FINITE: MeasStatus.MAG_INVALID,
    TriadStatus.BAD_SIGMA: MeasStatus.MAG_INVALID,
}


class AttitudeMeasurement:
    """Derived-quaternion measurement builder (preallocated; the flight path allocates nothing).

    ``model``: an object with ``field_ecef(r_ecef_m, year, b_ecef_out,
    b_ned_out) -> int`` (0 = OK), normally :class:`flight.env.wmm.MagneticModel`;
    ``css``: a :class:`CoarseSunSensor` (required for the ``sun`` source);
    ``earth``: a :class:`flight.math.frames.EarthOrientation` (one is made if None;
    pass the filter's to share it). Use :meth:`from_config` to build from
    configuration.
    """

    def __init__(self, model, second_vector: str = "gravity", *, css: CoarseSunSensor | None
                 = None, earth: frames.EarthOrientation | None = None, optimized: bool = True,
                 anchor_second: bool = True, min_separation_deg: float = 10.0,
                 max_mismatch_deg: float = 10.0, mag_sigma_nt: float = 100.0,
                 mag_model_sigma_nt: float = 150.0, accept_model_status: int = 0,
                 gravity: dict | None = None, sun: dict | None = None):
        if second_vector not in ("gravity", "sun"):
            raise ValueError(f"second_vector must be 'gravity' or 'sun', got {second_vector!r}")
        if second_vector == "sun" and css is None:
            raise ValueError("the sun source needs a CoarseSunSensor (css=...)")
        g = {**_defaults(SCHEMA["gravity"]), **(gravity or {})}
        s = {k: v for k, v in {**_defaults(SCHEMA["sun"]), **(sun or {})}.items() if k != "css"}
        self.model = model
        self.use_sun = second_vector == "sun"
        self.css = css
        self.earth = earth if earth is not None else frames.EarthOrientation()
        self.solver = TriadSolver(math.radians(min_separation_deg),
                                  math.radians(max_mismatch_deg), optimized)
        self.anchor_second = bool(anchor_second)
        # the raw (albedo-uncorrected) first TRIAD of the albedo iteration: its sun vector is
        # off by up to asin(albedo (R_E/r)^2) ~ 16 deg, so its consistency check is widened by
        # 30 deg; the final pass uses the configured max_mismatch_deg
        self._solver_raw = TriadSolver(math.radians(min_separation_deg),
                                       math.radians(max_mismatch_deg + 30.0), optimized)
        self.mag_var_nt2 = mag_sigma_nt**2 + mag_model_sigma_nt**2
        self.accept_model_status = int(accept_model_status)
        self.g_nominal = float(g["g_nominal_m_s2"])
        self.g_tol = float(g["g_tolerance_m_s2"])
        self.window_max_s = float(g["window_max_s"])
        self.max_age_s = float(g["max_age_s"])
        self.steady_tol = float(g["steady_tolerance_m_s2"])
        self.accel_sigma = float(g["sigma_m_s2"])
        self.min_illumination = float(s["min_illumination"])
        self.conical = bool(s["conical"])
        self.albedo = float(s["albedo"])
        self.albedo_sigma = float(s["albedo_sigma"])
        self.albedo_iterations = int(s["albedo_iterations"])
        self._i_corr = np.zeros(css.count) if css is not None else None
        self._e_ned = np.zeros(3)
        self._e_body = np.zeros(3)
        self._q_alb = np.zeros(4)
        self._p_alb = np.zeros((3, 3))
        self.albedo_k = 0.0  # albedo (R_E/r)^2 cos zeta of the last sun measurement
        self.albedo_max_residual = float(s["albedo_max_residual_sigma"])
        self.css_residual = 0.0  # worst normalised panel residual of the last albedo fit
        n = int(g["window_samples"])
        self._n = n
        self._t = [0.0] * n
        self._fx = [0.0] * n
        self._fy = [0.0] * n
        self._fz = [0.0] * n
        self._head = 0
        self._count = 0
        # preallocated work arrays
        self._b_ecef = np.zeros(3)
        self._b_ned = np.zeros(3)
        self._ned2ecef = np.zeros((3, 3))
        self._ned2gcrf = np.zeros((3, 3))
        self._v_body = np.zeros(3)
        self._v_ref = np.zeros(3)
        self._r_gcrf = np.zeros(3)
        self._r_sun = np.zeros(3)
        self._u = np.zeros(3)
        self._p_css = np.zeros((3, 3))
        self._q_frame = np.zeros(4)
        # telemetry of the last call
        self.model_status = 0
        self.css_status = CssStatus.OK
        self.illumination = 1.0
        self.sigma_mag_rad = 0.0
        self.sigma_second_rad = 0.0
        self._field_valid = False
        # the measured attitude's sensitivity to the sensors' constant errors (module
        # docstring), valid after an OK build with the optimised TRIAD
        self.sensitivity = np.zeros((3, 9))
        self.sensitivity_valid = False
        self._optimized = bool(optimized)
        self._w33 = np.zeros((3, 3))
        self._a_nb = np.zeros((3, 3))
        self._t33 = np.zeros((3, 3))

    @classmethod
    def from_config(cls, section: dict, model=None, earth=None, source: str = "<config>"
                    ) -> AttitudeMeasurement:
        """From a table validated against :data:`SCHEMA`; ``model`` defaults to
        ``flight.env.wmm.MagneticModel.load()``. Raises ConfigError for a sun source without
        sensor configuration."""
        css = None
        if section["second_vector"] == "sun":
            c = section["sun"]["css"]
            for key in ("normals_body", "full_sun_current_a", "current_noise_a"):
                if not c[key]:
                    raise ConfigError(source, f"attitude_measurement.sun.css.{key}",
                                      "required when second_vector = 'sun'")
            try:
                css = CoarseSunSensor.from_config(c)
            except ValueError as exc:
                raise ConfigError(source, "attitude_measurement.sun.css", str(exc)) from None
        if model is None:
            from flight.env.wmm import MagneticModel  # deferred: only when no model is injected

            model = MagneticModel.load()
        return cls(model, section["second_vector"], css=css, earth=earth,
                   optimized=section["method"] == "optimized",
                   anchor_second=section["anchor"] == "second",
                   min_separation_deg=section["min_separation_deg"],
                   max_mismatch_deg=section["max_mismatch_deg"],
                   mag_sigma_nt=section["mag_sigma_nt"],
                   mag_model_sigma_nt=section["mag_model_sigma_nt"],
                   accept_model_status=section["accept_model_status"],
                   gravity=section["gravity"], sun=section["sun"])

    # ------------------------------------------------------------------ gravity window

    def push_accel(self, t_s: float, f_body_m_s2) -> None:
        """Record one accelerometer sample: sensor-clock time (s) and specific force (m/s^2, body)."""
        i = self._head
        self._t[i] = float(t_s)
        self._fx[i] = float(f_body_m_s2[0])
        self._fy[i] = float(f_body_m_s2[1])
        self._fz[i] = float(f_body_m_s2[2])
        self._head = (i + 1) % self._n
        if self._count < self._n:
            self._count += 1

    def _gravity(self, t_s: float) -> MeasStatus:
        n = self._n
        if self._count < n:
            return MeasStatus.GRAVITY_NO_DATA
        newest = self._t[(self._head - 1) % n]
        oldest = self._t[self._head]
        # |t_s - newest|: a magnetometer slower than the IMU (a 20 Hz DroneCAN one, an
        # AK09916 at 10..50 Hz) is older than the newest accelerometer samples, which
        # still describe the same gravity (the window mean)
        if not (abs(t_s - newest) <= self.max_age_s and 0.0 <= newest - oldest
                <= self.window_max_s):
            return MeasStatus.GRAVITY_NO_DATA
        sx = sy = sz = 0.0
        lo, hi = self.g_nominal - self.g_tol, self.g_nominal + self.g_tol
        for k in range(n):
            x, y, z = self._fx[k], self._fy[k], self._fz[k]
            m = math.sqrt(x * x + y * y + z * z)
            if not (lo <= m <= hi):  # also NaN
                return MeasStatus.GRAVITY_NOT_1G
            sx += x
            sy += y
            sz += z
        sx, sy, sz = sx / n, sy / n, sz / n
        tol2 = self.steady_tol * self.steady_tol
        for k in range(n):
            dx, dy, dz = self._fx[k] - sx, self._fy[k] - sy, self._fz[k] - sz
            if dx * dx + dy * dy + dz * dz > tol2:
                return MeasStatus.GRAVITY_NOT_STEADY
        v = self._v_body
        v[0], v[1], v[2] = sx, sy, sz
        r = self._v_ref  # specific force at rest points up: -z in NED
        r[0], r[1], r[2] = 0.0, 0.0, -1.0
        self.sigma_second_rad = self.accel_sigma / math.sqrt(sx * sx + sy * sy + sz * sz)
        return MeasStatus.OK

    # ------------------------------------------------------------------ sun

    def _sun(self, currents_a, jd_tt: float, r_ecef_m) -> MeasStatus:
        if currents_a is None:
            return MeasStatus.NO_SUN_DATA
        if sun_position_gcrf(jd_tt, self._r_sun) != SunStatus.OK:
            return MeasStatus.TIME_INVALID
        self.earth.r_to_gcrf(r_ecef_m, self._r_gcrf)
        nu = illumination(self._r_gcrf, self._r_sun, self.conical)
        self.illumination = nu
        if nu < self.min_illumination:
            return MeasStatus.SUN_ECLIPSE
        # satellite -> Sun in GCRF, then ECEF, then NED (M^T of ned_to_ecef)
        u = self._u
        u[0] = self._r_sun[0] - self._r_gcrf[0]
        u[1] = self._r_sun[1] - self._r_gcrf[1]
        u[2] = self._r_sun[2] - self._r_gcrf[2]
        self.earth.vec_to_ecef(u, u)
        m = self._ned2ecef
        r = self._v_ref
        u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
        r[0] = m[0, 0] * u0 + m[1, 0] * u1 + m[2, 0] * u2
        r[1] = m[0, 1] * u0 + m[1, 1] * u1 + m[2, 1] * u2
        r[2] = m[0, 2] * u0 + m[1, 2] * u1 + m[2, 2] * u2
        self.albedo_k = 0.0
        if self.albedo > 0.0:
            # geocentric nadir -r/|r| in NED, and k = albedo (R_E/r)^2 max(0, r_hat . s_hat)
            x, y, z = float(r_ecef_m[0]), float(r_ecef_m[1]), float(r_ecef_m[2])
            rn = math.sqrt(x * x + y * y + z * z)
            x, y, z = -x / rn, -y / rn, -z / rn
            e = self._e_ned
            e[0] = m[0, 0] * x + m[1, 0] * y + m[2, 0] * z
            e[1] = m[0, 1] * x + m[1, 1] * y + m[2, 1] * z
            e[2] = m[0, 2] * x + m[1, 2] * y + m[2, 2] * z
            un = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            cz = -(x * u0 + y * u1 + z * u2) / un
            if cz > 0.0:
                self.albedo_k = self.albedo * (EARTH_RADIUS_M / rn) ** 2 * cz
        # raw pass: |v| may be off by up to k (albedo on the nadir faces); first without the
        # panels the albedo alone can light (current <= k I0), else with every lit panel
        k = self.albedo_k
        st = CssStatus.NOT_ENOUGH_LIT
        if k > 0.0:
            st = self.css.estimate(currents_a, self._v_body, self._p_css, k, k)
        if st == CssStatus.NOT_ENOUGH_LIT:
            st = self.css.estimate(currents_a, self._v_body, self._p_css, k)
        self.css_status = st
        if st != CssStatus.OK:
            return MeasStatus.SUN_SENSOR
        self.sigma_second_rad = self.css.sigma_rad
        return MeasStatus.OK

    def _albedo_pass(self, currents_a, q_ned) -> MeasStatus:
        """Refit the sun vector with the albedo predicted from the attitude ``q_ned``."""
        eb = self._e_body
        quat.rotate(q_ned, self._e_ned, out=eb)
        k = self.albedo_k
        self.css.albedo_correct(currents_a, eb, k, self._i_corr)
        st = self.css.estimate(self._i_corr, self._v_body, self._p_css)
        self.css_status = st
        if st != CssStatus.OK:
            return MeasStatus.SUN_SENSOR
        v = self._v_body
        se = float(v[0]) * float(eb[0]) + float(v[1]) * float(eb[1]) + float(v[2]) * float(eb[2])
        s_alb = self.albedo_sigma * k / self.albedo * math.sqrt(max(0.0, 1.0 - se * se))
        s_css = self.css.sigma_rad
        self.sigma_second_rad = math.sqrt(s_css * s_css + s_alb * s_alb)
        return MeasStatus.OK

    # ------------------------------------------------------------------ main

    def build(self, b_body_nt, r_ecef_m, jd_tt: float, jd_ut1: float, year: float, t_s: float,
              q_ned_out: np.ndarray, q_gcrf_out: np.ndarray, p_out: np.ndarray,
              currents_a=None) -> MeasStatus:
        """One derived measurement; outputs are written only on ``OK``.

        ``b_body_nt``: calibrated magnetometer (3,), nT, body. ``r_ecef_m``: GPS
        position (3,), m. ``jd_tt``, ``jd_ut1``, ``year``: the sample time as
        JD(TT), JD(UT1) and decimal year (``Epoch.jd_tt()``, ``.jd_ut1()``,
        ``.decimal_year()``). ``t_s``: the same instant on the sensor clock
        used by :meth:`push_accel`. ``currents_a``: panel currents for the
        ``sun`` source. Outputs: ``q_ned_out`` (4), ``q_gcrf_out`` (4),
        ``p_out`` (3x3, rad^2, body).
        """
        self._field_valid = False
        bx, by, bz = float(b_body_nt[0]), float(b_body_nt[1]), float(b_body_nt[2])
        bn2 = bx * bx + by * by + bz * bz
        if not (math.isfinite(bn2) and bn2 > 0.0):
            return MeasStatus.MAG_INVALID
        if not (math.isfinite(jd_tt) and math.isfinite(jd_ut1) and math.isfinite(year)
                and math.isfinite(t_s)):
            return MeasStatus.TIME_INVALID
        lat, lon, h = frames.ecef_to_geodetic_scalar(float(r_ecef_m[0]), float(r_ecef_m[1]),
                                                     float(r_ecef_m[2]))
        if math.isnan(lat) or not (-1.0e5 < h < 1.0e8):
            return MeasStatus.POSITION_INVALID
        ms = int(self.model.field_ecef(r_ecef_m, year, self._b_ecef, self._b_ned))
        self.model_status = ms
        if ms & ~self.accept_model_status:
            return MeasStatus.MAG_MODEL
        frames.ned_to_ecef_matrix(lat, lon, out=self._ned2ecef)
        self.earth.update(jd_tt, jd_ut1)
        self._field_valid = True  # the model field and the frame of this sample are in place
        st = self._sun(currents_a, jd_tt, r_ecef_m) if self.use_sun else self._gravity(t_s)
        if st != MeasStatus.OK:
            return st
        bm = self._b_ned
        b_model = math.sqrt(float(bm[0]) ** 2 + float(bm[1]) ** 2 + float(bm[2]) ** 2)
        if not b_model > 0.0:
            return MeasStatus.MAG_MODEL
        s_mag = math.sqrt(self.mag_var_nt2) / b_model
        self.sigma_mag_rad = s_mag
        # TRIAD into work buffers; with the albedo correction, refit and solve again
        # (outputs are written only on OK)
        qa, pa = self._q_alb, self._p_alb
        passes = self.albedo_iterations if (self.use_sun and self.albedo_k > 0.0) else 0
        for i in range(passes + 1):
            if i > 0:
                st = self._albedo_pass(currents_a, qa)
                if st != MeasStatus.OK:
                    return st
            solver = self._solver_raw if (i == 0 and passes > 0) else self.solver
            if self.anchor_second:
                ts = solver.solve(self._v_body, b_body_nt, self._v_ref, bm,
                                  self.sigma_second_rad, s_mag, qa, pa)
            else:
                ts = solver.solve(b_body_nt, self._v_body, bm, self._v_ref, s_mag,
                                  self.sigma_second_rad, qa, pa)
            if ts != TriadStatus.OK:
                return _TRIAD_TO_MEAS[ts]
        if passes > 0:
            # the converged attitude must explain every panel, lit or not (a wrong fixed point
            # of the iteration fits the lit panels only): same model, all panels
            quat.rotate(qa, self._e_ned, out=self._e_body)
            quat.rotate(qa, self._v_ref, out=self._u)
            u = self._u
            un = math.sqrt(float(u[0]) ** 2 + float(u[1]) ** 2 + float(u[2]) ** 2)
            u[0], u[1], u[2] = u[0] / un, u[1] / un, u[2] / un
            k = self.albedo_k
            self.css_residual = self.css.worst_residual(currents_a, self._u, self._e_body, k,
                                                        self.albedo_sigma * k / self.albedo)
            if not self.css_residual <= self.albedo_max_residual:
                self.css_status = CssStatus.BAD_NORM
                return MeasStatus.SUN_SENSOR
        q_ned_out[:] = qa
        p_out[:] = pa
        self.sensitivity_valid = False
        if self._optimized:
            self._sensitivity(b_body_nt, math.sqrt(bn2), s_mag, b_model, qa, pa)
        # A_gcrf->body = A_ned->body (M N)^T, with M N: NED -> GCRF; q(C^T) = q(C)*.
        np.matmul(self.earth.ecef_to_gcrf, self._ned2ecef, out=self._ned2gcrf)
        qf = self._q_frame
        quat.from_dcm(self._ned2gcrf, out=qf)
        quat.conjugate(qf, out=qf)
        quat.multiply(q_ned_out, qf, out=q_gcrf_out)
        quat.normalize(q_gcrf_out, out=q_gcrf_out)
        return MeasStatus.OK


    def _sensitivity(self, b_body_nt, b_norm: float, s_mag: float, b_model: float, qa, pa
                     ) -> None:
        """:attr:`sensitivity` of the last TRIAD (module docstring), in place."""
        out, w = self.sensitivity, self._w33
        mx, my, mz = (float(b_body_nt[0]) / b_norm, float(b_body_nt[1]) / b_norm,
                      float(b_body_nt[2]) / b_norm)
        v = self._v_body
        sx, sy, sz = float(v[0]), float(v[1]), float(v[2])
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        sx, sy, sz = sx / sn, sy / sn, sz / sn
        for col, (x, y, z), sig in ((0, (mx, my, mz), s_mag),
                                    (3, (sx, sy, sz), self.sigma_second_rad)):
            k = 1.0 / (sig * sig)
            w[0, 0], w[0, 1], w[0, 2] = k * (1.0 - x * x), -k * x * y, -k * x * z
            w[1, 0], w[1, 1], w[1, 2] = -k * x * y, k * (1.0 - y * y), -k * y * z
            w[2, 0], w[2, 1], w[2, 2] = -k * x * z, -k * y * z, k * (1.0 - z * z)
            np.matmul(pa, w, out=self._a_nb)
            out[:, col:col + 3] = self._a_nb
        # -P sigma_m^-2 [m x] A_ned->body / |B|
        quat.to_dcm(qa, out=self._a_nb)
        k = -1.0 / (s_mag * s_mag * b_model)
        w[0, 0], w[0, 1], w[0, 2] = 0.0, -k * mz, k * my
        w[1, 0], w[1, 1], w[1, 2] = k * mz, 0.0, -k * mx
        w[2, 0], w[2, 1], w[2, 2] = -k * my, k * mx, 0.0
        np.matmul(w, self._a_nb, out=self._t33)
        np.matmul(pa, self._t33, out=w)
        out[:, 6:9] = w
        self.sensitivity_valid = True

    def field_error_map_gcrf(self, out: np.ndarray) -> bool:
        """``C_ned->gcrf / |B_model|`` (3x3, per nT) of the last :meth:`build` into ``out``:
        the change of the GCRF reference direction per nT of field-model error (NED) across
        it (:meth:`flight.nav.mekf.Mekf.update_vector`, ``ref_error_eci``). Valid as
        :meth:`field_direction_gcrf`; False (nothing written) otherwise."""
        if not self._field_valid:
            return False
        bm = self._b_ned
        b = math.sqrt(float(bm[0]) ** 2 + float(bm[1]) ** 2 + float(bm[2]) ** 2)
        if not b > 0.0:
            return False
        np.matmul(self.earth.ecef_to_gcrf, self._ned2ecef, out=out)
        np.multiply(out, 1.0 / b, out=out)
        return True

    def field_direction_gcrf(self, b_gcrf_out: np.ndarray) -> float:
        """The model field of the last :meth:`build` in GCRF (nT) and its direction sigma.

        Valid after a call that got past the field model (statuses from
        ``SUN_ECLIPSE`` on, ``OK`` included): writes ``b_gcrf_out`` (3,) and returns
        ``sqrt(mag_sigma_nt^2 + mag_model_sigma_nt^2) / |B_model|`` (rad per
        tangent axis), the magnetometer's sigma in TRIAD. Otherwise returns NaN and
        writes nothing. For the magnetometer-only update in eclipse
        (:mod:`flight.nav.attitude_schedule`).
        """
        if not self._field_valid:
            return math.nan
        self.earth.vec_to_gcrf(self._b_ecef, b_gcrf_out)
        b0, b1, b2 = float(b_gcrf_out[0]), float(b_gcrf_out[1]), float(b_gcrf_out[2])
        b = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        return math.sqrt(self.mag_var_nt2) / b if b > 0.0 else math.nan


def _defaults(table: dict) -> dict:
    return {k: f.default for k, f in table.items() if isinstance(f, Field)}
