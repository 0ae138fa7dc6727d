"""Flight application (issue 8): bench scenario, warm/cold start, fault isolation, config errors.

Every run uses the emulated devices on the simulated clock (deterministic,
faster than real time). Truth references are independent of the app: scipy's
Euler rotation for the bench attitude, astropy's WGS-84 geodetic conversion for
the position.
"""

import json
import math
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.app.app import App, AppEvent, config_from_mapping, load_config
from drivers.types import Status
from flight.fsw.checkpoint import RestoreStatus, SaveStatus
from flight.config import ConfigError
from flight.fsw.executive import Mode
from tests.alloc import measure
from tests.conventions import from_scipy

ROOT = Path(__file__).resolve().parents[1]
EMULATED = ROOT / "deploy" / "vehicle-pi-emulated.toml"


@pytest.fixture(autouse=True)
def _stop_checkpoint_writers(monkeypatch):
    """Stop the checkpoint-writer thread of every App a test built and did not shut down.

    Without it each such App leaves an idle thread for the rest of the session,
    which other tests' tracemalloc windows would see (tracemalloc counts all
    threads)."""
    built = []
    init = App.__init__

    def tracking_init(self, *args, **kwargs):
        built.append(self)
        init(self, *args, **kwargs)

    monkeypatch.setattr(App, "__init__", tracking_init)
    yield
    for app in built:
        writer = getattr(app, "ckpt_writer", None)
        if writer is not None:
            writer.close()


def raw_config(tmp_path, **overrides):
    raw = tomllib.loads(EMULATED.read_text())
    raw["vehicle"]["state_dir"] = str(tmp_path)
    raw["downlink"]["enabled"] = False
    for table, values in overrides.items():
        raw.setdefault(table, {}).update(values)
    return raw


def make_app(tmp_path, wall=None, quiet=True, **overrides):
    cfg = config_from_mapping(raw_config(tmp_path, **overrides), "<test>")
    return App(cfg, "<test>", simulated=True, wall_clock_ns=wall,
               log=(lambda m: None) if quiet else None)


def att_error_deg(q_est, q_true):
    d = float(abs(np.dot(q_est, q_true)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def events(app):
    return app.events.drain()


class Wall:
    """Adjustable wall clock (checkpoint time base) for restart tests."""

    def __init__(self, t_ns=1_750_000_000 * 10**9):
        self.t_ns = t_ns

    def __call__(self):
        return self.t_ns


# ---------------------------------------------------------------- bench scenario

def test_app_bench_scenario_initialises_and_agrees_with_truth(tmp_path):
    app = make_app(tmp_path)
    app.run(duration_s=10.0)
    s = app.summary()
    assert s["start"] == "cold" and s["cold_reason"] == "NO_FILE"
    assert app.initialized and app.filter_healthy(), s
    assert app.exe.mode == Mode.NOMINAL
    assert s["executive"]["slips"] == 0
    c = app.counters
    assert c["pos_updates"] >= 40 and c["vel_updates"] >= 40 and c["quat_updates"] >= 40
    assert c["triad_failures"] == 0
    # attitude w.r.t. NED: the bench truth from scipy's z-y-x Euler angles
    yaw, pitch, roll = app.cfg["emulation"]["attitude_ypr_deg"]
    q_true = from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True))
    app.task_nav_snapshot()
    assert att_error_deg(app.snapshot.q_body_ned, q_true) < 3.0
    # the last TRIAD measurement itself (gravity + WMM field)
    assert att_error_deg(app._q_ned, q_true) < 3.0
    # position: astropy WGS-84 geodetic -> ITRS, within the GPS noise (2 m per axis)
    from astropy import units as u
    from astropy.coordinates import EarthLocation

    e = app.cfg["emulation"]
    loc = EarthLocation.from_geodetic(e["lon_deg"] * u.deg, e["lat_deg"] * u.deg,
                                      e["height_m"] * u.m, ellipsoid="WGS84")
    r_true = np.array([loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)])
    assert np.linalg.norm(app.snapshot.r_ecef_m - r_true) < 3.0 * 2.0 * math.sqrt(3.0)
    # velocity relative to the Earth: at rest
    assert abs(math.degrees(app.snapshot.lat_rad) - e["lat_deg"]) < 1e-4


def test_app_telemetry_reaches_a_udp_ground_station(tmp_path):
    import socket

    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    ground.settimeout(0.0)
    port = ground.getsockname()[1]
    raw = raw_config(tmp_path)
    raw["downlink"].update(enabled=True, url=f"udpout:127.0.0.1:{port}",
                           key_file=str(tmp_path / "k.key"), create_key=True)
    app = App(config_from_mapping(raw, "<test>"), "<test>", simulated=True, log=lambda m: None)
    app.run(duration_s=3.0)
    packets = []
    while True:
        try:
            packets.append(ground.recv(2048))
        except BlockingIOError:
            break
    ground.close()
    assert len(packets) > 5
    assert all(p[0] == 0xFD for p in packets)  # MAVLink 2 start byte
    assert app.exe.task("telemetry").failures == 0


# ---------------------------------------------------------------- checkpoints

def test_app_checkpoint_round_trip_warm_start_restores_the_state(tmp_path):
    wall = Wall()
    a = make_app(tmp_path, wall=wall)
    a.run(duration_s=6.0)  # periodic checkpoints + the final one at shutdown
    assert a.counters["checkpoints"] >= 2
    saved = {k: np.array(v) for k, v in (("r", a.mekf.position_eci_m),
                                          ("v", a.mekf.velocity_eci_m_s),
                                          ("q", a.mekf.q_body_eci), ("P", a.mekf.covariance),
                                          ("b_g", a.mekf.sensor_error("b_g")),
                                          ("s_a", a.mekf.sensor_error("s_a")))}
    t_saved = a.mekf.t_s
    wall.t_ns += 10**8  # restart 0.1 s later
    b = make_app(tmp_path, wall=wall)
    assert b.start_kind == "warm" and b.initialized
    for k, v in saved.items():
        got = {"r": b.mekf.position_eci_m, "v": b.mekf.velocity_eci_m_s, "q": b.mekf.q_body_eci,
               "P": b.mekf.covariance}.get(k)
        got = b.mekf.sensor_error(k) if got is None else got
        np.testing.assert_array_equal(got, v, err_msg=k)
    assert b.mekf.t_s == t_saved
    assert b.filter_epoch.minus(a.filter_epoch) == 0.0
    codes = [e[2] for e in events(b)]
    assert AppEvent.WARM_START in codes and AppEvent.COLD_START not in codes


def test_app_warm_start_continues_with_the_restored_covariance(tmp_path):
    wall = Wall()
    a = make_app(tmp_path, wall=wall)
    a.run(duration_s=4.0)
    sig_att = a.mekf.sigma("att").copy()
    wall.t_ns += 10**8
    b = make_app(tmp_path, wall=wall)
    b.run(duration_s=2.0)
    assert b.filter_healthy() and b.counters["pos_updates"] > 0
    assert b.mekf.counters["reinitializations"] == 0
    # not reset to the 0.1 rad prior: the restored, converged covariance went on
    assert np.all(b.mekf.sigma("att") < 2.0 * sig_att)
    assert np.all(b.mekf.sigma("att") < 0.05)


@pytest.mark.parametrize("damage, reason", [
    ("payload", RestoreStatus.BAD_PAYLOAD_CRC),
    ("truncate", RestoreStatus.TRUNCATED),
    ("stale", RestoreStatus.STALE),
    ("none", RestoreStatus.NO_FILE),
])
def test_app_bad_checkpoint_is_a_cold_start_with_the_named_reason(tmp_path, damage, reason):
    wall = Wall()
    a = make_app(tmp_path, wall=wall, checkpoint={"keep_previous": False})
    a.run(duration_s=3.0)
    path = Path(a.ckpt_path)
    data = bytearray(path.read_bytes())
    if damage == "payload":
        data[100] ^= 0x01
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(bytes(data[:30]))
    elif damage == "stale":
        wall.t_ns += int((a.cfg["checkpoint"]["max_age_s"] + 1) * 1e9)
    else:
        path.unlink()
    b = make_app(tmp_path, wall=wall, checkpoint={"keep_previous": False})
    assert b.start_kind == "cold" and b.cold_reason == reason
    cold = [e for e in events(b) if e[2] == AppEvent.COLD_START]
    assert cold and cold[0][3] == int(reason)
    b.run(duration_s=3.0)  # and it still comes up cold
    assert b.initialized and b.filter_healthy()


# ---------------------------------------------------------------- fault isolation

def test_app_raising_gps_decoder_does_not_kill_the_app(tmp_path):
    app = make_app(tmp_path)
    real = app.gps_rx.feed
    calls = {"n": 0}

    def flaky(data):
        calls["n"] += 1
        if calls["n"] <= 3:
            raise ValueError("injected decoder fault")
        return real(data)

    app.gps_rx.feed = flaky
    app.run(duration_s=8.0)
    t = app.exe.task("gps_read")
    assert t.failures == 3 and t.enabled and t.last_error == "ValueError"
    assert app.filter_healthy() and app.exe.mode == Mode.NOMINAL
    assert app.exe.task("propagate").failures == 0


def test_app_garbage_on_the_gps_line_is_counted_not_fatal(tmp_path):
    app = make_app(tmp_path, emulation={"gps_garbage_per_s": 4.0})
    app.run(duration_s=6.0)
    assert app.exe.task("gps_read").failures == 0
    assert app.filter_healthy() and app.counters["pos_updates"] > 10


class DeadImu:
    def start(self):
        from drivers.types import Status

        return Status.OK

    def read(self, sample):
        from drivers.types import Status

        sample.status = Status.TIMEOUT
        return Status.TIMEOUT


def test_app_dead_imu_enters_safe_mode_and_holds_the_watchdog(tmp_path):
    cfg = config_from_mapping(raw_config(tmp_path), "<test>")
    app = App(cfg, "<test>", simulated=True, imu=DeadImu(), log=lambda m: None,
              world=None)
    app.run(duration_s=2.0)
    t = app.exe.task("imu_read")
    assert t.failures > 0 and not t.enabled and t.last_error == "SensorDataLost"
    assert app.exe.mode == Mode.SAFE and not app.health.petting
    assert not app.initialized


# ---------------------------------------------------------------- configuration

def test_app_bad_config_key_names_key_and_file(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text(EMULATED.read_text().replace("[rates]", "[rates]\nimu_hzz = 3.0"))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "rates.imu_hzz" in str(e.value)
    p.write_text(EMULATED.read_text().replace("gps_hz = 20.0", "gps_hz = 30.0"))
    with pytest.raises(ConfigError, match=r"rates\.gps_hz"):
        load_config(p)
    p.write_text(EMULATED.read_text().replace("[mekf.filter]", "[mekf.filter]\nblocks = ['x']"))
    with pytest.raises(ConfigError, match=r"mekf\.filter\.blocks"):
        load_config(p)


def test_config_huge_integer_and_unreadable_files_are_config_errors(tmp_path):
    from flight import config
    p = tmp_path / "v.toml"
    # 1e400 does not fit a float (max ~1.8e308): float() raises OverflowError.
    p.write_text(EMULATED.read_text().replace("frame_rate_hz = 100.0",
                                              "frame_rate_hz = 1" + "0" * 400))
    with pytest.raises(ConfigError, match=r"executive\.frame_rate_hz") as e:
        load_config(p)
    assert str(p) in str(e.value)
    schema = {"a": config.Field(float, 1.0)}
    p.write_text("a = 1" + "0" * 400)
    with pytest.raises(ConfigError, match=r"key 'a'.*does not fit a float"):
        config.load(p, schema)
    p.write_text("a = 1" + "0" * 5000)  # tomllib's int() refuses > 4300 digits (ValueError)
    for load in (lambda q: config.load(q, schema), load_config):
        with pytest.raises(ConfigError, match=re.escape(str(p))):
            load(p)
    # A directory and undecodable bytes: the generic loader (filter, telemetry files) too.
    d = tmp_path / "cfgdir"
    d.mkdir()
    b = tmp_path / "bin.toml"
    b.write_bytes(b"\xff\xfe[vehicle]\n")
    for q in (d, b):
        for load in (lambda q: config.load(q, schema), load_config):
            with pytest.raises(ConfigError, match=re.escape(str(q)) + r".*cannot read"):
                load(q)


def test_emulation_start_time_errors_name_the_key(tmp_path):
    # Not a time; before UTC leap seconds exist (1972); after WMM-2025's span (2030).
    for utc, why in (("garbage", "ISO 8601"), ("1900-01-01T00:00:00Z", "1972"),
                     ("2040-06-01T12:00:00Z", "EXPIRED")):
        with pytest.raises(ConfigError, match=r"key 'emulation\.start_utc'.*" + why):
            make_app(tmp_path, emulation={"start_utc": utc})


def test_app_deploy_configs_validate():
    for name in ("vehicle-pi.toml", "vehicle-pi-emulated.toml"):
        cfg = load_config(ROOT / "deploy" / name)
        assert cfg["executive"]["frame_rate_hz"] == 100.0


def test_app_cli_runs_the_emulated_config_and_exits_0(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text(EMULATED.read_text().replace('state_dir = ""', f'state_dir = "{tmp_path}"'))
    r = subprocess.run([sys.executable, "-m", "flight", "--config", str(p), "--duration", "2",
                        "--simulated-clock"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "flight", "--config", str(tmp_path / "none.toml")],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "none.toml" in r.stderr and "file not found" in r.stderr


def test_app_cli_shipped_emulated_config_exits_0():
    r = subprocess.run([sys.executable, "-m", "flight", "--config", str(EMULATED), "--duration",
                        "2", "--simulated-clock"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr


# ---------------------------------------------------------------- checkpoint writes off the frame

def test_app_checkpoint_writes_never_fsync_in_the_cyclic_thread(tmp_path, monkeypatch):
    """The periodic checkpoint's blocking I/O (fsync) runs in the writer thread; only the
    final checkpoint at shutdown is written synchronously, after the frames have ended.

    The simulated clock jumps to each deadline without waiting, so a loop that never
    blocks would leave the writer only the GIL's switch interval (it coalesces, see
    flight/fsw/checkpoint_writer.py); here each simulated wait also idles 1 ms of real time,
    as the OBC idles most of each 10 ms frame, and the writer must keep up."""
    import threading

    from flight.fsw import checkpoint as ckpt
    from flight.fsw.executive import SimulatedClock

    sim_sleep = SimulatedClock.sleep_until_ns

    def idle_then_sleep(self, t_ns):
        time.sleep(0.001)
        sim_sleep(self, t_ns)

    monkeypatch.setattr(SimulatedClock, "sleep_until_ns", idle_then_sleep)

    real_fsync = ckpt.os.fsync
    calls = []

    def spy(fd):
        calls.append((threading.current_thread().name, app.exe.in_frame))
        return real_fsync(fd)

    monkeypatch.setattr(ckpt.os, "fsync", spy)
    app = make_app(tmp_path, checkpoint={"period_s": 1.0})
    app.run(duration_s=8.0)
    main = threading.main_thread().name
    assert not any(name == main for name, f in calls if f), calls  # never inside a frame
    n_main = sum(name == main for name, _ in calls)
    assert all(name == main for name, _ in calls[-n_main:])  # main: only the final save
    assert sum(name == "checkpoint-writer" for name, _ in calls) >= 5
    assert calls[-1][0] == threading.main_thread().name  # the final, synchronous save
    w = app.ckpt_writer
    assert w.written >= 5 and w.failed == 0
    assert app.counters["checkpoints"] == w.written
    assert app.exe.slips == 0
    status, payload = app.checkpoint.restore(app.wall_clock_ns(), None)
    assert status == RestoreStatus.OK
    np.testing.assert_array_equal(payload["P"], app.mekf.covariance)


def test_app_checkpoint_write_failure_is_an_event_not_a_task_failure(tmp_path):
    app = make_app(tmp_path, checkpoint={"period_s": 1.0})
    exe = app.exe
    for _ in range(300):  # 3 s of frames: initialised, checkpoints written
        exe.step()
    assert app.ckpt_writer.flush(5.0)
    for _ in range(100):  # the 1 Hz checkpoint task reports the writer's completions
        exe.step()
    assert app.counters["checkpoints"] >= 1 and app.counters["checkpoint_failures"] == 0
    # the checkpoint directory is replaced by a file: every later write is an OS error
    d = tmp_path / "gone"
    d.write_text("not a directory")
    app.checkpoint.tmp_path = str(d / "x.tmp")
    # three 1 s checkpoint periods, each write finished before the next (the simulated
    # clock never idles, so unflushed submissions would coalesce into one write)
    for _ in range(3):
        for _ in range(100):
            exe.step()
        assert app.ckpt_writer.flush(5.0)
    for _ in range(100):
        exe.step()
    failed = [e for e in events(app) if e[2] == AppEvent.CHECKPOINT_FAILED]
    assert failed and failed[0][3] == int(SaveStatus.IO_ERROR)
    assert app.counters["checkpoint_failures"] >= 2
    assert exe.task("checkpoint").failures == 0 and app.filter_healthy()
    app.shutdown()


# ---------------------------------------------------------------- allocation on the cyclic path

def running_app(tmp_path, seconds=3.0, **overrides):
    """An app stepped frame by frame (no run(): the test owns the loop), initialised."""
    app = make_app(tmp_path, **overrides)
    for _ in range(round(seconds * app.cfg["executive"]["frame_rate_hz"])):
        app.exe.step()
    assert app.initialized and app.filter_healthy()
    return app


class ReplayImu:
    """Recorded IMU samples replayed in place, stamped with the current clock.

    Allocates nothing per read (row views are built once), so an allocation
    measurement sees the app's task, not the register-level device model.
    """

    def __init__(self, rows, now_s):
        self.now_s = now_s
        self.gyro = [r[0] for r in rows]
        self.accel = [r[1] for r in rows]
        self.mag = [r[2] for r in rows]
        self.meta = [r[3] for r in rows]  # (flags, has_mag, temp_c)
        self.i = 0

    def start(self):
        return Status.OK

    def read(self, s):
        i = self.i
        self.i = i + 1 if i + 1 < len(self.gyro) else 0
        s.t_s = self.now_s()
        np.copyto(s.gyro_rad_s, self.gyro[i])
        np.copyto(s.accel_m_s2, self.accel[i])
        np.copyto(s.mag_nt, self.mag[i])
        s.flags, s.has_mag, s.temp_c = self.meta[i]
        s.status = Status.OK
        return Status.OK


def replaying_app(tmp_path):
    """An initialised app whose IMU replays 2 s recorded from the emulated ICM-20948."""
    app = running_app(tmp_path)
    rows = []
    real_read = app.imu.read

    def recording_read(s):
        st = real_read(s)
        if st == Status.OK:
            rows.append((s.gyro_rad_s.copy(), s.accel_m_s2.copy(), s.mag_nt.copy(),
                         (s.flags, s.has_mag, s.temp_c)))
        return st

    app.imu.read = recording_read
    for _ in range(200):
        app.exe.step()
    assert len(rows) > 150 and any(r[3][1] for r in rows)
    app.imu = ReplayImu(rows, app.now_s)
    return app


@pytest.mark.parametrize("tasks", [("imu_read", "propagate"), ("imu_read", "propagate", "attitude"),
                                   ("nav_snapshot",)])
def test_app_estimator_tasks_allocate_nothing_per_frame(tmp_path, tasks):
    """Estimator tasks on the cyclic path: no net growth, no array-sized transient.

    The simulated clock advances one frame per cycle (the emulated world does not:
    its device models are test doubles); the clock step alone is the floor."""
    app = replaying_app(tmp_path)
    clock = app.base_clock
    period = app.exe.period_ns
    fns = [getattr(app, "task_" + t) for t in tasks]
    counters = dict(app.counters)

    def clock_only():
        clock.advance_ns(period)

    def cycle():
        clock.advance_ns(period)
        for f in fns:
            f()

    _, peak_floor = measure(clock_only, 2000)
    net, peak = measure(cycle, 2000)
    assert net <= 64, (tasks, net)
    # Transients are numpy view objects and floats freed at once (measured 0.4-1.5 kB for
    # imu_read+propagate and nav_snapshot, ~3 kB with TRIAD's build); a copy of the 42x42
    # covariance alone would be 14 kB, so 4 kB excludes every covariance-sized temporary.
    assert peak - peak_floor < 4096, (tasks, peak, peak_floor)
    c = app.counters
    if "propagate" in tasks:
        assert c["imu_ok"] - counters["imu_ok"] > 1900 and app.mekf.t_s > 20.0
    if "attitude" in tasks:
        assert c["quat_updates"] - counters["quat_updates"] > 1900


def test_app_whole_cycle_memory_is_flat_over_thousands_of_frames(tmp_path):
    """GPS decoding (bytes -> sentences -> fix objects) and MAVLink encoding allocate
    short-lived objects per fix / packet; over many frames the app's memory must stay
    flat: the growth does not scale with the number of frames."""
    import socket

    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    port = ground.getsockname()[1]
    try:
        app = running_app(tmp_path, downlink={"enabled": True, "url": f"udpout:127.0.0.1:{port}",
                                              "key_file": str(tmp_path / "k.key"),
                                              "create_key": True},
                          checkpoint={"period_s": 1.0})
        exe = app.exe
        net_short, _ = measure(exe.step, 1000)
        net_long, _ = measure(exe.step, 4000)
    finally:
        ground.close()
    assert exe.slips == 0 and app.counters["pos_updates"] > 200
    assert app.ckpt_writer.submitted > 25
    # 2000 frames (20 s: 100 fixes, 200 telemetry ticks, 20 checkpoints) in the second
    # half of the long run: a per-frame leak of even 8 B would show as 16 kB
    assert net_short < 8192, net_short
    assert net_long < 8192, net_long
    app.shutdown()


# ---------------------------------------------------------------- SIGTERM (systemd stop)

def test_app_sigterm_exits_cleanly_with_a_restorable_final_checkpoint(tmp_path):
    """``systemctl stop`` sends SIGTERM: the real process, on the real-time clock, must
    finish its frame, write a final checkpoint and exit 0; the file must restore."""
    import os
    import signal
    import time

    from flight.app.app import CHECKPOINT_SCHEMA_VERSION, _checkpoint_layout
    from flight.fsw.checkpoint import Checkpoint

    p = tmp_path / "v.toml"
    p.write_text(EMULATED.read_text().replace('state_dir = ""', f'state_dir = "{tmp_path}"'))
    ckpt_path = tmp_path / "mekf.ckpt"
    proc = subprocess.Popen([sys.executable, "-m", "flight", "--config", str(p), "--summary"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not ckpt_path.exists():  # the first periodic checkpoint: filter initialised
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 60 s"
            time.sleep(0.1)
        layout = _checkpoint_layout(42)
        _, first = Checkpoint(ckpt_path, layout, CHECKPOINT_SCHEMA_VERSION).restore(None, None)
        # wait for the filter to fly on (a later periodic checkpoint ~1 s of filter time
        # on), not for a fixed wall time: a loaded machine only makes this slower
        while True:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline + 60.0, "the filter time did not advance 1 s"
            st, later = Checkpoint(ckpt_path, layout, CHECKPOINT_SCHEMA_VERSION).restore(None, None)
            if st == RestoreStatus.OK and later["t_s"] > first["t_s"] + 0.9:
                break
            time.sleep(0.1)
        t_term_ns = time.time_ns()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    s = json.loads(out)
    assert s["filter_healthy"] and s["counters"]["checkpoint_failures"] == 0
    assert s["counters"]["checkpoints"] >= 2  # the periodic one(s) and the final one
    assert not os.path.exists(str(ckpt_path) + ".tmp")
    ck = Checkpoint(ckpt_path, layout, CHECKPOINT_SCHEMA_VERSION)
    status, final = ck.restore(None, 600.0)
    assert status == RestoreStatus.OK
    assert ck.restored_t_ns >= t_term_ns  # written after the signal: the final checkpoint
    assert final["t_s"] > first["t_s"] + 0.9  # about 1 s of filter time later
    assert np.all(np.isfinite(final["P"])) and abs(np.linalg.norm(final["q"]) - 1.0) < 1e-9
    # and the flight software itself warm-starts from it
    b = App(load_config(p), str(p), log=lambda m: None)
    assert b.start_kind == "warm" and b.initialized
    np.testing.assert_array_equal(b.mekf.covariance, final["P"])
    b.shutdown()


# ---------------------------------------------------------------- fault findings (issue 11)
# The faults are injected at the driver boundary (the sample the IMU driver returns, the
# bytes the GPS port delivers) or in the filter's memory; the references are the
# injection itself: which samples were corrupted, when the bytes stopped, which bit flipped.

from flight.app.app import AppStatus  # noqa: E402
from flight.nav.mekf import MekfStatus  # noqa: E402
from flight.fsw.param_guard import Upset  # noqa: E402


def step_s(app, seconds):
    for _ in range(round(seconds * app.cfg["executive"]["frame_rate_hz"])):
        app.exe.step()


def codes_args(app, code):
    return [e[3] for e in events(app) if e[2] == code]


@pytest.mark.parametrize("kind", ["nan", "zero", "flagged"])
def test_app_invalid_magnetometer_is_counted_flagged_and_recovers(tmp_path, kind):
    """Req. (issue 11, 1): every unusable magnetometer sample (NaN, zero field, driver flag)
    is counted, the attitude task's MAG_INVALID is counted, the MAG health bit (SYS_STATUS
    via NavSnapshot.mag_ok) and AppStatus.MAG_INVALID reach the snapshot, one event per run."""
    from drivers.types import SampleFlags

    app = running_app(tmp_path, seconds=4.0)
    events(app)
    real = app.imu.read
    injected = {"n": 0, "on": True}

    def broken(s):
        st = real(s)
        if injected["on"] and st == Status.OK and s.has_mag and not s.flags & SampleFlags.MAG_STALE:
            injected["n"] += 1
            if kind == "nan":
                s.mag_nt[1] = math.nan
            elif kind == "zero":
                s.mag_nt[:] = 0.0
            else:
                s.flags |= SampleFlags.MAG_INVALID
        return st

    app.imu.read = broken
    c0 = dict(app.counters)
    step_s(app, 1.0)
    app.task_nav_snapshot()
    s = app.snapshot
    assert injected["n"] > 20
    assert app.counters["mag_invalid"] - c0["mag_invalid"] == injected["n"]
    assert app.counters["attitude_mag_invalid"] - c0["attitude_mag_invalid"] >= 3  # 5 Hz, > 0.25 s
    assert app.counters["quat_updates"] - c0["quat_updates"] <= 2  # only those within 0.25 s
    assert not s.mag_ok
    assert s.app_status & AppStatus.MAG_INVALID and s.status_word & AppStatus.MAG_INVALID
    assert len(codes_args(app, AppEvent.MAG_INVALID)) == 1  # one event for the run
    injected["on"] = False
    step_s(app, 1.0)
    app.task_nav_snapshot()
    assert app.snapshot.mag_ok and not app.snapshot.status_word & AppStatus.MAG_INVALID
    assert app.counters["quat_updates"] - c0["quat_updates"] >= 4 and app.filter_healthy()


def test_app_gps_silence_sets_stale_with_fix_age_and_events(tmp_path):
    """Req. (issue 11, 2): the age of the last used fix reaches the snapshot; after
    gps.stale_after_s of silence GPS_STALE is set (status word, SYS_STATUS GPS health off)
    with one event, and the next fix clears it with a GPS_FRESH event giving the silence."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    real = app.gps_port.read_into
    line = {"silent": False, "last_bytes_t": math.nan}

    def port(buf):
        st, n = real(buf)
        if line["silent"]:
            return Status.OK, 0  # the receiver's bytes never reach us
        if n:
            line["last_bytes_t"] = app.now_s()
        return st, n

    app.gps_port.read_into = port
    step_s(app, 0.5)
    stale_after = app.cfg["gps"]["stale_after_s"]
    line["silent"] = True
    t_cut = app.now_s()
    step_s(app, stale_after - 0.3)
    app.task_nav_snapshot()
    s = app.snapshot
    assert not s.status_word & AppStatus.GPS_STALE and s.gps_ok
    # age of the last fix: from the last bytes delivered (a fix is decoded when read)
    assert abs(s.gps_fix_age_s - (app.now_s() - line["last_bytes_t"])) < 1e-6
    step_s(app, 3.0)
    app.task_nav_snapshot()
    s = app.snapshot
    assert s.gps_fix_age_s > stale_after + 2.5
    assert s.status_word & AppStatus.GPS_STALE and s.app_status & AppStatus.GPS_STALE
    assert not s.gps_ok
    stale = codes_args(app, AppEvent.GPS_STALE)
    gps_period = 1.0 / app.cfg["rates"]["gps_hz"]
    assert len(stale) == 1 and stale_after * 1000 < stale[0] <= (stale_after + gps_period) * 1000 + 1
    assert app.counters["gps_stale_entries"] == 1
    silence = app.now_s() - line["last_bytes_t"]
    line["silent"] = False
    step_s(app, 1.0)
    app.task_nav_snapshot()
    s = app.snapshot
    assert not s.status_word & AppStatus.GPS_STALE and s.gps_ok and s.gps_fix_age_s < 0.5
    fresh = codes_args(app, AppEvent.GPS_FRESH)
    fix_period = 1.0 / app.cfg["gps"]["rate_hz"]
    assert len(fresh) == 1 and abs(fresh[0] / 1000.0 - silence) < fix_period + gps_period
    assert t_cut < app.now_s() and app.filter_healthy()


def test_app_gps_stale_threshold_is_validated(tmp_path):
    with pytest.raises(ConfigError, match=r"gps\.stale_after_s"):
        config_from_mapping(raw_config(tmp_path, gps={"stale_after_s": 0.1}), "<test>")
    with pytest.raises(ConfigError, match=r"guard\.invariants_hz"):
        config_from_mapping(raw_config(tmp_path, guard={"invariants_hz": 7.0}), "<test>")


def flip(arr, flat_index, bit):
    """Flip one bit of a float64 array element in place (the upset)."""
    v = arr.reshape(-1).view(np.uint64)
    v[flat_index] ^= np.uint64(1) << np.uint64(bit)


def test_app_parameter_upset_is_repaired_from_the_reference_next_frame(tmp_path):
    """Req. (issue 11, 3): a bit flip in a loaded parameter (the lever arm) is found by the
    CRC at the next frame start and repaired; the filter keeps running (no re-init)."""
    app = running_app(tmp_path, seconds=3.0)
    events(app)
    mk = app.mekf
    before = mk.lever_arm_body_m.copy()
    flip(mk.lever_arm_body_m, 1, 61)
    assert not np.array_equal(mk.lever_arm_body_m, before)
    app.exe.step()
    np.testing.assert_array_equal(mk.lever_arm_body_m, before)
    assert app.counters["upsets_detected"] == 1 and app.counters["param_repairs"] == 1
    assert app.counters["upset_reinits"] == 0
    (arg,) = codes_args_once = [a for a in codes_args(app, AppEvent.UPSET_DETECTED)]
    assert arg & Upset.PARAM_CRC and codes_args_once
    app.task_nav_snapshot()
    assert app.snapshot.status_word & AppStatus.UPSET
    step_s(app, 1.5)
    app.task_nav_snapshot()
    assert not app.snapshot.status_word & AppStatus.UPSET and app.filter_healthy()


@pytest.mark.parametrize("target, index, bit", [("P", 3 * 42 + 3, 52), ("b_g", 0, 62),
                                                ("q", 2, 40)])
def test_app_state_upset_is_detected_and_the_filter_reinitialises(tmp_path, target, index, bit):
    """Req. (issue 11, 3): a bit flip in the state or covariance between frames breaks the
    seal at the next frame start; the filter re-initialises from the next fix + TRIAD and
    the attitude returns to the bench truth (scipy Euler angles)."""
    app = running_app(tmp_path, seconds=4.0)
    events(app)
    mk = app.mekf
    arr = getattr(mk, target)  # the filter's own memory (as hil/faults/seu.py flips it)
    flip(arr, index, bit)
    app.exe.step()
    assert app.counters["upsets_detected"] == 1 and app.counters["upset_reinits"] == 1
    (arg,) = codes_args(app, AppEvent.UPSET_DETECTED)
    assert arg & Upset.STATE_SEAL
    assert mk.status & MekfStatus.REINIT_PENDING
    reinit0 = mk.counters["reinitializations"]
    step_s(app, 3.0)
    assert mk.counters["reinitializations"] == reinit0 + 1 and app.filter_healthy()
    assert app.counters["upsets_detected"] == 1  # no further detection after the recovery
    lim = 10.0 * np.sqrt(mk.P0_diag[mk.index["b_g"]])
    assert np.all(np.abs(mk.sensor_error("b_g")) < lim)  # the implausible bias was reset
    yaw, pitch, roll = app.cfg["emulation"]["attitude_ypr_deg"]
    q_true = from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True))
    app.task_nav_snapshot()
    assert att_error_deg(app.snapshot.q_body_ned, q_true) < 3.0


def in_operation(app, action, op="propagate"):
    """Run ``action`` once inside the filter's next ``op`` (after the operation's own work
    and its entry check, before its exit seal): the one place an upset escapes the seal.
    Returns a dict whose "done" says when it ran."""
    mk = app.mekf
    real = getattr(mk, op)
    hit = {"done": False}

    def corrupting(*a, **k):
        out = real(*a, **k)
        if not hit["done"]:
            hit["done"] = True
            del mk.__dict__[op]
            action()
        return out

    setattr(mk, op, corrupting)
    return hit


def test_app_in_frame_upset_is_caught_by_the_invariants(tmp_path):
    """An upset inside a filter operation (after its entry check, before its exit seal)
    escapes the seal: the
    invariants catch it within their period. An exponent flip of a bias stays finite:
    1e3 m/s^2 is ~12 000 prior sigmas (0.08 m/s^2, mission spec Table 1). Two layers run
    that plausibility check at 10 Hz, the App's guard (guard.invariants_hz) and the
    filter's own invariant check (Mekf._implausible_estimate); and the guard's motion
    check at the next propagate's exit (the bias turns into an acceleration no
    accelerometer measures); whichever runs first restarts the filter, and the restart
    resets the implausible estimate."""
    app = running_app(tmp_path, seconds=4.0)
    mk = app.mekf
    hit = in_operation(app, lambda: mk.b_a.__setitem__(1, 1e3))
    frames = round(app.cfg["executive"]["frame_rate_hz"] / app.cfg["guard"]["invariants_hz"])
    step_s(app, 1.0)
    assert hit["done"]
    # (the next propagate's motion check sees the 1e3 m/s^2 bias first: 10 m/s in 10 ms)
    by_guard = app.guard.detections["IMPLAUSIBLE"] + app.guard.detections["IMPLAUSIBLE_MOTION"]
    by_filter = mk.counters["divergences"]
    assert by_guard + by_filter == 1 and app.counters["upset_reinits"] == by_guard
    assert app.guard.detections["STATE_SEAL"] == 0 and frames == 10
    step_s(app, 3.0)
    assert app.filter_healthy() and abs(mk.sensor_error("b_a")[1]) < 10 * 0.08


def test_app_guard_tasks_allocate_nothing_per_frame(tmp_path):
    """The guard's every-frame work (parameter CRC, state seal and its check) allocates
    nothing; the full invariant set leaves no lasting allocation either. Known: inside
    ParamGuard.invariants numpy makes ~30 kB of transient buffers (np.subtract(p, p.T,
    out=...) and np.multiply.outer(..., out=...)), freed at once: reported to the owner
    of flight/fsw/param_guard.py; one more reason it runs at guard.invariants_hz only."""
    app = running_app(tmp_path, seconds=3.0)
    check, seal = app.task_guard_check, app.task_guard_seal

    def cycle():
        check()
        seal()

    app._guard_inv_every = 10**6  # the every-frame part alone
    seal()  # (the period is under the App's scalar seal: a change between frames is an upset)
    net, peak = measure(cycle, 2000)
    assert net <= 64 and peak < 4096, (net, peak)
    app._guard_inv_every = 1  # and the invariants every frame
    seal()
    net, _ = measure(cycle, 2000)
    assert net <= 64, net
    assert app.counters["upsets_detected"] == 0


# ---------------------------------------------------------------- review: meaningless config values


def _bad_file(tmp_path, old, new):
    text = EMULATED.read_text()
    assert old in text, old
    p = tmp_path / "v.toml"
    p.write_text(text.replace(old, new))
    return p


def _rejects(p, key_regex):
    with pytest.raises(ConfigError, match=key_regex) as e:
        load_config(p)
    assert str(p) in str(e.value)
    return str(e.value)


_WARN = "heartbeat_warn_s  = [0.05,       0.05,        2.0,        2.0,        2.0]"
_CRIT = 'critical = ["imu_read", "propagate"]'
_TASKS = 'heartbeat_tasks   = ["imu_read", "propagate", "gps_read", "attitude", "telemetry"]'


def test_config_health_lists_of_the_wrong_length_are_rejected_at_load(tmp_path):
    _rejects(_bad_file(tmp_path, _WARN, "heartbeat_warn_s = [0.05]"),
             r"key 'health\.heartbeat_warn_s'.*1 elements.*heartbeat_tasks has 5")
    _rejects(_bad_file(tmp_path, "heartbeat_fatal_s = [0.5,", "heartbeat_fatal_s = [0.5, 0.5,"),
             r"key 'health\.heartbeat_fatal_s'")
    _rejects(_bad_file(tmp_path, _WARN, _WARN.replace("0.05,       0.05", "0.05,       5.0")),
             r"key 'health\.heartbeat_fatal_s\[1\]'.*warn_s < fatal_s")


def test_config_health_names_of_unknown_tasks_are_rejected_at_load(tmp_path):
    _rejects(_bad_file(tmp_path, _CRIT, 'critical = ["imu_readx"]'),
             r"key 'health\.critical\[0\]'.*'imu_readx'")
    _rejects(_bad_file(tmp_path, _TASKS, _TASKS.replace('"attitude"', '"atitude"')),
             r"key 'health\.heartbeat_tasks\[3\]'.*unknown task 'atitude'")
    _rejects(_bad_file(tmp_path, _TASKS, _TASKS.replace('"attitude"', '"propagate"')),
             r"key 'health\.heartbeat_tasks\[3\]'.*twice")
    # a critical task that is a real task but has no heartbeat entry
    _rejects(_bad_file(tmp_path, _CRIT, 'critical = ["imu_read", "gps_update"]'),
             r"key 'health\.critical\[1\]'.*not in health\.heartbeat_tasks")


def test_config_task_names_are_the_app_rate_table(tmp_path):
    """vehicle_config.TASK_NAMES (what [health] may name) is exactly the App's topology."""
    from flight.app import vehicle_config
    app = make_app(tmp_path)
    assert sorted(vehicle_config.TASK_NAMES) == sorted(app.exe.task_names)


@pytest.mark.parametrize("url", ["nonsense", "udpout:127.0.0.1", "udpout::14550",
                                 "udpout:127.0.0.1:", "udpout:127.0.0.1:1_0",
                                 "udpout:127.0.0.1: 14550", "udpout:127.0.0.1:+14550",
                                 "udpout:127.0.0.1:0", "udpout:127.0.0.1:65536",
                                 "udpin:0.0.0.0:x", "serial:/dev/ttyS0:0", "serial::57600",
                                 "/dev/ttyS0:-1", "tcp:127.0.0.1:5760"])
def test_config_malformed_downlink_url_is_rejected_at_load(tmp_path, url):
    _rejects(_bad_file(tmp_path, 'url = "udpout:127.0.0.1:14550"', f'url = "{url}"'),
             r"key 'downlink\.url'")


def test_config_wellformed_downlink_urls_are_accepted(tmp_path):
    for url in ("udpout:127.0.0.1:14550", "udpin:0.0.0.0:14550", "udp:localhost:1",
                "serial:/dev/ttyUSB0:57600", "/dev/ttyAMA0:115200"):
        load_config(_bad_file(tmp_path, 'url = "udpout:127.0.0.1:14550"', f'url = "{url}"'))


@pytest.mark.parametrize("old,new,key", [
    ("checkpoint_hz = 1.0", "checkpoint_hz = 1e-300", r"rates\.checkpoint_hz"),
    ("health_hz = 10.0", "health_hz = 1e-300", r"rates\.health_hz"),
    ("attitude_hz = 5.0", "attitude_hz = 1e-6", r"rates\.attitude_hz"),
    ("[downlink]", "[guard]\ninvariants_hz = 1e-300\n[downlink]", r"guard\.invariants_hz"),
    ("[downlink]", "[guard]\ninvariants_hz = 1e-4\n[downlink]", r"guard\.invariants_hz"),
    ("[downlink]", "[guard]\ninvariants_hz = 200.0\n[downlink]", r"guard\.invariants_hz"),
])
def test_config_rates_meaning_never_are_rejected(tmp_path, old, new, key):
    msg = _rejects(_bad_file(tmp_path, old, new), key)
    assert "3600" in msg or "frame rate" in msg


def test_config_rate_at_the_documented_bound_is_accepted(tmp_path):
    from flight.app import vehicle_config
    assert vehicle_config.MAX_PERIOD_S == 3600.0
    cfg = load_config(_bad_file(tmp_path, "checkpoint_hz = 1.0",
                                f"checkpoint_hz = {1.0 / 3600.0!r}\n"))
    assert vehicle_config.rate_divisors(cfg)["checkpoint"] == 360000


def test_config_frame_rate_has_a_range(tmp_path):
    for hz in ("1e-300", "0.5", "2000.0"):
        _rejects(_bad_file(tmp_path, "frame_rate_hz = 100.0", f"frame_rate_hz = {hz}"),
                 r"key 'executive\.frame_rate_hz'")
