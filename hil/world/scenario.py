"""Scenario files: the schema, loading and validation of a HIL / analysis scenario.

A scenario is one TOML file (``hil/scenarios/NAME.toml`` or any path) with

* ``[scenario]``: name, duration, base seed, quaternion mode, output rate;
* ``[rates]``: IMU, GPS and derived-quaternion rates (Hz); the GPS and
  quaternion periods and the output period must be whole multiples of the
  IMU period;
* ``[orbit]``: osculating Keplerian elements at t = 0 in the GCRF and the truth
  gravity (zonal degree, RK4 step);
* ``[attitude]``: the body-rate profile (see :mod:`hil.world.truth`);
* ``[truth]``: dispersions of the truth, by default the filter's own values;
* ``[pipeline]``: magnetometer and coarse-sun-sensor emulation (pipeline mode);
* ``[errors.*]``: the realistic error sources, each off unless enabled
  (:mod:`hil.world.error_sources`);
* ``[mekf.*]``: the filter configuration, validated by
  :mod:`flight.nav.mekf_config` (merged over its default).

Validation goes through :mod:`flight.config`: unknown, missing or bad keys
raise :class:`flight.config.ConfigError` naming the key and the file.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

from flight.config import (ConfigError, Field, in_range, load, merge, non_negative, one_of,
                           positive, validate)
from flight.nav.mekf_config import DEFAULT_PATH, check_reduction
from flight.nav.mekf_config import SCHEMA as MEKF_SCHEMA
from hil.world.error_sources import SCHEMA as ERRORS_SCHEMA
from hil.world.error_sources import apply_direction_consider, apply_imu_grade

__all__ = ["SCHEMA", "SCENARIO_DIR", "load_scenario", "scenario_from_mapping", "resolve"]

SCENARIO_DIR = Path(__file__).parent.parent / "scenarios"


def _vec3(x):
    return None if len(x) == 3 else "expected 3 elements"


def _optional_table(table: dict) -> dict:
    """A copy of a flat schema table whose every field defaults to None (take the filter's)."""
    return {k: Field(f.kind, None, check=f.check, unit=f.unit) for k, f in table.items()}


SCHEMA: dict[str, Any] = {
    "scenario": {
        "name": Field(str),
        "duration_s": Field(float, check=positive, unit="s"),
        "seed": Field(int, check=non_negative),
        "quaternion_mode": Field(str, "paper", check=one_of("paper", "pipeline")),
        "output_hz": Field(float, 5.0, check=positive, unit="Hz"),
    },
    "rates": {
        "imu_hz": Field(float, check=positive, unit="Hz"),
        "gps_hz": Field(float, check=positive, unit="Hz"),
        "quaternion_hz": Field(float, check=positive, unit="Hz"),
    },
    "orbit": {
        "semi_major_axis_m": Field(float, check=in_range(6.5e6, 5.0e7), unit="m"),
        "eccentricity": Field(float, 0.0, check=in_range(0.0, 0.9)),
        "inclination_deg": Field(float, check=in_range(0.0, 180.0), unit="deg"),
        "raan_deg": Field(float, 0.0, unit="deg"),
        "arg_perigee_deg": Field(float, 0.0, unit="deg"),
        "true_anomaly_deg": Field(float, 0.0, unit="deg"),
        "gravity_degree": Field(int, 6, check=in_range(0, 6)),
        "rk4_step_s": Field(float, 0.01, check=in_range(1e-4, 10.0), unit="s"),
        # "reference": hil.world.truth.rk4_orbit (numpy); "compiled": the same RK4 in C
        # (hil.world._orbit_core, equal to rounding), for multi-orbit truths
        "integrator": Field(str, "reference", check=one_of("reference", "compiled")),
    },
    "attitude": {
        "profile": Field(str, "detumble", check=one_of("detumble", "constant")),
        "initial_rate_deg_s": Field(list, length=3, unit="deg/s"),
        "detumble_s": Field(float, 30.0, check=positive, unit="s"),
        "residual_fraction": Field(float, 0.0, check=in_range(0.0, 1.0)),
        "initial_q_body_eci": Field(list, [0.0, 0.0, 0.0, 1.0], length=4),
    },
    "truth": {
        "initial_sigma": _optional_table(MEKF_SCHEMA["initial_sigma"]),
        "measurement_sigma": _optional_table(MEKF_SCHEMA["measurement_sigma"]),
        "process_noise": _optional_table(MEKF_SCHEMA["process_noise"]),
    },
    "pipeline": {
        "mag_noise_nt": Field(float, 100.0, check=positive, unit="nT"),
        "css_full_sun_current_a": Field(float, 0.1, check=positive, unit="A"),
        "css_current_noise_a": Field(float, 0.001, check=positive, unit="A"),
        # the TRIAD's field-model sigma (flight.nav.attitude_measurement), root-sum-squared with
        # mag_noise_nt into the measurement covariance; 0: the truth field is the filter's WMM
        "mag_model_sigma_nt": Field(float, 0.0, check=non_negative, unit="nT"),
        # the flight CSS fit's Earth-albedo correction (attitude_measurement.sun.albedo,
        # albedo_sigma): the Bond albedo it assumes (0: off) and the local albedo's 1-sigma
        "css_albedo": Field(float, 0.0, check=in_range(0.0, 1.0)),
        "css_albedo_sigma": Field(float, 0.1, check=non_negative),
    },
    "errors": ERRORS_SCHEMA,
}
"""Schema of a scenario file except ``[mekf]`` (that one is :data:`flight.nav.mekf_config.SCHEMA`)."""

FULL_SCHEMA: dict[str, Any] = {**SCHEMA, "mekf": MEKF_SCHEMA}
"""The whole file; ``[mekf]`` is merged over the shipped filter default (paper Table 1)."""


def resolve(name_or_path: str | Path) -> Path:
    """A scenario name (``paper``: the shipped ``hil/scenarios/paper.toml``) or a path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        return p
    return SCENARIO_DIR / f"{name_or_path}.toml"


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """Load and validate a scenario; returns plain dicts (defaults filled, truth resolved)."""
    p = resolve(name_or_path)
    return _finish(load(p, FULL_SCHEMA, base=_base()), str(p))


def scenario_from_mapping(raw: dict[str, Any], source: str = "<scenario>") -> dict[str, Any]:
    """Validate a raw scenario mapping (as read from TOML); see :func:`load_scenario`."""
    return _finish(validate(merge(_base(), copy.deepcopy(dict(raw))), FULL_SCHEMA, source), source)


def _base() -> dict[str, Any]:
    return {"mekf": tomllib.loads(DEFAULT_PATH.read_text(encoding="utf-8"))}


def _finish(scn: dict[str, Any], source: str) -> dict[str, Any]:
    for table in ("initial_sigma", "measurement_sigma", "process_noise"):
        t = scn["truth"][table]
        for k, v in t.items():
            if v is None:
                t[k] = scn["mekf"][table][k]
    apply_imu_grade(scn, source)
    apply_direction_consider(scn, source)
    try:  # the reduced-order keys' cross checks, naming the scenario file and its key
        check_reduction(scn["mekf"], source)
    except ConfigError as exc:
        raise ConfigError(source, f"mekf.{exc.key}", exc.message) from None
    _check_rates(scn, source)
    _check_attitude_source(scn, source)
    return scn


def _check_attitude_source(scn: dict[str, Any], source: str) -> None:
    """The filter's attitude model must be the scenario's measurement (issue 20).

    ``paper`` mode emulates the biased quaternion of paper eq. 2 (the truth draws
    b_q); ``pipeline`` mode builds the attitude from the magnetometer and the
    sun sensor (no bias, b_q = 0 in the truth). ``eclipse_attitude`` needs the
    magnetometer of the pipeline mode.
    """
    mode = scn["scenario"]["quaternion_mode"]
    f = scn["mekf"]["filter"]
    want = "biased_quaternion" if mode == "paper" else "vectors"
    if f["attitude_source"] != want:
        raise ConfigError(source, "mekf.filter.attitude_source",
                          f"scenario.quaternion_mode = {mode!r} measures "
                          f"{'a biased quaternion (paper eq. 2)' if mode == 'paper' else 'attitudes built from directions (TRIAD)'}"
                          f": set attitude_source = {want!r}"
                          + (" and leave b_q out of mekf.filter.blocks" if want == "vectors"
                             else ""))
    if mode == "paper" and f["eclipse_attitude"] != "none":
        raise ConfigError(source, "mekf.filter.eclipse_attitude",
                          "the paper quaternion mode has no magnetometer: needs "
                          "scenario.quaternion_mode = 'pipeline'")


def _check_rates(scn: dict[str, Any], source: str) -> None:
    r = scn["rates"]
    imu = r["imu_hz"]
    if scn["mekf"]["filter"]["imu_rate_hz"] != imu:
        raise ConfigError(source, "mekf.filter.imu_rate_hz",
                          f"must equal rates.imu_hz = {imu} (the filter's nominal IMU step)")
    for key, rate in (("rates.gps_hz", r["gps_hz"]), ("rates.quaternion_hz", r["quaternion_hz"]),
                      ("scenario.output_hz", scn["scenario"]["output_hz"])):
        ratio = imu / rate
        if rate > imu or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(source, key, f"the IMU rate {imu} Hz must be a whole multiple "
                              f"of it, got {rate}")
    steps = scn["scenario"]["duration_s"] * imu
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(source, "scenario.duration_s", "must be a whole number of IMU periods")
    h = scn["orbit"]["rk4_step_s"]
    ratio = h * imu
    if not (abs(ratio - round(ratio)) < 1e-9 or abs(1.0 / ratio - round(1.0 / ratio)) < 1e-9):
        raise ConfigError(source, "orbit.rk4_step_s",
                          "must be a whole multiple or a whole fraction of the IMU period")
    if h * imu > 1.0 + 1e-9:
        raise ConfigError(source, "orbit.rk4_step_s", "must not exceed the IMU period")


def steps(scn: dict[str, Any]) -> dict[str, int]:
    """Integer step counts: IMU samples in the run and IMU periods per GPS, quaternion, output."""
    r = scn["rates"]
    imu = r["imu_hz"]
    return {"n_imu": int(round(scn["scenario"]["duration_s"] * imu)),
            "gps_every": int(round(imu / r["gps_hz"])),
            "quat_every": int(round(imu / r["quaternion_hz"])),
            "out_every": int(round(imu / scn["scenario"]["output_hz"])),
            "rk4_sub": max(1, int(round(1.0 / (scn["orbit"]["rk4_step_s"] * imu))))}
