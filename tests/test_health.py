"""flight.fsw.health: heartbeats, SAFE mode and watchdog gating, driven through the executive.

The executive runs on the SimulatedClock; the systemd side is a real AF_UNIX
datagram socket in a temp dir standing in for $NOTIFY_SOCKET, and the tests
read what was sent to it (the independent observable: sd_notify(3) wire
format). Expected times are derived by hand from the heartbeat limits.
"""


import pytest

from flight.config import ConfigError, validate
from flight.fsw.events import EventCode
from flight.fsw.executive import Executive, Mode, SimulatedClock
from flight.fsw.health import SCHEMA, Beat, Health
from flight.fsw.watchdog import Notifier
from tests.alloc import measure
from tests.notify_socket import drain

MS = 1_000_000
P = 10 * MS




class Imu:
    """A task that can be told to fail."""

    def __init__(self):
        self.failing = False

    def __call__(self):
        if self.failing:
            raise OSError("I2C NACK")


def build(path=None, watchdog_usec=200_000, max_failures=3):
    clock = SimulatedClock()
    imu = Imu()
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(watchdog_usec)} if path else {}
    notifier = Notifier(env)
    health = Health(clock, heartbeats=[("imu", 0.05, 0.2), ("tlm", 0.5, 2.0)],
                    critical=["imu"], notifier=notifier)
    table = [("fast", 1, 0, [("imu", imu)]), ("tlm", 10, 3, [("tlm", lambda: None)]),
             ("health", 1, 0, [("health", health.run)])]
    exe = Executive(table, clock, max_consecutive_failures=max_failures)
    health.bind(exe)
    return exe, health, imu, clock


def codes(exe):
    return [(e[0], e[2], e[3]) for e in exe.events.drain()]


def test_hlt01_watchdog_petted_every_half_interval_while_healthy(systemd):
    """HLT-03: healthy: WATCHDOG=1 every WATCHDOG_USEC/2 (100 ms), nothing else sent."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    for _ in range(100):  # 1 s of frames at 100 Hz
        exe.step()
    msgs = drain(sock)
    assert msgs == [b"WATCHDOG=1"] * 10  # t = 0, 100, ..., 900 ms
    assert health.pets == 10 and exe.mode == Mode.NOMINAL and health.petting


def test_hlt03_petting_stops_when_critical_task_disabled(systemd):
    """HLT-02/03: a critical task disabled after N failures -> SAFE, petting stops at once."""
    path, sock = systemd
    exe, health, imu, _ = build(path, max_failures=3)
    for _ in range(50):
        exe.step()
    assert drain(sock) == [b"WATCHDOG=1"] * 5
    codes(exe)
    imu.failing = True  # frames 50, 51, 52 fail; disabled in frame 52
    for _ in range(3):
        exe.step()
    # frame 50 still pets (heartbeat 10 ms old, task enabled); frame 52 goes SAFE
    assert drain(sock) == [b"WATCHDOG=1", b"STATUS=SAFE mode: critical task imu unhealthy"]
    for _ in range(100):
        exe.step()
    assert drain(sock) == []
    assert exe.mode == Mode.SAFE and not health.petting
    ev = codes(exe)
    imu_i = exe.task("imu").index
    assert (52 * P, EventCode.TASK_DISABLED, imu_i) in ev
    assert (52 * P, EventCode.MODE_SAFE, imu_i) in ev
    assert (52 * P, EventCode.WATCHDOG_HELD, imu_i) in ev
    # ground re-enables the task: it beats, petting resumes, mode stays SAFE until commanded
    imu.failing = False
    exe.enable_task("imu")
    for _ in range(30):
        exe.step()
    assert b"WATCHDOG=1" in drain(sock)
    assert exe.mode == Mode.SAFE
    assert EventCode.WATCHDOG_RESUMED in [c for _, c, _ in codes(exe)]
    assert health.command_nominal() and exe.mode == Mode.NOMINAL
    assert drain(sock) == [b"STATUS=NOMINAL mode"]


def test_hlt01_heartbeat_warn_then_fatal_times(systemd):
    """HLT-01: a critical task that keeps failing (not yet disabled) loses its heartbeat:
    WARN once older than 50 ms, FATAL once older than 200 ms (hand-derived frame times)."""
    path, sock = systemd
    exe, health, imu, _ = build(path, max_failures=1000)
    for _ in range(10):
        exe.step()  # last good beat at frame 9, t = 90 ms
    codes(exe)
    drain(sock)
    imu.failing = True
    for _ in range(40):
        exe.step()
    ev = [(t, c) for t, c, _ in codes(exe) if c != EventCode.TASK_FAILED]
    # age > 50 ms first at t = 150 ms (frame 15); age > 200 ms first at t = 300 ms (frame 30)
    assert ev[0] == (150 * MS, EventCode.HEARTBEAT_WARN)
    assert (300 * MS, EventCode.HEARTBEAT_FATAL) in ev
    assert (300 * MS, EventCode.MODE_SAFE) in ev and (300 * MS, EventCode.WATCHDOG_HELD) in ev
    assert health.state("imu") == Beat.FATAL
    msgs = drain(sock)
    # pets at 100 and 200 ms while WARN (still healthy), none after FATAL
    assert msgs.count(b"WATCHDOG=1") == 2 and msgs[-1].startswith(b"STATUS=SAFE")
    imu.failing = False
    exe.step()
    assert health.state("imu") == Beat.OK
    assert codes(exe)[-1][1] == EventCode.WATCHDOG_RESUMED


def test_hlt02_non_critical_failure_neither_safes_nor_holds(systemd):
    """HLT-02: a non-critical heartbeat going FATAL is reported but the watchdog keeps going."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    exe.task("tlm").enabled = False
    msgs = []
    for k in range(300):
        exe.step()
        if k % 50 == 0:  # the socket queue is short (net.unix.max_dgram_qlen)
            msgs += drain(sock)
    msgs += drain(sock)
    assert health.state("tlm") == Beat.FATAL and exe.mode == Mode.NOMINAL
    assert msgs == [b"WATCHDOG=1"] * 30
    assert EventCode.HEARTBEAT_FATAL in [c for _, c, _ in codes(exe)]


def test_hlt03_without_systemd_nothing_is_sent_and_logic_still_runs():
    """HLT-03: no NOTIFY_SOCKET: no pets, but SAFE mode and events work the same."""
    exe, health, imu, _ = build(None)
    imu.failing = True
    for _ in range(5):
        exe.step()
    assert health.pets == 0 and exe.mode == Mode.SAFE


def test_hlt04_validation():
    """HLT-04: bad heartbeat tables, unknown names and a too-slow health rate are refused."""
    c = SimulatedClock()
    with pytest.raises(ValueError, match="0 < warn_s < fatal_s"):
        Health(c, [("a", 0.5, 0.1)])
    with pytest.raises(ValueError, match="no heartbeat limits"):
        Health(c, [("a", 0.1, 0.5)], critical=["b"])
    with pytest.raises(ValueError, match="given twice"):
        Health(c, [("a", 0.1, 0.5), ("a", 0.1, 0.5)])
    h = Health(c, [("ghost", 0.1, 0.5)])
    exe = Executive([("g", 1, 0, [("health", h.run)])], c)
    with pytest.raises(ValueError, match="unknown task 'ghost'"):
        h.bind(exe)
    h2 = Health(c, [("x", 0.1, 0.5)])
    exe2 = Executive([("g", 1, 0, [("x", lambda: None)])], c)
    with pytest.raises(ValueError, match="not a task"):
        h2.bind(exe2)
    with pytest.raises(RuntimeError, match="bind"):
        h2.run()


def test_hlt04_health_slower_than_pet_interval_refused(systemd):
    """HLT-04: a health group slower than WATCHDOG_USEC/2 could never pet in time."""
    path, _ = systemd
    c = SimulatedClock()
    h = Health(c, [("x", 0.1, 0.5)], notifier=Notifier({"NOTIFY_SOCKET": path,
                                                         "WATCHDOG_USEC": "100000"}))
    exe = Executive([("g", 1, 0, [("x", lambda: None)]), ("h", 10, 0, [("health", h.run)])], c)
    with pytest.raises(ValueError, match="slower than the watchdog pet interval"):
        h.bind(exe)


def test_hlt04_from_config():
    """HLT-04: the [health] table builds the same monitor; mismatches name the key."""
    cfg = validate({"critical": ["imu"], "heartbeat_tasks": ["imu"], "heartbeat_warn_s": [0.05],
                    "heartbeat_fatal_s": [0.2]}, SCHEMA)
    h = Health.from_config(cfg, SimulatedClock())
    assert h._spec == [("imu", 50 * MS, 200 * MS)]
    bad = dict(cfg, heartbeat_warn_s=[0.05, 0.1])
    with pytest.raises(ConfigError, match="health.heartbeat_tasks"):
        Health.from_config(bad, SimulatedClock(), source="vehicle.toml")
    bad = dict(cfg, critical=["gps"])
    with pytest.raises(ConfigError, match="health.critical"):
        Health.from_config(bad, SimulatedClock())


def test_hlt05_health_frames_allocate_nothing(systemd):
    """HLT-05: frames with the health task and watchdog petting allocate nothing."""
    path, sock = systemd
    exe, health, _, _ = build(path, watchdog_usec=20_000)  # pet every frame

    def frame():
        exe.step()
        sock.recv_into(buf)

    buf = bytearray(64)
    net, peak = measure(frame, 2000)
    assert health.pets > 2000
    assert net <= 64 and peak <= 2048, (net, peak)


# ------------------------------------------------ integrity of the monitor's state (issue 18)

def flipped_int64(x, bit):
    """``x`` as the int64 it is stored as, with one bit flipped (the upset)."""
    import struct

    (u,) = struct.unpack("<Q", struct.pack("<q", int(x)))
    return struct.unpack("<q", struct.pack("<Q", u ^ (1 << bit)))[0]


def _settle(exe, sock, frames=50):
    for _ in range(frames):
        exe.step()
    drain(sock)
    codes(exe)


@pytest.mark.parametrize("attr, bit", [("fatal_ns", 63), ("warn_ns", 63), ("fatal_ns", 27)])
def test_hlt06_flipped_heartbeat_limit_is_restored_no_safe_mode(systemd, attr, bit):
    """A sign flip of the critical task's fatal limit (int64: 200 ms becomes negative, so
    every heartbeat is 'lost') used to enter SAFE mode and hold the watchdog, and systemd
    would kill a healthy process; the monitor's seal restores it at its next run and
    names it (HEALTH_STATE_REPAIRED, the task's index); petting goes on at its cadence."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    _settle(exe, sock)
    e = health.entries[0]
    before = getattr(e, attr)
    setattr(e, attr, flipped_int64(before, bit))
    for _ in range(50):
        exe.step()
    ev = codes(exe)
    assert [c for _, c, _ in ev] == [EventCode.HEALTH_STATE_REPAIRED], ev
    assert ev[0][2] == e.task.index
    assert getattr(e, attr) == before and health.seal_repairs == 1
    assert health.last_damaged == f"imu.{attr}"
    assert exe.mode == Mode.NOMINAL and health.petting
    assert drain(sock) == [b"WATCHDOG=1"] * 5


def test_hlt07_flipped_last_pet_time_is_restored_petting_goes_on(systemd):
    """Bit 62 of the last pet time (about 146 years ahead) used to stop petting for good
    (systemd then kills a healthy service): restored at the next run, petting goes on."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    _settle(exe, sock)
    health._last_pet_ns = flipped_int64(health._last_pet_ns, 62)
    for _ in range(50):
        exe.step()
    assert drain(sock) == [b"WATCHDOG=1"] * 5
    ev = codes(exe)
    assert [(c, a) for _, c, a in ev] == [(EventCode.HEALTH_STATE_REPAIRED, -1)]
    assert health.last_damaged == "health._last_pet_ns"


def test_hlt08_flipped_heartbeat_state_gives_no_false_event(systemd):
    """An entry's state flipped OK -> FATAL (bit 1) between runs used to be 'corrected' by
    the next run with a spurious HEARTBEAT_OK on the ground; now it is restored and named,
    and no heartbeat event is sent."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    _settle(exe, sock)
    e = health.entries[1]
    e.state = e.state ^ 2
    exe.step()
    ev = codes(exe)
    assert [(c, a) for _, c, a in ev] == [(EventCode.HEALTH_STATE_REPAIRED, e.task.index)]
    assert health.state("tlm") == Beat.OK


def test_hlt09_hit_sealed_copy_keeps_the_live_values(systemd):
    """A flip in the sealed copy itself is told from a flip of the value (the copy's own
    CRC): the live values are kept, the copy renewed, the finding named, nothing else."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    _settle(exe, sock)
    s = health._seals[1]
    s._sealed[9] ^= 0x10  # inside warn_ns's copy
    before = (health.entries[0].warn_ns, health.entries[0].fatal_ns)
    for _ in range(50):
        exe.step()
    assert (health.entries[0].warn_ns, health.entries[0].fatal_ns) == before
    assert [c for _, c, _ in codes(exe)] == [EventCode.HEALTH_STATE_REPAIRED]
    assert health.seal_detections == 1 and health.seal_repairs == 0
    assert exe.mode == Mode.NOMINAL and drain(sock) == [b"WATCHDOG=1"] * 5


def test_hlt10_limit_change_by_command_is_sealed(systemd):
    """A legitimate change (set_limits, the App's HBW_/HBF_ parameters) is sealed with it:
    no finding, and the new limit is the one judged (a 5 ms warn limit with 10 ms frames)."""
    path, sock = systemd
    exe, health, _, _ = build(path)
    _settle(exe, sock)
    health.set_limits(health.entries[1], 5 * MS, 2000 * MS)
    for _ in range(20):
        exe.step()
    ev = [c for _, c, _ in codes(exe)]
    assert EventCode.HEALTH_STATE_REPAIRED not in ev and EventCode.HEARTBEAT_WARN in ev
    assert health.seal_detections == 0
