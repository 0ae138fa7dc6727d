"""The realistic error sources of hil/world/error_sources.py against physics and published values,
the orbit scenario's validation, and a short whole-orbit Monte Carlo smoke (issue 20)."""

from __future__ import annotations

import copy
import json
import math
import tomllib

import numpy as np
import pytest

from flight.math import frames
from flight.config import ConfigError
from flight.env.wmm import MagneticModel
from hil.world import error_sources as es
from hil.world.scenario import SCENARIO_DIR, load_scenario, scenario_from_mapping
from hil.world.sensors import draw_errors, emulate, run_seed_sequence

ORBIT_RAW = tomllib.loads((SCENARIO_DIR / "orbit.toml").read_text())
PAPER_RAW = tomllib.loads((SCENARIO_DIR / "paper.toml").read_text())
SOURCES = ("field_model", "external_field", "magnetometer", "dipole", "sun_sensor")


def _orbit(duration=60.0, only=(), errors=None, pipeline=None, **scenario):
    """The orbit scenario, shortened, with only the named sources on (overrides in ``errors``)."""
    raw = copy.deepcopy(ORBIT_RAW)
    raw["scenario"]["duration_s"] = duration
    raw["pipeline"].update(pipeline or {})
    raw["scenario"].update(scenario)
    for name in SOURCES:
        raw["errors"][name]["enabled"] = name in only
    if "imu" not in only:
        raw["errors"]["imu"]["grade"] = "none"
    if "lever_arm" not in only:
        raw["errors"]["lever_arm"]["imu_offset_m"] = [0.0, 0.0, 0.0]
    for k, v in (errors or {}).items():
        table, key = k.split(".")
        raw["errors"][table][key] = v
    return scenario_from_mapping(raw, "orbit-test")


def _source(scn, run=0):
    return es.EmulatedErrors(scn, run_seed_sequence(7, run).spawn(5)[4])


# ------------------------------------------------------------ magnetometer


def test_hard_iron_residual_is_the_configured_vector():
    beta = np.array([300.0, -200.0, 120.0])
    scn = _orbit(only=("magnetometer",), errors={
        "magnetometer.hard_iron_nt": beta.tolist(), "magnetometer.misalignment_sigma_rad": 0.0,
        "magnetometer.soft_iron_sigma": 0.0, "magnetometer.hard_iron_sigma_nt": 0.0})
    rng = np.random.default_rng(1)
    h = rng.standard_normal((500, 3)) * 30000.0
    b = _source(scn).magnetometer(np.zeros(500), h, np.ones(500))
    np.testing.assert_allclose(b - h, np.broadcast_to(beta, h.shape), atol=1e-9)


def test_soft_iron_and_misalignment_follow_the_magcal_model():
    """``b = (I + D) A(q(phi)) H + beta`` with D symmetric (flight/nav/magcal.py), phi small."""
    d6 = [0.01, -0.02, 0.005, 0.003, -0.004, 0.002]
    phi = [0.01, 0.0, 0.0]
    scn = _orbit(only=("magnetometer",), errors={
        "magnetometer.soft_iron": d6, "magnetometer.misalignment_rad": phi,
        "magnetometer.misalignment_sigma_rad": 0.0, "magnetometer.soft_iron_sigma": 0.0,
        "magnetometer.hard_iron_sigma_nt": 0.0})
    h = np.array([[0.0, 30000.0, 0.0]])
    b = _source(scn).magnetometer(np.zeros(1), h, np.ones(1))[0]
    # a frame rotation by +0.01 rad about x takes y to (0, cos, -sin) (JPL, A = exp(-[phi x]))
    rot = np.array([0.0, math.cos(0.01), -math.sin(0.01)]) * 30000.0
    d = np.array([[0.01, 0.003, -0.004], [0.003, -0.02, 0.002], [-0.004, 0.002, 0.005]])
    np.testing.assert_allclose(b, rot + d @ rot, atol=1e-6)


def test_dipole_field_on_axis_and_broadside_and_sunlit_only():
    """Point dipole: 2 m mu0/(4 pi d^3) on the axis, -m mu0/(4 pi d^3) broadside (Jackson 5.56)."""
    m, d = 1e-3, 0.05
    mu0_4pi_nt = 1e-7 * 1e9
    on_axis = es.dipole_field_nt([m, 0, 0], [d, 0, 0])
    broad = es.dipole_field_nt([0, 0, m], [d, 0, 0])
    np.testing.assert_allclose(on_axis, [2 * mu0_4pi_nt * m / d**3, 0, 0], rtol=1e-12)
    np.testing.assert_allclose(broad, [0, 0, -mu0_4pi_nt * m / d**3], rtol=1e-12)
    scn = _orbit(only=("dipole",), errors={"dipole.offset_m": [d, 0.0, 0.0],
                                           "dipole.sunlit_dipole_am2": [m, 0.0, 0.0]})
    h = np.zeros((2, 3))
    b = _source(scn).magnetometer(np.array([100.0, 100.0]), h, np.array([1.0, 0.0]))
    np.testing.assert_allclose(b[0], on_axis, rtol=1e-12)
    np.testing.assert_array_equal(b[1], 0.0)  # in eclipse the array carries no current


# ------------------------------------------------------------ field model


def _ned_components(err_ecef, r_ecef):
    lat, lon, _ = frames.ecef_to_geodetic(r_ecef)
    m = np.array([frames.ned_to_ecef_matrix(a, o) for a, o in zip(lat, lon, strict=True)])
    return np.einsum("kji,kj->ki", m, err_ecef)  # M^T e


def test_wmm_uncertainty_sample_sigmas_match_noaa():
    """NED sample sigmas = WMM2025 technical report's 137 / 89 / 141 nT (X, Y, Z)."""
    scn = _orbit(only=("field_model",), errors={"field_model.correlation_time_s": 0.5})
    n = 40000
    rng = np.random.default_rng(3)
    u = rng.standard_normal((n, 3))
    r = 6.778e6 * u / np.linalg.norm(u, axis=1)[:, None]
    e = _source(scn).field_error_ecef(np.arange(n, dtype=float), r, MagneticModel.load())
    ned = _ned_components(e, r)
    # geocentric vs geodetic frames differ by <= 0.2 deg: a 0.3 % effect on the sigmas
    np.testing.assert_allclose(ned.std(axis=0), [137.0, 89.0, 141.0], rtol=0.03)
    np.testing.assert_allclose(ned.mean(axis=0), 0.0, atol=5.0)


def test_field_model_error_is_correlated_over_its_time_constant():
    tau = 300.0
    scn = _orbit(only=("field_model",), errors={"field_model.correlation_time_s": tau})
    n = 200000
    r = np.tile([6.778e6, 0.0, 0.0], (n, 1))  # on the equator at 0 E: NED = (z, y, -x) ECEF
    e = _source(scn).field_error_ecef(np.arange(n, dtype=float), r, MagneticModel.load())
    x = e[:, 2]  # north
    rho = np.corrcoef(x[:-300], x[300:])[0, 1]
    assert abs(rho - math.exp(-1.0)) < 0.06


@pytest.mark.parametrize("n", [1, 7, 256, 257, 3000])
def test_gauss_markov_blocks_are_the_sample_recursion(n):
    """The blocked evaluation equals x_k = phi x_{k-1} + w_k sample by sample (Gelb 1974,
    table 3.4-1), written here as the loop, on the same draws, across block boundaries."""
    dt, tau, sig = 0.05, 30.0, np.array([1.0, 2.0, 3.0])
    phi = math.exp(-dt / tau)
    rng = np.random.default_rng(5)
    w = rng.standard_normal((n, 3)) * (sig * math.sqrt(1.0 - phi * phi))
    x = rng.standard_normal(3) * sig
    ref = np.empty((n, 3))
    for k in range(n):
        x = phi * x + w[k]
        ref[k] = x
    got = es.gauss_markov(np.random.default_rng(5), n, 3, dt, sig, tau)
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-12)


def test_ring_current_is_dst_along_the_geomagnetic_axis_and_grows_to_storm():
    """Centred-dipole north pole of IGRF-13 at 2020.0: 80.59 N, 73.17 W (WHOI table of the
    DGRF/IGRF poles); it moves < 0.1 deg/yr, so WMM2025's is within 0.4 / 1 deg of it."""
    zm = es.geomagnetic_axis_ecef(MagneticModel.load())
    lat, lon = math.degrees(math.asin(zm[2])), math.degrees(math.atan2(zm[1], zm[0]))
    assert abs(lat - 80.59) < 0.4 and abs(lon + 73.17) < 1.0
    r = np.tile([6.778e6, 0.0, 0.0], (50, 1))  # equator: geomagnetic latitude < 12 deg
    mags = []
    for level in ("quiet", "moderate", "storm", "severe"):
        scn = _orbit(only=("external_field",), errors={"external_field.level": level})
        e = _source(scn).field_error_ecef(np.arange(50.0), r, MagneticModel.load())
        np.testing.assert_allclose(e, np.broadcast_to(es.STORM_LEVELS[level]["dst_nt"] * zm,
                                                      e.shape), atol=1e-9)
        # at auroral latitudes the field-aligned currents add their perturbation
        pole = np.tile(6.778e6 * zm, (2000, 1))
        ep = _source(scn).field_error_ecef(np.arange(2000.0), pole, MagneticModel.load())
        mags.append(float(np.sqrt(np.mean(np.sum((ep - es.STORM_LEVELS[level]["dst_nt"] * zm)
                                                  ** 2, axis=1)))))
    assert mags == sorted(mags) and mags[-1] > 10 * mags[0]


# ------------------------------------------------------------ sun sensor


def test_albedo_current_on_the_lit_side_by_the_stated_model():
    scn = _orbit(only=("sun_sensor",), errors={"sun_sensor.albedo": 0.3,
                                                "sun_sensor.misalignment_sigma_rad": 0.0})
    src = _source(scn)
    faces = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                      [0, 0, -1.0]])
    r = np.array([6.778e6, 0.0, 0.0])
    a = np.eye(3)  # body = GCRF: nadir is -x, the -x face looks at the Earth
    zeta = math.radians(40.0)
    sun = np.array([math.cos(zeta), math.sin(zeta), 0.0])
    cur = src.albedo_currents(faces, 0.1, r, sun, a)
    expect = 0.1 * 0.3 * (6378137.0 / 6.778e6) ** 2 * math.cos(zeta)
    np.testing.assert_allclose(cur, [0, expect, 0, 0, 0, 0], rtol=1e-12)
    night = src.albedo_currents(faces, 0.1, r, -sun, a)
    np.testing.assert_array_equal(night, 0.0)


def test_albedo_spoils_the_emulated_sun_sensor_on_the_day_side():
    """Albedo 0.3 lights the nadir face (~0.2 I0 here): the flight CSS fit without its albedo
    correction (pipeline.css_albedo = 0) flags the samples (SUN_SENSOR, INCONSISTENT);
    albedo 0 on the same run leaves them all valid."""
    from hil.world.sim import context

    def unusable(albedo):
        scn = _orbit(duration=300.0, only=("sun_sensor",), errors={
            "sun_sensor.albedo": albedo, "sun_sensor.misalignment_sigma_rad": 0.0},
            pipeline={"css_albedo": 0.0})
        ctx = context(scn)
        err = draw_errors(scn, np.random.default_rng(0))
        m = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(5, 0),
                    ctx.env)
        return (m.q_status != 0).mean()

    assert unusable(0.0) == 0.0
    assert unusable(0.3) > 0.5


# ------------------------------------------------------------ IMU


def _allan(x, dt, m):
    """Overlapping Allan deviation at cluster size m, from the integrated rate (IEEE Std 952-1997
    Annex C: sigma^2 = <(theta_{k+2m} - 2 theta_{k+m} + theta_k)^2> / (2 tau^2))."""
    theta = np.cumsum(x) * dt
    tau = m * dt
    d = theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]
    return math.sqrt(np.mean(d ** 2) / (2 * tau ** 2))


def test_bias_instability_allan_floor_is_the_datasheet_value():
    """Gauss-Markov sigma BI/0.618: its Allan deviation peaks at BI near 1.89 tau. The
    0.618 here is the closed-form peak of that Allan variance, computed by the test."""
    t = np.linspace(0.1, 20.0, 20001)
    peak_k = float(np.sqrt(np.max((2 * t - 3 + 4 * np.exp(-t) - np.exp(-2 * t)) / t**2)))
    bi = 8.0 * math.pi / 180 / 3600  # ADIS16470: 8 deg/h
    tau, dt = 50.0, 0.5
    x = es.gauss_markov(np.random.default_rng(11), 400000, 1, dt, bi / peak_k, tau)[:, 0]
    peak = max(_allan(x, dt, int(k * tau / dt)) for k in (1.7, 1.9, 2.1))
    assert abs(peak / bi - 1.0) < 0.04
    # and the emulation uses that same sigma for the datasheet value
    assert es._GM_ALLAN_PEAK == pytest.approx(peak_k, rel=1e-3)


def test_icm20948_grade_sets_datasheet_noise_density_in_truth_and_filter():
    scn = _orbit(only=("imu",), errors={"imu.bias_instability_scale": 0.0})
    dps = math.pi / 180
    for table in (scn["truth"]["process_noise"], scn["mekf"]["process_noise"]):
        assert table["gyro_rad_s_per_sqrt_hz"] == pytest.approx(0.015 * dps)
        assert table["accel_m_s2_per_sqrt_hz"] == pytest.approx(230e-6 * 9.80665)
    # the emulated gyro's white noise has that density: sigma = N / sqrt(dt)
    scn = _orbit(duration=600.0, only=("imu",), errors={"imu.bias_instability_scale": 0.0})
    from hil.world.sim import context

    ctx = context(scn)
    err = draw_errors(scn, np.random.default_rng(0))
    for k in err.values:
        err.values[k] = np.zeros_like(err.values[k])
    m = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(1, 0), ctx.env)
    resid = m.gyro_rad_s - ctx.truth.omega_body_rad_s
    np.testing.assert_allclose(resid.std(axis=0) * math.sqrt(1 / 20.0), 0.015 * dps, rtol=0.03)


def test_bias_instability_makes_the_gyro_bias_wander():
    """Two-minute means of the gyro residual (constant errors zero, after de-tumbling): white
    noise alone averages to N / sqrt(T); with the ICM-20948's assumed 10 deg/h instability the
    means wander by ~its Gauss-Markov sigma on top."""
    from hil.world.sim import context

    def drift(scale):
        scn = _orbit(duration=3600.0, only=("imu",), errors={"imu.bias_instability_scale": scale})
        ctx = context(scn)
        err = draw_errors(scn, np.random.default_rng(0))
        for k in err.values:
            err.values[k] = np.zeros_like(err.values[k])
        m = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(1, 0),
                    ctx.env)
        r = (m.gyro_rad_s - ctx.truth.omega_body_rad_s)[1200:]
        w = 20 * 120
        means = r[: len(r) // w * w].reshape(-1, w, 3).mean(axis=1)
        return means.std(axis=0).mean()

    white = 0.015 * math.pi / 180 / math.sqrt(120.0)
    assert drift(0.0) == pytest.approx(white, rel=0.35)
    assert drift(1.0) > 2.0 * drift(0.0)


def test_lever_arm_gives_the_centripetal_specific_force():
    lever = [0.03, -0.02, 0.01]
    raw = copy.deepcopy(ORBIT_RAW)
    raw["scenario"]["duration_s"] = 10.0
    raw["attitude"]["profile"] = "constant"
    for name in SOURCES:
        raw["errors"][name]["enabled"] = False
    raw["errors"]["imu"]["grade"] = "none"
    raw["errors"]["lever_arm"]["imu_offset_m"] = lever
    scn = scenario_from_mapping(raw, "lever")
    from hil.world.sim import context

    ctx = context(scn)
    f = _source(scn).specific_force(ctx.truth)
    w = np.radians(np.array(ORBIT_RAW["attitude"]["initial_rate_deg_s"]))
    expect = np.cross(w, np.cross(w, lever))  # constant rate: no tangential term
    np.testing.assert_allclose(f[5:-5], np.broadcast_to(expect, f[5:-5].shape), atol=1e-12)
    dr, dv = _source(scn).gps_lever(ctx.truth, np.array([0, 100]))
    np.testing.assert_allclose(np.linalg.norm(dr, axis=1), np.linalg.norm(lever), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(dv, axis=1),
                               np.linalg.norm(np.cross(w, lever)), rtol=1e-12)


# ------------------------------------------------------------ scenario


def test_paper_scenario_samples_unchanged_by_the_error_machinery():
    """All sources off: the same samples as with no [errors] table at all (streams 1-4 kept)."""
    scn = load_scenario("paper")
    from hil.world.sim import context

    ctx = context(scn)
    bare = copy.deepcopy(scn)
    del bare["errors"]
    err = draw_errors(scn, np.random.default_rng(0))
    a = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(1, 0))
    b = emulate(bare, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(1, 0))
    for x, y in ((a.gyro_rad_s, b.gyro_rad_s), (a.accel_m_s2, b.accel_m_s2),
                 (a.r_ecef_m, b.r_ecef_m), (a.q_meas, b.q_meas)):
        np.testing.assert_array_equal(x, y)
    assert not es.any_enabled(scn["errors"])


def test_orbit_scenario_is_three_orbits_with_eclipses_and_every_source_on():
    scn = load_scenario("orbit")
    a = scn["orbit"]["semi_major_axis_m"]
    period = 2 * math.pi * math.sqrt(a**3 / 3.986004418e14)
    assert scn["scenario"]["duration_s"] >= 3 * period
    e = scn["errors"]
    assert all(e[name]["enabled"] for name in SOURCES)
    assert e["imu"]["grade"] == "icm20948" and any(e["lever_arm"]["imu_offset_m"])
    f = scn["mekf"]["filter"]
    assert "b_q" not in f["blocks"] or "b_q" in f["consider"]  # never estimated (issue 20)


def test_consider_sigma_follows_the_sources_and_the_orbit_field():
    """The orbit scenario's consider blocks: the field magnitude is the harmonic RMS of the
    WMM2025 field along the scenario's first orbit; phi_mag and phi_css take the formula's
    sigmas over the scenario's sources without the field-model term, which db_field carries
    with the truth's own Gauss-Markov sigmas and correlation time (the white field-model noise
    then the auroral field's sigma); a changed source changes them, no source leaves none. With
    the common block b_q instead, b_q_rad is the formula's attitude sigma."""
    from hil.world.sim import context

    raw = copy.deepcopy(ORBIT_RAW)
    raw["scenario"]["duration_s"] = 5600.0
    scn = scenario_from_mapping(raw, "orbit-1")
    tr = context(scn).truth
    k = np.arange(0, len(tr.t_s), 200)  # every 10 s
    rot = np.array([frames.ecef_to_gcrf_matrix(tr.jd_tt0 + tr.t_s[i] / 86400.0,
                                               tr.jd_ut10 + tr.t_s[i] / 86400.0) for i in k])
    r_ecef = np.einsum("kji,kj->ki", rot, tr.r_eci_m[k])
    b = MagneticModel.load().field_ecef_batch(r_ecef, tr.year0)
    harmonic = 1.0 / math.sqrt(np.mean(1.0 / np.sum(b * b, axis=1)))
    assert abs(harmonic / scn["errors"]["consider"]["field_nt"] - 1.0) < 0.01
    init = scn["mekf"]["initial_sigma"]
    want = es.direction_bias_sigmas_rad(scn["errors"], harmonic, field_model=False)
    assert abs(init["mag_misalignment_rad"] / want["magnetometer"] - 1.0) < 0.01
    assert abs(init["sun_misalignment_rad"] / want["sun_sensor"] - 1.0) < 1e-12
    fm = scn["errors"]["field_model"]
    assert init["field_model_ned_nt"] == [137.0, 89.0, 141.0] == fm["sigma_ned_nt"]
    assert scn["mekf"]["filter"]["field_model_tau_s"] == fm["correlation_time_s"] == 300.0
    assert scn["pipeline"]["mag_model_sigma_nt"] == es.STORM_LEVELS["quiet"]["auroral_sigma_nt"]
    # the field-model term is the difference between the two formulas
    full = es.direction_bias_sigmas_rad(scn["errors"], harmonic)["magnetometer"]
    assert abs(full ** 2 - want["magnetometer"] ** 2
               - np.mean(np.square(fm["sigma_ned_nt"])) / harmonic ** 2) < 1e-12
    off = copy.deepcopy(raw)
    for name in SOURCES:
        off["errors"][name]["enabled"] = False
    o = scenario_from_mapping(off, "off")
    assert o["mekf"]["initial_sigma"]["mag_misalignment_rad"] == 0.0
    assert o["mekf"]["initial_sigma"]["sun_misalignment_rad"] == 0.0
    assert o["mekf"]["initial_sigma"]["field_model_ned_nt"] == [0.0, 0.0, 0.0]
    assert o["pipeline"]["mag_model_sigma_nt"] == 0.0
    two = copy.deepcopy(raw)
    two["errors"]["sun_sensor"]["misalignment_sigma_rad"] *= 2.0
    two["errors"]["field_model"]["scale"] = 2.0
    t = scenario_from_mapping(two, "2x")["mekf"]["initial_sigma"]
    assert t["sun_misalignment_rad"] == 2.0 * want["sun_sensor"]
    assert t["field_model_ned_nt"] == [274.0, 178.0, 282.0]
    assert t["mag_misalignment_rad"] == init["mag_misalignment_rad"]
    # the common block b_q, as before the per-sensor blocks
    common = copy.deepcopy(raw)
    f = common["mekf"]["filter"]
    f["blocks"] = ["b_q"] + [x for x in f["blocks"] if x not in ("phi_mag", "phi_css", "db_field")]
    f["consider"] = ["b_q"]
    c = scenario_from_mapping(common, "common")
    want_q = es.direction_bias_sigmas_rad(c["errors"], harmonic)["attitude"]
    assert abs(c["mekf"]["initial_sigma"]["b_q_rad"] / want_q - 1.0) < 0.01


def test_magnetometer_direction_bias_sigma_against_the_emulated_sensor():
    """direction_bias_sigmas_rad's magnetometer part against the emulation itself: the
    angle between the emulated calibrated reading (misalignment, residual hard and soft iron,
    sunlit dipole; no white noise) and the true field, over many runs' draws and random field
    directions of the stated magnitude, per tangent axis (RMS angle / sqrt 2)."""
    scn = _orbit(only=("magnetometer", "dipole"))
    field = 29700.0
    rng = np.random.default_rng(3)
    ang = []
    for run in range(300):
        src = _source(scn, run)
        u = rng.standard_normal((40, 3))
        h = field * u / np.linalg.norm(u, axis=1)[:, None]
        m = src.magnetometer(np.full(40, 1e4), h, np.ones(40))  # sunlit, torquers off
        c = np.sum(m * h, axis=1) / (np.linalg.norm(m, axis=1) * field)
        ang.append(np.arccos(np.clip(c, -1.0, 1.0)))
    per_axis = math.sqrt(np.mean(np.square(ang)) / 2.0)
    want = es.direction_bias_sigmas_rad(scn["errors"], field)["magnetometer"]
    assert abs(per_axis / want - 1.0) < 0.1, (per_axis, want)


def test_consider_follows_needs_a_consider_b_q():
    raw = copy.deepcopy(ORBIT_RAW)
    raw["mekf"]["filter"]["consider"] = []
    for b in ("phi_mag", "phi_css", "db_field"):
        raw["mekf"]["filter"]["blocks"].remove(b)
    with pytest.raises(ConfigError) as ei:
        scenario_from_mapping(raw, "my-orbit.toml")
    assert "errors.consider.filter_follows" in str(ei.value) and "my-orbit.toml" in str(ei.value)


@pytest.mark.parametrize("table,key,value,fragment", [
    ("dipole", "offest_m", [0.1, 0, 0], "errors.dipole.offest_m"),
    ("external_field", "level", "hurricane", "errors.external_field.level"),
    ("imu", "grade", "mpu6050", "errors.imu.grade"),
    ("sun_sensor", "albedo", 1.5, "errors.sun_sensor.albedo"),
    ("magnetometer", "soft_iron", [0.0] * 5, "errors.magnetometer.soft_iron"),
])
def test_bad_error_key_names_the_key_and_the_file(table, key, value, fragment):
    raw = copy.deepcopy(ORBIT_RAW)
    raw["errors"][table][key] = value
    with pytest.raises(ConfigError) as ei:
        scenario_from_mapping(raw, "my-orbit.toml")
    assert fragment in str(ei.value) and "my-orbit.toml" in str(ei.value)


def test_magnetometer_sources_need_the_pipeline_mode():
    raw = copy.deepcopy(PAPER_RAW)
    raw["errors"] = {"imu": {"grade": "icm20948"}, "magnetometer": {"enabled": True}}
    with pytest.raises(ConfigError, match="scenario.quaternion_mode"):
        scenario_from_mapping(raw, "p.toml")


# ------------------------------------------------------------ Monte Carlo smoke


def test_orbit_montecarlo_smoke_reports_sunlight_and_eclipse(tmp_path, monkeypatch):
    """A short campaign across an eclipse entry: the CLI writes orbit.md / orbit.json."""
    import hil.world.scenario
    from hil.cli import main

    raw = copy.deepcopy(ORBIT_RAW)
    raw["scenario"]["duration_s"] = 300.0
    raw["orbit"]["true_anomaly_deg"] = 145.0  # the eclipse begins ~150 s in
    scn = scenario_from_mapping(raw, "short-orbit")
    monkeypatch.setattr(hil.world.scenario, "load_scenario", lambda name: scn)
    assert main(["montecarlo", "--scenario", "short-orbit", "--runs", "2", "--workers", "1",
                 "--out", str(tmp_path / "mc")]) == 0
    js = json.loads((tmp_path / "mc" / "orbit.json").read_text())["campaign"]
    assert 0.1 < js["eclipse_fraction"] < 0.9
    for part in ("overall", "sunlight", "eclipse"):
        assert len(js["attitude_rms_deg"][part]) == 3
    assert (tmp_path / "mc" / "attitude_orbit.png").stat().st_size > 10000
    assert "eclipse" in (tmp_path / "mc" / "orbit.md").read_text()


def test_app_world_magnetometer_carries_the_hard_iron(tmp_path):
    """The App's emulated world (hil.loop.emulation.OrbitWorld) applies the same sources."""
    from hil.loop.emulation import OrbitWorld, vehicle_config

    beta = [400.0, 0.0, -250.0]
    scn = _orbit(duration=20.0, only=("magnetometer",), errors={
        "magnetometer.hard_iron_nt": beta, "magnetometer.hard_iron_sigma_nt": 0.0,
        "magnetometer.misalignment_sigma_rad": 0.0, "magnetometer.soft_iron_sigma": 0.0})
    w = OrbitWorld(scn, vehicle_config(scn, tmp_path))
    resid = w.mag_nt - w.b_body_true_nt
    n = len(resid)
    np.testing.assert_allclose(resid.mean(axis=0), beta, atol=5 * 100.0 / math.sqrt(n))


def test_budget_variant_adds_one_group_to_the_imu_baseline():
    from hil.analysis.orbit_report import GROUPS, _variant

    scn = _variant(ORBIT_RAW, GROUPS["earth_albedo"][1], 60.0, ["imu"] + GROUPS["earth_albedo"][0])
    e = scn["errors"]
    assert [n for n in SOURCES if e[n]["enabled"]] == ["sun_sensor"]
    assert e["sun_sensor"]["albedo"] == 0.3 and e["sun_sensor"]["misalignment_sigma_rad"] == 0.0
    assert e["imu"]["grade"] == "icm20948" and not any(e["lever_arm"]["imu_offset_m"])
    assert scn["scenario"]["duration_s"] == 60.0
