"""Attitude through eclipse (issue 20): the update schedule, the state set per source,
the gyro bias random walk.

Independent references: the eclipse transitions are written out by hand; the
model field is checked against the batch WMM and the frame matrix of
``flight.math.frames`` (another code path than the builder's); the attitude sigma
without updates against the angle random walk ``q_g sqrt(T)``; the NEES
interval is the chi-square(3) quantile (scipy); the bias random walk's variance
against ``q_b T``.
"""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest
from scipy.stats import chi2

from flight.nav.attitude_measurement import MeasStatus
from flight.nav.attitude_schedule import Action, AttitudeSchedule, Transition
from flight.config import ConfigError
from flight.nav.mekf import Mekf
from flight.nav.mekf_config import config_from_mapping
from hil.world import sim
from hil.world.scenario import SCENARIO_DIR, scenario_from_mapping
from hil.world.sensors import draw_errors, emulate, run_seed_sequence
from tests.alloc import measure

S = MeasStatus


def _raw(duration, mode="pipeline", **filter_keys):
    raw = tomllib.loads((SCENARIO_DIR / "paper.toml").read_text())
    raw["scenario"].update(duration_s=duration, quaternion_mode=mode)
    f = raw["mekf"]["filter"]
    if mode == "pipeline":
        f["blocks"] = [b for b in f["blocks"] if b != "b_q"]
        f["attitude_source"] = "vectors"
    f.update(filter_keys)
    return raw


# ------------------------------------------------------------------ the schedule

def test_eclipse_transitions_from_builder_statuses():
    sched = AttitudeSchedule("magnetometer")
    seq = [S.OK, S.MAG_INVALID, S.SUN_ECLIPSE, S.SUN_ECLIPSE, S.MAG_INVALID, S.POSITION_INVALID,
           S.SUN_ECLIPSE, S.SUN_SENSOR, S.OK, S.SUN_ECLIPSE, S.DEGENERATE]
    want = [0, 0, 1, 0, 0, 0, 0, 2, 0, 1, 2]  # written out: entry 1, exit 2
    got = [sched.step(st, float(i)) for i, st in enumerate(seq)]
    assert got == want
    assert (sched.entries, sched.exits, sched.entry_t_s) == (2, 2, 9.0)
    assert [sched.action(st) for st in (S.OK, S.SUN_ECLIPSE, S.SUN_SENSOR, S.MAG_INVALID)] == \
        [Action.QUATERNION, Action.MAGNETOMETER, Action.NONE, Action.NONE]
    assert AttitudeSchedule("none").action(S.SUN_ECLIPSE) == Action.NONE
    assert Transition.NONE == 0
    with pytest.raises(ValueError, match="eclipse_attitude"):
        AttitudeSchedule("sun")


def test_builder_gives_the_model_field_of_an_eclipse_sample():
    """In eclipse the builder has evaluated the field model: its GCRF field is the batch WMM
    at that point rotated by the frame matrix, its sigma the TRIAD magnetometer sigma."""
    from flight.math import frames
    from flight.nav.attitude_measurement import AttitudeMeasurement
    from flight.env.sun import CoarseSunSensor, sun_position_gcrf_m
    from flight.math.timesys import Epoch
    from flight.env.wmm import MagneticModel

    model = MagneticModel.load()
    faces = np.vstack([np.eye(3), -np.eye(3)])
    meas = AttitudeMeasurement(model, "sun", css=CoarseSunSensor(faces, [0.1] * 6, [1e-3] * 6),
                               mag_sigma_nt=100.0, mag_model_sigma_nt=150.0)
    ep = Epoch.from_iso("2025-06-01T00:00:00Z")
    jd_tt, jd_ut1, year = ep.jd_tt(), ep.jd_ut1(0.0), ep.decimal_year()
    r_sun = sun_position_gcrf_m(jd_tt)
    r_gcrf = -r_sun / np.linalg.norm(r_sun) * 6.778e6  # behind the Earth: umbra
    m = frames.ecef_to_gcrf_matrix(jd_tt, jd_ut1)
    r_ecef = m.T @ r_gcrf
    out = np.zeros(3)
    assert math.isnan(meas.field_direction_gcrf(out))  # nothing built yet
    st = meas.build(np.array([2e4, 0.0, 1e4]), r_ecef, jd_tt, jd_ut1, year, 0.0, np.zeros(4),
                    np.zeros(4), np.zeros((3, 3)), np.zeros(6))
    assert st == S.SUN_ECLIPSE
    sig = meas.field_direction_gcrf(out)
    ref = m @ model.field_ecef_batch(r_ecef[None, :], year)[0]
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-6)
    assert sig == pytest.approx(math.hypot(100.0, 150.0) / np.linalg.norm(ref), rel=1e-12)
    bad = meas.build(np.array([np.nan, 0.0, 0.0]), r_ecef, jd_tt, jd_ut1, year, 0.0,
                     np.zeros(4), np.zeros(4), np.zeros((3, 3)), np.zeros(6))
    assert bad == S.MAG_INVALID and math.isnan(meas.field_direction_gcrf(out))


# ------------------------------------------------------------------ synthetic eclipse, hil.world.sim

ECL = (60.0, 660.0)  # the synthetic eclipse: the builder's statuses forced to SUN_ECLIPSE
GYRO_ICM20948 = math.radians(0.015)
"""Rate noise density of the ICM-20948, 0.015 deg/s/sqrt(Hz) (TDK InvenSense datasheet
DS-000189, table 1), in rad/s/sqrt(Hz): a real MEMS gyro, 67x quieter than the paper's
Table 1 value (docs/mekf.md "Attitude in eclipse" for what the paper's value does)."""


def _eclipse_run(eclipse_attitude):
    raw = _raw(720.0, eclipse_attitude=eclipse_attitude)
    raw["mekf"]["process_noise"]["gyro_rad_s_per_sqrt_hz"] = GYRO_ICM20948  # truth: the same
    scn = scenario_from_mapping(raw, "synthetic")
    ctx = sim.context(scn)
    ss = run_seed_sequence(scn["scenario"]["seed"], 0)
    err = draw_errors(scn, np.random.default_rng(ss.spawn(1)[0]))
    meas = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err,
                   run_seed_sequence(scn["scenario"]["seed"], 0), ctx.env)
    tq = ctx.truth.t_s[meas.quat_k]
    assert np.all(meas.q_status == 0)  # the paper orbit is sunlit here
    meas.q_status[(tq >= ECL[0]) & (tq < ECL[1])] = int(S.SUN_ECLIPSE)
    return sim.simulate(scn, 0, errors=err, meas=meas)


@pytest.fixture(scope="module")
def eclipse_runs():
    return {m: _eclipse_run(m) for m in ("none", "magnetometer")}


def test_eclipse_entry_and_exit_are_seen_once(eclipse_runs):
    for res in eclipse_runs.values():
        e = res.counts["eclipse"]
        assert e["entries_s"] == [pytest.approx(ECL[0])]
        assert e["exits_s"] == [pytest.approx(ECL[1])]
    n_ecl = round((ECL[1] - ECL[0]) * 5.0)
    assert eclipse_runs["magnetometer"].counts["eclipse"]["vector_updates"] == n_ecl
    assert eclipse_runs["none"].counts["eclipse"]["vector_updates"] == 0
    assert eclipse_runs["none"].counts["quaternion_unavailable"] == n_ecl


def test_magnetometer_keeps_the_attitude_through_eclipse_and_no_storm_after(eclipse_runs):
    """Without updates the attitude sigma grows at least as the angle random walk
    q_g sqrt(T) (0.015 deg/s/sqrt(Hz) over 600 s: 0.37 deg); with the magnetometer alone
    it stays well below that, the errors stay inside their sigmas, and after the exit
    no TRIAD quaternion is refused (issue 20 measured 117 after a 36 min eclipse)."""
    t = eclipse_runs["none"].t_s
    end = np.argmin(np.abs(t - (ECL[1] - 0.2)))
    arw = GYRO_ICM20948 * math.sqrt(ECL[1] - ECL[0])
    sig_none = np.sqrt(np.diag(eclipse_runs["none"].cov[end])[6:9])
    assert np.all(sig_none > 0.9 * arw)
    res = eclipse_runs["magnetometer"]
    sig = np.sqrt(np.einsum("mii->mi", res.cov[:, 6:9, 6:9]))
    inside = (t >= ECL[0]) & (t < ECL[1])
    # bounded (the field turns along the orbit): measured 0.6 deg at most against 2.1 deg
    # at the end without updates (the gyro bias uncertainty adds to the walk there)
    assert sig[inside].max() < 0.5 * sig_none.min()
    assert np.all(np.abs(res.error[inside, 6:9]) < 4.0 * sig[inside])
    assert np.degrees(np.sqrt(np.mean(res.error[inside, 6:9] ** 2, axis=0))).max() < 3.0
    after = [x for x in res.counts["quaternion_rejected_s"] if x >= ECL[1]]
    assert after == []
    assert res.counts["status"] == 0


# ------------------------------------------------------------------ the state set per source

def test_vector_source_with_b_q_is_refused_naming_key_and_file():
    raw = {"filter": {"attitude_source": "vectors"}}
    with pytest.raises(ConfigError) as e:
        config_from_mapping(raw, "veh.toml")
    assert e.value.key == "filter.blocks" and "veh.toml" in str(e.value)
    ok = copy.deepcopy(raw)
    ok["filter"]["blocks"] = ["b_p", "b_v", "b_a", "s_a", "gamma_a", "b_g", "s_g", "gamma_g"]
    assert config_from_mapping(ok, "veh.toml")["filter"]["attitude_source"] == "vectors"


def test_vector_source_takes_b_q_as_a_consider_state_only():
    """A consider b_q (the direction sensors' common misalignment) is accepted, an estimated
    one refused."""
    raw = {"filter": {"attitude_source": "vectors", "consider": ["b_q"]}}
    assert config_from_mapping(raw, "veh.toml")["filter"]["consider"] == ["b_q"]
    raw["filter"]["consider"] = ["b_g"]
    with pytest.raises(ConfigError) as e:
        config_from_mapping(raw, "veh.toml")
    assert e.value.key == "filter.blocks" and "consider" in str(e.value)


def _consider_filter(source, sigma_bq):
    blocks = ["b_q", "b_p", "b_v", "b_g"]
    cfg = {"filter": {"attitude_source": source, "blocks": blocks,
                      "consider": ["b_q"] if source == "vectors" else []},
           "initial_sigma": {"b_q_rad": sigma_bq},
           "process_noise": {"gyro_rad_s_per_sqrt_hz": 1e-7}}
    f = Mekf(config_from_mapping(cfg))
    f.initialize(0.0, [6.778e6, 0.0, 0.0], [0.0, 7668.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    return f


def test_consider_b_q_bounds_the_attitude_and_rotates_the_vector_updates():
    """z = dalpha + b_q + n with b_q a constant the updates cannot learn: after N updates of
    white noise sigma_n the attitude variance is sigma_bq^2 + sigma_n^2 / N (the least-squares
    mean of N samples plus the constant), not sigma_n^2 / N; b_q's estimate stays zero. The
    direction update sees the same rotation: H_b_q = H_dalpha (and none in the paper's
    biased-quaternion mode, where b_q belongs to the derived quaternion alone)."""
    sig_bq, sig_n, n_upd = 0.0133, 1e-3, 400
    f = _consider_filter("vectors", sig_bq)
    cov = np.eye(3) * sig_n ** 2
    for k in range(1, n_upd + 1):
        f.propagate(k * 0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        assert f.update_quaternion(k * 0.01, [0.0, 0.0, 0.0, 1.0], "inertial", cov)
    want = math.sqrt(sig_bq ** 2 + sig_n ** 2 / n_upd)
    np.testing.assert_allclose(f.sigma("att"), want, rtol=0.02)
    assert np.all(f.sensor_error("b_q") == 0.0)
    u_ref = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
    assert f.update_vector(f.t_s, u_ref, u_ref, 0.01)
    h = f.linearization()[0]
    att, bq = f.index["att"], f.index["b_q"]
    assert np.abs(h[:, att]).max() > 0.5
    np.testing.assert_array_equal(h[:, bq], h[:, att])
    g = _consider_filter("biased_quaternion", sig_bq)
    g.propagate(0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert g.update_vector(g.t_s, u_ref, u_ref, 0.01)
    assert np.all(g.linearization()[0][:, g.index["b_q"]] == 0.0)


@pytest.mark.parametrize("mode, keys, bad_key", [
    ("pipeline", {"attitude_source": "biased_quaternion"}, "mekf.filter.attitude_source"),
    ("paper", {"attitude_source": "vectors", "blocks": ["b_p", "b_g"]},
     "mekf.filter.attitude_source"),
    ("paper", {"eclipse_attitude": "magnetometer"}, "mekf.filter.eclipse_attitude"),
])
def test_scenario_source_and_filter_must_agree(mode, keys, bad_key):
    raw = _raw(2.0, mode)
    raw["mekf"]["filter"].update(keys)
    with pytest.raises(ConfigError) as e:
        scenario_from_mapping(raw, "orbit.toml")
    assert e.value.key == bad_key and "orbit.toml" in str(e.value)


def _nees_inside(scn, runs):
    """Fraction of epochs whose attitude NEES averaged over ``runs`` lies in its 95 %
    interval ``chi2.ppf([0.025, 0.975], 3 R) / R`` (Bar-Shalom, Li and Kirubarajan 2001,
    sec. 5.4; the test of hil/analysis/montecarlo.py, on the attitude block)."""
    nees = []
    for i in range(runs):
        res = sim.simulate(scn, i)
        e, p = res.error[1:, 6:9], res.cov[1:, 6:9, 6:9]
        nees.append(np.einsum("mi,mij,mj->m", e, np.linalg.inv(p), e))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    m = np.mean(nees, axis=0)
    return float(np.mean((m >= lo) & (m <= hi)))


def test_without_b_q_the_vector_built_attitude_is_consistent():
    """The 60 s pipeline run: NEES of the attitude inside its 95 % interval. The layout the
    validation now requires (no b_q) is consistent; the refused one (b_q estimated on a
    TRIAD attitude, forced past the check here) is not (issue 20: 49 % of epochs)."""
    good = scenario_from_mapping(_raw(60.0), "pipeline")
    bad = copy.deepcopy(good)
    bad["mekf"]["filter"]["blocks"] = ["b_q", *good["mekf"]["filter"]["blocks"]]
    bad["mekf"]["filter"]["attitude_source"] = "biased_quaternion"
    runs = 10
    inside_good, inside_bad = _nees_inside(good, runs), _nees_inside(bad, runs)
    assert inside_good >= 0.9, inside_good  # measured 0.95
    assert inside_bad < 0.8, inside_bad  # measured 0.63


# ------------------------------------------------------------------ gyro bias random walk

@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
@pytest.mark.parametrize("mode", ["per_sample", "accumulated"])
@pytest.mark.parametrize("key, block, prior, reaches", [
    ("gyro_bias_rad_s2_per_sqrt_hz", "b_g", "b_g_rad_s", "att"),
    ("accel_bias_m_s3_per_sqrt_hz", "b_a", "b_a_m_s2", "v")])
def test_bias_random_walk_grows_the_bias_variance_by_q_t(kernels, mode, key, block, prior,
                                                         reaches):
    q_b = 1e-5  # rad/s^2/sqrt(Hz) or m/s^3/sqrt(Hz)
    small = {prior: 1e-6}  # a small prior: the growth is not lost in its rounding
    cfg = config_from_mapping({"filter": {"kernels": kernels, "covariance_mode": mode},
                               "initial_sigma": small,
                               "process_noise": {key: q_b}})
    base = config_from_mapping({"filter": {"kernels": kernels, "covariance_mode": mode},
                                "initial_sigma": small})
    fs = [Mekf(cfg), Mekf(base)]
    for f in fs:
        f.initialize(0.0, [6.778e6, 0.0, 0.0], [0.0, 7668.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        for k in range(1, 1001):
            f.propagate(k * 0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        _ = f.covariance  # flushes an accumulated transition
    sl = fs[0].index[block]
    grow = np.diag(fs[0].covariance)[sl] - np.diag(fs[1].covariance)[sl]
    np.testing.assert_allclose(grow, q_b ** 2 * 10.0, rtol=1e-9)
    # the walk reaches the attitude (gyro) or velocity (accelerometer) through the transition
    a = fs[0].index[reaches]
    assert np.all(np.diag(fs[0].covariance)[a] > np.diag(fs[1].covariance)[a])


def test_accel_bias_random_walk_needs_b_a():
    with pytest.raises(ConfigError) as e:
        config_from_mapping({"filter": {"blocks": ["b_p"]},
                             "process_noise": {"accel_bias_m_s3_per_sqrt_hz": 1e-5}}, "v.toml")
    assert e.value.key == "process_noise.accel_bias_m_s3_per_sqrt_hz"


def test_gyro_bias_random_walk_needs_b_g_and_is_not_in_the_budget():
    with pytest.raises(ConfigError) as e:
        config_from_mapping({"filter": {"blocks": ["b_p"]},
                             "process_noise": {"gyro_bias_rad_s2_per_sqrt_hz": 1e-5}}, "v.toml")
    assert e.value.key == "process_noise.gyro_bias_rad_s2_per_sqrt_hz"
    from hil.analysis.budget import RecordingMekf

    with pytest.raises(ValueError, match="gyro_bias"):
        RecordingMekf(config_from_mapping({"process_noise": {"gyro_bias_rad_s2_per_sqrt_hz":
                                                             1e-5}}))


_CONSIDER_FILTER = {"filter": {"blocks": ["b_g", "phi_mag", "phi_css", "db_field"],
                               "consider": ["phi_mag", "phi_css", "db_field"],
                               "attitude_source": "vectors"},
                    "initial_sigma": {"mag_misalignment_rad": 0.01, "sun_misalignment_rad": 0.02,
                                      "field_model_ned_nt": [137.0, 89.0, 141.0]}}


@pytest.mark.parametrize("layout", ["default", "direction_consider"])
def test_magnetometer_update_path_allocates_nothing(layout):
    """The eclipse update of the App's attitude task: builder, schedule, vector update (with
    the direction consider blocks: the field-model map too; the decay with time moving:
    tests/test_direction_consider.py)."""
    from flight.math import frames
    from flight.nav.attitude_measurement import AttitudeMeasurement
    from flight.env.sun import CoarseSunSensor, sun_position_gcrf_m
    from flight.math.timesys import Epoch
    from flight.env.wmm import MagneticModel

    model = MagneticModel.load()
    faces = np.vstack([np.eye(3), -np.eye(3)])
    meas = AttitudeMeasurement(model, "sun", css=CoarseSunSensor(faces, [0.1] * 6, [1e-3] * 6))
    ep = Epoch.from_iso("2025-06-01T00:00:00Z")
    jd_tt, jd_ut1, year = ep.jd_tt(), ep.jd_ut1(0.0), ep.decimal_year()
    r_sun = sun_position_gcrf_m(jd_tt)
    r_gcrf = -r_sun / np.linalg.norm(r_sun) * 6.778e6
    m = frames.ecef_to_gcrf_matrix(jd_tt, jd_ut1)
    r_ecef = m.T @ r_gcrf
    extra = _CONSIDER_FILTER if layout == "direction_consider" else {}
    f = Mekf(config_from_mapping({"epoch": {"utc": "2025-06-01T00:00:00Z"}, **extra}))
    f.initialize(0.0, r_gcrf, [0.0, 7668.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    b_ref = m @ model.field_ecef_batch(r_ecef[None, :], year)[0]
    b_body = b_ref.copy()  # the body is aligned with GCRF
    sched = AttitudeSchedule("magnetometer")
    q4, q4b, p33, cur = np.zeros(4), np.zeros(4), np.zeros((3, 3)), np.zeros(6)
    t = [0.0]

    f.propagate(0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    t[0] = 0.01

    def cycle():  # the attitude task's eclipse path (propagate: tests/test_mekf.py)
        st = meas.build(b_body, r_ecef, jd_tt, jd_ut1, year, t[0], q4, q4b, p33, cur)
        sched.step(st, t[0])
        if sched.action(st) == Action.MAGNETOMETER:
            sched.update_magnetometer(f, meas, t[0], b_body)

    net, peak = measure(cycle, 1000)
    assert net <= 64, net
    assert peak < 4096, peak
    assert sched.vector_updates > 1000 and sched.vector_rejected == 0
    if layout == "direction_consider":  # the map reached the filter's Jacobian
        assert np.abs(f.linearization()[0][:, f.index["db_field"]]).max() > 0.0


# ------------------------------------------------------------------ the flight application

class _EventSpy:
    def __init__(self, log, seen, app):
        self._log, self._seen, self._app = log, seen, app

    def emit(self, t_ns, severity, code, arg=0):
        self._seen.append((code, arg, self._app.mekf.t_s))
        return self._log.emit(t_ns, severity, code, arg)

    def __getattr__(self, name):
        return getattr(self._log, name)


def test_app_flies_a_synthetic_eclipse_with_events_and_magnetometer_updates(tmp_path):
    """The unmodified App on the HIL orbit (real drivers, executive): the sun is hidden
    from 20 s to 32 s (the builder's illumination threshold raised above 1, so its own
    eclipse test fires). ECLIPSE_ENTRY and ECLIPSE_EXIT are emitted once each, the
    telemetry status carries AppStatus.ECLIPSE meanwhile, the magnetometer updates the
    filter, and no TRIAD quaternion is refused after the exit."""
    from flight.app.app import AppEvent, AppStatus
    from hil.loop.replay import run_scenario, summary

    scn = scenario_from_mapping(_raw(45.0, eclipse_attitude="magnetometer"), "synthetic")
    seen: list = []
    status_in: list = []
    state = {"hooked": False, "exit_rej": None}

    def on_frame(app):
        inner = app.att_meas._inner  # the HIL wrapper feeding the sun-sensor currents
        if not state["hooked"]:  # record what the App emits (then passed on unchanged)
            app.events = _EventSpy(app.events, seen, app)
            state["hooked"] = True
        t = app.mekf.t_s if app.mekf is not None and app.initialized else -1.0
        inner.min_illumination = 2.0 if 20.0 <= t < 32.0 else 0.99
        if 22.0 <= t < 31.0:
            status_in.append(app.snapshot.app_status & int(AppStatus.ECLIPSE))
        if t >= 32.5 and state["exit_rej"] is None:
            state["exit_rej"] = app.counters["quat_rejected"]

    out = run_scenario(scn, state_dir=tmp_path / "obc", on_frame=on_frame)
    app = out.app
    codes = [c for c, _, _ in seen]
    assert codes.count(AppEvent.ECLIPSE_ENTRY) == 1 and codes.count(AppEvent.ECLIPSE_EXIT) == 1
    entry = next(x for x in seen if x[0] == AppEvent.ECLIPSE_ENTRY)
    exit_ = next(x for x in seen if x[0] == AppEvent.ECLIPSE_EXIT)
    assert entry[1] == 1 and entry[2] == pytest.approx(20.0, abs=0.3)
    assert exit_[2] == pytest.approx(32.0, abs=0.3) and exit_[1] == 12
    assert status_in and all(status_in)
    c = app.counters
    assert c["eclipse_entries"] == 1
    assert c["mag_vector_updates"] >= 55  # 12 s at 5 Hz
    assert c["quat_rejected"] == state["exit_rej"]  # none refused after the exit
    assert app.filter_healthy() and c["quat_updates"] > 100
    s = summary(out)["final"]
    assert all(abs(x) <= y for x, y in zip(s["attitude_error_deg"], s["attitude_3sigma_deg"],
                                           strict=True)), s


def test_truth_gyro_bias_walks_by_k_sqrt_t():
    """The emulated gyro at rest: its bias drifts with variance K^2 t (the random walk's
    definition), independent of the white noise; the other streams are unchanged."""
    raw = _raw(50.0, mode="paper")
    k = 1e-3
    raw["truth"] = {"process_noise": {"gyro_bias_rad_s2_per_sqrt_hz": k,
                                      "gyro_rad_s_per_sqrt_hz": 0.0}}
    raw["mekf"]["process_noise"]["gyro_bias_rad_s2_per_sqrt_hz"] = k
    scn = scenario_from_mapping(raw, "walk")
    still = copy.deepcopy(scn)
    still["truth"]["process_noise"]["gyro_bias_rad_s2_per_sqrt_hz"] = 0.0
    ctx = sim.context(scn)
    err = draw_errors(scn, np.random.default_rng(1))
    drift = []
    for run in range(40):
        a = emulate(scn, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(9, run))
        b = emulate(still, ctx.truth, ctx.rot_gps, ctx.rot_quat, err, run_seed_sequence(9, run))
        assert np.array_equal(a.accel_m_s2, b.accel_m_s2)
        assert np.array_equal(a.r_ecef_m, b.r_ecef_m) and np.array_equal(a.q_meas, b.q_meas)
        drift.append((a.gyro_rad_s - b.gyro_rad_s)[-1])  # the walk at t = 50 s
    var = np.var(np.array(drift), axis=0, ddof=1).mean()
    assert var == pytest.approx(k * k * 50.0, rel=0.3)  # 120 samples: ~13 % sigma
