"""flight.nav.attitude_measurement: the derived quaternion from magnetometer + gravity or sun.

The magnetic field comes from a tilted centred dipole written here (an
independent physical model, so the builder is tested whatever the state of
flight.env.wmm); one test uses the real flight.env.wmm.MagneticModel when present.
Truth attitudes are drawn here; body vectors are synthesised from them with
the frames' checked API. References: exact geometry, the accelerometer sign
of a level IMU (physics), chi-square NEES.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from flight import config
from flight.math import frames, quat
from flight.nav.attitude_measurement import SCHEMA, AttitudeMeasurement, MeasStatus
from flight.env.sun import CoarseSunSensor, illumination, sun_position_gcrf_m
from tests.alloc import measure

JD_TT = 2461000.5 + 0.3  # 2025-11-19
JD_UT1 = JD_TT - 69.184 / 86400.0
YEAR = 2025.88
G = 9.80665


class DipoleModel:
    """Tilted centred dipole, B = (B0 R^3/r^3) (3 (m.r_hat) r_hat - m) nT, in ECEF.

    Implements the MagneticModel.field_ecef protocol; ``status`` is what it returns.
    """

    def __init__(self, b0_nt=30000.0, status=0):
        tilt = math.radians(9.4)
        self.m = -np.array([math.sin(tilt) * math.cos(math.radians(-72.0)),
                            math.sin(tilt) * math.sin(math.radians(-72.0)), math.cos(tilt)])
        self.b0 = b0_nt
        self.status = status

    def field_ecef(self, r_ecef_m, year, b_ecef_out, b_ned_out=None):
        r = np.asarray(r_ecef_m, dtype=float)
        rn = np.linalg.norm(r)
        rh = r / rn
        b = self.b0 * (frames.WGS84_A_M / rn) ** 3 * (3.0 * (self.m @ rh) * rh - self.m)
        b_ecef_out[:] = b
        if b_ned_out is not None:
            lat, lon, _ = frames.ecef_to_geodetic(r)
            b_ned_out[:] = frames.ned_to_ecef_matrix(lat, lon).T @ b
        return self.status


def _geo(lat_deg, lon_deg, h_m):
    return frames.geodetic_to_ecef(math.radians(lat_deg), math.radians(lon_deg), h_m)


def _truth_vectors(q_ned, r_ecef, model):
    b_ecef = np.zeros(3)
    b_ned = np.zeros(3)
    model.field_ecef(r_ecef, YEAR, b_ecef, b_ned)
    return quat.rotate(q_ned, b_ned), quat.rotate(q_ned, np.array([0.0, 0.0, -G]))


def _a_gcrf_to_ned(r_ecef):
    lat, lon, _ = frames.ecef_to_geodetic(r_ecef)
    n = frames.ned_to_ecef_matrix(lat, lon)
    m = frames.ecef_to_gcrf_matrix(JD_TT, JD_UT1)
    return (m @ n).T


def _gravity_builder(model=None, **kw):
    b = AttitudeMeasurement(model or DipoleModel(), "gravity", **kw)
    return b


def _fill_accel(builder, f_body, t_end=10.0, n=20, dt=0.01, noise=None, rng=None):
    for k in range(n):
        f = f_body if noise is None else f_body + rng.normal(scale=noise, size=3)
        builder.push_accel(t_end - (n - 1 - k) * dt, f)


unit_quats = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(4))).filter(
    lambda t: np.linalg.norm(t) > 1e-2).map(lambda t: np.array(t) / np.linalg.norm(t))


# ---------------------------------------------------------------- gravity (ground)


def test_level_imu_reads_minus_g_on_z_and_gives_identity():
    """Physics: a level IMU with z down reads f_z = -1 g (specific force points up)."""
    r = _geo(48.1, 11.6, 520.0)
    model = DipoleModel()
    b_body, _ = _truth_vectors(quat.identity(), r, model)
    bld = _gravity_builder(model)
    _fill_accel(bld, np.array([0.0, 0.0, -G]))
    q_ned, q_gcrf, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, 10.0, q_ned, q_gcrf, p) == MeasStatus.OK
    assert quat.angle_between(q_ned, quat.identity()) < 1e-9
    # with the wrong sign (+g on z) the result is upside down, not level
    _fill_accel(bld, np.array([0.0, 0.0, +G]))
    bld.solver.max_mismatch_rad = math.inf
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, 10.0, q_ned, q_gcrf, p) == MeasStatus.OK
    assert quat.angle_between(q_ned, quat.identity()) > math.radians(90.0)


@settings(max_examples=60, deadline=None)
@given(unit_quats, st.floats(-70.0, 70.0), st.floats(-180.0, 180.0))
def test_noiseless_gravity_recovers_ned_and_gcrf_attitude(q_true, lat, lon):
    r = _geo(lat, lon, 300.0)
    model = DipoleModel()
    b_body, f_body = _truth_vectors(q_true, r, model)
    bld = _gravity_builder(model)
    _fill_accel(bld, f_body)
    q_ned, q_gcrf, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    st_ = bld.build(b_body, r, JD_TT, JD_UT1, YEAR, 10.0, q_ned, q_gcrf, p)
    if st_ == MeasStatus.DEGENERATE:  # field nearly vertical (near the dip poles)
        return
    assert st_ == MeasStatus.OK
    assert quat.angle_between(q_ned, q_true) < 1e-9
    # independent check of the inertial quaternion: A(q_gcrf) = A(q_ned) A_gcrf->ned
    a_expect = quat.to_dcm(q_true) @ _a_gcrf_to_ned(r)
    assert np.abs(quat.to_dcm(q_gcrf) - a_expect).max() < 1e-9
    assert np.all(np.linalg.eigvalsh(p) > 0)


def test_noisy_gravity_nees_consistent():
    rng = np.random.default_rng(9)
    model = DipoleModel()
    bld = _gravity_builder(model, mag_sigma_nt=100.0, mag_model_sigma_nt=0.0,
                           gravity={"sigma_m_s2": 0.08})
    total, n = 0.0, 0
    q_ned, q_gcrf, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    for _ in range(2000):
        q_true = quat.normalize(rng.normal(size=4))
        r = _geo(rng.uniform(-60, 60), rng.uniform(-180, 180), 100.0)
        b_body, f_body = _truth_vectors(q_true, r, model)
        b_meas = b_body + rng.normal(scale=100.0, size=3)
        bias = rng.normal(scale=0.08, size=3)  # the window-mean error the sigma describes
        _fill_accel(bld, f_body + bias, noise=1e-4, rng=rng)
        if bld.build(b_meas, r, JD_TT, JD_UT1, YEAR, 10.0, q_ned, q_gcrf, p) != MeasStatus.OK:
            continue
        e = quat.to_rotvec(quat.multiply(q_true, quat.conjugate(q_ned)))
        total += e @ np.linalg.solve(p, e)
        n += 1
    assert n > 1800
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n)
    assert lo <= total <= hi, total / n


@pytest.mark.parametrize("case,expected", [
    ("not_full", MeasStatus.GRAVITY_NO_DATA),
    ("stale", MeasStatus.GRAVITY_NO_DATA),
    ("gap", MeasStatus.GRAVITY_NO_DATA),
    ("free_fall", MeasStatus.GRAVITY_NOT_1G),
    ("accelerating", MeasStatus.GRAVITY_NOT_1G),
    ("shaking", MeasStatus.GRAVITY_NOT_STEADY),
    ("nan_accel", MeasStatus.GRAVITY_NOT_1G),
])
def test_gravity_validity_statuses(case, expected):
    r = _geo(10.0, 20.0, 0.0)
    model = DipoleModel()
    b_body, f_body = _truth_vectors(quat.identity(), r, model)
    bld = _gravity_builder(model)
    t_now = 10.0
    if case == "not_full":
        _fill_accel(bld, f_body, n=5)
    elif case == "stale":
        _fill_accel(bld, f_body, t_end=9.0)
    elif case == "gap":
        _fill_accel(bld, f_body, dt=0.1)  # 1.9 s span > window_max_s
    elif case == "free_fall":
        _fill_accel(bld, np.array([0.01, -0.02, 0.005]))  # in orbit: ~0 g
    elif case == "accelerating":
        _fill_accel(bld, f_body * 1.05)
    elif case == "shaking":
        for k in range(20):
            bld.push_accel(t_now - (19 - k) * 0.01, f_body + (0.4 if k % 2 else -0.4) *
                           np.array([1.0, 0.0, 0.0]))
    elif case == "nan_accel":
        _fill_accel(bld, f_body)
        bld.push_accel(t_now, np.array([np.nan, 0.0, 0.0]))
    q1, q2, p = np.full(4, 3.0), np.full(4, 3.0), np.full((3, 3), 3.0)
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, t_now, q1, q2, p) == expected
    assert np.all(q1 == 3.0) and np.all(q2 == 3.0) and np.all(p == 3.0)


@pytest.mark.parametrize("lag_s,expected", [(0.03, MeasStatus.OK), (0.19, MeasStatus.OK),
                                             (0.25, MeasStatus.GRAVITY_NO_DATA)])
def test_gravity_window_newer_than_a_slow_magnetometer(lag_s, expected):
    """A magnetometer slower than the IMU (20 Hz DroneCAN, AK09916 at 10..50 Hz) is older
    than the newest accelerometer samples: within max_age_s (0.2 s) the window still gives
    gravity, and the TRIAD attitude is the truth (identity) to the noise-free vectors."""
    r = _geo(10.0, 20.0, 0.0)
    model = DipoleModel()
    b_body, f_body = _truth_vectors(quat.identity(), r, model)
    bld = _gravity_builder(model)
    t_mag = 10.0
    _fill_accel(bld, f_body, t_end=t_mag + lag_s)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, t_mag, q1, q2, p) == expected
    if expected == MeasStatus.OK:
        assert abs(q1 @ quat.identity()) > 1 - 1e-9


@pytest.mark.parametrize("what,expected", [
    ("mag_nan", MeasStatus.MAG_INVALID), ("mag_zero", MeasStatus.MAG_INVALID),
    ("pos_nan", MeasStatus.POSITION_INVALID), ("pos_centre", MeasStatus.POSITION_INVALID),
    ("time_nan", MeasStatus.TIME_INVALID), ("model_flag", MeasStatus.MAG_MODEL),
    ("degenerate", MeasStatus.DEGENERATE), ("inconsistent", MeasStatus.INCONSISTENT),
])
def test_input_statuses(what, expected):
    r = _geo(10.0, 20.0, 0.0)
    model = DipoleModel(status=4 if what == "model_flag" else 0)
    b_body, f_body = _truth_vectors(quat.identity(), r, model)
    bld = _gravity_builder(model)
    _fill_accel(bld, f_body)
    jd = JD_TT
    if what == "mag_nan":
        b_body = np.array([np.nan, 1.0, 1.0])
    elif what == "mag_zero":
        b_body = np.zeros(3)
    elif what == "pos_nan":
        r = np.array([np.nan, 0.0, 0.0])
    elif what == "pos_centre":
        r = np.array([10.0, 0.0, 0.0])
    elif what == "time_nan":
        jd = math.nan
    elif what == "degenerate":
        b_body = f_body * 1000.0  # magnetometer parallel to gravity
    elif what == "inconsistent":
        b_body = quat.rotate(quat.from_rotvec([0.0, 0.5, 0.0]), b_body)  # dip off by 29 deg
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r, jd, JD_UT1, YEAR, 10.0, q1, q2, p) == expected


def test_model_status_bits_can_be_accepted():
    r = _geo(10.0, 20.0, 0.0)
    model = DipoleModel(status=4)
    b_body, f_body = _truth_vectors(quat.identity(), r, model)
    bld = _gravity_builder(model, accept_model_status=4)
    _fill_accel(bld, f_body)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, 10.0, q1, q2, p) == MeasStatus.OK
    assert bld.model_status == 4


# ---------------------------------------------------------------- sun (orbit)


def _css():
    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                        [1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], dtype=float)
    return CoarseSunSensor(normals, np.full(10, 0.3), np.full(10, 0.003)), \
        normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _sunlit_orbit_point():
    """A 400 km point on the day side (sub-solar longitude) in ECEF."""
    s = sun_position_gcrf_m(JD_TT)
    r_gcrf = (frames.WGS84_A_M + 400e3) * s / np.linalg.norm(s)
    m = frames.ecef_to_gcrf_matrix(JD_TT, JD_UT1)
    return m.T @ r_gcrf, s


@settings(max_examples=40, deadline=None)
@given(unit_quats)
def test_noiseless_sun_recovers_attitude(q_true):
    css, normals = _css()
    r_ecef, r_sun = _sunlit_orbit_point()
    model = DipoleModel()
    b_body, _ = _truth_vectors(q_true, r_ecef, model)
    a_g2n = _a_gcrf_to_ned(r_ecef)
    r_gcrf = frames.ecef_to_gcrf_matrix(JD_TT, JD_UT1) @ r_ecef
    s_ned = a_g2n @ (r_sun - r_gcrf)
    s_body = quat.rotate(q_true, s_ned / np.linalg.norm(s_ned))
    currents = 0.3 * np.maximum(0.0, normals @ s_body)
    bld = AttitudeMeasurement(model, "sun", css=css)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    st_ = bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, currents_a=currents)
    if st_ in (MeasStatus.SUN_SENSOR, MeasStatus.DEGENERATE):
        return  # fewer than 3 lit panels, or sun along the field
    assert st_ == MeasStatus.OK
    assert quat.angle_between(q1, q_true) < 1e-9
    assert np.abs(quat.to_dcm(q2) - quat.to_dcm(q_true) @ a_g2n).max() < 1e-9


def test_sun_source_in_eclipse_and_without_currents():
    css, normals = _css()
    r_ecef, r_sun = _sunlit_orbit_point()
    night = -r_ecef  # antipode: in the Earth's shadow
    assert illumination(frames.ecef_to_gcrf_matrix(JD_TT, JD_UT1) @ night, r_sun) == 0.0
    model = DipoleModel()
    b_body, _ = _truth_vectors(quat.identity(), night, model)
    bld = AttitudeMeasurement(model, "sun", css=css)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    cur = np.full(10, 0.1)
    assert bld.build(b_body, night, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, cur) == \
        MeasStatus.SUN_ECLIPSE
    assert bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, None) == \
        MeasStatus.NO_SUN_DATA
    assert bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, np.zeros(10)) == \
        MeasStatus.SUN_SENSOR


def _albedo_currents(normals, q_true, r_ecef, r_sun, albedo):
    """Sun plus Earth-albedo currents (I0 = 0.3 A): the uniform Lambertian Earth lit at the
    sub-satellite solar zenith angle, plate-to-sphere view factor (Bhanderi and Bak 2005, first
    order), written here from the formula: I0 [max(0, n.s) + a (R_E/r)^2 cos(zeta) max(0, n.e)]."""
    m = frames.ecef_to_gcrf_matrix(JD_TT, JD_UT1)
    r_gcrf = m @ r_ecef
    a_g2n = _a_gcrf_to_ned(r_ecef)
    u = r_sun - r_gcrf
    s_body = quat.rotate(q_true, a_g2n @ (u / np.linalg.norm(u)))
    e_body = quat.rotate(q_true, a_g2n @ (-r_gcrf / np.linalg.norm(r_gcrf)))
    r = np.linalg.norm(r_gcrf)
    cos_zeta = max(0.0, float(r_gcrf @ r_sun) / (r * np.linalg.norm(r_sun)))
    k = albedo * (6378137.0 / r) ** 2 * cos_zeta
    return 0.3 * (np.maximum(0.0, normals @ s_body) + k * np.maximum(0.0, normals @ e_body))


def _day_point(lat_offset_deg):
    """A 400 km day-side point ``lat_offset_deg`` from the sub-solar point (ECEF) and the Sun."""
    r_ecef, r_sun = _sunlit_orbit_point()
    axis = np.cross(r_ecef, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    rot = quat.to_dcm(quat.from_rotvec(np.radians(lat_offset_deg) * axis))
    return rot.T @ r_ecef, r_sun


@settings(max_examples=40, deadline=None)
@given(unit_quats, st.floats(0.0, 60.0))
def test_albedo_corrected_sun_recovers_attitude(q_true, offset_deg):
    """Noiseless currents with albedo 0.3: the corrected fit converges to the true attitude
    (error shrinks ~albedo (R_E/r)^2 per pass: 10 passes reach < 1e-4 rad) or is refused,
    never wrong; the uncorrected fit of the same currents is off."""
    css, normals = _css()
    r_ecef, r_sun = _day_point(offset_deg)
    model = DipoleModel()
    b_body, _ = _truth_vectors(q_true, r_ecef, model)
    cur = _albedo_currents(normals, q_true, r_ecef, r_sun, 0.3)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    bld = AttitudeMeasurement(model, "sun", css=css, max_mismatch_deg=10.0,
                              sun={"albedo": 0.3, "albedo_sigma": 0.0, "albedo_iterations": 10})
    st_ = bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, currents_a=cur)
    if st_ in (MeasStatus.SUN_SENSOR, MeasStatus.DEGENERATE, MeasStatus.INCONSISTENT):
        return  # refused (too few panels, sun along the field, no consistent fit): never wrong
    assert st_ == MeasStatus.OK
    assert bld.albedo_k > 0.0
    assert quat.angle_between(q1, q_true) < 1e-4
    raw = AttitudeMeasurement(model, "sun", css=css, max_mismatch_deg=90.0)
    if raw.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, cur) == MeasStatus.OK:
        assert quat.angle_between(q1, q_true) > 1e-3  # the albedo biases the plain fit


def test_albedo_sigma_covers_an_albedo_mismatch():
    """The true albedo 0.1 off the assumed one: the error is covered by the quadrature sigma
    (albedo_sigma 0.1); without that term the builder refuses the sample (its panel residual
    check) or is overconfident."""
    css, normals = _css()
    model = DipoleModel()
    rng = np.random.default_rng(3)
    z_with, z_without = [], []
    for _ in range(120):
        q_true = quat.normalize(rng.standard_normal(4))
        r_ecef, r_sun = _day_point(float(rng.uniform(0.0, 40.0)))
        b_body, _ = _truth_vectors(q_true, r_ecef, model)
        cur = _albedo_currents(normals, q_true, r_ecef, r_sun, 0.4)
        out = []
        for sig in (0.1, 0.0):
            bld = AttitudeMeasurement(model, "sun", css=css, mag_sigma_nt=1.0,
                                      mag_model_sigma_nt=0.0,
                                      sun={"albedo": 0.3, "albedo_sigma": sig})
            q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
            if bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 0.0, q1, q2, p, cur) != \
                    MeasStatus.OK:
                out.append(math.inf)  # refused
                continue
            d = quat.multiply(q1, quat.conjugate(q_true))
            e = 2.0 * d[:3] * np.sign(d[3])
            out.append(float(e @ np.linalg.solve(p, e)))
        if math.isfinite(out[0]):
            z_with.append(out[0])
            z_without.append(out[1])
    assert len(z_with) > 20
    # NEES of a 3-dof error: mean 3 if honest; the isotropic sun sigma is an upper bound
    assert np.mean(z_with) < 3.0 * 1.5
    bad = np.array(z_without) > chi2.ppf(0.99, 3)  # refused (inf) or overconfident
    assert bad.mean() > 0.5


# ---------------------------------------------------------------- config, allocation


def test_from_config_validation():
    cfg = config.validate({"second_vector": "gravity", "method": "classic"}, SCHEMA,
                          "vehicle.toml", "attitude_measurement.")
    bld = AttitudeMeasurement.from_config(cfg, model=DipoleModel())
    assert not bld.solver.optimized and not bld.use_sun
    with pytest.raises(config.ConfigError, match="attitude_measurement.second_vector"):
        config.validate({"second_vector": "stars"}, SCHEMA, "v.toml", "attitude_measurement.")
    cfg = config.validate({"second_vector": "sun"}, SCHEMA, "v.toml", "attitude_measurement.")
    with pytest.raises(config.ConfigError, match="sun.css.normals_body"):
        AttitudeMeasurement.from_config(cfg, model=DipoleModel(), source="v.toml")
    _, normals = _css()
    cfg = config.validate({"second_vector": "sun", "sun": {"css": {
        "normals_body": normals.reshape(-1).tolist(), "full_sun_current_a": [0.3] * 10,
        "current_noise_a": [0.003] * 10}}}, SCHEMA, "v.toml", "attitude_measurement.")
    assert AttitudeMeasurement.from_config(cfg, model=DipoleModel()).use_sun


class _PreallocatedDipole(DipoleModel):
    """Allocation-free stand-in (fixed answer) so the allocation test measures the builder."""

    def __init__(self, r):
        super().__init__()
        self._e, self._n = np.zeros(3), np.zeros(3)
        DipoleModel.field_ecef(self, r, YEAR, self._e, self._n)

    def field_ecef(self, r_ecef_m, year, b_ecef_out, b_ned_out=None):
        b_ecef_out[0], b_ecef_out[1], b_ecef_out[2] = self._e[0], self._e[1], self._e[2]
        b_ned_out[0], b_ned_out[1], b_ned_out[2] = self._n[0], self._n[1], self._n[2]
        return 0


@pytest.mark.parametrize("source", ["gravity", "sun", "sun_albedo"])
def test_build_allocates_nothing(source):
    css, normals = _css()
    sun = source.startswith("sun")
    r_ecef, r_sun = _sunlit_orbit_point() if sun else (_geo(45, 7, 200.0), None)
    model = _PreallocatedDipole(r_ecef)
    q_true = quat.normalize(np.array([0.1, -0.3, 0.2, 0.9]))
    b_body, f_body = _truth_vectors(q_true, r_ecef, model)
    bld = AttitudeMeasurement(model, "sun" if sun else source, css=css,
                              sun={"albedo": 0.3} if source == "sun_albedo" else None)
    cur = None
    if sun:
        cur = _albedo_currents(normals, q_true, r_ecef, r_sun,
                               0.3 if source == "sun_albedo" else 0.0)
    else:
        _fill_accel(bld, f_body)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 10.0, q1, q2, p, cur) == MeasStatus.OK
    net, peak = measure(lambda: bld.build(b_body, r_ecef, JD_TT, JD_UT1, YEAR, 10.0, q1, q2, p,
                                          cur), 500)
    assert net <= 64
    assert peak <= 4000


# ---------------------------------------------------------------- with the real WMM


def test_with_flight_wmm_model():
    wmm = pytest.importorskip("flight.env.wmm", reason="flight.env.wmm (issue: WMM2025 evaluator) is "
                              "not in the tree yet; the builder is tested with a dipole above")
    model = wmm.MagneticModel.load()
    r = _geo(48.1, 11.6, 520.0)
    q_true = quat.normalize(np.array([0.2, 0.1, -0.4, 0.8]))
    b_body, f_body = _truth_vectors(q_true, r, model)
    bld = AttitudeMeasurement(model, "gravity")
    _fill_accel(bld, f_body)
    q1, q2, p = np.zeros(4), np.zeros(4), np.zeros((3, 3))
    assert bld.build(b_body, r, JD_TT, JD_UT1, YEAR, 10.0, q1, q2, p) == MeasStatus.OK
    assert quat.angle_between(q1, q_true) < 1e-9
