"""MEKF configuration schema and the shipped default (the paper's Table 1).

Every key, its unit and its meaning is declared here once; ``flight.config``
does the validation. The default file is ``flight/data/mekf_default.toml``.
A vehicle or scenario file only needs the keys it changes: it is merged over
the default, and unknown keys are errors naming the key and the file.
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

from flight.config import (REQUIRED, ConfigError, Field, check_value, in_range, load, merge,
                           non_negative, one_of, positive, validate)

__all__ = ["SCHEMA", "DEFAULT_PATH", "BLOCK_NAMES", "CONSIDER_BLOCK_NAMES", "TUNABLES", "load_config",
           "default_config", "config_from_mapping", "check_reduction", "field", "with_value"]

DEFAULT_PATH = Path(__file__).parent.parent / "data" / "mekf_default.toml"

BLOCK_NAMES = ("b_q", "b_p", "b_v", "b_a", "s_a", "gamma_a", "b_g", "s_g", "gamma_g")
"""Optional error-state blocks, in state order (after r, v, attitude)."""

CONSIDER_BLOCK_NAMES = ("phi_mag", "phi_css", "db_field")
"""Consider-only blocks of direction-built attitudes (``attitude_source = "vectors"``), in
state order after :data:`BLOCK_NAMES`; never estimated, so their nominal value is always
zero (no checkpoint field): ``phi_mag`` the magnetometer's and ``phi_css`` the sun sensor's
constant sensor-to-body misalignment (rad, body; calibration residuals folded in), each in
its own measurement's Jacobian only; ``db_field`` the field-model error (true minus model,
nT, NED at the satellite), a first-order Gauss-Markov process of per-axis sigma
``initial_sigma.field_model_ned_nt`` and correlation time ``filter.field_model_tau_s``
(docs/mekf.md "Direction consider blocks")."""


def _blocks(x):
    names = BLOCK_NAMES + CONSIDER_BLOCK_NAMES
    bad = [b for b in x if b not in names]
    if bad:
        return f"unknown block(s) {bad}; choose from {list(names)}"
    if len(set(x)) != len(x):
        return "blocks listed twice"
    return None


def _sigma(unit: str) -> Field:
    return Field(float, check=non_negative, unit=unit)


MAX_NOISE_DENSITY = 1.0
"""Upper bound of every process-noise spectral density, in its key's unit (m/s^2/sqrt(Hz),
rad/s/sqrt(Hz), rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz)): 57 times the paper's white noise
(0.0175, Table 1) and far beyond any MEMS bias walk (~1e-5 .. 1e-3); a larger value is a
typo or an upset of the uploaded number, not a sensor."""
MEASUREMENT_SIGMA_MAX = {"gps_position_m": 1000.0, "gps_velocity_m_s": 100.0,
                         "quaternion_rad": math.pi}
"""Upper bound of each measurement sigma (the lower bound is an open 0): a GPS position
sigma of 1 km and a velocity sigma of 100 m/s carry almost no information in orbit, and an
attitude sigma above pi rad is no measurement."""


def _density(unit: str, default: Any = REQUIRED, doc: str = "") -> Field:
    return Field(float, default, check=in_range(0.0, MAX_NOISE_DENSITY), unit=unit, doc=doc)


def _meas_sigma(key: str, unit: str) -> Field:
    return Field(float, check=in_range(0.0, MEASUREMENT_SIGMA_MAX[key], open_lo=True), unit=unit)


SCHEMA: dict[str, Any] = {
    "epoch": {
        "utc": Field(str, doc="UTC ISO time of t_s = 0"),
        "dut1_s": Field(float, 0.0, check=in_range(-0.9, 0.9), unit="s"),
    },
    "filter": {
        "blocks": Field(list, item=str, check=_blocks),
        "imu_rate_hz": Field(float, check=positive, unit="Hz"),
        "covariance_mode": Field(str, "per_sample", check=one_of("per_sample", "accumulated")),
        "gravity_degree": Field(int, 2, check=in_range(0, 6)),
        "lever_arm_body_m": Field(list, [0.0, 0.0, 0.0], length=3, unit="m"),
        "max_gap_s": Field(float, 1.0, check=positive, unit="s"),
        "max_latency_s": Field(float, 0.5, check=positive, unit="s"),
        "max_rate_rad_s": Field(
            float, 70.0, check=positive, unit="rad/s",
            doc="an IMU sample whose rate magnitude exceeds this is skipped (IMU_INVALID): "
                "no gyro measures it (default ~4000 deg/s, twice the widest MEMS full "
                "scale, 2000 deg/s); a corrupted sample would turn the attitude into NaN"),
        "max_specific_force_m_s2": Field(
            float, 320.0, check=positive, unit="m/s^2",
            doc="as max_rate_rad_s for the accelerometer (default ~32 g, twice the widest "
                "MEMS full scale, 16 g)"),
        "specific_force_linearisation": Field(
            str, "measured", check=one_of("measured", "free_fall"),
            doc="specific force at which the error dynamics are linearised: the corrected "
                "accelerometer sample ('measured': ground, bench, thrusting) or the modelled "
                "true specific force of free fall, zero ('free_fall': coasting in orbit, where "
                "drag and radiation pressure are far below the accelerometer's resolution)"),
        "rate_linearisation_tau_s": Field(
            float, 0.0, check=non_negative, unit="s",
            doc="time constant of the fast average of the corrected rate in the estimate of "
                "the true rate at which the attitude block and the gyro scale-factor and "
                "misalignment columns of Phi are evaluated (0: the sample itself, whose "
                "white noise then enters the Jacobians; see rate_quiet_s, rate_memory_s, "
                "rate_change_sigma and docs/mekf.md)"),
        "rate_quiet_s": Field(
            float, 10.0, check=positive, unit="s",
            doc="with rate_linearisation_tau_s > 0: how long the fast average must stay "
                "within rate_change_sigma of the slow mean before the slow mean is used"),
        "rate_memory_s": Field(
            float, 600.0, check=positive, unit="s",
            doc="with rate_linearisation_tau_s > 0: the longest window of the slow mean of "
                "the rate"),
        "rate_change_sigma": Field(
            float, 4.0, check=positive,
            doc="with rate_linearisation_tau_s > 0: a rate change is the fast average "
                "leaving the slow mean by this many of its own sigmas on any axis"),
        "attitude_covariance_reset": Field(
            str, "jacobian", check=one_of("jacobian", "identity"),
            doc="covariance step of the attitude reset: G P G^T with G = I - [dalpha/2 x] "
                "('jacobian'), or P unchanged ('identity', first order; keeps the "
                "unobservable attitude / b_q direction of a body at rest, docs/mekf.md)"),
        "consider": Field(
            list, [], item=str, check=_blocks,
            doc="blocks of `blocks` carried as consider states (Schmidt-Kalman): kept in "
                "the state and the covariance, cross-covariances included, with zero gain, "
                "so their estimate stays at its nominal value, zero (docs/mekf.md)"),
        "omitted": Field(
            str, "ignore", check=one_of("ignore", "process_noise"),
            doc="treatment of the error blocks left out of `blocks`: ignored, or absorbed "
                "by the added white noise of omitted_accel_noise_m_s2_per_sqrt_hz and "
                "omitted_gyro_noise_rad_s_per_sqrt_hz ('process_noise')"),
        "omitted_accel_noise_m_s2_per_sqrt_hz": Field(
            float, 0.0, check=non_negative, unit="m/s^2/sqrt(Hz)",
            doc="with omitted = 'process_noise': accelerometer white noise added to the "
                "filter's Q (root sum square with process_noise.accel_m_s2_per_sqrt_hz)"),
        "omitted_gyro_noise_rad_s_per_sqrt_hz": Field(
            float, 0.0, check=non_negative, unit="rad/s/sqrt(Hz)",
            doc="with omitted = 'process_noise': gyro white noise added to the filter's Q"),
        "attitude_source": Field(
            str, "biased_quaternion", check=one_of("biased_quaternion", "vectors"),
            doc="what the attitude measurements are: a derived quaternion with a body-fixed "
                "bias, paper eq. 2, whose bias b_q the filter may estimate "
                "('biased_quaternion'), or attitudes built from measured directions "
                "(TRIAD from the magnetometer and the sun sensor, or direct vector "
                "updates: 'vectors'), which have no estimable bias: an estimated b_q is "
                "then an error (a state the measurements cannot tell from the attitude, "
                "issue 20); a consider b_q (filter.consider) is the sensors' common "
                "misalignment, in the quaternion and the vector updates alike"),
        "eclipse_attitude": Field(
            str, "none", check=one_of("none", "magnetometer"),
            doc="read by the measurement scheduler (flight/nav/attitude_schedule.py), not by the "
                "filter: with the sun hidden, no attitude update ('none') or the "
                "magnetometer direction alone against the field model "
                "(Mekf.update_vector, noise = the measurement builder's sensor and model "
                "sigmas: 'magnetometer')"),
        "field_model_tau_s": Field(
            float, 300.0, check=positive, unit="s",
            doc="correlation time of the field-model error block db_field (first-order "
                "Gauss-Markov; the truth's errors.field_model.correlation_time_s)"),
        "kernels": Field(str, "auto", check=one_of("auto", "compiled", "numpy"),
                         doc="hot-path backend: the compiled flight.nav._mekf_core ('compiled'; "
                             "'auto' uses it when built) or the numpy reference ('numpy')"),
        "max_consecutive_rejections": Field(int, 25, check=positive,
                                            doc="GPS position gate rejections in a row after "
                                                "which the filter re-initialises"),
    },
    "gate": {
        "gps_position_sigma": Field(float, 5.0, check=in_range(1.0, 100.0), unit="sigma"),
        "gps_velocity_sigma": Field(float, 5.0, check=in_range(1.0, 100.0), unit="sigma"),
        "quaternion_sigma": Field(float, 5.0, check=in_range(1.0, 100.0), unit="sigma"),
        "vector_sigma": Field(float, 5.0, check=in_range(1.0, 100.0), unit="sigma"),
    },
    "initial_sigma": {
        "position_m": _sigma("m"),
        "velocity_m_s": _sigma("m/s"),
        "attitude_rad": _sigma("rad"),
        "b_q_rad": _sigma("rad"),
        "b_p_m": _sigma("m"),
        "b_v_m_s": _sigma("m/s"),
        "b_a_m_s2": _sigma("m/s^2"),
        "s_a": _sigma("-"),
        "accel_misalignment_rad": _sigma("rad"),
        "accel_nonorthogonality_rad": _sigma("rad"),
        "b_g_rad_s": _sigma("rad/s"),
        "s_g": _sigma("-"),
        "gyro_misalignment_rad": _sigma("rad"),
        "gyro_nonorthogonality_rad": _sigma("rad"),
        "mag_misalignment_rad": Field(float, 0.0, check=non_negative, unit="rad",
                                      doc="per-axis sigma of the consider block phi_mag"),
        "sun_misalignment_rad": Field(float, 0.0, check=non_negative, unit="rad",
                                      doc="per-axis sigma of the consider block phi_css"),
        "field_model_ned_nt": Field(list, [0.0, 0.0, 0.0], length=3, unit="nT",
                                    doc="stationary N, E, D sigmas of the consider block "
                                        "db_field (the field model's error model)"),
    },
    "measurement_sigma": {
        "gps_position_m": _meas_sigma("gps_position_m", "m"),
        "gps_velocity_m_s": _meas_sigma("gps_velocity_m_s", "m/s"),
        "quaternion_rad": _meas_sigma("quaternion_rad", "rad"),
    },
    "process_noise": {
        "accel_m_s2_per_sqrt_hz": _density("m/s^2/sqrt(Hz)"),
        "gyro_rad_s_per_sqrt_hz": _density("rad/s/sqrt(Hz)"),
        "gyro_bias_rad_s2_per_sqrt_hz": _density(
            "rad/s^2/sqrt(Hz)", 0.0,
            doc="gyro bias random walk (rate random walk, IEEE Std 952 K): the b_g "
                "variance grows by its square times the step, for long runs where the "
                "bias is not a constant (0: a constant bias, the paper's model)"),
        "accel_bias_m_s3_per_sqrt_hz": _density(
            "m/s^3/sqrt(Hz)", 0.0,
            doc="accelerometer bias random walk: the b_a variance grows by its square "
                "times the step (0: a constant bias, the paper's model)"),
    },
}


def check_reduction(cfg: dict[str, Any], source: str) -> dict[str, Any]:
    """Cross-field checks of the layout keys of a validated config; returns it.

    ``attitude_source = "vectors"`` excludes an estimated ``b_q`` (a consider ``b_q``,
    the direction sensors' common misalignment, is allowed); a gyro bias random walk
    needs ``b_g``; ``consider`` must name estimated blocks; added noise needs
    ``omitted = "process_noise"`` (else it would be silently unused), and
    ``"process_noise"`` needs some added noise and an omitted block.
    """
    f = cfg["filter"]
    if (f["attitude_source"] == "vectors" and "b_q" in f["blocks"]
            and "b_q" not in f["consider"]):
        raise ConfigError(source, "filter.blocks",
                          "b_q is estimated but filter.attitude_source = 'vectors': an "
                          "attitude built from measured directions has no estimable "
                          "body-fixed bias, and b_q would only absorb attitude error; remove "
                          "b_q from blocks, carry it as a consider state (filter.consider, "
                          "the sensors' misalignment) or set attitude_source = "
                          "'biased_quaternion'")
    if (cfg["process_noise"]["gyro_bias_rad_s2_per_sqrt_hz"] > 0.0
            and "b_g" not in f["blocks"]):
        raise ConfigError(source, "process_noise.gyro_bias_rad_s2_per_sqrt_hz",
                          "a gyro bias random walk needs the gyro bias b_g in filter.blocks")
    if (cfg["process_noise"]["accel_bias_m_s3_per_sqrt_hz"] > 0.0
            and "b_a" not in f["blocks"]):
        raise ConfigError(source, "process_noise.accel_bias_m_s3_per_sqrt_hz",
                          "an accelerometer bias random walk needs b_a in filter.blocks")
    only = [b for b in f["blocks"] if b in CONSIDER_BLOCK_NAMES]
    if only and f["attitude_source"] != "vectors":
        raise ConfigError(source, "filter.blocks",
                          f"{only} are the direction sensors' consider blocks: they need "
                          "filter.attitude_source = 'vectors'")
    estimated = [b for b in only if b not in f["consider"]]
    if estimated:
        raise ConfigError(source, "filter.consider",
                          f"{estimated} must be consider states (filter.consider): a "
                          "misalignment or field-model error is not observable from the "
                          "attitude measurements it rotates")
    if only and "b_q" in f["blocks"]:
        raise ConfigError(source, "filter.blocks",
                          f"b_q (the sensors' common misalignment) and {only} (each "
                          "sensor's own) describe the same errors: choose one")
    if any(x < 0.0 for x in cfg["initial_sigma"]["field_model_ned_nt"]):
        raise ConfigError(source, "initial_sigma.field_model_ned_nt", "sigmas must be >= 0")
    stray = [b for b in f["consider"] if b not in f["blocks"]]
    if stray:
        raise ConfigError(source, "filter.consider",
                          f"consider blocks {stray} are not in filter.blocks {f['blocks']}")
    added = (f["omitted_accel_noise_m_s2_per_sqrt_hz"], f["omitted_gyro_noise_rad_s_per_sqrt_hz"])
    if f["omitted"] == "ignore":
        for key, v in zip(("omitted_accel_noise_m_s2_per_sqrt_hz",
                           "omitted_gyro_noise_rad_s_per_sqrt_hz"), added, strict=True):
            if v != 0.0:
                raise ConfigError(source, f"filter.{key}",
                                  "added noise needs filter.omitted = 'process_noise'")
    elif not any(added):
        raise ConfigError(source, "filter.omitted",
                          "'process_noise' needs omitted_accel_noise_m_s2_per_sqrt_hz or "
                          "omitted_gyro_noise_rad_s_per_sqrt_hz > 0")
    elif set(f["blocks"]) >= set(BLOCK_NAMES):
        raise ConfigError(source, "filter.omitted",
                          "'process_noise' absorbs omitted blocks, but filter.blocks omits none")
    return cfg


def _default_raw() -> dict[str, Any]:
    return tomllib.loads(DEFAULT_PATH.read_text(encoding="utf-8"))


def default_config() -> dict[str, Any]:
    """The validated shipped default (paper Table 1)."""
    return check_reduction(validate(_default_raw(), SCHEMA, str(DEFAULT_PATH)), str(DEFAULT_PATH))


def load_config(path: str | Path) -> dict[str, Any]:
    """Load a filter config file merged over the shipped default."""
    return check_reduction(load(path, SCHEMA, base=_default_raw()), str(path))


def config_from_mapping(overrides: dict[str, Any], source: str = "<overrides>") -> dict[str, Any]:
    """Validate a raw mapping merged over the default (for scenarios and tests)."""
    return check_reduction(validate(merge(_default_raw(), overrides), SCHEMA, source), source)


TUNABLES = ("process_noise.accel_m_s2_per_sqrt_hz", "process_noise.gyro_rad_s_per_sqrt_hz",
            "process_noise.gyro_bias_rad_s2_per_sqrt_hz",
            "process_noise.accel_bias_m_s3_per_sqrt_hz", "measurement_sigma.gps_position_m",
            "measurement_sigma.gps_velocity_m_s", "measurement_sigma.quaternion_rad",
            "gate.gps_position_sigma", "gate.gps_velocity_sigma", "gate.quaternion_sigma",
            "gate.vector_sigma")
"""The keys a running filter may change (:meth:`flight.nav.mekf.Mekf.retune`, the MAVLink
parameters of the App): noise and gate values only, never the layout, the time base or the
prior, which the state and covariance were built with."""


def field(key: str) -> Field:
    """The schema :class:`~flight.config.Field` of a dotted key (``"gate.vector_sigma"``)."""
    table, name = key.split(".")
    return SCHEMA[table][name]


def with_value(cfg: dict[str, Any], key: str, value: float, source: str) -> dict[str, Any]:
    """A copy of the validated ``cfg`` with the tunable ``key`` set to ``value``, checked
    as a file's value is (the key's field, then :func:`check_reduction`: a bias walk
    without its block is refused): the one validation of a runtime change. Raises
    :class:`~flight.config.ConfigError` naming ``source`` and the key; ``cfg`` is unchanged.
    Works on the vehicle file's ``[mekf]`` table (no ``epoch.utc``) and on a filter's config."""
    if key not in TUNABLES:
        raise ConfigError(source, key, f"not a tunable (tunables: {', '.join(TUNABLES)})")
    table, name = key.split(".")
    out = copy.deepcopy(cfg)
    out[table][name] = check_value(value, field(key), source, key)
    return check_reduction(out, source)
