"""Replay: the unmodified flight application against a recording or a scenario.

``python -m hil replay LOG --config FILE [--speed X | --fast] [--baseline CSV]``

* ``LOG`` a recording (a ``sensors.hsl`` file or the directory holding it,
  :mod:`flight.app.recorder`): every I2C transaction is answered from the log in
  order (:class:`ReplayI2cBus`, below the real :class:`drivers.i2c.RetryingBus`,
  so the ICM-20948 driver decodes the recorded registers), every GPS
  ``read_into`` returns the recorded chunk once the simulated clock reaches its
  time (:class:`ReplayPort`), recorded analogue inputs (sun-sensor currents)
  likewise. ``--config``: the vehicle file (default: the one stored in the log).
* ``LOG`` a scenario name or ``.toml`` (:mod:`hil.world.scenario`): the pipeline
  emulation of :mod:`hil.loop.emulation` (``--config`` defaults to
  ``hil/vehicles/orbit-emulated.toml``); ``--record DIR`` records it.

Either way the application runs on a :class:`flight.fsw.executive.SimulatedClock`
whose frame 0 is the recording's (``--fast``: as fast as the CPU allows;
``--speed X``: paced at X times real time). Runs are deterministic: the
state, checkpoints and signing state live in a fresh directory (a temporary one,
removed when the run ends, on error too, unless ``state_dir`` is given), the downlink
goes to a capture link, and the signing timestamps come from the simulated
wall clock, so two replays of the same input give bit-identical state,
covariance and telemetry bytes (:class:`Digest`; sha256 of all three, printed).

A recording made live (:func:`run_scenario` with ``record_dir``) replays to
the same estimates bit for bit, because the drivers see the same bytes at the
same simulated times.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import shutil
import struct
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.types import Status
from flight.app.recorder import LOG_NAME, Kind, RecordingPort, SensorLog, read_log

__all__ = ["ReplayI2cBus", "ReplayPort", "ReplayAnalog", "Digest", "CaptureLink", "RunOutput",
           "run_app", "run_scenario", "replay_log", "write_baseline", "read_baseline",
           "BASELINE_COLUMNS", "main_replay", "register", "run_can_scenario", "check_duration",
           "DurationError"]

_STATUS = {int(s): s for s in Status}

SUN_CHANNEL = 1
"""ANALOG channel of the six coarse-sun-sensor currents (A)."""


class ReplayI2cBus:
    """A raw I2C bus answering from recorded transactions, in order.

    A transaction that does not match the next record (address, register,
    direction, length) means the replayed software diverged from the recorded
    one: it returns ``BUS_ERROR`` and counts ``mismatches``; past the end of the
    log every transaction returns ``TIMEOUT`` (the device is gone).
    """

    def __init__(self, records) -> None:
        # one flat tuple per transaction, status already a Status member (an enum
        # call per transaction was a visible share of a replay's cost)
        self._recs = [(r.kind == Kind.I2C_READ, r.channel, Status(r.status), r.payload,
                       len(r.payload) if r.status == 0 else -1)
                      for r in records if r.kind in (Kind.I2C_READ, Kind.I2C_WRITE)]
        self._n = len(self._recs)
        self._i = 0
        self.mismatches = 0
        self.exhausted = 0
        self._b = bytearray(1)

    def read_block(self, addr: int, reg: int, n: int, out: bytearray) -> Status:
        i = self._i
        if i >= self._n:
            self.exhausted += 1
            return Status.TIMEOUT
        is_read, channel, st, payload, m = self._recs[i]
        if not is_read or channel != ((addr << 8) | reg) or (m >= 0 and m != n):
            self.mismatches += 1
            return Status.BUS_ERROR
        self._i = i + 1
        if m >= 0 and st is Status.OK:
            out[:n] = payload
        return st

    def write_byte(self, addr: int, reg: int, value: int) -> Status:
        i = self._i
        if i >= self._n:
            self.exhausted += 1
            return Status.TIMEOUT
        is_read, channel, st, _, _ = self._recs[i]
        if is_read or channel != ((addr << 8) | reg):
            self.mismatches += 1
            return Status.BUS_ERROR
        self._i = i + 1
        return st

    def read_byte(self, addr: int, reg: int) -> tuple[Status, int]:
        st = self.read_block(addr, reg, 1, self._b)
        return st, (self._b[0] if st == Status.OK else 0)

    def close(self) -> None:
        pass


class ReplayPort:
    """A serial port returning the recorded ``read_into`` chunks once ``clock_ns()`` reaches them."""

    def __init__(self, records, clock_ns, port_id: int = 0) -> None:
        self._recs = [r for r in records if r.kind == Kind.SERIAL_RX and r.channel == port_id]
        self._i = 0
        self._clock = clock_ns
        self._rest = b""
        self.written = bytearray()

    def open(self) -> Status:
        return Status.OK

    def close(self) -> None:
        pass

    def read_into(self, buf: bytearray) -> tuple[Status, int]:
        if not self._rest:
            if self._i >= len(self._recs) or self._recs[self._i].t_ns > self._clock():
                return Status.NOT_READY, 0
            r = self._recs[self._i]
            self._i += 1
            if r.status != 0:
                return (_STATUS[r.status] if r.status in _STATUS else Status(r.status)), 0
            self._rest = r.payload
        n = min(len(buf), len(self._rest))
        buf[:n] = self._rest[:n]
        self._rest = self._rest[n:]
        return Status.OK, n

    def write(self, data) -> Status:
        self.written += data
        return Status.OK


class ReplayAnalog:
    """Recorded analogue values of one channel: the latest at or before ``t_s``."""

    def __init__(self, records, channel: int) -> None:
        rs = [r for r in records if r.kind == Kind.ANALOG and r.channel == channel]
        self.t_ns = [r.t_ns for r in rs]
        self.values = [np.array(struct.unpack(f"<{len(r.payload) // 8}d", r.payload))
                       for r in rs]
        self._i = 0

    def __call__(self, t_s: float):
        t = round(t_s * 1e9)
        while self._i + 1 < len(self.t_ns) and self.t_ns[self._i + 1] <= t:
            self._i += 1
        if not self.values or self.t_ns[self._i] > t:
            return None
        return self.values[self._i]


class CaptureLink:
    """Telemetry link that hashes every packet (and forwards it to ``inner`` if given)."""

    def __init__(self, inner=None) -> None:
        self.inner = inner
        self.sha = hashlib.sha256()
        self.packets = 0
        self.bytes = 0
        self.data: list[bytes] | None = None

    def write(self, data: bytes) -> None:
        self.sha.update(data)
        self.packets += 1
        self.bytes += len(data)
        if self.data is not None:
            self.data.append(bytes(data))
        if self.inner is not None:
            self.inner.write(data)

    def read(self) -> bytes:
        return self.inner.read() if self.inner is not None else b""

    def close(self) -> None:
        if self.inner is not None:
            self.inner.close()


BASELINE_COLUMNS = (["t_s"] + [f"r_eci_m_{a}" for a in "xyz"] + [f"v_eci_m_s_{a}" for a in "xyz"]
                    + [f"q_body_eci_{a}" for a in "xyzw"] + [f"sig_r_m_{a}" for a in "xyz"]
                    + [f"sig_v_m_s_{a}" for a in "xyz"] + [f"sig_att_rad_{a}" for a in "xyz"]
                    + [f"b_g_rad_s_{a}" for a in "xyz"] + [f"sig_b_g_rad_s_{a}" for a in "xyz"]
                    + [f"b_a_m_s2_{a}" for a in "xyz"] + [f"sig_b_a_m_s2_{a}" for a in "xyz"])
"""Columns of the 1 Hz state/sigma CSV (the change-indication baseline)."""


@dataclass
class Digest:
    """sha256 of the run's filter state + covariance (every 1 Hz sample) and telemetry bytes."""

    state_sha256: str
    telemetry_sha256: str
    packets: int

    @property
    def combined(self) -> str:
        return hashlib.sha256((self.state_sha256 + self.telemetry_sha256).encode()).hexdigest()


@dataclass
class RunOutput:
    app: Any
    rows: list[list[float]]
    digest: Digest
    wall_s: float
    sim_s: float
    extra: dict = field(default_factory=dict)

    @property
    def speed_x(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


def _state_row(app) -> list[float] | None:
    mk = app.mekf
    if mk is None or not app.initialized:
        return None
    row = [mk.t_s, *mk.position_eci_m, *mk.velocity_eci_m_s, *mk.q_body_eci, *mk.sigma("r"),
           *mk.sigma("v"), *mk.sigma("att")]
    for b in ("b_g", "b_a"):
        row += list(mk.sensor_error(b))
        row += list(mk.sigma(b)) if b in mk.index else [math.nan] * 3
    return [float(x) for x in row]


def deterministic_downlink(app, forward: bool = False) -> CaptureLink | None:
    """Route the App's telemetry through a :class:`CaptureLink`, signed on the simulated clock.

    ``forward``: keep sending to the App's own link (the demo); otherwise it is closed
    and the bytes are only hashed (replays stay off the network).
    """
    tlm = app.telemetry
    if tlm is None:
        return None
    from flight.link.signing import EPOCH_2015_UNIX_S

    old = tlm.link
    if not forward and hasattr(old, "close"):
        old.close()
    cap = CaptureLink(old if forward else None)
    tlm.link = cap
    wall = app.wall_clock_ns
    # signing timestamps from the simulated wall clock (TimestampStore keeps them increasing)
    tlm._ts._clock = lambda: int((wall() * 1e-9 - EPOCH_2015_UNIX_S) * 100_000)
    return cap


def run_app(app, duration_s: float, *, speed: float | None = None, capture: CaptureLink | None
            = None, t0_ns: int | None = None, on_frame=None, log: SensorLog | None = None
            ) -> RunOutput:
    """Run ``app``'s executive for ``duration_s`` of frames; 1 Hz state rows and the digest.

    ``speed``: pace at that multiple of real time (None: as fast as possible).
    ``t0_ns``: frame-0 time (a recording's); ``on_frame(app)`` after every frame.
    """
    exe = app.exe
    rate = app.cfg["executive"]["frame_rate_hz"]
    n = max(1, round(duration_s * rate))
    per_s = round(rate)
    rows: list[list[float]] = []
    sha = hashlib.sha256()
    t_start = app.clock.now_ns() if t0_ns is None else t0_ns
    exe.start(t_start)
    if log is not None:
        log.mark("exec_start", t0_ns=t_start)
    import gc

    gc_was = gc.isenabled()
    gc.collect()  # set-up (the whole heap), before the clock starts
    gc.freeze()
    gc.disable()
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    try:
        for i in range(n):
            exe.step()
            if on_frame is not None:
                on_frame(app)
            if (i + 1) % per_s == 0:
                row = _state_row(app)
                if row is not None:
                    rows.append(row)
                    mk = app.mekf
                    sha.update(mk.q_body_eci.tobytes())
                    sha.update(mk.position_eci_m.tobytes())
                    sha.update(mk.velocity_eci_m_s.tobytes())
                    sha.update(mk.covariance.tobytes())
                if i % (4 * per_s) == 0:
                    gc.collect(0)
            if speed:
                lag = wall0 + (i + 1) / (rate * speed) - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
    finally:
        gc.unfreeze()
        if gc_was:
            gc.enable()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    if log is not None:
        log.mark("stop", frames=exe.frames)
    mk = app.mekf
    if mk is not None:
        sha.update(mk.covariance.tobytes())
        for b in ("b_g", "b_a", "b_q", "b_p", "b_v", "s_g", "s_a", "gamma_g", "gamma_a"):
            sha.update(np.asarray(mk.sensor_error(b)).tobytes())
    app.shutdown()
    tel = capture.sha.hexdigest() if capture is not None else hashlib.sha256().hexdigest()
    return RunOutput(app, rows, Digest(sha.hexdigest(), tel, capture.packets if capture else 0),
                     wall, n / rate, {"cpu_s": cpu})


REPLAY_KEY = hashlib.sha256(b"halfsat hil replay key (not a mission key)").digest()
"""The signing key of replays without ``key_file``: fixed, so the telemetry bytes are too."""


def _temporary_state_dir(run):
    """``run(..., state_dir=None)``: a new temporary state directory for the run, removed
    when it returns or raises (it holds the replay key and the checkpoints: 92 of them
    were left in the system temp directory, issue 24). A given ``state_dir`` is kept."""
    @functools.wraps(run)
    def wrapper(*args, state_dir=None, **kw):
        if state_dir is not None:
            return run(*args, state_dir=state_dir, **kw)
        tmp = tempfile.mkdtemp(prefix="halfsat-replay-")
        try:
            return run(*args, state_dir=tmp, **kw)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return wrapper


def _fresh_dir(state_dir) -> Path:
    """The run's state directory (:func:`_temporary_state_dir`), holding the replay key."""
    from flight.link import signing

    d = Path(state_dir)
    d.mkdir(parents=True, exist_ok=True)
    if not (d / "mission.key").exists():
        signing.write_key(d / "mission.key", REPLAY_KEY)
    return d


@_temporary_state_dir
def run_scenario(scenario="paper", *, config: str | Path | None = None, duration_s: float | None
                 = None, speed: float | None = None, run_index: int = 0, state_dir=None,
                 record_dir=None, forward: bool = False, downlink_url: str | None = None,
                 key_file: str | None = None, on_frame=None, log=None) -> RunOutput:
    """The App on the pipeline emulation of a scenario (:mod:`hil.loop.emulation`).

    ``forward``: send the telemetry to ``downlink_url`` (signed with
    ``key_file``) as well as hashing it; ``record_dir``: also write a sensor log there.
    """
    from flight.fsw.executive import SimulatedClock
    from hil.loop.emulation import OrbitWorld, make_app, vehicle_config
    from hil.world.scenario import load_scenario

    scn = load_scenario(scenario) if not isinstance(scenario, dict) else scenario
    check_duration(duration_s, scn["scenario"]["duration_s"],
                   f"scenario {scn['scenario']['name']!r} (scenario.duration_s)")
    sd = _fresh_dir(state_dir)
    cfg = vehicle_config(scn, sd, path=config, downlink_url=downlink_url, key_file=key_file)
    clock = SimulatedClock()
    slog = None
    world = OrbitWorld(scn, cfg, run_index)
    if record_dir is not None:
        cfg_path = Path(config) if config is not None else None
        from hil.loop.emulation import VEHICLE_PATH

        slog = SensorLog(Path(record_dir) / LOG_NAME, {
            "config_text": (cfg_path or VEHICLE_PATH).read_text(encoding="utf-8"),
            "vehicle": _jsonable(cfg), "clock": "simulated", "t0_ns": 0, "app": "hil-orbit",
            "info": {"scenario": scn["scenario"]["name"], "run_index": run_index}},
            clock.now_ns)
        world.raw_bus.on_transaction(slog.i2c_callback())
        world.gps_port = RecordingPort(world.gps_port, slog)
    currents = recorded_currents(world.css_currents, slog) if slog is not None else None
    app, world = make_app(scn, cfg, clock=clock, world=world, currents=currents,
                          log=log if log is not None else (lambda m: None))
    cap = deterministic_downlink(app, forward)
    dur = duration_s if duration_s is not None else scn["scenario"]["duration_s"]
    try:
        out = run_app(app, dur, speed=speed, capture=cap, on_frame=on_frame, log=slog)
    finally:
        if slog is not None:
            slog.close()
    out.extra.update(world=world, scenario=scn, config=cfg)
    return out


class DurationError(ValueError):
    """A requested run longer than the streams that feed it (a usage error, exit status 2)."""


def check_duration(duration_s: float | None, available_s: float, what: str) -> None:
    """Refuse ``duration_s`` beyond ``available_s``, the span of the sensor streams.

    Past the end of its streams the App would fly on without GPS (the emulation
    holds the last truth sample and sends no fix) and report the coasted
    estimate as if the run had been supported: ``hil demo --duration 120`` on the
    60 s paper scenario printed a 300 km position error (issue 20).
    """
    if duration_s is not None and duration_s > available_s + 1e-9:
        raise DurationError(f"--duration {duration_s:g} s is longer than the {available_s:g} s "
                            f"of sensor streams of {what}; give at most {available_s:g} s")


@_temporary_state_dir
def run_can_scenario(scenario="paper", *, duration_s: float | None = None, run_index: int = 0,
                     record_dir=None, can_log: str | Path | None = None, mag_hz: float = 20.0,
                     state_dir=None, channel: str | None = None):
    """The App on the paper orbit with its GPS and magnetometer on DroneCAN (module docstring).

    The emulated Fix2 / MagneticFieldStrength2 frames go over a python-can
    ``virtual`` bus; the App's side receives them through a
    :class:`flight.app.recorder.RecordingCanLink` (``record_dir``: into the sensor
    log; ``can_log``: into that python-can file) and :class:`hil.loop.can_replay.CanSensors`.
    Returns :class:`RunOutput` with ``extra`` holding ``world``,
    ``sensors`` and the frame counts.
    """
    from flight.fsw.executive import SimulatedClock
    from flight.app.recorder import RecordingCanLink, SensorLog
    from hil.loop.emulation import (VEHICLE_PATH, OrbitWorld, _hil_app_class, attach_sun_sensor,
                               vehicle_config)
    from drivers.can_link import CanLink
    from drivers.imu import Imu
    from hil.loop.can_replay import CanSensors, CanWorld, can_log_writer, virtual_channel
    from hil.world.scenario import load_scenario

    scn = load_scenario(scenario) if not isinstance(scenario, dict) else scenario
    sd = _fresh_dir(state_dir)
    cfg = vehicle_config(scn, sd)
    clock = SimulatedClock()
    ch = channel or virtual_channel()
    tx, rx_raw = CanLink("virtual", ch), CanLink("virtual", ch)
    for link in (tx, rx_raw):
        if link.open() != Status.OK:
            raise OSError(link.last_error)
    slog = None
    if record_dir is not None:
        slog = SensorLog(Path(record_dir) / LOG_NAME, {
            "config_text": VEHICLE_PATH.read_text(encoding="utf-8"), "vehicle": _jsonable(cfg),
            "clock": "simulated", "t0_ns": 0, "app": "hil-orbit-can",
            "info": {"scenario": scn["scenario"]["name"], "run_index": run_index,
                     "can": {"mag_hz": mag_hz}}}, clock.now_ns)
    mirror = can_log_writer(can_log) if can_log is not None else None
    rx = RecordingCanLink(rx_raw, slog, mirror=mirror, clock_ns=clock.now_ns) if (
        slog is not None or mirror is not None) else rx_raw
    inner = OrbitWorld(scn, cfg, run_index)
    if slog is not None:
        inner.raw_bus.on_transaction(slog.i2c_callback())
    world = CanWorld(inner, tx, mag_hz=mag_hz)
    sensors = CanSensors(rx, lambda: clock.now_ns() * 1e-9)
    icfg, chip = cfg["imu"], cfg["imu"]["chip"]
    imu = Imu(inner.bus, chip, icfg[chip], source=f"hil-can:imu.{chip}", sleep=lambda s: None,
              clock=lambda: clock.now_ns() * 1e-9)
    app = _hil_app_class()(cfg, "hil-can", clock=clock, world=world, imu=sensors.wrap_imu(imu),
                           gps_port=sensors.gps_port, log=lambda m: None)
    attach_sun_sensor(app, recorded_currents(inner.css_currents, slog) if slog is not None
                      else inner.css_currents)
    cap = deterministic_downlink(app)
    dur = duration_s if duration_s is not None else scn["scenario"]["duration_s"]
    try:
        out = run_app(app, dur, capture=cap, log=slog)
    finally:
        if slog is not None:
            slog.close()
        if mirror is not None:
            mirror.stop()
        tx.close()
        rx_raw.close()
    out.extra.update(world=inner, scenario=scn, config=cfg, sensors=sensors,
                     frames_sent=world.frames_sent, frames_rx=rx_raw.frames_rx)
    return out


def recorded_currents(css_currents, slog: SensorLog):
    """``css_currents(t_s)`` that also writes each result to ``slog`` (ANALOG, sun channel).

    The record is stamped with ``t_s``, the sample time the currents are asked
    for (the magnetometer sample's), which :class:`ReplayAnalog` looks up; with a
    magnetometer slower than the frame rate (CAN) that is earlier than the call.
    """
    def currents(t_s):
        c = css_currents(t_s)
        slog.append(Kind.ANALOG, 0, SUN_CHANNEL, struct.pack("<6d", *c), round(t_s * 1e9))
        return c
    return currents


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _log_path(p) -> Path:
    p = Path(p)
    return p / LOG_NAME if p.is_dir() else p


class _PumpedCanLink:
    """The App's CAN link in a replay: each receive first sends the recorded frames due
    by now (:class:`hil.loop.can_replay.CanPlayer`) onto the virtual bus it reads."""

    def __init__(self, link, player, clock_s) -> None:
        self.link = link
        self.player = player
        self.clock_s = clock_s

    def recv(self, timeout_s: float = 0.0):
        self.player.pump(self.clock_s())
        return self.link.recv(timeout_s)

    def close(self) -> None:
        pass  # closed with the replay's links

    def __getattr__(self, name):
        return getattr(self.link, name)


@_temporary_state_dir
def replay_log(path, *, config: str | Path | None = None, speed: float | None = None,
               duration_s: float | None = None, state_dir=None, log=None) -> RunOutput:
    """Replay a sensor log through the real drivers and the unmodified App (module docstring)."""
    from drivers.i2c import RetryingBus, RetryPolicy
    from drivers.imu import Imu
    from flight.app.app import config_from_mapping, load_config
    from flight.fsw.executive import SimulatedClock
    from hil.loop.emulation import _hil_app_class, attach_sun_sensor

    contents = read_log(_log_path(path))
    if contents.meta is None:
        raise ValueError(f"{path}: sensor log header unusable ({contents.reason}): the replay "
                         "needs its configuration")
    meta, recs = contents.meta, contents.records
    sd = _fresh_dir(state_dir)
    if config is not None:
        cfg = load_config(config)
        source = str(config)
    elif "vehicle" in meta:
        cfg = config_from_mapping(meta["vehicle"], f"{path}:vehicle")
        source = "replay"
    else:
        import tomllib

        cfg = config_from_mapping(tomllib.loads(meta["config_text"]), f"{path}:config_text")
        source = "replay"
    cfg["vehicle"]["state_dir"] = str(sd)
    cfg["checkpoint"]["path"] = ""
    cfg["downlink"]["key_file"] = str(sd / "mission.key")
    cfg["downlink"]["create_key"] = True
    cfg["downlink"]["store_dir"] = ""
    marks = [json.loads(r.payload) for r in recs if r.kind == Kind.MARK]
    start = next((m for m in marks if m.get("mark") == "exec_start"), None)
    stop = next((m for m in marks if m.get("mark") == "stop"), None)
    clock = SimulatedClock(int(meta.get("t0_ns", 0)))
    icfg, chip = cfg["imu"], cfg["imu"]["chip"]
    rbus = ReplayI2cBus(recs)
    imu = Imu(RetryingBus(rbus, RetryPolicy(icfg["retries"])), chip, icfg[chip],
              source=f"{source}:imu.{chip}", sleep=lambda s: None,
              clock=lambda: clock.now_ns() * 1e-9)
    port = ReplayPort(recs, clock.now_ns)
    links = []
    can_link = None
    if any(r.kind == Kind.CAN_RX for r in recs):
        # CAN GNSS/magnetometer (hil.loop.can_replay): the recorded frames go back onto a
        # virtual bus as the clock reaches them, into the DroneCAN decoder and adapters
        from drivers.can_link import CanLink
        from hil.loop.can_replay import CanPlayer, CanSensors, sensor_log_can_messages, virtual_channel

        ch = virtual_channel("halfsat-replay")
        links = [CanLink("virtual", ch), CanLink("virtual", ch)]
        for link in links:
            if link.open() != Status.OK:
                raise OSError(link.last_error)
        player = CanPlayer(sensor_log_can_messages(recs), links[0])
        if cfg["can"]["enabled"]:  # the App's own [can] path reads the replayed bus
            can_link = _PumpedCanLink(links[1], player, lambda: clock.now_ns() * 1e-9)
        else:  # a hil run_can_scenario log: the hil adapters
            sensors = CanSensors(links[1], lambda: clock.now_ns() * 1e-9, feed=player.pump)
            imu, port = sensors.wrap_imu(imu), sensors.gps_port
    # the orbit corrections of hil.loop.emulation.HilApp only for logs recorded in orbit by hil
    from flight.app.app import App

    app_cls = _hil_app_class() if str(meta.get("app", "")).startswith("hil-orbit") else App
    app = app_cls(cfg, source, clock=clock, imu=imu, gps_port=port, can_link=can_link,
                  log=log if log is not None else (lambda m: None))
    analog = ReplayAnalog(recs, SUN_CHANNEL)
    if analog.t_ns:
        attach_sun_sensor(app, analog)
    cap = deterministic_downlink(app)
    rate = cfg["executive"]["frame_rate_hz"]
    recorded_s = (stop["frames"] / rate if stop else
                  (recs[-1].t_ns - int(meta.get("t0_ns", 0))) * 1e-9 if recs else 0.0)
    check_duration(duration_s, recorded_s, f"the log {path}")
    if duration_s is None:
        duration_s = recorded_s
    try:
        out = run_app(app, duration_s, speed=speed, capture=cap,
                      t0_ns=start["t0_ns"] if start else None)
    finally:
        for link in links:
            link.close()
    out.extra.update(i2c_mismatches=rbus.mismatches, i2c_exhausted=rbus.exhausted,
                     truncated=contents.truncated, truncation=contents.reason,
                     records=len(recs))
    return out


def write_baseline(rows: list[list[float]], path: str | Path) -> None:
    """The 1 Hz state and sigmas as CSV (``repr`` floats: exact round trip)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(BASELINE_COLUMNS)
        for r in rows:
            w.writerow([repr(float(x)) for x in r])


def read_baseline(path: str | Path) -> np.ndarray:
    with open(path, newline="") as f:
        rd = csv.reader(f)
        head = next(rd)
        if head != BASELINE_COLUMNS:
            raise ValueError(f"{path}: columns differ from BASELINE_COLUMNS")
        return np.array([[float(x) for x in r] for r in rd])


def summary(out: RunOutput) -> dict:
    """Plain-value summary: counters, final filter state and (scenario runs) error vs truth."""
    from flight.math import quat

    app = out.app
    s = {"sim_s": out.sim_s, "wall_s": round(out.wall_s, 3), "speed_x": round(out.speed_x, 1),
         "digest": out.digest.combined, "state_sha256": out.digest.state_sha256,
         "telemetry_sha256": out.digest.telemetry_sha256, "packets": out.digest.packets,
         "counters": dict(app.counters)}
    world = out.extra.get("world")
    mk = app.mekf
    if world is not None and mk is not None and app.initialized:
        k = world.index(mk.t_s)
        tr = world.truth
        da = quat.to_rotvec(quat.multiply(tr.q_body_eci[k], quat.conjugate(mk.q_body_eci)))
        s["final"] = {
            "t_s": round(mk.t_s, 3),
            "attitude_error_deg": [round(math.degrees(x), 3) for x in da],
            "attitude_3sigma_deg": [round(3 * math.degrees(x), 3) for x in mk.sigma("att")],
            "position_error_m": [round(float(x), 2) for x in tr.r_eci_m[k] - mk.position_eci_m],
            "position_3sigma_m": [round(3 * float(x), 2) for x in mk.sigma("r")],
            "velocity_error_m_s": [round(float(x), 4)
                                   for x in tr.v_eci_m_s[k] - mk.velocity_eci_m_s],
            "velocity_3sigma_m_s": [round(3 * float(x), 4) for x in mk.sigma("v")]}
    for k in ("i2c_mismatches", "i2c_exhausted", "truncated", "records"):
        if k in out.extra:
            s[k] = out.extra[k]
    return s


def main_replay(args, scn=None) -> int:
    """``python -m hil replay`` (see the module docstring)."""
    from flight.config import ConfigError

    speed = None if args.fast else args.speed
    target = Path(args.log)
    try:
        if _log_path(target).suffix == ".hsl" and _log_path(target).exists():
            out = replay_log(target, config=args.config, speed=speed, duration_s=args.duration)
        else:
            out = run_scenario(args.log, config=args.config, duration_s=args.duration, speed=speed,
                               record_dir=args.record)
    except (ConfigError, DurationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.baseline:
        write_baseline(out.rows, args.baseline)
    print(json.dumps(summary(out), indent=2))
    return 0


def register(p, common=None) -> None:
    """The arguments of ``python -m hil replay`` (parser ``p``; table in :mod:`hil.cli`)."""
    from flight.app.cli_types import positive_float

    p.add_argument("log", help="sensors.hsl file or its directory, or a scenario name / .toml")
    p.add_argument("--config", default=None, help="vehicle TOML (default: from the log, or "
                                                  "hil/vehicles/orbit-emulated.toml)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=positive_float, default=1.0,
                   help="multiple of real time (default 1)")
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="seconds (default: all; longer than the log or the scenario's "
                        "streams is refused)")
    p.add_argument("--record", default=None, metavar="DIR", help="scenario runs: record a log")
    p.add_argument("--baseline", default=None, metavar="CSV", help="write the 1 Hz state CSV")
    p.set_defaults(func=main_replay, scenario="paper")


