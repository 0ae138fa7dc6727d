"""Integrity (issue 18): upsets outside the state seal, the App in the loop.

The upsets are injected the way a single-event upset arrives: one bit of a value the
filter or the executive steers by is flipped, between frames (the seal must catch it and
restore the sealed value exactly) or inside a frame (after the check, before the seal:
the seal then seals the garbage, and the per-frame plausibility checks must catch it).
The references are the injection itself (which value, which bit) and the bench truth of
the emulated vehicle (the attitude the App recovers to, scipy Euler angles).
"""

import math
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.app.app import AppEvent
from flight.fsw.param_guard import Upset
from tests.conventions import from_scipy
from flight.app.app import App, config_from_mapping
from tests.test_app import (_stop_checkpoint_writers, att_error_deg, codes_args, flip,  # noqa: F401
                            events, in_operation, raw_config, running_app, step_s)

ATT_RECOVERED_DEG = 3.0
"""Absolute recovery bound: attitude error against the bench truth (not the filter's 3 sigma)."""


def flipped(x, bit):
    """``x`` (float, int or bool) with one bit of its machine representation flipped."""
    if type(x) is bool:
        return not x
    if type(x) is int:
        return x ^ (1 << bit)
    (u,) = struct.unpack("<Q", struct.pack("<d", x))
    return struct.unpack("<d", struct.pack("<Q", u ^ (1 << bit)))[0]


def truth_error_deg(app):
    yaw, pitch, roll = app.cfg["emulation"]["attitude_ypr_deg"]
    q_true = from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True))
    app.task_nav_snapshot()
    return att_error_deg(app.snapshot.q_body_ned, q_true)


def test_filter_time_flip_between_frames_is_restored_from_the_seal(tmp_path):
    """Issue 18: bit 61 of Mekf.t_s flipped between frames (it used to reject every IMU
    sample as TIME_BACKWARDS while filter_healthy() stayed True): the scalar seal sees it
    at the next frame start, names it in an UPSET_DETECTED event and puts the sealed value
    back, so the filter keeps propagating without a restart."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    t0 = mk.t_s
    mk.t_s = flipped(t0, 61)
    assert mk.t_s > 1e100
    app.exe.step()
    assert app.counters["upsets_detected"] == 1
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.SCALAR_SEAL
    assert app.counters["scalar_repairs"] == 1 and app.counters["upset_reinits"] == 0
    assert t0 < mk.t_s < t0 + 0.05  # restored, then propagated by this frame's sample
    ok0 = mk.counters["imu_samples"]
    step_s(app, 1.0)
    assert abs(mk.t_s - (t0 + 1.0 + 0.01)) < 0.05
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG
    assert mk.counters["imu_samples"] >= ok0 + 99 and mk.counters["time_backwards"] == 0


@pytest.mark.parametrize("name, bit", [("t_s", 61), ("t_s", 55), ("t_s", 63), ("_rate_k", 62),
                                       ("_rate_n", 62), ("_rate_change_t", 62), ("_st", 3),
                                       ("_have_prev", 0), ("_rate_quiet", 61)])
def test_filter_scalar_flips_between_frames_are_detected_and_restored(tmp_path, name, bit):
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    before = getattr(mk, name)
    setattr(mk, name, flipped(before, bit))
    app.exe.step()
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.SCALAR_SEAL and app.counters["scalar_repairs"] == 1
    step_s(app, 2.0)
    assert app.counters["upsets_detected"] == 1
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG


def _in_frame(app, action):
    """Run ``action`` once inside the next frame, inside the filter's propagate (after its
    entry check, before its exit seal), so the seal seals the corrupted value. (Between
    two filter operations the operation seal sees a flip: tested below.)"""
    return in_operation(app, action)


@pytest.mark.parametrize("bit", [61, 55, 52, 63])
def test_filter_time_flip_inside_a_frame_is_caught_by_plausibility_and_recovered(tmp_path, bit):
    """The seal cannot see a flip made inside a frame; the per-frame plausibility of the
    filter time against the executive clock (now + offset) does, the App names it
    (Upset.IMPLAUSIBLE_TIME), restarts the filter from the next fix + TRIAD, and the
    attitude returns to the truth; no checkpoint carries the corrupt time."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    hit = _in_frame(app, lambda: setattr(mk, "t_s", flipped(mk.t_s, bit)))
    step_s(app, 1.0)
    assert hit["done"]
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.IMPLAUSIBLE_TIME, args
    assert app.counters["upset_reinits"] == 1
    step_s(app, 4.0)
    assert app.filter_healthy() and abs(app.mekf.t_s - (app.now_s() + app.offset_s)) < 0.05
    assert truth_error_deg(app) < ATT_RECOVERED_DEG
    assert app.counters["upsets_detected"] == 1
    st = app.save_checkpoint()
    assert st is not None
    status, payload = app.checkpoint.restore(app.wall_clock_ns(), None)
    assert payload is not None and abs(payload["t_s"] - app.mekf.t_s) < 1e-9


@pytest.mark.parametrize("name, value", [("_rate_k", -5.0), ("_rate_n", 1e300),
                                         ("_rate_change_t", 1e300), ("_rate_quiet", 7.0)])
def test_rate_estimate_corruption_inside_a_frame_is_caught_and_restarted(tmp_path, name, value):
    """The rate estimate (on with rate_linearisation_tau_s > 0, as the paper scenario
    flies it) is range-checked every frame; a corrupt one restarts at the next sample."""
    raw = raw_config(tmp_path)
    raw["mekf"].setdefault("filter", {})["rate_linearisation_tau_s"] = 1.0
    app = App(config_from_mapping(raw, "<test>"), "<test>", simulated=True, log=lambda m: None)
    step_s(app, 4.0)
    assert app.filter_healthy() and app.mekf._rate_k > 100
    events(app)
    mk = app.mekf
    hit = _in_frame(app, lambda: setattr(mk, name, value))
    step_s(app, 1.0)
    assert hit["done"]
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.IMPLAUSIBLE_SCALAR, args
    step_s(app, 3.0)
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG
    assert 0.0 < mk._rate_k and mk._rate_n <= mk.rate_memory_s / mk.dt_nominal_s + 1


def test_rate_table_arrays_flip_is_detected(tmp_path):
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    v = app.mekf._rate_slow.view(np.uint64)
    v[1] ^= np.uint64(1) << np.uint64(62)
    app.exe.step()
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.STATE_SEAL
    step_s(app, 3.0)
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG


@pytest.mark.parametrize("name, bit", [("offset_s", 61), ("offset_s", 40), ("_prop_t", 61),
                                       ("initialized", 0), ("_guard_inv_every", 20)])
def test_app_scalar_flips_between_frames_are_restored(tmp_path, name, bit):
    """The App's own steering values (the sensor-to-filter clock offset, the guard's
    period, the initialised flag) are under a scalar seal too."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    before = getattr(app, name)
    setattr(app, name, flipped(before, bit))
    app.exe.step()
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.SCALAR_SEAL
    assert getattr(app, name) == before or name in ("offset_s", "_prop_t")
    step_s(app, 2.0)
    assert app.counters["upsets_detected"] == 1
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG


def test_offset_corruption_inside_a_frame_is_caught_by_plausibility(tmp_path):
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    hit = _in_frame(app, lambda: setattr(app, "offset_s", flipped(app.offset_s, 61)))
    step_s(app, 1.0)
    assert hit["done"]
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.IMPLAUSIBLE_TIME, args
    step_s(app, 4.0)
    assert app.filter_healthy() and math.isfinite(app.offset_s) and abs(app.offset_s) < 1e6
    assert truth_error_deg(app) < ATT_RECOVERED_DEG


@pytest.mark.parametrize("group, field, value", [("gps", "divisor", 0), ("imu", "divisor", 2),
                                                 ("checkpoint", "offset", 77),
                                                 ("attitude", "divisor", 1 << 40)])
def test_executive_rate_table_upset_is_repaired_and_named(tmp_path, group, field, value):
    """A flipped divisor or offset in the executive's rate table would stop a group (or
    divide by zero in the frame loop); the executive checks the table against its
    sealed copy every frame, repairs it and emits EXEC_TABLE_REPAIRED."""
    from flight.fsw.events import EventCode

    app = running_app(tmp_path, seconds=3.0)
    events(app)
    g = app.exe.group(group)
    before = getattr(g, field)
    setattr(g, field, value)
    runs = {x.name: x.runs for x in app.exe.groups}
    step_s(app, 1.0)
    assert getattr(g, field) == before
    assert app.exe.integrity_repairs == 1
    assert len(codes_args(app, int(EventCode.EXEC_TABLE_REPAIRED))) == 1
    ran = {x.name: x.runs - runs[x.name] for x in app.exe.groups}
    assert ran["imu"] == 100 and ran["gps"] >= 9
    assert app.filter_healthy()


def test_executive_frame_counter_upset_is_repaired(tmp_path):
    """The frame index decides which group runs; it is tied to the timeline
    (next start = t0 + frame * period), so a flipped index is seen and rebuilt."""
    from flight.fsw.events import EventCode

    app = running_app(tmp_path, seconds=3.0)
    events(app)
    exe = app.exe
    exe.frame ^= 1 << 33
    step_s(app, 1.0)
    assert exe.integrity_repairs == 1
    assert len(codes_args(app, int(EventCode.EXEC_STATE_REPAIRED))) == 1
    assert exe.frame < 1000 and app.filter_healthy()


# ---------------------------------------------------------------- CRC-valid absurd checkpoints
# A checkpoint that passes every CRC can still hold garbage (a software bug on the way to
# the disk, an upset between the state and its CRC, a file written by another build): the
# restore judges what it holds. The references are physics (|q| = 1, P symmetric positive
# definite, |r| between the Earth's surface and the Moon, a time after 2020) and the
# injection itself.

from pathlib import Path  # noqa: E402

from flight.app.app import CHECKPOINT_SCHEMA_VERSION, _checkpoint_layout  # noqa: E402
from flight.fsw.checkpoint import Checkpoint, RestoreStatus  # noqa: E402
from tests.test_app import Wall, make_app  # noqa: E402

N_STATE = 42


def _absurd(payload, what):
    p = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in payload.items()}
    if what == "q0":
        p["q"][:] = 0.0
    elif what == "q2":
        p["q"] *= 2.0
    elif what == "t_s_huge":
        p["t_s"] = 1e300
    elif what == "t_s_neg":
        p["t_s"] = -1e9
    elif what == "epoch_huge":
        p["epoch_tai_j2000_s"] = 1e300
    elif what == "epoch_neg":
        p["epoch_tai_j2000_s"] = -3e10
    elif what == "P_neg":
        p["P"] = -np.eye(N_STATE)
    elif what == "P_asym":
        p["P"][0, 5] += 1.0
    elif what == "P_zero":
        p["P"][:] = 0.0
    elif what == "P_huge":
        p["P"] = p["P"] * 1e300
    elif what == "b_g_huge":
        p["b_g"][0] = 1e300
    elif what == "r0":
        p["r"][:] = 0.0
    elif what == "v_huge":
        p["v"][:] = 1e9
    else:
        raise AssertionError(what)
    return p


ABSURD = {"q0": RestoreStatus.IMPLAUSIBLE_ATTITUDE, "q2": RestoreStatus.IMPLAUSIBLE_ATTITUDE,
          "t_s_huge": RestoreStatus.IMPLAUSIBLE_TIME, "t_s_neg": RestoreStatus.IMPLAUSIBLE_TIME,
          "epoch_huge": RestoreStatus.IMPLAUSIBLE_EPOCH,
          "epoch_neg": RestoreStatus.IMPLAUSIBLE_EPOCH,
          "P_neg": RestoreStatus.IMPLAUSIBLE_COVARIANCE,
          "P_asym": RestoreStatus.IMPLAUSIBLE_COVARIANCE,
          "P_zero": RestoreStatus.IMPLAUSIBLE_COVARIANCE,
          "P_huge": RestoreStatus.IMPLAUSIBLE_COVARIANCE,
          "b_g_huge": RestoreStatus.IMPLAUSIBLE_SENSOR_ERROR,
          "r0": RestoreStatus.IMPLAUSIBLE_STATE, "v_huge": RestoreStatus.IMPLAUSIBLE_STATE}


@pytest.fixture(scope="module")
def good_checkpoint(tmp_path_factory):
    """One converged checkpoint of the bench App (bytes) and its payload."""
    d = tmp_path_factory.mktemp("ckpt")
    wall = Wall()
    a = make_app(d, wall=wall, checkpoint={"keep_previous": False})
    a.run(duration_s=3.0)
    path = Path(a.ckpt_path)
    status, payload = Checkpoint(path, _checkpoint_layout(N_STATE),
                                 CHECKPOINT_SCHEMA_VERSION).restore(wall(), None)
    assert status == RestoreStatus.OK
    return path.read_bytes(), payload, wall.t_ns


@pytest.mark.parametrize("what", sorted(ABSURD))
def test_crc_valid_absurd_checkpoint_is_a_named_cold_start_never_a_traceback(
        tmp_path, good_checkpoint, what):
    """Issue 18: q = 0, t_s = 1e300 or epoch = 1e300 crashed the boot with a traceback;
    P = -I, b_g = 1e300 and r = 0 were accepted as a warm start. Each is now a cold start
    with its named reason (the event's argument), and the App then comes up cold."""
    _, payload, t_ns = good_checkpoint
    wall = Wall(t_ns)
    path = tmp_path / "mekf.ckpt"
    ck = Checkpoint(path, _checkpoint_layout(N_STATE), CHECKPOINT_SCHEMA_VERSION,
                    keep_previous=False)
    ck.save(_absurd(payload, what), t_ns)
    assert ck.restore(t_ns, None)[0] == RestoreStatus.OK  # CRC-valid: the old checks pass it
    b = make_app(tmp_path, wall=wall, checkpoint={"keep_previous": False})
    want = ABSURD[what]
    assert b.start_kind == "cold" and b.cold_reason == want, (b.cold_reason, what)
    assert b.checkpoint.last_detail  # names the field and the value
    cold = [e for e in events(b) if e[2] == AppEvent.COLD_START]
    assert cold and cold[0][3] == int(want)
    b.run(duration_s=3.0)
    assert b.initialized and b.filter_healthy()


def test_implausible_checkpoint_falls_back_to_the_previous_one(tmp_path, good_checkpoint):
    """An implausible main file with a plausible previous one: warm start from the
    previous one (OK_PREVIOUS), the main file's reason kept in last_reasons."""
    raw, payload, t_ns = good_checkpoint
    wall = Wall(t_ns)
    path = tmp_path / "mekf.ckpt"
    Path(str(path) + ".prev").write_bytes(raw)
    Checkpoint(path, _checkpoint_layout(N_STATE), CHECKPOINT_SCHEMA_VERSION).save(
        _absurd(payload, "P_neg"), t_ns)
    b = make_app(tmp_path, wall=wall)
    assert b.start_kind == "warm"
    assert b.checkpoint.last_reasons == (RestoreStatus.IMPLAUSIBLE_COVARIANCE, RestoreStatus.OK)


# ---------------------------------------------------------------- ScalarSeal on its own

class _Obj:
    def __init__(self):
        self.t = 12.5
        self.k = 7
        self.flag = True


def test_scalar_seal_restores_a_flip_and_tells_a_hit_copy_from_a_hit_value():
    from flight.fsw.param_guard import ScalarSeal

    o = _Obj()
    s = ScalarSeal(o, ("t", "k", "flag"))
    s.seal()
    assert s.verify() == 0
    o.t = flipped(o.t, 62)
    assert s.verify() == 1 and o.t == 12.5 and s.last_damaged == "t"
    s.seal()
    s._sealed[3] ^= 0x10  # the copy hit, the live values intact
    assert s.verify() == 2 and (o.t, o.k, o.flag) == (12.5, 7, True)
    assert s.verify() == 0  # the copy was rebuilt from the live values
    s._sealed[9] ^= 1  # both hit: nothing to trust
    o.k = 8
    assert s.verify() == 3


def test_scalar_seal_survives_type_changes_and_ints_beyond_64_bits():
    from flight.fsw.param_guard import ScalarSeal

    o = _Obj()
    s = ScalarSeal(o, ("t", "k", "flag"))
    s.seal()
    o.k = 1 << 70  # an int no 64-bit slot holds, set between frames: an upset
    assert s.verify() == 1 and o.k == 7
    o.k = 2.5  # a type change inside a frame (sealed at the frame end): re-packed
    s.seal()
    assert s.verify() == 0
    o.k = 1 << 70  # inside a frame: nothing can be sealed, and nothing raises
    s.seal()
    assert s.verify() == 0


def test_rate_mean_corruption_is_undone_by_the_estimator_or_caught_by_the_guard(tmp_path):
    """A rate-estimate mean beyond any gyro's range (1000 rad/s) written inside a frame:
    the estimator's own change test (fast mean against slow mean) restarts the slow mean
    at the next sample, before the guard's 10 Hz look; were it to persist, the guard's
    range check names it (checked on the corrupted state directly)."""
    raw = raw_config(tmp_path)
    raw["mekf"].setdefault("filter", {})["rate_linearisation_tau_s"] = 1.0
    app = App(config_from_mapping(raw, "<test>"), "<test>", simulated=True, log=lambda m: None)
    step_s(app, 4.0)
    events(app)
    mk = app.mekf
    saved = mk._rate_slow.copy()
    mk._rate_slow[1] = 1e3
    assert app.guard.rate_plausible() & Upset.IMPLAUSIBLE_SCALAR
    np.copyto(mk._rate_slow, saved)
    done = _in_frame(app, lambda: mk._rate_slow.__setitem__(1, 1e3))
    for _ in range(200):  # up to the checkpoint task's frame (1 Hz), then one more frame
        app.exe.step()
        if done["done"]:
            break
    app.exe.step()
    assert done["done"] and abs(mk._rate_slow[1]) < 10.0  # undone at the next sample
    assert not codes_args(app, AppEvent.UPSET_DETECTED)
    step_s(app, 3.0)
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG


# ------------------------------------------------ the operation seal (issue 18, remainder)

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563


def site_ecef_m(app):
    """The bench truth position (the [emulation] site), WGS-84 geodetic to ECEF (NIMA TR8350.2
    eq. 4-14), written here independently of flight.math.frames."""
    em = app.cfg["emulation"]
    lat, lon, h = math.radians(em["lat_deg"]), math.radians(em["lon_deg"]), em["height_m"]
    e2 = WGS84_F * (2.0 - WGS84_F)
    n = WGS84_A_M / math.sqrt(1.0 - e2 * math.sin(lat) ** 2)
    return np.array([(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1.0 - e2) + h) * math.sin(lat)])


def position_error_m(app):
    """|filter position - site| (m), the filter's GCRF position rotated to ECEF at the
    filter time (flight.math.frames.gcrf_to_ecef, IAU 2006/2000A)."""
    from flight.math import frames

    mk = app.mekf
    t = mk.t_s
    r_ecef, _ = frames.gcrf_to_ecef(mk.position_eci_m, np.zeros(3), mk.jd_tt(t),
                                    app._jd_ut1_0 + t / 86400.0)
    return float(np.linalg.norm(r_ecef - site_ecef_m(app)))


def _in_task(app, task, action, when=lambda: True):
    """Run ``action`` once at the start of executive task ``task`` (when ``when()``): between
    two of the filter's operations, inside a frame."""
    t = app.exe.task(task)
    real = t.fn
    hit = {"done": False, "frame": -1}

    def corrupting():
        if not hit["done"] and when():
            hit["done"] = True
            hit["frame"] = app.exe.frame
            action()
            t.fn = real
        real()

    t.fn = corrupting
    return hit


def step_until_hit(app, hit, max_frames):
    """Step frame by frame until the injection of ``hit`` has run (at most ``max_frames``)."""
    for _ in range(max_frames):
        app.exe.step()
        if hit["done"]:
            return
    raise AssertionError(f"the injection did not run in {max_frames} frames")


@pytest.mark.parametrize("index, bit", [(2, 50), (1, 42), (0, 51)])
def test_position_flip_between_operations_is_caught_at_the_next_operation(tmp_path, index, bit):
    """The campaign's harmful in-frame upsets (position bits 42 and 50, issue 18: every
    invariant holds and the GPS gate needed ~25 rejected fixes, ~5 s): a position bit
    flipped between the propagate and the GPS update of a frame breaks the
    seal the propagate's exit left; the GPS update's entry sees it in the same frame
    (the flip is made at the start of the gps_update task of a frame with a new fix),
    names it (UPSET_DETECTED, STATE_SEAL), the filter restarts from the next fix and
    TRIAD, and is back on the bench truth (site position from WGS-84, attitude)."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    err0 = position_error_m(app)
    assert err0 < 20.0
    hit = _in_task(app, "gps_update", lambda: flip(mk._xs, index, bit), lambda: app._fix_new)
    step_until_hit(app, hit, 40)
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.STATE_SEAL  # in the frame of the flip
    assert app.guard.detections["STATE_SEAL"] == 1 and app.counters["upset_reinits"] == 1
    step_s(app, 4.0)
    assert app.counters["upsets_detected"] == 1 and app.filter_healthy()
    assert position_error_m(app) < 20.0 and truth_error_deg(app) < ATT_RECOVERED_DEG


@pytest.mark.parametrize("task", ["nav_snapshot", "health", "checkpoint"])
def test_state_flip_after_the_last_operation_of_a_frame_is_caught_at_the_next_frame(tmp_path, task):
    """A flip after the frame's last filter operation (in telemetry, health or the
    checkpoint task) used to be sealed by the frame-end seal and escape it; the filter
    is now sealed by its operations only, so the next frame start sees it."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    hit = _in_task(app, task, lambda: flip(mk.b_v, 1, 54))  # the campaign's harmful b_v bit
    step_until_hit(app, hit, 200)
    assert not codes_args(app, AppEvent.UPSET_DETECTED)
    app.exe.step()
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.STATE_SEAL
    step_s(app, 4.0)
    assert app.counters["upsets_detected"] == 1 and app.filter_healthy()
    assert position_error_m(app) < 20.0 and truth_error_deg(app) < ATT_RECOVERED_DEG


def test_filter_time_flip_between_operations_is_restored_in_the_frame(tmp_path):
    """Bit 61 of t_s flipped between the propagate and the attitude update of a frame:
    the attitude update's entry restores it from the sealed copy (SCALAR_SEAL), so the
    update is fused at the right time and no restart is needed."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    hit = _in_task(app, "attitude", lambda: setattr(mk, "t_s", flipped(mk.t_s, 61)))
    step_until_hit(app, hit, 40)
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.SCALAR_SEAL and not args[0] & Upset.IMPLAUSIBLE_TIME
    assert app.counters["scalar_repairs"] == 1 and app.counters["upset_reinits"] == 0
    assert abs(mk.t_s - (app.now_s() + app.offset_s)) < 0.05
    step_s(app, 2.0)
    assert app.counters["upsets_detected"] == 1 and app.filter_healthy()
    assert truth_error_deg(app) < ATT_RECOVERED_DEG


def test_nominal_flight_with_operation_seals_detects_nothing(tmp_path):
    """No false alarm: every legitimate write to the filter (operations, restart requests,
    initialisation) re-seals it, so 30 s of nominal flight verify clean at every
    operation and frame start."""
    app = running_app(tmp_path, seconds=30.0)
    assert app.counters["upsets_detected"] == 0
    assert sum(app.guard.detections.values()) == 0
    assert app.counters["pos_updates"] > 100 and app.counters["quat_updates"] > 100


@pytest.mark.parametrize("index, bit", [(3, 63), (1, 34), (4, 62)])
def test_position_velocity_flip_inside_the_propagate_is_caught_by_its_motion_check(
        tmp_path, index, bit):
    """Inside the propagate (after its work, before its exit seal) a flip is sealed; the
    campaign's residual harmful ones were a velocity sign flip and a position mantissa bit
    there. The motion check at the propagate's exit (|dv| <= 2 a dt, |dr - v dt| <= a dt^2,
    a = accelerometer range + gravity) names it in the same frame (IMPLAUSIBLE_MOTION),
    the filter restarts, and is back on the bench truth."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    hit = in_operation(app, lambda: flip(mk._xs, index, bit))
    step_until_hit(app, hit, 5)
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.IMPLAUSIBLE_MOTION, args
    assert app.counters["upset_reinits"] == 1
    step_s(app, 4.0)
    assert app.counters["upsets_detected"] == 1 and app.filter_healthy()
    assert position_error_m(app) < 20.0 and truth_error_deg(app) < ATT_RECOVERED_DEG


@pytest.mark.parametrize("name, bit", [("in_eclipse", 0), ("entry_t_s", 62),
                                       ("use_magnetometer", 0)])
def test_attitude_schedule_flips_between_frames_are_restored(tmp_path, name, bit):
    """The attitude schedule's eclipse state decides which update each attitude epoch takes
    (TRIAD, the magnetometer alone, none) and the eclipse events: a flip of it between
    frames is found by the App's scalar seal and undone exactly."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    sched = app.att_schedule
    before = getattr(sched, name)
    setattr(sched, name, flipped(before, bit))
    assert getattr(sched, name) is not before and getattr(sched, name) != before or (
        before != before)
    app.exe.step()
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.SCALAR_SEAL
    after = getattr(sched, name)
    assert after == before or (after != after and before != before)
    assert not codes_args(app, AppEvent.ECLIPSE_ENTRY)  # no spurious eclipse from the flip


def test_every_sealed_name_exists_on_the_filter_and_the_app(tmp_path):
    """The seals skip names the object lacks (``hasattr``) so one list serves every filter
    layout: a renamed attribute would then fall out of the seal silently. Each listed name
    must exist on a full filter and on a running App."""
    from flight.app.status import APP_SCALARS
    from flight.fsw.param_guard import FILTER_ARRAYS, FILTER_SCALARS, PARAM_SCALARS
    from flight.fsw.scalar_seal import owner_of

    app = running_app(tmp_path, seconds=1.0)
    missing = [n for n in PARAM_SCALARS + FILTER_SCALARS + FILTER_ARRAYS
               if not hasattr(app.mekf, n)]
    assert not missing, f"sealed filter names missing on Mekf: {missing}"
    for n in APP_SCALARS:
        obj, attr = owner_of(app, n)
        assert hasattr(obj, attr), n
    assert set(APP_SCALARS) <= set(app._app_seal.names)


def test_epoch_flip_before_the_attitude_task_never_reaches_the_triad(tmp_path):
    """Review finding: the attitude task built its TRIAD from the filter's position, epoch
    and status before its entry check, so a flip of the filter epoch (``_jd_tt0``, the TT
    Julian date of t = 0) after the last operation's exit seal went into the measurement (at
    +0.01 d, 3.6 deg of Earth rotation in the field model) and was fused, although the entry
    check then restored the scalar. Now the check comes before the first read: the upset is
    found and repaired, and no attitude is fused in that epoch."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    jd0 = mk._jd_tt0
    seen = []
    real_build = app.att_meas.build

    def build(*a, **kw):
        seen.append(a[2])  # the TT Julian date the TRIAD is built at
        return real_build(*a, **kw)

    app.att_meas.build = build
    quat_before = app.counters["quat_updates"]

    def flip():
        mk._jd_tt0 = jd0 + 0.01

    hit = _in_task(app, "attitude", flip)
    step_until_hit(app, hit, 200)
    assert mk._jd_tt0 == jd0  # repaired from the seal
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.SCALAR_SEAL
    assert app.counters["quat_updates"] == quat_before  # the epoch was skipped, nothing fused
    assert all(abs(jd - (jd0 + 0.01)) > 0.005 for jd in seen)  # never built at the flipped epoch
    step_s(app, 2.0)
    assert app.counters["quat_updates"] > quat_before
    assert app.filter_healthy() and truth_error_deg(app) < ATT_RECOVERED_DEG


@pytest.mark.parametrize("name, index, bit", [("_u7", 4, 62), ("_u7", 3, 52), ("_reinit_t", 0, 62),
                                              ("_reinit_have", 1, 0), ("_reinit_r", 2, 50)])
def test_lever_arm_rate_and_restart_state_flips_are_caught_by_the_state_seal(tmp_path, name, index,
                                                                            bit):
    """The review's finding (issue 18): the corrected rate ``_u7[3:6]`` the GPS velocity's
    lever-arm term reads, and a restart in progress (``_reinit_have``, ``_reinit_t``), lay
    outside the seal: bit 62 of ``_u7[4]`` (the rate x 2^512) was neither sealed nor seen
    by the invariants. Flipped between the propagate and the GPS update of a frame with a
    new fix, each is now seen at the GPS update's entry (STATE_SEAL) in that frame, and
    the App is back on the bench truth. The flip is hil.faults.seu.flip_bit (any element
    width: the restart flags are bools)."""
    from hil.faults.seu import flip_bit

    app = running_app(tmp_path, seconds=4.0)
    events(app)
    arr = getattr(app.mekf, name)
    hit = _in_task(app, "gps_update", lambda: flip_bit(arr, index, bit), lambda: app._fix_new)
    step_until_hit(app, hit, 40)
    args = codes_args(app, AppEvent.UPSET_DETECTED)
    assert len(args) == 1 and args[0] & Upset.STATE_SEAL  # in the frame of the flip
    step_s(app, 4.0)
    assert app.counters["upsets_detected"] == 1 and app.filter_healthy()
    assert position_error_m(app) < 20.0 and truth_error_deg(app) < ATT_RECOVERED_DEG
