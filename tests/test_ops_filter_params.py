"""The filter's tunables as MAVLink parameters (issue 24, Deliver "Parameters").

Driven as QGroundControl would (pymavlink's stock ``mavutil``, signing with the uplink key:
the harness of tests/test_ops_mavlink.py): the list shows them with the values of the
shipped files (read here with tomllib, not from the App), a signed PARAM_SET is echoed,
applied to the filter AND to the upset guard's reference (no false PARAM_CRC upset, a later
flip is repaired to the NEW value) and persists across a restart; bad values are refused
with the old value echoed. The filter's response is checked against the Kalman filter's
own algebra on both backends: a bias-walk density q adds exactly q dt to P[b_g, b_g] over
one propagate (Phi leaves the sensor-error block alone), and a measurement variance r
enters the innovation variance as S = H P H^T + r.
"""

import math
import struct
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from flight.app.app import config_from_mapping
from flight.app.commands import APP_UNUSED_TUNABLES, FILTER_PARAMS
from flight.config import ConfigError
from flight.fsw.param_guard import ParamGuard, Upset
from flight.link import signing
from flight.nav.mekf import Meas, Mekf
from flight.nav.mekf_config import TUNABLES
from tests import test_ops_mavlink
from tests.test_ops_mavlink import EMULATED, Qgc

ROOT = Path(__file__).resolve().parents[1]
ML = mavutil.mavlink
qgc = test_ops_mavlink.qgc  # the fixture: a spacecraft App and a signing mavutil ground
F32 = lambda x: float(np.float32(x))  # noqa: E731 (a PARAM_SET value travels as float32)


def _shipped(key):
    """A tunable's value in the shipped files: the vehicle file's [mekf] over the default."""
    table, name = key.split(".")
    veh = tomllib.loads(EMULATED.read_text()).get("mekf", {}).get(table, {})
    if name in veh:
        return veh[name]
    default = tomllib.loads((ROOT / "flight" / "data" / "mekf_default.toml").read_text())
    return default[table].get(name, 0.0)  # the bias walks: absent, 0 (a constant bias)


def _values(q, names):
    """PARAM_VALUE by name from what the ground received (the last of each)."""
    return {m.param_id: m for m in q.seen.get("PARAM_VALUE", []) if m.param_id in names}


def _set(q, name, value, signed=True):
    """PARAM_SET as QGC sends it; returns the PARAM_VALUE echo of ``name`` (or None)."""
    q.wait(lambda: "HEARTBEAT" in q.seen)
    q.seen.pop("PARAM_VALUE", None)
    q.seen.pop("STATUSTEXT", None)
    q.conn.mav.signing.sign_outgoing = signed
    try:
        q.conn.mav.param_set_send(1, 1, name.encode(), value, ML.MAV_PARAM_TYPE_REAL32)
    finally:
        q.conn.mav.signing.sign_outgoing = True
    try:
        return q.wait(lambda: _values(q, {name}).get(name), seconds=3.0)
    except AssertionError:
        return None


def _no_upset_for(q, seconds):
    before = (q.app.counters["upsets_detected"], dict(q.app.guard.detections))
    q.step(int(seconds * 100))
    assert (q.app.counters["upsets_detected"], q.app.guard.detections) == before


def test_every_tunable_but_the_unused_one_is_a_parameter_named_within_16_chars():
    keys = [k for _, k, _ in FILTER_PARAMS]
    assert sorted(keys + list(APP_UNUSED_TUNABLES)) == sorted(TUNABLES)
    assert all(len(n) <= 16 and n.isascii() for n, _, _ in FILTER_PARAMS)


def test_the_list_shows_the_filter_and_health_parameters_with_the_shipped_values(qgc):
    """PARAM_REQUEST_LIST as QGC's parameter page: every NAV_* and HB*_ parameter, float32
    of the value in the shipped TOML files (deploy/vehicle-pi-emulated.toml over
    flight/data/mekf_default.toml), param_count the whole table."""
    names = {n for n, _, _ in FILTER_PARAMS}
    health = tomllib.loads(EMULATED.read_text())["health"]
    expect = {n: F32(_shipped(k)) for n, k, _ in FILTER_PARAMS}
    for task, w, f in zip(health["heartbeat_tasks"], health["heartbeat_warn_s"],
                          health["heartbeat_fatal_s"], strict=True):
        expect[f"HBW_{task.upper()}"], expect[f"HBF_{task.upper()}"] = F32(w), F32(f)
    qgc.wait(lambda: "HEARTBEAT" in qgc.seen)
    qgc.conn.mav.param_request_list_send(1, 1)
    got = qgc.wait(lambda: (lambda v: v if len(v) == len(expect) else None)(
        _values(qgc, set(expect))), seconds=60.0)
    assert {n: m.param_value for n, m in got.items()} == expect
    assert names <= set(got)
    counts = {m.param_count for m in qgc.seen["PARAM_VALUE"]}
    assert counts == {len(qgc.app.telemetry.params)} and max(
        m.param_index for m in qgc.seen["PARAM_VALUE"]) == len(qgc.app.telemetry.params) - 1


def test_a_signed_set_is_echoed_applied_to_filter_and_reference_without_upset_and_persists(
        tmp_path):
    q = Qgc(tmp_path)
    try:
        q.wait(lambda: q.app.initialized, seconds=60.0)
        app = q.app
        v = 2.0e-4
        pv = _set(q, "NAV_Q_GBIAS", v)
        assert pv is not None and pv.param_value == F32(v)
        # the filter and the guard's golden reference both run with it (rad/s^2)^2/Hz
        assert app.mekf.q_gyro_bias == F32(v) ** 2 == app.guard._ref.q_gyro_bias
        pv = _set(q, "NAV_R_POS", 7.5)
        assert pv.param_value == 7.5 and app.mekf.r_pos_var == 56.25
        pv = _set(q, "NAV_GATE_VEL", 8.0)
        # chi-square gate of 3 dof at the probability of 8 sigma (scipy as the reference)
        from scipy.stats import chi2, norm
        thr = app.mekf.stats[Meas.VELOCITY].threshold[3]
        assert math.isclose(thr, chi2.isf(2.0 * norm.sf(8.0), 3), rel_tol=1e-9)
        _no_upset_for(q, 10.0)  # no UPSET_DETECTED, no PARAM_CRC detection for 10 s
        assert app.counters["quat_updates"] > 0 and app.counters["pos_updates"] > 0
    finally:
        q.close()
    q2 = Qgc(tmp_path)  # the restart: the saved values, validated again, in the new filter
    try:
        q2.wait(lambda: q2.app.initialized, seconds=60.0)
        mk = q2.app.mekf
        assert mk.q_gyro_bias == F32(v) ** 2 and mk.r_pos_var == 56.25
        assert q2.app.guard._ref.q_gyro_bias == mk.q_gyro_bias
        assert q2.app.telemetry.params.get("NAV_GATE_VEL").value == 8.0
        _no_upset_for(q2, 2.0)
    finally:
        q2.close()


@pytest.mark.parametrize("name, value", [
    ("NAV_GATE_POS", 0.5),          # below the schema's 1 sigma
    ("NAV_Q_ACC", 2.0),             # above MAX_NOISE_DENSITY
    ("NAV_R_VEL", 0.0),             # a sigma must be > 0 (the config's open bound)
    ("NAV_R_POS", float("nan")),
    ("NAV_Q_GYRO", float("inf")),
    ("NAV_R_NOPE", 1.0),            # unknown name
    ("NAV_GATE_QUAT", 9.0),         # valid, but unsigned: below
])
def test_bad_or_unsigned_sets_are_refused_with_the_old_value_and_change_nothing(qgc, name,
                                                                                value):
    qgc.wait(lambda: qgc.app.initialized, seconds=60.0)
    app = qgc.app
    params = qgc.app.telemetry.params
    before = {p.name: p.value for p in params}
    cfg_before, filt_before = repr(app.cfg["mekf"]), repr(app.mekf.config)
    crc = app.guard.crc
    signed = name != "NAV_GATE_QUAT"
    pv = _set(qgc, name, value, signed=signed)
    if params.get(name) is None:
        assert pv is None  # nothing to echo; the refusal is named in an event
    elif signed:
        assert pv is not None and pv.param_value == F32(before[name])
    else:
        assert pv is None  # an unsigned packet is not acted upon at all
    if signed:
        texts = [m.text for m in qgc.seen.get("STATUSTEXT", [])]
        assert any("PARAM_SET refused" in t for t in texts), texts
    assert {p.name: p.value for p in params} == before
    assert (repr(app.cfg["mekf"]), repr(app.mekf.config), app.guard.crc) == (
        cfg_before, filt_before, crc)
    assert not (Path(app.telemetry._params_path)).exists()
    _no_upset_for(qgc, 2.0)


def test_a_flip_after_a_legitimate_set_is_repaired_to_the_new_value(qgc):
    qgc.wait(lambda: qgc.app.initialized, seconds=60.0)
    app = qgc.app
    assert _set(qgc, "NAV_Q_GBIAS", 1.0e-3).param_value == F32(1.0e-3)
    new = F32(1.0e-3) ** 2
    # a single-event upset: one mantissa bit of the filter's loaded value
    bits = struct.unpack("<Q", struct.pack("<d", app.mekf.q_gyro_bias))[0] ^ (1 << 40)
    app.mekf.q_gyro_bias = struct.unpack("<d", struct.pack("<Q", bits))[0]
    repairs = app.counters["param_repairs"]
    qgc.step(2)
    assert app.counters["param_repairs"] == repairs + 1
    assert app.mekf.q_gyro_bias == new  # the reference followed the set: not the config's 0


# ------------------------------------------------------------------ the filter itself

def _filter(kernels, **over):
    cfg = {"filter": {"kernels": kernels}, "epoch": {"utc": "2025-06-01T00:00:00Z"}}
    for k, v in over.items():
        cfg.setdefault(k, {}).update(v)
    mk = Mekf(cfg)
    r = np.array([6.9e6, 0.0, 0.0])
    mk.initialize(0.0, r, [0.0, 7.6e3, 0.0], [0.0, 0.0, 0.0, 1.0])
    return mk


def _propagate(mk, n, t0=0.0):
    dt = mk.dt_nominal_s
    for i in range(1, n + 1):
        mk.propagate(t0 + i * dt, [1e-3, -2e-3, 5e-4], [0.0, 0.0, 0.0])
    return t0 + n * dt


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_a_bias_walk_set_grows_p_bg_by_exactly_q_dt_over_one_propagate(kernels):
    """P_bg,bg <- P_bg,bg + q h (Phi's sensor-error rows are the identity), after a change
    of q at run time; the compiled propagate used to keep the q of its construction."""
    mk = _filter(kernels)
    assert mk.kernels == kernels and (kernels == "numpy" or mk._whole)
    g = ParamGuard(mk)
    t = _propagate(mk, 20)
    g.apply_parameter("process_noise.gyro_bias_rad_s2_per_sqrt_hz", 3.0e-3)
    g.apply_parameter("process_noise.accel_bias_m_s3_per_sqrt_hz", 2.0e-2)
    bg, ba = mk.index["b_g"], mk.index["b_a"]
    p0 = np.diag(mk.covariance).copy()
    _propagate(mk, 1, t)
    p1 = np.diag(mk.covariance)
    h = mk.dt_nominal_s
    np.testing.assert_allclose(p1[bg] - p0[bg], 3.0e-3 ** 2 * h, rtol=1e-7)
    np.testing.assert_allclose(p1[ba] - p0[ba], 2.0e-2 ** 2 * h, rtol=1e-7)
    assert g.check() == 0  # the legitimate change is no upset


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_white_noise_set_changes_q_of_the_current_step(kernels):
    """Q_vv = q_a h (Van Loan, white accelerometer noise): a set reaches the discrete Q of
    the step already built, not only the next step-length change."""
    mk = _filter(kernels)
    g = ParamGuard(mk)
    _propagate(mk, 5)
    g.apply_parameter("process_noise.accel_m_s2_per_sqrt_hz", 0.05)
    h = mk.dt_nominal_s
    assert mk._qd[3, 3] == pytest.approx(0.05 ** 2 * h, rel=1e-12)
    assert mk._qd[0, 0] == pytest.approx(0.05 ** 2 * h ** 3 / 3.0, rel=1e-12)


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_a_larger_quaternion_sigma_enters_the_innovation_variance(kernels):
    """S = H P H^T + r I with H_dalpha = I: two filters in the same state, one retuned from
    0.05 to 0.2 rad, see innovation variances that differ by exactly 0.2^2 - 0.05^2."""
    a = _filter(kernels)
    t = _propagate(a, 10)
    b = _filter(kernels)
    _propagate(b, 10)
    ParamGuard(b).apply_parameter("measurement_sigma.quaternion_rad", 0.2)
    q = np.array([0.01, -0.02, 0.005, 1.0])
    q /= np.linalg.norm(q)
    assert a.update_quaternion(t, q) and b.update_quaternion(t, q)
    sa = a.stats[Meas.QUATERNION].sigma[:3]
    sb = b.stats[Meas.QUATERNION].sigma[:3]
    np.testing.assert_allclose(sb ** 2 - sa ** 2, 0.2 ** 2 - 0.05 ** 2, rtol=1e-9)


def test_apply_parameter_refuses_while_a_parameter_upset_is_pending():
    """Taking the CRC over a flipped value would make the flip golden: refused, the flip
    still detected and repaired to the configured value."""
    mk = _filter("compiled")
    g = ParamGuard(mk)
    mk.r_vel_var = 1e6
    with pytest.raises(ValueError, match="pending"):
        g.apply_parameter("measurement_sigma.gps_position_m", 4.0)
    assert mk.r_pos_var == 9.0
    assert g.check() == Upset.PARAM_CRC and g.repair() and mk.r_vel_var == 0.1 ** 2


def test_values_are_refused_exactly_where_the_config_file_refuses_them(qgc):
    """The one validation: at each parameter's schema bounds the vehicle file and the
    parameter agree (a bound itself as the field says, one float beyond refused by both)."""
    from flight.nav.mekf_config import field

    params = qgc.app.telemetry.params
    for name, key, _ in FILTER_PARAMS:
        table, k = key.split(".")
        lo, hi = field(key).bounds
        old = params.get(name).value
        for v in (lo, hi, math.nextafter(hi, math.inf), math.nextafter(lo, -math.inf)):
            raw = tomllib.loads(EMULATED.read_text())
            raw.setdefault("mekf", {}).setdefault(table, {})[k] = v
            try:
                config_from_mapping(raw, "<f>")
                file_ok = True
            except ConfigError:
                file_ok = False
            assert params.set(name, v)[0] == file_ok, (name, v)
            if v not in (lo, hi):
                assert not file_ok, (name, v)
            assert params.set(name, old)[0]
        assert params.set(name, hi)[0]  # every upper bound is a usable value


def test_heartbeat_limits_beyond_the_schema_range_are_refused_in_the_file():
    raw = tomllib.loads(EMULATED.read_text())
    raw["health"]["heartbeat_fatal_s"][2] = 601.0
    with pytest.raises(ConfigError, match=r"health\.heartbeat_fatal_s.*600"):
        config_from_mapping(raw, "<f>")


def test_a_power_cut_in_the_middle_of_the_save_keeps_the_old_file(qgc, monkeypatch):
    """The write is tmp + fsync + rename: a cut before the rename (here the rename fails, a
    torn temporary file is left) leaves the old complete file, which the restart reads."""
    import json

    qgc.wait(lambda: qgc.app.initialized, seconds=60.0)
    assert _set(qgc, "NAV_R_VEL", 0.25).param_value == F32(0.25)
    path = Path(qgc.app.telemetry._params_path)
    old = path.read_text()
    assert json.loads(old)["NAV_R_VEL"] == F32(0.25)

    def cut(src, dst):
        Path(src).write_text(old[: len(old) // 2])  # torn temporary file
        raise OSError(5, "power cut")

    monkeypatch.setattr(signing.os, "replace", cut)
    pv = _set(qgc, "NAV_R_VEL", 0.5)
    assert pv.param_value == 0.5  # applied now; not saved, and said so
    assert any("parameters not saved" in m.text for m in qgc.seen.get("STATUSTEXT", []))
    assert path.read_text() == old
    monkeypatch.undo()
    q2 = Qgc(path.parents[2])  # <state_dir>/telemetry/state/params.json
    try:
        assert q2.app.telemetry.params.get("NAV_R_VEL").value == F32(0.25)
    finally:
        q2.close()



def test_without_the_guard_a_set_still_reaches_the_filter(tmp_path):
    """guard.enabled = false: the filter is retuned directly (no reference to follow)."""
    from flight.app.app import App

    raw = tomllib.loads(EMULATED.read_text())
    raw["vehicle"]["state_dir"] = str(tmp_path)
    raw["downlink"].update(url="udpout:127.0.0.1:9", key_file=str(tmp_path / "k.key"))
    raw["guard"] = {"enabled": False}
    app = App(config_from_mapping(raw, "<t>"), "<t>", simulated=True, log=lambda m: None)
    try:
        for _ in range(6000):
            if app.initialized:
                break
            app.exe.step()
        assert app.initialized and app.guard is None
        ok, why = app.telemetry.params.set("NAV_R_POS", 6.0)
        assert ok, why
        assert app.mekf.r_pos_var == 36.0 and app.mekf.config["measurement_sigma"][
            "gps_position_m"] == 6.0
        assert not app.telemetry.params.set("NAV_Q_GBIAS", float("nan"))[0]
    finally:
        app.ckpt_writer.close()
