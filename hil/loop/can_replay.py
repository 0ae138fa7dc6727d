"""CAN in the loop: emulated DroneCAN GNSS/magnetometer, python-can log files, replay.

The pieces, each usable alone (docs/hil.md, "CAN"):

* Emulation: :class:`CanWorld` wraps a :class:`hil.loop.emulation.OrbitWorld` and
  publishes its GPS epochs as ``uavcan.equipment.gnss.Fix2`` and its
  magnetometer truth as ``uavcan.equipment.ahrs.MagneticFieldStrength2`` on a
  CAN link (python-can ``virtual`` bus in tests and HIL), framed by the
  ``dronecan`` package (:func:`fix2_frames`, :func:`mag2_frames`; hil only:
  the flight image decodes with our own :mod:`drivers.dronecan`).
* Recording: :class:`flight.app.recorder.RecordingCanLink` logs every received
  frame into the sensor log (kind ``CAN_RX``) and mirrors it into a python-can
  log file (:func:`can_log_writer`: ``.asc``, ``.blf``, ``.log`` (candump /
  ``CanutilsLogWriter``), ``.csv``, by suffix, as ``can.Logger``) with the
  sensor-clock time as its timestamp. :func:`export_can_log` writes a sensor
  log's CAN records into such a file afterwards (``python -m hil can-export``).
* Replay: :func:`read_can_log` reads any of those files (``can.LogReader``),
  :class:`CanPlayer` sends its frames onto a bus when the replay clock
  reaches their time, and a :class:`drivers.dronecan.DronecanReceiver` on the
  same bus (through :class:`drivers.can_link.CanLink`) decodes them.
* The App: it has no CAN device (its GPS task reads NMEA bytes from a port,
  its magnetometer is the IMU's). :class:`CanSensors` is the hil-side adapter:
  a port whose ``read_into`` returns each decoded Fix2 rendered as the NMEA
  burst the App's GPS task consumes (:func:`hil.loop.emulation.gps_burst`), and an
  IMU wrapper that replaces the chip's magnetometer with the latest decoded
  MagneticFieldStrength2. :func:`hil.loop.replay.run_can_scenario` flies the paper scenario
  that way. What the App would need to do this itself is in docs/hil.md.

Wire precision (DroneCAN data types): latitude/longitude 1e-8 deg (1.1 mm),
heights and ECEF position 1 mm, velocities float32 (0.5 mm/s at 7.7 km/s),
magnetic field float16 gauss (11-bit significand: 15 nT steps at 0.3 G, far
below the 100 nT emulated noise).
"""

from __future__ import annotations

import calendar
import math
import uuid
from pathlib import Path

import can
import numpy as np

from drivers.can_link import CanLink
from drivers.dronecan import DronecanDecoder, DronecanReceiver
from drivers.dronecan_sensors import civil_from_days
from drivers.types import SampleFlags, Status
from flight.math import frames
from flight.app.recorder import LOG_NAME, Kind, read_log
from flight.math.timesys import Epoch

__all__ = ["FORMATS", "fix2_frames", "mag2_frames", "utc_to_unix_us", "unix_us_to_utc",
           "CanWorld", "CanSensors", "CanPlayer", "can_log_writer", "read_can_log",
           "export_can_log", "sensor_log_can_messages", "register"]

FORMATS = (".asc", ".blf", ".log", ".csv")
"""python-can log formats written and read here (chosen by file suffix)."""

GPS_NODE = 21
MAG_NODE = 22
_H_MAX_MM = (1 << 26) - 1
H_MAX_M = _H_MAX_MM * 1e-3
"""Largest height Fix2 can carry (int27 mm), m."""
_PRIORITY = 16  # DroneCAN default message priority (0 highest .. 31)


def utc_to_unix_us(utc: Epoch) -> int:
    """UTC epoch -> microseconds since 1970-01-01 UTC, POSIX (leap seconds not counted),
    as DroneCAN's ``gnss_timestamp`` with ``gnss_time_standard = UTC``."""
    y, mo, d, hh, mi, s = utc.utc_calendar()
    whole = int(math.floor(s))
    base = calendar.timegm((y, mo, d, hh, mi, whole, 0, 0, 0))
    return base * 1_000_000 + round((s - whole) * 1e6)


def unix_us_to_utc(us: int) -> Epoch:
    """Inverse of :func:`utc_to_unix_us` (microsecond resolution)."""
    days, rest = divmod(int(us), 86_400_000_000)
    y, mo, d = civil_from_days(days)
    h, rest = divmod(rest, 3_600_000_000)
    mi, rest = divmod(rest, 60_000_000)
    return Epoch.from_utc(y, mo, d, h, mi, rest / 1e6)


# ---------------------------------------------------------------- encoding (dronecan)


def _frames(payload, node: int, tid: int) -> list[tuple[int, bytes]]:
    import dronecan

    t = dronecan.transport.Transfer(transfer_id=tid % 32, source_node_id=node, payload=payload,
                                    transfer_priority=_PRIORITY)
    return [(f.message_id, bytes(f.bytes)) for f in t.to_frames()]


def fix2_frames(utc: Epoch, r_ecef_m, v_ecef_m_s, sigma_m: float, sigma_v_m_s: float, *,
                node: int = GPS_NODE, tid: int = 0, sats: int = 10) -> list[tuple[int, bytes]]:
    """One GNSS epoch as a framed ``uavcan.equipment.gnss.Fix2`` transfer.

    Geodetic position (WGS-84, :func:`flight.math.frames.ecef_to_geodetic_scalar`),
    NED velocity (rotated at that point), MSL height = ellipsoidal (geoid
    separation 0, as the NMEA emulation), 3D fix, UTC time tag
    (:func:`utc_to_unix_us`; ``num_leap_seconds`` = TAI - UTC - 10 s, 27 since 2017,
    as the DSDL defines it), diagonal position/velocity
    covariance, and the ECEF position/velocity block. ``(can id, data)`` per frame.

    Fix2's heights are int27 mm: they saturate at +/-67.1 km (:data:`H_MAX_M`), so in
    orbit only the ECEF block (int36 mm, +/-34 000 km) carries the position; the
    heights are sent saturated, as a receiver would have to.
    """
    import dronecan

    gnss = dronecan.uavcan.equipment.gnss
    r = [float(x) for x in r_ecef_m]
    v = np.asarray(v_ecef_m_s, dtype=float)
    lat, lon, h = frames.ecef_to_geodetic_scalar(*r)
    v_ned = frames.ned_to_ecef_matrix(lat, lon).T @ v
    sp, sv = float(sigma_m) ** 2, float(sigma_v_m_s) ** 2
    h_mm = min(max(round(h * 1e3), -_H_MAX_MM - 1), _H_MAX_MM)
    m = gnss.Fix2(
        latitude_deg_1e8=round(math.degrees(lat) * 1e8),
        longitude_deg_1e8=round(math.degrees(lon) * 1e8),
        height_ellipsoid_mm=h_mm, height_msl_mm=h_mm,
        ned_velocity=[float(x) for x in v_ned], sats_used=sats, status=3, mode=0, sub_mode=0,
        covariance=[sp, sp, sp, sv, sv, sv], pdop=1.6, gnss_time_standard=2,
        num_leap_seconds=utc.tai_minus_utc() - 10)  # DSDL: UTC = TAI - leap - 10 s
    m.gnss_timestamp.usec = utc_to_unix_us(utc)
    m.ecef_position_velocity = [gnss.ECEFPositionVelocity(
        velocity_xyz=[float(x) for x in v], position_xyz_mm=[round(x * 1e3) for x in r],
        covariance=[])]
    return _frames(m, node, tid)


def mag2_frames(b_body_nt, *, node: int = MAG_NODE, tid: int = 0, sensor_id: int = 0
                ) -> list[tuple[int, bytes]]:
    """A field reading (nT, sensor frame) as ``MagneticFieldStrength2`` (gauss, float16)."""
    import dronecan

    m = dronecan.uavcan.equipment.ahrs.MagneticFieldStrength2(
        sensor_id=sensor_id, magnetic_field_ga=[float(x) * 1e-5 for x in b_body_nt],
        magnetic_field_covariance=[])
    return _frames(m, node, tid)


# ---------------------------------------------------------------- emulation


class CanWorld:
    """An :class:`~hil.loop.emulation.OrbitWorld` whose GPS and magnetometer are DroneCAN nodes.

    Every GPS epoch is sent as Fix2 on ``link`` when it becomes readable
    (:meth:`OrbitWorld.gps_epoch`, the NMEA stream's time), the body-frame
    field of the nearest IMU truth sample (``world.mag_nt``: truth + noise) as
    MagneticFieldStrength2 every ``1 / mag_hz`` s. Everything else (IMU
    registers, NMEA port, truth) is the wrapped world's; ``frames_sent`` counts.
    """

    def __init__(self, world, link: CanLink, *, mag_hz: float = 20.0,
                 sigma_v_m_s: float | None = None) -> None:
        self.world = world
        self.link = link
        self.mag_period_s = 1.0 / float(mag_hz)
        sv = world.scn["truth"]["measurement_sigma"].get("gps_velocity_m_s", 0.1)
        self.sigma_v_m_s = float(sigma_v_m_s if sigma_v_m_s is not None else sv)
        self._next_fix = 0
        self._next_mag = 0
        self._tid_fix = 0
        self._tid_mag = 0
        self.frames_sent = 0
        self.send_errors = 0

    def _send(self, frames_) -> None:
        for can_id, data in frames_:
            if self.link.send(can_id, data, True) == Status.OK:
                self.frames_sent += 1
            else:
                self.send_errors += 1

    def advance_to(self, t_s: float) -> None:
        w = self.world
        w.advance_to(t_s)
        while self._next_fix < len(w.gps_k):
            t_ready, utc, r, v = w.gps_epoch(self._next_fix)
            if t_ready > t_s:
                break
            self._send(fix2_frames(utc, r, v, w.gps_sigma_m, self.sigma_v_m_s,
                                   tid=self._tid_fix))
            self._tid_fix += 1
            self._next_fix += 1
        while self._next_mag * self.mag_period_s <= t_s:
            k = w.index(self._next_mag * self.mag_period_s)
            self._send(mag2_frames(w.mag_nt[k], tid=self._tid_mag))
            self._tid_mag += 1
            self._next_mag += 1

    def __getattr__(self, name):
        return getattr(self.world, name)


# ---------------------------------------------------------------- the App's side


class _FixPort:
    """``read_into`` port of the NMEA bursts rendered from decoded Fix2 transfers."""

    def __init__(self, hub: CanSensors) -> None:
        self.hub = hub
        self.written = bytearray()

    def open(self) -> Status:
        return Status.OK

    def close(self) -> None:
        pass

    def write(self, data) -> Status:
        self.written += data
        return Status.OK

    def read_into(self, buf: bytearray) -> tuple[Status, int]:
        hub = self.hub
        hub.poll()
        pend = hub.pending
        n = min(len(buf), len(pend))
        if n == 0:
            return Status.NOT_READY, 0
        buf[:n] = pend[:n]
        del pend[:n]
        return Status.OK, n


_MAG_BITS = int(SampleFlags.MAG_STALE | SampleFlags.MAG_INVALID | SampleFlags.MAG_SATURATED
                | SampleFlags.MAG_STUCK)


class _CanMagImu:
    """The App's IMU with the magnetometer replaced by the CAN one (see :class:`CanSensors`)."""

    def __init__(self, imu, hub: CanSensors) -> None:
        self.imu = imu
        self.hub = hub
        self._seen = 0

    def start(self):
        return self.imu.start()

    def read(self, sample) -> Status:
        st = self.imu.read(sample)
        hub = self.hub
        hub.poll()
        if st != Status.OK:
            return st
        m = hub.receiver.decoder.mag
        fl = int(sample.flags) & ~_MAG_BITS
        if m.count != self._seen and math.isfinite(m.b_nt[0]):
            self._seen = m.count
            sample.mag_nt[:] = m.b_nt
        else:
            fl |= int(SampleFlags.MAG_STALE)
        sample.has_mag = m.count > 0
        sample.flags = SampleFlags(fl)
        return st

    def __getattr__(self, name):
        return getattr(self.imu, name)


class CanSensors:
    """DroneCAN GNSS + magnetometer presented as the App's GPS port and IMU magnetometer.

    ``link``: an open :class:`CanLink`; ``clock_s``: sensor clock (s) for the
    decoder's transfer timeouts. :attr:`gps_port` goes to ``App(gps_port=)``,
    :meth:`wrap_imu` around the ``imu`` given to the App; ``feed(now_s)``, if
    given, runs before every poll (a :meth:`CanPlayer.pump` in replays). A decoded Fix2 is
    rendered with :func:`hil.loop.emulation.gps_burst` (ECEF block if present, else
    from the geodetic position; UTC from ``gnss_timestamp``; sigma from the
    covariance); fixes without a 3D status or a UTC time are counted in
    ``fixes_unusable`` and not passed on. ``fixes`` / ``mags`` count decodes.
    """

    def __init__(self, link: CanLink, clock_s, feed=None) -> None:
        self.receiver = DronecanReceiver(link, DronecanDecoder(clock=clock_s))
        self._clock_s = clock_s
        self._feed = feed  # replay: CanPlayer.pump, called with the time before each poll
        self.pending = bytearray()
        self.gps_port = _FixPort(self)
        self.fixes = 0
        self.fixes_unusable = 0
        self._fix_seen = 0
        self.bus_errors = 0

    def wrap_imu(self, imu) -> _CanMagImu:
        return _CanMagImu(imu, self)

    def poll(self) -> None:
        if self._feed is not None:
            self._feed(self._clock_s())
        rx = self.receiver
        before = rx.fix_updates
        while True:
            st = rx.poll(64)
            if st == Status.BUS_ERROR:
                self.bus_errors += 1
            f = rx.decoder.fix
            if rx.fix_updates != before and f.count != self._fix_seen:
                # one poll decodes at most one fix in practice (5 Hz); render the latest
                self._fix_seen = f.count
                self._render(f)
                before = rx.fix_updates
            if st != Status.OK:
                return

    def _render(self, f) -> None:
        from hil.loop.emulation import gps_burst

        if f.fix_status != 3 or f.gnss_time_standard != 2 or not f.gnss_timestamp_us:
            self.fixes_unusable += 1
            return
        if f.has_ecef:
            r, v = f.r_ecef_m, f.v_ecef_m_s
        elif abs(f.h_ellipsoid_m) >= H_MAX_M:
            self.fixes_unusable += 1  # saturated height and no ECEF block: no position
            return
        else:
            r = frames.geodetic_to_ecef(f.lat_rad, f.lon_rad, f.h_ellipsoid_m)
            v = frames.ned_to_ecef_matrix(f.lat_rad, f.lon_rad) @ f.v_ned_m_s
        var = f.cov_pv[0, 0]
        sigma = math.sqrt(var) if math.isfinite(var) and var > 0 else 5.0
        self.pending += gps_burst(unix_us_to_utc(f.gnss_timestamp_us), r, v, sigma,
                                  f.sats_used)
        self.fixes += 1


# ---------------------------------------------------------------- python-can files


def can_log_writer(path: str | Path):
    """A python-can writer for ``path`` chosen by suffix (:data:`FORMATS`), as ``can.Logger``."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: CAN log suffix must be one of {FORMATS}")
    p.parent.mkdir(parents=True, exist_ok=True)
    return can.Logger(str(p))


def read_can_log(path: str | Path) -> list[can.Message]:
    """Every frame of a python-can log file (``can.LogReader``), in file order."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: CAN log suffix must be one of {FORMATS}")
    if not p.exists():
        raise ValueError(f"{path}: no such CAN log")
    with can.LogReader(str(p)) as rd:
        return list(rd)


def sensor_log_can_messages(log) -> list[can.Message]:
    """The ``CAN_RX`` records of a sensor log (path, its directory, or a record list) as
    ``can.Message`` (timestamp: sensor clock, s)."""
    from flight.app.recorder import decode_can

    if isinstance(log, (str, Path)):
        p = Path(log)
        log = read_log(p / LOG_NAME if p.is_dir() else p).records
    out = []
    for r in log:
        if r.kind == Kind.CAN_RX:
            can_id, flags, data = decode_can(r.payload)
            out.append(can.Message(timestamp=r.t_ns * 1e-9, arbitration_id=can_id,
                                   is_extended_id=bool(flags & 1), is_remote_frame=bool(flags & 2),
                                   is_error_frame=bool(flags & 4), data=data, channel=0))
    return out


def export_can_log(sensor_log: str | Path, out_path: str | Path) -> int:
    """Write a sensor log's CAN frames into a python-can log file; returns the frame count."""
    msgs = sensor_log_can_messages(sensor_log)
    w = can_log_writer(out_path)
    try:
        for m in msgs:
            w.on_message_received(m)
    finally:
        w.stop()
    return len(msgs)


class CanPlayer:
    """Sends recorded frames onto a bus as a replay clock reaches them.

    ``messages``: ``can.Message`` (e.g. :func:`read_can_log`); frame ``i`` is
    due at ``start_s + (t_i - t_0)``, ``start_s`` defaulting to ``t_0`` (the
    recorded time: sensor-clock seconds for files written here, except
    ``.asc``, whose reader makes times relative to the first frame: give
    ``start_s`` then). :meth:`pump` ``(now_s)`` sends everything due, in order,
    on ``link`` (a :class:`CanLink`), keeping identifier, extension, remote
    and error flags and data.
    """

    def __init__(self, messages, link: CanLink, start_s: float | None = None) -> None:
        self.messages = list(messages)
        self.link = link
        t0 = self.messages[0].timestamp if self.messages else 0.0
        self._shift = (start_s - t0) if start_s is not None else 0.0
        self._i = 0
        self.sent = 0
        self.errors = 0

    @property
    def done(self) -> bool:
        return self._i >= len(self.messages)

    def pump(self, now_s: float) -> int:
        n = 0
        msgs = self.messages
        while self._i < len(msgs) and msgs[self._i].timestamp + self._shift <= now_s + 1e-9:
            m = msgs[self._i]
            self._i += 1
            if m.is_error_frame or m.is_remote_frame:
                continue  # a CanLink sends data frames only; error frames are not replayed
            if self.link.send(m.arbitration_id, bytes(m.data), m.is_extended_id) == Status.OK:
                self.sent += 1
                n += 1
            else:
                self.errors += 1
        return n


# ---------------------------------------------------------------- the HIL loop


def virtual_channel(prefix: str = "halfsat-can") -> str:
    """A fresh python-can ``virtual`` channel name (buses on it see only each other)."""
    return f"{prefix}-{uuid.uuid4().hex}"


def _main_export(args, scn=None) -> int:
    import json
    import sys

    try:
        n = export_can_log(args.log, args.out)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({"frames": n, "out": str(args.out)}))
    return 0


def register(p, common=None) -> None:
    """The arguments of ``python -m hil can-export LOG OUT`` (OUT suffix: .asc, .blf, .log,
    .csv; table in :mod:`hil.cli`)."""
    p.add_argument("log", help="sensors.hsl file or its directory")
    p.add_argument("out", help="output file: .asc, .blf, .log (candump) or .csv")
    p.set_defaults(func=_main_export)

