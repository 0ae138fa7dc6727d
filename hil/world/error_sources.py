"""Realistic error sources of the truth and the sensors, each selectable and scaled in ``[errors]``.

The reference scenario's truth is idealised: the true field is the filter's own
WMM, the magnetometer is perfectly calibrated and aligned, the sun sensor sees
only the Sun, the IMU bias is constant and the IMU sits at the centre of mass.
This module adds, to the truth and to the emulated samples of
:mod:`hil.world.sensors`, the error sources of a flying 0.5U smallsat. Every table of
``[errors.*]`` (:data:`SCHEMA`) is off unless ``enabled = true``, so a scenario
without ``[errors]`` (``paper.toml``) is unchanged bit for bit; every random
draw comes from a fifth child of the run's seed sequence (the four existing
children keep their streams).

Field-model error (``[errors.field_model]``)
    WMM2025 is a degree-12 core-field model; the true field differs from it by
    the crustal field, unmodelled core-field change and disturbance fields.
    NOAA's error model (Chulliat et al., *The US/UK World Magnetic Model for
    2025-2030: Technical Report*, NOAA NCEI, 2025, section 3: global average
    uncertainty) gives 1-sigma ``X = 137, Y = 89, Z = 141 nT`` (north, east,
    down; also H 133, F 138 nT, I 0.20 deg, D sqrt(0.26^2 + (5417 nT/H)^2) deg).
    Emulated as a first-order Gauss-Markov process per NED axis with those
    steady-state sigmas (times ``scale``) and correlation time
    ``correlation_time_s`` (default 300 s: ~2300 km along track, the scale of
    the degree 13-20 crustal and core residual at 400 km), rotated NED -> ECEF at
    the geocentric latitude and longitude (<= 0.2 deg from geodetic: negligible
    for an error model). The NOAA figures are at the Earth's surface; at 400 km
    the crustal part is smaller (Nair et al., Space Weather 23, e2025SW004579,
    2025), so the default ``scale = 1`` is conservative there.
External field (``[errors.external_field]``, quiet to storm)
    Two parts, by ``level`` (:data:`STORM_LEVELS`) times ``scale``:
    the magnetospheric ring current, a field uniform over LEO along the
    geomagnetic dipole axis, ``dB = Dst z_m`` (``z_m`` the unit vector to the
    geomagnetic north pole from WMM2025's g10, g11, h11; Dst < 0 weakens the
    equatorial northward field; levels after Gonzalez et al., J. Geophys. Res.
    99(A4), 5771, 1994: moderate storm Dst <= -50 nT, intense <= -100 nT), and
    the auroral field-aligned currents, a Gauss-Markov perturbation (3 axes,
    sigma ``auroral_sigma_nt``, tau 60 s: a FAC sheet crossed in about a minute)
    switched on poleward of ``auroral_latitude_deg`` geomagnetic latitude with a
    5 deg ramp (LEO FAC signatures of ~100 nT quiet to >1000 nT in storms:
    Iijima and Potemra, J. Geophys. Res. 81(13), 2165, 1976; Anderson et al.,
    Geophys. Res. Lett. 27(24), 4045, 2000).
Magnetometer calibration residual and misalignment (``[errors.magnetometer]``)
    After :mod:`flight.nav.magcal` the corrected reading is
    ``b = (I + D_res) A_mis H + beta_res + n`` (the magcal model with its
    residual hard iron ``beta_res`` (nT) and symmetric soft iron ``D_res``;
    ``A_mis = A(q(phi))`` the sensor-to-body misalignment, not observable by
    magcal, flight/nav/magcal.py). Each is the configured value plus a zero-mean
    normal draw of the configured sigma, constant over a run.
Bus and magnetorquer dipole (``[errors.dipole]``)
    The field of a point dipole ``m`` (A m^2) at ``offset_m`` from the
    magnetometer (body axes): ``B = mu0/(4 pi) (3 (m . u) u - m) / d^3``
    (Jackson, *Classical Electrodynamics*, 3rd ed., eq. 5.56), 100 nT m^3 per
    A m^2. A constant bus dipole is hard iron, removed by magcal; what remains
    is what changes: the solar-array current loops (``sunlit_dipole_am2``,
    present in sunlight only) and the remanence of the magnetorquers during
    de-tumbling (``magnetorquer_dipole_am2`` for ``t < magnetorquer_off_s``).
Coarse sun sensor misalignment and Earth albedo (``[errors.sun_sensor]``)
    The sun vector in the sensor frame is ``A(q(phi_css)) s_body``. Albedo: the
    Earth as a Lambertian reflector of Bond albedo ``albedo`` (0.30, CERES
    global mean ~0.29: Loeb et al., J. Climate 31, 895, 2018) lit at the solar
    zenith angle of the sub-satellite point, seen by a face of normal ``n`` with
    the view factor of a plate to a sphere, ``(R_E / r)^2 max(0, n . nadir)``
    (exact for a nadir-facing plate; the whole disc above the face's horizon
    otherwise). Added face current:
    ``I_alb = I0 albedo (R_E / r)^2 max(0, r_hat . s_hat) max(0, n . nadir)``,
    zero on the night side (the lit side only), so in eclipse it is zero.
IMU grade and bias instability (``[errors.imu]``)
    ``grade`` (:data:`IMU_GRADES`) sets the truth's white-noise densities (and,
    with ``filter_follows``, the filter's ``process_noise``: a well-modelled
    filter) and adds in-run bias instability as a first-order Gauss-Markov
    bias per axis with steady-state sigma ``BI / 0.618`` and tau
    ``bias_tau_s``: the Allan deviation of a Gauss-Markov process peaks at
    ``0.618 sigma`` near ``T = 1.89 tau`` (from its Allan variance
    ``sigma^2 (tau/T)^2 (2T/tau - 3 + 4 e^(-T/tau) - e^(-2T/tau))``) (IEEE Std 952-1997 Annex C;
    El-Sheimy, Hou and Niu, IEEE Trans. Instrum. Meas. 57(1), 140, 2008), so
    the model's Allan floor is the datasheet's bias instability ``BI``.
Consider state (``[errors.consider]``)
    With ``filter_follows``, the filter's consider state ``b_q`` (in ``vectors`` mode the
    direction sensors' common body-fixed misalignment, :mod:`flight.nav.mekf`) gets the
    per-axis sigma of the constant and slowly varying direction errors above
    (:func:`direction_bias_sigmas_rad`), which the white noise of the TRIAD and eclipse
    updates cannot carry: a constant error is not averaged down by 1 Hz updates.
Lever arm (``[errors.lever_arm]``)
    The IMU at ``imu_offset_m`` (body) from the centre of mass: its specific
    force is ``omega x (omega x l) + omega_dot x l`` (rigid body, free fall);
    the GPS antenna is taken at the IMU, so the GPS position and velocity get
    ``A^T l`` and ``A^T (omega x l)``. The recorded errors stay against the
    centre of mass (the difference is <= |l|, a few cm).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flight.math import quat
from flight.config import ConfigError, Field, in_range, non_negative, one_of, positive

__all__ = ["SCHEMA", "WMM2025_SIGMA_NED_NT", "STORM_LEVELS", "IMU_GRADES", "R_EARTH_M",
           "apply_imu_grade", "apply_direction_consider", "direction_bias_sigmas_rad",
           "gauss_markov", "dipole_field_nt", "geomagnetic_axis_ecef",
           "EmulatedErrors", "any_enabled"]

R_EARTH_M = 6378137.0
"""WGS-84 equatorial radius (m), the albedo view factor's Earth radius."""

WMM2025_SIGMA_NED_NT = (137.0, 89.0, 141.0)
"""WMM2025 global average 1-sigma uncertainty X, Y, Z (nT), NOAA technical report section 3."""

STORM_LEVELS: dict[str, dict[str, float]] = {
    "quiet": {"dst_nt": -10.0, "auroral_sigma_nt": 50.0},
    "moderate": {"dst_nt": -50.0, "auroral_sigma_nt": 200.0},
    "storm": {"dst_nt": -100.0, "auroral_sigma_nt": 500.0},
    "severe": {"dst_nt": -300.0, "auroral_sigma_nt": 1000.0},
}
"""External-field levels: ring-current Dst (nT; Gonzalez et al. 1994 classes, ``severe`` as
the 2003 and 2024 superstorms' order) and the 1-sigma auroral FAC perturbation at LEO (nT)."""

_DPS = math.pi / 180.0
_DPH = _DPS / 3600.0
_UG = 9.80665e-6

IMU_GRADES: dict[str, dict[str, Any]] = {
    "paper": {
        "gyro_noise_rad_s_per_sqrt_hz": 0.0175, "accel_noise_m_s2_per_sqrt_hz": 0.0175,
        "gyro_bias_instability_rad_s": 0.0, "accel_bias_instability_m_s2": 0.0,
        "source": "Awad and Bishop, Table 1 (constant biases, no instability)"},
    "icm20948": {
        "gyro_noise_rad_s_per_sqrt_hz": 0.015 * _DPS,
        "accel_noise_m_s2_per_sqrt_hz": 230.0 * _UG,
        "gyro_bias_instability_rad_s": 10.0 * _DPH,
        "accel_bias_instability_m_s2": 100.0 * _UG,
        "source": "TDK InvenSense ICM-20948 datasheet DS-000189 rev 1.3, tables 1-2: rate "
                  "noise 0.015 dps/sqrt(Hz), accel noise 230 ug/sqrt(Hz). The datasheet "
                  "gives no bias instability: 10 deg/h and 100 ug are ASSUMED (consumer MEMS "
                  "Allan floors are typically 5-20 deg/h)"},
    "adis16470": {
        "gyro_noise_rad_s_per_sqrt_hz": 0.008 * _DPS,
        "accel_noise_m_s2_per_sqrt_hz": 230.0 * _UG,
        "gyro_bias_instability_rad_s": 8.0 * _DPH,
        "accel_bias_instability_m_s2": 13.0 * _UG,
        "source": "Analog Devices ADIS16470 datasheet, features: gyro 8 deg/h in-run bias "
                  "stability, 0.008 dps/sqrt(Hz) rate noise; accel 13 ug in-run bias "
                  "stability (accel noise kept at the ICM-20948's: not checked here)"},
}
"""IMU grades for ``[errors.imu].grade`` (the paper's Table 1 and two named datasheets)."""

_GM_ALLAN_PEAK = 0.6174
"""Allan deviation peak of a first-order Gauss-Markov process, in units of its sigma."""


def _vec3(unit):
    return Field(list, [0.0, 0.0, 0.0], length=3, unit=unit)


SCHEMA: dict[str, Any] = {
    "field_model": {
        "enabled": Field(bool, False),
        "scale": Field(float, 1.0, check=non_negative),
        "sigma_ned_nt": Field(list, list(WMM2025_SIGMA_NED_NT), length=3, check=non_negative,
                              unit="nT"),
        "correlation_time_s": Field(float, 300.0, check=positive, unit="s"),
    },
    "external_field": {
        "enabled": Field(bool, False),
        "level": Field(str, "quiet", check=one_of(*STORM_LEVELS)),
        "scale": Field(float, 1.0, check=non_negative),
        "auroral_latitude_deg": Field(float, 60.0, check=in_range(0.0, 90.0), unit="deg"),
        "auroral_tau_s": Field(float, 60.0, check=positive, unit="s"),
    },
    "magnetometer": {
        "enabled": Field(bool, False),
        "hard_iron_nt": _vec3("nT"),
        "hard_iron_sigma_nt": Field(float, 0.0, check=non_negative, unit="nT"),
        "soft_iron": Field(list, [0.0] * 6, length=6,
                           doc="residual D: d_xx, d_yy, d_zz, d_xy, d_xz, d_yz (flight.nav.magcal)"),
        "soft_iron_sigma": Field(float, 0.0, check=non_negative),
        "misalignment_rad": _vec3("rad"),
        "misalignment_sigma_rad": Field(float, 0.0, check=non_negative, unit="rad"),
    },
    "dipole": {
        "enabled": Field(bool, False),
        "offset_m": Field(list, [0.07, 0.0, 0.0], length=3, unit="m"),
        "sunlit_dipole_am2": _vec3("A m^2"),
        "magnetorquer_dipole_am2": _vec3("A m^2"),
        "magnetorquer_off_s": Field(float, 0.0, check=non_negative, unit="s"),
    },
    "sun_sensor": {
        "enabled": Field(bool, False),
        "misalignment_rad": _vec3("rad"),
        "misalignment_sigma_rad": Field(float, 0.0, check=non_negative, unit="rad"),
        "albedo": Field(float, 0.0, check=in_range(0.0, 1.0)),
    },
    "imu": {
        "grade": Field(str, "none", check=one_of("none", *IMU_GRADES)),
        "filter_follows": Field(bool, True),
        "bias_instability_scale": Field(float, 1.0, check=non_negative),
        "bias_tau_s": Field(float, 300.0, check=positive, unit="s"),
    },
    "lever_arm": {
        "imu_offset_m": _vec3("m"),
    },
    "consider": {
        # the filter's consider state b_q (the direction sensors' common misalignment) sized
        # from the sources above (direction_bias_sigmas_rad), like imu.filter_follows
        "filter_follows": Field(bool, False),
        "field_nt": Field(float, 29700.0, check=positive, unit="nT",
                          doc="the field magnitude the nT errors are divided by: the "
                              "harmonic RMS E[|B|^-2]^-1/2 along the orbit (WMM2025)"),
    },
}
"""Schema of ``[errors]`` (module docstring); every source off by default."""


def any_enabled(err_cfg: dict) -> bool:
    """True when some source of a validated ``[errors]`` table changes the samples."""
    return (any(err_cfg[k]["enabled"] for k in ("field_model", "external_field", "magnetometer",
                                                "dipole", "sun_sensor"))
            or err_cfg["imu"]["grade"] != "none" or any(err_cfg["lever_arm"]["imu_offset_m"]))


def apply_imu_grade(scn: dict, source: str) -> None:
    """Set the truth's (and with ``filter_follows`` the filter's) IMU noise from the grade."""
    cfg = scn["errors"]["imu"]
    if cfg["grade"] == "none":
        return
    g = IMU_GRADES[cfg["grade"]]
    targets = [scn["truth"]["process_noise"]]
    if cfg["filter_follows"]:
        targets.append(scn["mekf"]["process_noise"])
    for t in targets:
        t["gyro_rad_s_per_sqrt_hz"] = g["gyro_noise_rad_s_per_sqrt_hz"]
        t["accel_m_s2_per_sqrt_hz"] = g["accel_noise_m_s2_per_sqrt_hz"]
    if cfg["filter_follows"]:
        # the filter's bias random walk matched to the truth's Gauss-Markov bias: the same
        # variance rate at short times, q = 2 sigma^2 / tau (Gelb 1974, table 3.4-1), so
        # K = sigma sqrt(2 / tau) with sigma = BI scale / 0.618 (module docstring)
        sig = g["gyro_bias_instability_rad_s"] * cfg["bias_instability_scale"] / 0.618
        scn["mekf"]["process_noise"]["gyro_bias_rad_s2_per_sqrt_hz"] = (
            sig * math.sqrt(2.0 / cfg["bias_tau_s"]))
        sig_a = g["accel_bias_instability_m_s2"] * cfg["bias_instability_scale"] / 0.618
        scn["mekf"]["process_noise"]["accel_bias_m_s3_per_sqrt_hz"] = (
            sig_a * math.sqrt(2.0 / cfg["bias_tau_s"]))
    if scn["scenario"]["quaternion_mode"] != "pipeline" and any_enabled(
            {**scn["errors"], "imu": {"grade": "none"}}):
        raise ConfigError(source, "scenario.quaternion_mode",
                          "the magnetometer and sun-sensor error sources need 'pipeline'")


def _per_axis_sq(mean, sigma: float) -> float:
    """Mean square per axis of a configured vector plus a zero-mean normal draw of ``sigma``."""
    m = np.asarray(mean, dtype=float)
    return float(m @ m) / m.size + sigma * sigma


def direction_bias_sigmas_rad(errors: dict, field_nt: float, field_model: bool = True
                              ) -> dict[str, float]:
    """Per-axis 1-sigma (rad) of the direction errors that stay (nearly) constant over the
    filter's memory, which the white measurement noise of TRIAD and of the eclipse
    magnetometer update does not cover: the size of the filter's consider state ``b_q``
    (the direction sensors' common misalignment, docs/mekf.md "Attitude source").

    ``errors``: a validated ``[errors]`` table (:data:`SCHEMA`); ``field_nt``: the field
    magnitude the nT errors are divided by (the harmonic RMS ``E[|B|^-2]^-1/2`` along the
    orbit). Each source enabled in ``errors`` adds its mean square per tangent axis, a
    configured vector ``v`` plus a normal draw of ``sigma`` giving ``|v|^2 / k + sigma^2``
    (``k`` its size; a fixed body vector seen at a random angle puts ``|v|^2 / 3`` on each
    axis):

    * magnetometer: misalignment ``phi``; soft-iron residual ``D`` (its tangential part
      ``(I - b b^T) D b``, one element of D per axis); hard-iron residual ``/ |B|``; the
      sunlit dipole's field ``/ |B|``; the field-model error (RMS of its N, E, D sigmas,
      times ``scale``: correlated over ``correlation_time_s``, 300 s, so the 1 Hz updates
      do not average it) and the ring current ``Dst`` ``/ |B|``;
    * sun sensor: misalignment.

    ``field_model = False`` leaves the field-model term out of the magnetometer's (for a
    filter that carries it in its own Gauss-Markov block, ``db_field``).

    The attitude from the two (TRIAD, :mod:`flight.nav.triad`): the magnetometer, the more
    precise direction, fixes the two axes across the field and the sun the one about it,
    so per body axis, averaged over the three, ``sigma_q^2 = (2 sigma_m^2 + sigma_c^2) / 3``.
    Left out: the geometric factor ``1 / sin(theta)`` of the axis about the field
    (``theta`` the field-to-sun angle; ``E[1/sin^2] = 2.9`` along the orbit scenario), whose
    error turns with the geometry along the orbit and is averaged by the filter; with it
    the orbit scenario's NEES is conservative (docs/mekf.md). Returns ``{"magnetometer":
    sigma_m, "sun_sensor": sigma_c, "attitude": sigma_q}``.
    """
    if not field_nt > 0.0:
        raise ValueError("field_nt must be > 0 (nT)")
    b2 = field_nt * field_nt
    m2 = 0.0
    m = errors["magnetometer"]
    if m["enabled"]:
        m2 += _per_axis_sq(m["misalignment_rad"], m["misalignment_sigma_rad"])
        m2 += _per_axis_sq(m["soft_iron"], m["soft_iron_sigma"])
        m2 += _per_axis_sq(m["hard_iron_nt"], m["hard_iron_sigma_nt"]) / b2
    d = errors["dipole"]
    if d["enabled"] and any(d["sunlit_dipole_am2"]):
        m2 += _per_axis_sq(dipole_field_nt(d["sunlit_dipole_am2"], d["offset_m"]), 0.0) / b2
    f = errors["field_model"]
    if f["enabled"] and field_model:
        m2 += float(np.mean(np.square(np.asarray(f["sigma_ned_nt"]) * f["scale"]))) / b2
    x = errors["external_field"]
    if x["enabled"]:
        m2 += (STORM_LEVELS[x["level"]]["dst_nt"] * x["scale"]) ** 2 / 3.0 / b2
    c = errors["sun_sensor"]
    c2 = _per_axis_sq(c["misalignment_rad"], c["misalignment_sigma_rad"]) if c["enabled"] else 0.0
    return {"magnetometer": math.sqrt(m2), "sun_sensor": math.sqrt(c2),
            "attitude": math.sqrt((2.0 * m2 + c2) / 3.0)}


def apply_direction_consider(scn: dict, source: str) -> None:
    """With ``errors.consider.filter_follows``: the filter's direction consider states sized
    from the scenario's ``[errors]`` (:func:`direction_bias_sigmas_rad`), the stated error
    values, not tuned.

    * Per-sensor blocks (``phi_mag``, ``phi_css``, ``db_field`` of
      :data:`flight.nav.mekf_config.CONSIDER_BLOCK_NAMES`): ``initial_sigma.mag_misalignment_rad``
      the magnetometer's constant direction errors (misalignment, calibration residuals,
      sunlit dipole, ring current; the field-model error too unless ``db_field`` carries
      it), ``sun_misalignment_rad`` the sun sensor's misalignment; with ``db_field``,
      ``initial_sigma.field_model_ned_nt`` and ``filter.field_model_tau_s`` are the truth's
      ``errors.field_model`` sigmas (times ``scale``) and correlation time, and the
      white field-model noise of TRIAD and the eclipse update (``pipeline.mag_model_sigma_nt``)
      becomes what the block does not carry: the auroral field's sigma (times ``scale``)
      with ``errors.external_field`` on, else zero.
    * Else the common block ``b_q``: ``initial_sigma.b_q_rad``, the per-axis attitude sigma.

    The blocks must be consider states of a filter whose attitudes are built from directions."""
    cfg = scn["errors"]["consider"]
    if not cfg["filter_follows"]:
        return
    f = scn["mekf"]["filter"]
    own = [b for b in ("phi_mag", "phi_css", "db_field") if b in f["blocks"]]
    if own and f["attitude_source"] == "vectors" and all(b in f["consider"] for b in own):
        err = scn["errors"]
        sig = direction_bias_sigmas_rad(err, cfg["field_nt"],
                                        field_model="db_field" not in own)
        init = scn["mekf"]["initial_sigma"]
        init["mag_misalignment_rad"] = sig["magnetometer"]
        init["sun_misalignment_rad"] = sig["sun_sensor"]
        if "db_field" in own:
            fm = err["field_model"]
            init["field_model_ned_nt"] = ([float(x) * fm["scale"] for x in fm["sigma_ned_nt"]]
                                          if fm["enabled"] else [0.0, 0.0, 0.0])
            f["field_model_tau_s"] = float(fm["correlation_time_s"])
            ex = err["external_field"]
            scn["pipeline"]["mag_model_sigma_nt"] = (
                STORM_LEVELS[ex["level"]]["auroral_sigma_nt"] * ex["scale"]
                if ex["enabled"] else 0.0)
        return
    if "b_q" not in f["consider"] or f["attitude_source"] != "vectors":
        raise ConfigError(source, "errors.consider.filter_follows",
                          "sizes the consider states of a filter on direction-built "
                          "attitudes: needs mekf.filter.attitude_source = 'vectors' and b_q "
                          "or phi_mag / phi_css / db_field in mekf.filter.blocks and "
                          "mekf.filter.consider")
    scn["mekf"]["initial_sigma"]["b_q_rad"] = direction_bias_sigmas_rad(
        scn["errors"], cfg["field_nt"])["attitude"]


def gauss_markov(rng: np.random.Generator, n: int, dim: int, dt_s: float, sigma, tau_s: float
                 ) -> np.ndarray:
    """``(n, dim)`` samples of a stationary first-order Gauss-Markov process, step ``dt_s``.

    ``x_k = phi x_{k-1} + sigma sqrt(1 - phi^2) w_k``, ``phi = exp(-dt / tau)``,
    ``x_0 ~ N(0, sigma^2)`` (Gelb, *Applied Optimal Estimation*, 1974, table 3.4-1);
    ``sigma`` scalar or per axis.
    """
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (dim,))
    if n == 0:
        return np.zeros((0, dim))
    phi = math.exp(-dt_s / tau_s)
    w = rng.standard_normal((n, dim)) * (sig * math.sqrt(1.0 - phi * phi))
    x0 = rng.standard_normal(dim) * sig
    # the recursion y_k = w_k + phi y_{k-1} (y_{-1} = x0) in blocks of L samples, each one
    # product: y[k0 + i] = sum_{j <= i} phi^(i - j) w[k0 + j] + phi^(i + 1) y[k0 - 1]
    # (numpy only: scipy is not a hil dependency; equal to the sample loop to rounding)
    ell = min(n, 256)
    i = np.arange(ell)
    expo = i[:, None] - i[None, :]
    tri = np.where(expo >= 0, phi ** np.maximum(expo, 0), 0.0)  # (L, L) lower triangular
    carry = phi ** (i + 1.0)
    y = np.empty((n, dim))
    prev = x0
    for k0 in range(0, n, ell):
        m = min(ell, n - k0)
        np.matmul(tri[:m, :m], w[k0:k0 + m], out=y[k0:k0 + m])
        y[k0:k0 + m] += carry[:m, None] * prev
        prev = y[k0 + m - 1]
    return y


def dipole_field_nt(m_am2, offset_m) -> np.ndarray:
    """Field (nT) of a point dipole ``m`` (A m^2, (..., 3)) at ``offset_m`` from it (Jackson 5.56)."""
    r = np.asarray(offset_m, dtype=float)
    d = float(np.linalg.norm(r))
    if d <= 0.0:
        raise ValueError("the dipole offset must be non-zero")
    u = r / d
    m = np.asarray(m_am2, dtype=float)
    return 100.0 * (3.0 * (m @ u)[..., None] * u - m) / d**3  # mu0/4pi = 1e-7 T m/A = 100 nT m/A


def geomagnetic_axis_ecef(model) -> np.ndarray:
    """Unit vector (ECEF) to the geomagnetic north pole: ``-(g11, h11, g10)`` normalised."""
    cof = model._cof
    v = -np.array([cof.g[1][1], cof.h[1][1], cof.g[1][0]], dtype=float)
    return v / np.linalg.norm(v)


def _small_rotation(phi) -> np.ndarray:
    """``A(q(phi))`` (JPL, flight/math/quat.py): the frame rotation by the small vector phi (rad)."""
    return quat.to_dcm(quat.from_rotvec(np.asarray(phi, dtype=float)))


def _sym(d6) -> np.ndarray:
    xx, yy, zz, xy, xz, yz = (float(v) for v in d6)
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


class EmulatedErrors:
    """The error sources of one run: constants drawn at construction, samples on demand.

    ``ss``: the run's error seed sequence (a child of :func:`hil.world.sensors.run_seed_sequence`).
    ``drawn`` records the constants drawn (for the report and the tests).
    """

    def __init__(self, scn: dict, ss: np.random.SeedSequence):
        self.cfg = scn["errors"]
        self.dt = 1.0 / scn["rates"]["imu_hz"]
        s = ss.spawn(6)
        self._rng_field, self._rng_ext = (np.random.default_rng(x) for x in s[:2])
        rng_mag, rng_css = np.random.default_rng(s[2]), np.random.default_rng(s[3])
        self._rng_imu = np.random.default_rng(s[4])
        m = self.cfg["magnetometer"]
        self._css_rot: np.ndarray | None = None
        self.drawn: dict[str, np.ndarray] = {}
        if m["enabled"]:
            self.drawn["hard_iron_nt"] = (np.asarray(m["hard_iron_nt"])
                                          + rng_mag.standard_normal(3) * m["hard_iron_sigma_nt"])
            self.drawn["soft_iron"] = (np.asarray(m["soft_iron"])
                                       + rng_mag.standard_normal(6) * m["soft_iron_sigma"])
            self.drawn["mag_misalignment_rad"] = (
                np.asarray(m["misalignment_rad"])
                + rng_mag.standard_normal(3) * m["misalignment_sigma_rad"])
        c = self.cfg["sun_sensor"]
        if c["enabled"]:
            self.drawn["css_misalignment_rad"] = (
                np.asarray(c["misalignment_rad"])
                + rng_css.standard_normal(3) * c["misalignment_sigma_rad"])

    # ------------------------------------------------------------------ IMU

    def imu(self, truth, gyro: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gyro and accelerometer samples plus the bias instability (Gauss-Markov)."""
        cfg = self.cfg["imu"]
        if cfg["grade"] == "none":
            return gyro, accel
        g = IMU_GRADES[cfg["grade"]]
        k = cfg["bias_instability_scale"] / _GM_ALLAN_PEAK
        n = gyro.shape[0]
        if g["gyro_bias_instability_rad_s"] * k > 0.0:
            gyro = gyro + gauss_markov(self._rng_imu, n, 3, self.dt,
                                       g["gyro_bias_instability_rad_s"] * k, cfg["bias_tau_s"])
        if g["accel_bias_instability_m_s2"] * k > 0.0:
            accel = accel + gauss_markov(self._rng_imu, n, 3, self.dt,
                                         g["accel_bias_instability_m_s2"] * k, cfg["bias_tau_s"])
        return gyro, accel

    def specific_force(self, truth) -> np.ndarray:
        """True specific force at the IMU (m/s^2, body): free fall plus the lever-arm terms."""
        lever = np.asarray(self.cfg["lever_arm"]["imu_offset_m"], dtype=float)
        if not lever.any():
            return truth.f_body_m_s2
        w = truth.omega_body_rad_s
        w_dot = np.gradient(w, truth.t_s, axis=0)
        return (truth.f_body_m_s2 + np.cross(w, np.cross(w, lever))
                + np.cross(w_dot, lever))

    def gps_lever(self, truth, gk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GCRF position and velocity of the IMU (antenna) relative to the centre of mass."""
        lever = np.asarray(self.cfg["lever_arm"]["imu_offset_m"], dtype=float)
        if not lever.any():
            z = np.zeros((len(gk), 3))
            return z, z
        a = quat.to_dcm(truth.q_body_eci[gk])  # GCRF -> body
        dr = np.einsum("kji,j->ki", a, lever)
        dv = np.einsum("kji,kj->ki", a, np.cross(truth.omega_body_rad_s[gk], lever))
        return dr, dv

    # ------------------------------------------------------------- field

    def field_error_ecef(self, t_s: np.ndarray, r_ecef_m: np.ndarray, model) -> np.ndarray:
        """True minus WMM2025 field (nT, ECEF) at the samples: model error + external field."""
        m = len(t_s)
        out = np.zeros((m, 3))
        if m == 0:
            return out
        dt = float(t_s[1] - t_s[0]) if m > 1 else 1.0
        u = r_ecef_m / np.linalg.norm(r_ecef_m, axis=1)[:, None]
        fm = self.cfg["field_model"]
        if fm["enabled"] and fm["scale"] > 0.0:
            ned = gauss_markov(self._rng_field, m, 3, dt,
                               np.asarray(fm["sigma_ned_nt"]) * fm["scale"],
                               fm["correlation_time_s"])
            lat = np.arcsin(np.clip(u[:, 2], -1.0, 1.0))
            lon = np.arctan2(u[:, 1], u[:, 0])
            sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
            north = np.stack([-sl * co, -sl * so, cl], axis=1)
            east = np.stack([-so, co, np.zeros_like(so)], axis=1)
            down = -u
            out += ned[:, :1] * north + ned[:, 1:2] * east + ned[:, 2:3] * down
        ex = self.cfg["external_field"]
        if ex["enabled"] and ex["scale"] > 0.0:
            lv = STORM_LEVELS[ex["level"]]
            zm = geomagnetic_axis_ecef(model)
            out += lv["dst_nt"] * ex["scale"] * zm
            lat_m = np.degrees(np.arcsin(np.clip(u @ zm, -1.0, 1.0)))
            w = np.clip((np.abs(lat_m) - ex["auroral_latitude_deg"]) / 5.0 + 1.0, 0.0, 1.0)
            aur = gauss_markov(self._rng_ext, m, 3, dt, lv["auroral_sigma_nt"] * ex["scale"],
                               ex["auroral_tau_s"])
            out += w[:, None] * aur
        return out

    def magnetometer(self, t_s: np.ndarray, h_body_nt: np.ndarray, lit: np.ndarray
                     ) -> np.ndarray:
        """The calibrated magnetometer reading (nT, before white noise) for the true body field."""
        b = h_body_nt
        m = self.cfg["magnetometer"]
        d = self.cfg["dipole"]
        if d["enabled"]:
            on = (t_s < d["magnetorquer_off_s"]).astype(float)[:, None]
            moment = (lit[:, None] * np.asarray(d["sunlit_dipole_am2"])
                      + on * np.asarray(d["magnetorquer_dipole_am2"]))
            b = b + dipole_field_nt(moment, d["offset_m"])
        if m["enabled"]:
            a_mis = _small_rotation(self.drawn["mag_misalignment_rad"])
            k = (np.eye(3) + _sym(self.drawn["soft_iron"])) @ a_mis
            b = b @ k.T + self.drawn["hard_iron_nt"]
        return b

    # --------------------------------------------------------- sun sensor

    def css_rotation(self) -> np.ndarray:
        """Body -> sun-sensor frame matrix (identity when the source is off); read-only, made
        once (the albedo current of every sample rotates by it)."""
        if self._css_rot is None:
            rot = (_small_rotation(self.drawn["css_misalignment_rad"])
                   if self.cfg["sun_sensor"]["enabled"] else np.eye(3))
            rot.flags.writeable = False
            self._css_rot = rot
        return self._css_rot

    def albedo_currents(self, faces: np.ndarray, i0_a: float, r_gcrf_m, sun_hat_gcrf,
                        a_body_gcrf) -> np.ndarray:
        """Albedo current (A) per face (module docstring), one sample."""
        c = self.cfg["sun_sensor"]
        if not c["enabled"] or c["albedo"] == 0.0:
            return np.zeros(len(faces))
        r = float(np.linalg.norm(r_gcrf_m))
        r_hat = np.asarray(r_gcrf_m) / r
        cos_zeta = max(0.0, float(r_hat @ sun_hat_gcrf))
        nadir_sensor = self.css_rotation() @ (a_body_gcrf @ -r_hat)
        return (i0_a * c["albedo"] * (R_EARTH_M / r) ** 2 * cos_zeta
                * np.maximum(faces @ nadir_sensor, 0.0))
