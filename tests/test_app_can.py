"""The App with its GPS and magnetometer on DroneCAN (``[can]``, flight.app.can_tasks).

The peripheral is the ``dronecan`` package (tests.dronecan_peripheral) with a dynamic
node id on a python-can virtual bus: it gets its node id from halfsat's allocator,
then publishes Fix2 (from the bench truth plus noise, UTC time tags, a packed 21-element
covariance) and MagneticFieldStrength2 (the bench field plus noise, gauss). References:
astropy's WGS-84 geodetic -> ECEF for the true position, scipy's z-y-x Euler angles for
the true attitude, Python's datetime for the POSIX time tags, dronecan's decode of
halfsat's NodeStatus. Runs on the simulated clock; waits are bounded loops on
observable conditions.
"""

import datetime as dt
import math
import subprocess
import sys
import tomllib
import uuid
from pathlib import Path

import dronecan
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.app.app import App, config_from_mapping
from flight.app.status import AppEvent, AppStatus
from flight.config import ConfigError
from tests.alloc import measure
from tests.conventions import from_scipy
from tests.dronecan_peripheral import Peripheral

ROOT = Path(__file__).resolve().parents[1]
EMULATED = ROOT / "deploy" / "vehicle-pi-emulated.toml"
GNSS = dronecan.uavcan.equipment.gnss
AHRS = dronecan.uavcan.equipment.ahrs
NODE_STATUS = dronecan.uavcan.protocol.NodeStatus
UID = bytes(range(0x40, 0x50))


def raw_config(tmp_path, **can):
    raw = tomllib.loads(EMULATED.read_text())
    raw["vehicle"]["state_dir"] = str(tmp_path)
    raw["downlink"]["enabled"] = False
    raw["can"] = {"enabled": True, "interface": "virtual",
                  "channel": f"halfsat-app-{uuid.uuid4().hex}", "gps": True,
                  "magnetometer": True, **can}
    return raw


class CanBench:
    """The bench world with its GPS and magnetometer replaced by a DroneCAN peripheral.

    Every ``advance_to`` steps the peripheral (allocation first); once it has a node
    id it publishes a Fix2 per GPS epoch (readable ``latency_s`` after its validity
    time, as the NMEA emulation) and MagneticFieldStrength2 at 20 Hz.
    """

    def __init__(self, world, periph, start_utc, gps_period_s, latency_s, seed=5):
        self.world = world
        self.p = periph
        self.t0_posix = dt.datetime.fromisoformat(start_utc.replace("Z", "+00:00")).timestamp()
        self.period = gps_period_s
        self.latency = latency_s
        self.rng = np.random.default_rng(seed)
        self._k = None
        self._next_mag = 0.0
        self.fixes = self.mags = 0

    def advance_to(self, t_s):
        w = self.world
        w.advance_to(t_s)
        p = self.p
        p.step(t_s)
        if p.node_id is None:
            return
        if self._k is None:
            self._k = math.ceil(t_s / self.period)
        while self._k * self.period + self.latency <= t_s:
            self._send_fix(self._k * self.period)
            self._k += 1
        while self._next_mag <= t_s:
            b = w.b_body_nt + self.rng.normal(0.0, w.sig_m, 3)
            p.send(AHRS.MagneticFieldStrength2(sensor_id=0,
                                               magnetic_field_ga=[float(x) * 1e-5 for x in b]))
            self.mags += 1
            self._next_mag += 0.05

    def _send_fix(self, t_fix):
        w = self.world
        sp = w.sig_p
        lat = w.lat_deg + math.degrees(self.rng.normal(0.0, sp) / 6378137.0)
        lon = w.lon_deg + math.degrees(self.rng.normal(0.0, sp) / (
            6378137.0 * math.cos(math.radians(w.lat_deg))))
        h = w.h_m + self.rng.normal(0.0, sp)
        tri = np.zeros(21)
        tri[[0, 6, 11]] = sp * sp  # upper triangle row-major: diagonal at 0, 6, 11, 15, 18, 20
        tri[[15, 18, 20]] = w.sig_v ** 2
        m = GNSS.Fix2(latitude_deg_1e8=round(lat * 1e8), longitude_deg_1e8=round(lon * 1e8),
                      height_ellipsoid_mm=round(h * 1e3),
                      height_msl_mm=round((h - w.geoid_sep_m) * 1e3),
                      ned_velocity=[float(x) for x in self.rng.normal(0.0, w.sig_v, 3)],
                      sats_used=10, status=3, covariance=[float(x) for x in tri], pdop=1.6,
                      gnss_time_standard=2, num_leap_seconds=27)
        m.gnss_timestamp.usec = round((self.t0_posix + t_fix) * 1e6)
        self.p.send(m)
        self.fixes += 1

    def __getattr__(self, name):
        return getattr(self.world, name)


def can_app(tmp_path, **can):
    from flight.app.emulation import BenchWorld
    from flight.env.wmm import MagneticModel

    cfg = config_from_mapping(raw_config(tmp_path, **can), "<test>")
    world = BenchWorld(cfg["emulation"], cfg["imu"], cfg["gps"]["rate_hz"],
                       cfg["gps"]["latency_s"], MagneticModel.load())
    periph = Peripheral(cfg["can"]["channel"], UID, seed=11)
    bench = CanBench(world, periph, cfg["emulation"]["start_utc"], 1.0 / cfg["gps"]["rate_hz"],
                     cfg["gps"]["latency_s"])
    app = App(cfg, "<test>", simulated=True, world=bench, log=lambda m: None)
    return app, bench, periph


def step_until(app, cond, max_frames):
    for _ in range(max_frames):
        app.exe.step()
        if cond():
            return True
    return False


@pytest.fixture
def running(tmp_path):
    made = []

    def make(**can):
        app, bench, periph = can_app(tmp_path, **can)
        made.append((app, periph))
        app.exe.start(app.clock.now_ns())
        return app, bench, periph

    yield make
    for app, periph in made:
        app.shutdown()
        periph.close()


def test_app_fuses_fix_and_field_from_a_dronecan_peripheral_with_a_dynamic_node_id(running):
    """REQ-CAN-APP: the dronecan peripheral gets node id 125 from halfsat, publishes, and
    the App initialises from CAN alone (no NMEA byte read), fuses the fixes and TRIAD
    attitudes: position and attitude near the truth; halfsat's NodeStatus, decoded by
    dronecan, turns OPERATIONAL once the filter runs."""
    app, bench, periph = running()
    assert step_until(app, lambda: periph.node_id is not None, 3000)
    assert periph.node_id == 125
    assert step_until(app, lambda: app.initialized and app.counters["pos_updates"] >= 40, 3000)
    for _ in range(200):
        app.exe.step()
    c = app.counters
    assert c["gps_bytes"] == 0 and c["can_fixes"] >= 40 and c["vel_updates"] >= 40
    assert c["can_fixes_unusable"] == 0 and c["can_fixes_foreign"] == 0
    assert c["quat_updates"] >= 20 and c["mag_invalid"] == 0
    assert app.imu.used >= 200  # CAN field readings into the IMU samples
    from astropy import units as u
    from astropy.coordinates import EarthLocation

    e = app.cfg["emulation"]
    loc = EarthLocation.from_geodetic(e["lon_deg"] * u.deg, e["lat_deg"] * u.deg,
                                      e["height_m"] * u.m, ellipsoid="WGS84")
    r_true = np.array([loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)])
    app.task_nav_snapshot()
    assert np.linalg.norm(app.snapshot.r_ecef_m - r_true) < 3.0 * 2.0 * math.sqrt(3.0)
    yaw, pitch, roll = e["attitude_ypr_deg"]
    q_true = from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True))
    d = float(abs(np.dot(app.snapshot.q_body_ned, q_true)))
    assert math.degrees(2.0 * math.acos(min(1.0, d))) < 3.0
    # the fix time: the UTC of the Fix2 time tag (datetime), as the filter epoch saw it
    y, mo, dd = app.fix.date_ymd
    tag = dt.datetime(y, mo, dd, tzinfo=dt.UTC) + dt.timedelta(
        milliseconds=app.fix.tod_ms)
    assert abs(tag.timestamp() - bench.t0_posix - app.now_s()) < 0.5
    status = [t for t in periph.of_type(NODE_STATUS) if t.source_node_id == 10]
    assert status and status[0].payload.mode == NODE_STATUS().MODE_INITIALIZATION
    assert status[-1].payload.mode == NODE_STATUS().MODE_OPERATIONAL
    assert status[-1].payload.health == NODE_STATUS().HEALTH_OK
    ups = [t.payload.uptime_sec for t in status]
    assert ups == sorted(ups) and len(status) >= int(app.now_s()) - 1


def test_app_ignores_a_fix_and_field_from_another_node(running):
    """gps_node / magnetometer_node set: a peripheral with another id is counted, not used."""
    app, bench, periph = running(gps_node="7", magnetometer_node="8")
    assert step_until(app, lambda: app.counters["can_fixes_foreign"] >= 5, 4000)
    assert app.counters["can_fixes"] == 0 and app.counters["fixes"] == 0
    assert app.counters["can_mag_foreign"] >= 20 and app.imu.used == 0
    assert not app.initialized


def test_app_with_a_missing_can_interface_alarms_retries_and_keeps_running(tmp_path):
    """REQ-CAN-DOWN: a socketcan interface that does not exist: a CAN_DOWN event and
    status bit, retries every retry_s, the estimator's tasks keep running (IMU read);
    never an exception."""
    cfg = config_from_mapping(raw_config(tmp_path, interface="socketcan",
                                         channel="halfsat-no-such-if", retry_s=0.5), "<test>")
    app = App(cfg, "<test>", simulated=True, log=lambda m: None)
    try:
        app.run(duration_s=3.0)
        codes = [e[2] for e in app.events.drain()]  # (t_ns, severity, code, arg)
        assert AppEvent.CAN_DOWN in codes
        assert app.counters["can_down"] == 1 and app.counters["imu_ok"] > 250
        assert app.can_node.reopens >= 4  # every 0.5 s for 3 s
        app.task_nav_snapshot()
        assert app.snapshot.app_status & int(AppStatus.CAN_DOWN)
        assert app.exe.mode == 0  # NOMINAL: a missing bus is no fault of the estimator
    finally:
        app.shutdown()


@pytest.mark.parametrize("key,value,match", [
    ("interface", "pcan", "can.interface"),
    ("gps_node", "abc", "can.gps_node"),
    ("gps_node", "126", "can.gps_node"),
    ("node_id", 200, "can.node_id"),
    ("gps_nodes", "1", "can.gps_nodes"),
])
def test_can_config_errors_name_the_key_and_file(tmp_path, key, value, match):
    raw = raw_config(tmp_path, **{key: value})
    with pytest.raises(ConfigError, match=match) as e:
        config_from_mapping(raw, "vehicle-x.toml")
    assert "vehicle-x.toml" in str(e.value)


@pytest.mark.parametrize("can,match", [
    ({"node_id": 0, "allocator": True}, "can.allocator"),
    ({"gps": False, "magnetometer": False}, "can.enabled"),
    ({"interface": "slcan", "channel": "/dev/ttyACM0"}, "can.bitrate"),
    ({"gps_node": "10"}, "can.gps_node"),
])
def test_can_config_cross_checks(tmp_path, can, match):
    with pytest.raises(ConfigError, match=match):
        config_from_mapping(raw_config(tmp_path, **can), "<test>")


def test_flight_app_without_can_never_imports_python_can(tmp_path):
    """[can] absent: the App runs and python-can is not imported (pip install without
    the 'can' extra)."""
    code = f"""
import sys, tomllib
from flight.app.app import App, config_from_mapping
raw = tomllib.loads(open({str(EMULATED)!r}).read())
raw["vehicle"]["state_dir"] = {str(tmp_path)!r}
raw["downlink"]["enabled"] = False
app = App(config_from_mapping(raw), simulated=True, log=lambda m: None)
app.run(duration_s=0.5)
print("can" in sys.modules, "drivers.can_link" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]


def test_can_rx_allocates_nothing_per_frame(running):
    """REQ-CAN-ALLOC: the can_rx task decoding a Fix2 (into the App's fix) or a field
    reading every frame, and NodeStatus going out: no net growth (python-can's received
    Message objects are freed at once). The frames are prebuilt by dronecan and sent
    from a plain python-can bus, so the measurement holds the App's side only."""
    import can

    app, bench, periph = running()
    assert step_until(app, lambda: app.initialized, 4000)
    periph.bus.shutdown()  # its queue would keep every frame sent here
    periph.bus = can.Bus(interface="virtual", channel=f"halfsat-idle-{uuid.uuid4().hex}")
    tx = can.Bus(interface="virtual", channel=app.cfg["can"]["channel"])
    fix_msgs = []
    for tid in range(32):
        m = GNSS.Fix2(latitude_deg_1e8=4_885_660_000, longitude_deg_1e8=235_220_000,
                      height_ellipsoid_mm=80_000, height_msl_mm=35_000, status=3,
                      ned_velocity=[0.0, 0.0, 0.0], covariance=[4.0] * 21, pdop=1.0,
                      gnss_time_standard=2)
        m.gnss_timestamp.usec = round((bench.t0_posix + 30.0) * 1e6)
        mag = AHRS.MagneticFieldStrength2(magnetic_field_ga=[0.2, 0.0, 0.4])
        for payload in (m, mag):
            t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=125,
                                            payload=payload)
            fix_msgs.append([can.Message(arbitration_id=f.message_id, data=bytes(f.bytes))
                             for f in t.to_frames()])
    clock, period = app.base_clock, app.exe.period_ns
    k = [0]
    n0 = app.can_node.decoder.transfers_ok
    s0 = app.can_node.status_sent

    def cycle():
        clock.advance_ns(period)
        for msg in fix_msgs[k[0] % len(fix_msgs)]:
            tx.send(msg)
        k[0] += 1
        app.task_can_rx()
        while tx.recv(0.0) is not None:  # halfsat's NodeStatus
            pass

    try:
        net, _ = measure(cycle, 2000)
    finally:
        tx.shutdown()
    assert app.can_node.decoder.transfers_ok - n0 > 5000  # every transfer decoded
    assert app.counters["can_fixes"] > 2500 and app.can_node.status_sent - s0 > 40
    assert net <= 64, net


def test_recorded_can_run_replays_to_the_live_estimates(tmp_path):
    """REQ-CAN-RECORD: an App with [can] records every received CAN frame (CAN_RX), and
    the replay through the same [can] path gives the live estimates exactly (nothing
    recorded is lost: the replayed App sees the same fixes and field readings)."""
    from flight.app.emulation import BenchWorld
    from flight.app.recorder import run_recorded, recording_app
    from flight.env.wmm import MagneticModel
    from hil.loop.replay import replay_log

    ch = f"halfsat-rec-{uuid.uuid4().hex}"
    text = EMULATED.read_text().replace('state_dir = ""', f'state_dir = "{tmp_path / "sd"}"')
    text += (f'\n[can]\nenabled = true\ninterface = "virtual"\nchannel = "{ch}"\n'
             'gps = true\nmagnetometer = true\n')
    cfg_path = tmp_path / "vehicle-can.toml"
    cfg_path.write_text(text)
    cfg = config_from_mapping(tomllib.loads(text), str(cfg_path))
    world = BenchWorld(cfg["emulation"], cfg["imu"], cfg["gps"]["rate_hz"],
                       cfg["gps"]["latency_s"], MagneticModel.load())
    periph = Peripheral(ch, UID, seed=11)
    bench = CanBench(world, periph, cfg["emulation"]["start_utc"], 0.2, 0.05)
    app, log = recording_app(str(cfg_path), tmp_path / "rec", simulated=True, world=bench)
    try:
        run_recorded(app, log, 12.0)
    finally:
        log.close()
        periph.close()
    live = app.counters
    assert live["can_fixes"] >= 40 and live["pos_updates"] >= 30 and live["gps_bytes"] == 0
    r_live = app.mekf.position_eci_m.copy()
    rep = replay_log(tmp_path / "rec")
    c = rep.app.counters
    for k in ("can_fixes", "fixes", "pos_updates", "vel_updates", "quat_updates"):
        assert c[k] == live[k], k
    assert rep.app.can_node.decoder.transfers_ok == app.can_node.decoder.transfers_ok
    assert np.array_equal(rep.app.mekf.position_eci_m, r_live)


class FlakyLink:
    """A CanLink that fails on demand: receive errors (as a bus-off socketcan gives) and
    refused opens while ``broken``."""

    def __init__(self, link):
        self.link = link
        self.broken = False

    def open(self):
        from drivers.types import Status

        if self.broken:
            self.link.last_error = "virtual: bus-off (test)"
            return Status.BUS_ERROR
        return self.link.open()

    def recv(self, timeout_s=0.0):
        from drivers.types import Status

        if self.broken:
            self.link.last_error = "virtual: bus-off (test)"
            return Status.BUS_ERROR, None
        return self.link.recv(timeout_s)

    def __getattr__(self, name):
        return getattr(self.link, name)


def test_bus_off_in_flight_is_an_alarm_then_recovers_and_the_gps_goes_stale(tmp_path):
    """REQ-CAN-DOWN: the bus fails while flying: CAN_DOWN event and status bit, the App
    keeps estimating, the GPS goes stale through the usual rule (gps.stale_after_s); the
    bus comes back: CAN_UP, fixes again, GPS_FRESH; at shutdown halfsat's last NodeStatus
    says OFFLINE (dronecan's decode)."""
    from drivers.can_link import CanLink
    from flight.app.emulation import BenchWorld
    from flight.env.wmm import MagneticModel

    cfg = config_from_mapping(raw_config(tmp_path, retry_s=0.5), "<test>")
    world = BenchWorld(cfg["emulation"], cfg["imu"], cfg["gps"]["rate_hz"],
                       cfg["gps"]["latency_s"], MagneticModel.load())
    periph = Peripheral(cfg["can"]["channel"], UID, seed=11)
    bench = CanBench(world, periph, cfg["emulation"]["start_utc"], 0.2, 0.05)
    link = FlakyLink(CanLink("virtual", cfg["can"]["channel"]))
    app = App(cfg, "<test>", simulated=True, world=bench, log=lambda m: None, can_link=link)
    try:
        app.exe.start(app.clock.now_ns())
        assert step_until(app, lambda: app.initialized and app.counters["pos_updates"] > 10,
                          4000)
        app.events.drain()
        link.broken = True
        stale_after = app.cfg["gps"]["stale_after_s"]
        assert step_until(app, lambda: app.gps_stale, round((stale_after + 1.0) * 100))
        codes = [e[2] for e in app.events.drain()]
        assert AppEvent.CAN_DOWN in codes and AppEvent.GPS_STALE in codes
        app.task_nav_snapshot()
        assert app.snapshot.app_status & int(AppStatus.CAN_DOWN)
        assert app.counters["imu_ok"] > 0 and app.filter_healthy()
        n_fix = app.counters["can_fixes"]
        link.broken = False
        assert step_until(app, lambda: not app.gps_stale, 300)
        codes = [e[2] for e in app.events.drain()]
        assert AppEvent.CAN_UP in codes and AppEvent.GPS_FRESH in codes
        assert app.counters["can_fixes"] > n_fix and app.can_node.reopens >= 3
        app.task_nav_snapshot()
        assert not app.snapshot.app_status & int(AppStatus.CAN_DOWN)
    finally:
        app.shutdown()
    periph.step(app.now_s())
    last = [t for t in periph.of_type(NODE_STATUS) if t.source_node_id == 10][-1]
    assert last.payload.mode == NODE_STATUS().MODE_OFFLINE
    periph.close()


def test_shipped_can_example_config_validates():
    from flight.app.app import load_config

    c = load_config(ROOT / "deploy" / "vehicle-pi-can.toml")
    assert c["can"]["enabled"] and c["can"]["gps"] and c["can"]["magnetometer"]
    assert c["can"]["interface"] == "socketcan" and c["can"]["node_id"] == 10
