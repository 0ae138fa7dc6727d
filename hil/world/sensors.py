"""Sensor emulation with the mission spec's error models (section 2) and random draws.

For one Monte Carlo run, :func:`draw_errors` draws every random constant of the
truth from the scenario's ``[truth]`` dispersions (zero mean, normal,
independent): the initial estimation error (dr, dv, dalpha) and the sensor
errors ``b_q, b_p, b_v, b_a, s_a, gamma_a, b_g, s_g, gamma_g`` (gamma =
[misalignment(3), non-orthogonality(3)], :mod:`flight.nav.imu_model`).
:func:`emulate` then builds every sample of the run, vectorised, before the
filter loop:

* IMU (:func:`flight.nav.imu_model.corrupt`): ``y = K x + b + n`` with ``n`` white,
  per-sample sigma ``Q / sqrt(dt)`` for the spectral density ``Q``
  (``process_noise``; a white process of density Q sampled at 1/dt); with
  ``process_noise.gyro_bias_rad_s2_per_sqrt_hz = K > 0`` the gyro bias walks,
  ``b_g(t_k) = b_g + sum K sqrt(dt) N(0, 1)`` (its own random stream).
* GPS (ECEF, ECEF biases): ``z_p = R^T r + b_p + n_p``,
  ``z_v = R^T (v - omega_E x r) + b_v + n_v`` with ``R`` the ECEF->GCRF matrix
  (:func:`flight.math.frames.ecef_to_gcrf_matrix`) and ``omega_E`` along the ITRF z
  axis.
* Derived quaternion, ``paper`` mode (paper eq. 2):
  ``q_meas = q(b_q + eta) (x) q_true``, ``eta ~ N(0, sigma_q^2 I)``, frame GCRF.
* Derived quaternion, ``pipeline`` mode: a magnetometer (WMM2025 truth field,
  :mod:`flight.env.wmm`, rotated to the body, plus white noise ``mag_noise_nt``)
  and a coarse sun sensor on the six body faces (current
  ``I0 max(0, n . s) nu (1 au / d)^2`` plus white noise, ``nu`` the
  illumination of :func:`flight.env.sun.illumination`) through
  :class:`flight.nav.attitude_measurement.AttitudeMeasurement` (TRIAD), which
  returns the quaternion and its covariance, or a status (eclipse, ...). The
  position given to it is the true ECEF position plus the GPS bias. In this
  mode the truth has no quaternion bias (``b_q = 0``): the errors come from
  the sensors.

Random streams: the run's :class:`numpy.random.SeedSequence` is spawned into
independent children (errors, IMU noise, GPS noise, quaternion noise), so a
change to one sensor does not reshuffle the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.math import quat
from flight.nav import imu_model
from hil.world.error_sources import EmulatedErrors
from hil.world.scenario import steps
from hil.world.truth import OMEGA_EARTH_RAD_S, Truth

__all__ = ["ERROR_SIGMA_KEYS", "SensorErrors", "Measurements", "run_seed_sequence",
           "draw_errors", "emulate"]

ERROR_SIGMA_KEYS: dict[str, tuple[str, ...]] = {
    "dr": ("position_m",) * 3,
    "dv": ("velocity_m_s",) * 3,
    "dalpha": ("attitude_rad",) * 3,
    "b_q": ("b_q_rad",) * 3,
    "b_p": ("b_p_m",) * 3,
    "b_v": ("b_v_m_s",) * 3,
    "b_a": ("b_a_m_s2",) * 3,
    "s_a": ("s_a",) * 3,
    "gamma_a": ("accel_misalignment_rad",) * 3 + ("accel_nonorthogonality_rad",) * 3,
    "b_g": ("b_g_rad_s",) * 3,
    "s_g": ("s_g",) * 3,
    "gamma_g": ("gyro_misalignment_rad",) * 3 + ("gyro_nonorthogonality_rad",) * 3,
}
"""Each drawn random constant and the ``initial_sigma`` key of each component."""

AU_M = 149_597_870_700.0
_FACES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                   [0, 0, -1.0]])


@dataclass(frozen=True)
class SensorErrors:
    """The random constants of one run (dict of arrays, keys of :data:`ERROR_SIGMA_KEYS`)."""

    values: dict

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]


@dataclass
class Measurements:
    """Every sensor sample of a run; index ``k`` is the IMU sample at ``t_s[k]``."""

    gyro_rad_s: np.ndarray  # (N+1, 3); row 0 unused (the filter starts at t = 0)
    accel_m_s2: np.ndarray  # (N+1, 3)
    gps_k: np.ndarray  # (G,) IMU indices of the GPS epochs
    r_ecef_m: np.ndarray  # (G, 3)
    v_ecef_m_s: np.ndarray  # (G, 3)
    quat_k: np.ndarray  # (Q,)
    q_meas: np.ndarray  # (Q, 4) body w.r.t. GCRF
    q_cov_rad2: np.ndarray | None  # (Q, 3, 3) pipeline mode, else None (config sigma)
    q_status: np.ndarray  # (Q,) MeasStatus of the pipeline (0 = OK; always 0 in paper mode)
    # pipeline mode: the magnetometer sample (body, nT), the model field the builder
    # used (GCRF, nT) and its direction sigma (rad; NaN where the builder stopped before
    # the model) of each quaternion epoch, for the magnetometer-only update in eclipse
    mag_body_nt: np.ndarray | None = None  # (Q, 3)
    mag_ref_gcrf_nt: np.ndarray | None = None  # (Q, 3)
    mag_sigma_rad: np.ndarray | None = None  # (Q,)
    # pipeline mode: the TRIAD attitude's sensitivity to the magnetometer's and the sun
    # sensor's misalignment and to the field-model error (AttitudeMeasurement.sensitivity;
    # NaN where the builder gave none), and the reference direction's change per nT of
    # field-model error (AttitudeMeasurement.field_error_map_gcrf; NaN likewise), for the
    # filter's direction consider blocks (flight.nav.mekf_config.CONSIDER_BLOCK_NAMES)
    q_sens: np.ndarray | None = None  # (Q, 3, 9)
    mag_ref_error: np.ndarray | None = None  # (Q, 3, 3), GCRF per nT NED


def run_seed_sequence(seed: int, run_index: int) -> np.random.SeedSequence:
    """The run's seed sequence: a function of (base seed, run index) only."""
    return np.random.SeedSequence([int(seed), int(run_index)])


def draw_errors(scn: dict, rng: np.random.Generator) -> SensorErrors:
    """Draw the run's initial error and sensor errors from ``scn['truth']`` dispersions."""
    s = scn["truth"]["initial_sigma"]
    vals = {}
    for name, keys in ERROR_SIGMA_KEYS.items():
        sig = np.array([s[k] for k in keys])
        vals[name] = rng.standard_normal(len(keys)) * sig
    if scn["scenario"]["quaternion_mode"] == "pipeline":
        vals["b_q"] = np.zeros(3)
    return SensorErrors(vals)


def ecef_rotations(truth: Truth, ks: np.ndarray) -> np.ndarray:
    """ECEF->GCRF matrices (len(ks), 3, 3) at IMU indices ``ks``."""
    from flight.math import frames

    day = truth.t_s[ks] / 86400.0
    return np.array([frames.ecef_to_gcrf_matrix(truth.jd_tt0 + d, truth.jd_ut10 + d) for d in day])


def emulate(scn: dict, truth: Truth, rot_gps: np.ndarray, rot_quat: np.ndarray,
            err: SensorErrors, ss: np.random.SeedSequence, env=None) -> Measurements:
    """All samples of one run (module docstring); ``rot_*``: :func:`ecef_rotations`."""
    st = steps(scn)
    n = st["n_imu"]
    dt = 1.0 / scn["rates"]["imu_hz"]
    _, s_imu, s_gps, s_q, s_err = ss.spawn(5)  # the fifth: hil.world.error_sources (streams 1-4 kept)
    src = EmulatedErrors(scn, s_err) if "errors" in scn else None
    pn = scn["truth"]["process_noise"]
    ms = scn["truth"]["measurement_sigma"]
    rng = np.random.default_rng(s_imu)
    ng = rng.standard_normal((n + 1, 3)) * (pn["gyro_rad_s_per_sqrt_hz"] / math.sqrt(dt))
    na = rng.standard_normal((n + 1, 3)) * (pn["accel_m_s2_per_sqrt_hz"] / math.sqrt(dt))
    b_g = err["b_g"]
    walk = pn["gyro_bias_rad_s2_per_sqrt_hz"]
    if walk > 0.0:  # gyro bias random walk: b_g(t_k) = b_g + sum of K sqrt(dt) N(0, 1)
        # its own stream (the sixth child; the fifth is the error sources): nothing else moves
        s_walk = np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, 5))
        steps_b = np.random.default_rng(s_walk).standard_normal((n + 1, 3)) * (
            walk * math.sqrt(dt))
        steps_b[0] = 0.0
        b_g = b_g + np.cumsum(steps_b, axis=0)
    gyro = imu_model.corrupt(truth.omega_body_rad_s, b_g, err["s_g"], err["gamma_g"], ng)
    f_true = truth.f_body_m_s2 if src is None else src.specific_force(truth)
    accel = imu_model.corrupt(f_true, err["b_a"], err["s_a"], err["gamma_a"], na)
    if src is not None:
        gyro, accel = src.imu(truth, gyro, accel)

    gk = np.arange(st["gps_every"], n + 1, st["gps_every"])
    rng = np.random.default_rng(s_gps)
    r, v = truth.r_eci_m[gk], truth.v_eci_m_s[gk]
    if src is not None:  # the GPS antenna at the IMU (errors.lever_arm)
        dr, dv = src.gps_lever(truth, gk)
        r, v = r + dr, v + dv
    r_ecef = np.einsum("kji,kj->ki", rot_gps, r)  # R^T r
    pole = rot_gps[:, :, 2]
    v_rel = v - OMEGA_EARTH_RAD_S * np.cross(pole, r)
    v_ecef = np.einsum("kji,kj->ki", rot_gps, v_rel)
    zp = r_ecef + err["b_p"] + rng.standard_normal((len(gk), 3)) * ms["gps_position_m"]
    zv = v_ecef + err["b_v"] + rng.standard_normal((len(gk), 3)) * ms["gps_velocity_m_s"]

    qk = np.arange(st["quat_every"], n + 1, st["quat_every"])
    rng = np.random.default_rng(s_q)
    q_true = truth.q_body_eci[qk]
    if scn["scenario"]["quaternion_mode"] == "paper":
        eta = rng.standard_normal((len(qk), 3)) * ms["quaternion_rad"]
        q_meas = quat.multiply(quat.from_rotvec(err["b_q"] + eta), q_true)
        return Measurements(gyro, accel, gk, zp, zv, qk, q_meas, None,
                            np.zeros(len(qk), dtype=np.int64))
    q_meas, cov, status, mag = _pipeline(scn, truth, qk, rot_quat, err, rng, env, src)
    return Measurements(gyro, accel, gk, zp, zv, qk, q_meas, cov, status, *mag)


def pipeline_environment(scn: dict):
    """The shared (per process) pieces of the pipeline mode: WMM model and TRIAD builder."""
    from flight.nav.attitude_measurement import AttitudeMeasurement
    from flight.env.sun import CoarseSunSensor
    from flight.env.wmm import MagneticModel

    p = scn["pipeline"]
    model = MagneticModel.load()
    css = CoarseSunSensor(_FACES, [p["css_full_sun_current_a"]] * 6,
                          [p["css_current_noise_a"]] * 6)
    meas = AttitudeMeasurement(model, "sun", css=css, mag_sigma_nt=p["mag_noise_nt"],
                               mag_model_sigma_nt=p.get("mag_model_sigma_nt", 0.0),
                               sun={"albedo": p.get("css_albedo", 0.0),
                                    "albedo_sigma": p.get("css_albedo_sigma", 0.1)})
    return model, meas


def _pipeline(scn, truth, qk, rot, err, rng, env, src=None):
    from flight.env.sun import illumination, sun_position_gcrf_m

    model, meas = env if env is not None else pipeline_environment(scn)
    p = scn["pipeline"]
    m = len(qk)
    r_gcrf = truth.r_eci_m[qk]
    r_ecef = np.einsum("kji,kj->ki", rot, r_gcrf)
    year = truth.year0 + truth.t_s[qk] / (365.25 * 86400.0)
    b_ecef = model.field_ecef_batch(r_ecef, year)
    if src is not None:  # the true field: WMM2025 + its error + the external field
        b_ecef = b_ecef + src.field_error_ecef(truth.t_s[qk], r_ecef, model)
    b_gcrf = np.einsum("kij,kj->ki", rot, b_ecef)
    a = quat.to_dcm(truth.q_body_eci[qk])  # GCRF -> body
    jd_tt = truth.jd_tt0 + truth.t_s[qk] / 86400.0
    r_sun = np.array([sun_position_gcrf_m(j) for j in jd_tt]).reshape(m, 3)
    nu = np.array([max(illumination(r_gcrf[i], r_sun[i]), 0.0) for i in range(m)])
    h_body = np.einsum("kij,kj->ki", a, b_gcrf)
    if src is not None:
        h_body = src.magnetometer(truth.t_s[qk], h_body, nu)
    b_body = h_body + rng.standard_normal((m, 3)) * p["mag_noise_nt"]
    q_out = np.zeros((m, 4))
    q_out[:, 3] = 1.0
    cov = np.zeros((m, 3, 3))
    status = np.zeros(m, dtype=np.int64)
    q_ned = np.zeros(4)
    cur_noise = rng.standard_normal((m, 6)) * p["css_current_noise_a"]
    mag_ref = np.zeros((m, 3))
    mag_sig = np.full(m, np.nan)
    sens = np.full((m, 3, 9), np.nan)
    ref_err = np.full((m, 3, 3), np.nan)
    css_rot = np.eye(3) if src is None else src.css_rotation()
    i0 = p["css_full_sun_current_a"]
    for i, k in enumerate(qk):
        day = truth.t_s[k] / 86400.0
        jd_ut1 = truth.jd_ut10 + day
        u = r_sun[i] - r_gcrf[i]
        d = float(np.linalg.norm(u))
        s_body = css_rot @ (a[i] @ (u / d))
        currents = i0 * np.maximum(_FACES @ s_body, 0.0) * nu[i] * (AU_M / d) ** 2 + cur_noise[i]
        if src is not None:
            currents = currents + src.albedo_currents(_FACES, i0, r_gcrf[i],
                                                      r_sun[i] / np.linalg.norm(r_sun[i]), a[i])
        status[i] = int(meas.build(b_body[i], r_ecef[i] + err["b_p"], float(jd_tt[i]), jd_ut1,
                                   float(year[i]), float(truth.t_s[k]), q_ned, q_out[i], cov[i],
                                   currents))
        mag_sig[i] = meas.field_direction_gcrf(mag_ref[i])
        if status[i] == 0 and meas.sensitivity_valid:
            sens[i] = meas.sensitivity
        meas.field_error_map_gcrf(ref_err[i])
    return q_out, cov, status, (b_body, mag_ref, mag_sig, sens, ref_err)
