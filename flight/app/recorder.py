"""Sensor recording on the OBC: the raw streams as the drivers saw them, append-only.

Format ``halfsat sensor log`` version 1 (docs/hil.md is the reference):

* File header: ``MAGIC`` (8 bytes ``b"HSATLOG\\0"``), ``<HI`` format version
  and metadata length, the metadata (UTF-8 JSON object: vehicle config text,
  clock origin, free-form ``info``), ``<I`` CRC-32 of the metadata.
* Then records, each ``<BBHqI`` (kind, status, channel, ``t_ns`` on the
  sensor clock, payload length), the payload, and ``<I`` CRC-32
  (:func:`zlib.crc32`) of header + payload. Kinds (:class:`Kind`):

  ===============  =================================================================
  ``I2C_READ``     channel = (addr << 8) | reg; payload: the bytes read (empty on error)
  ``I2C_WRITE``    channel = (addr << 8) | reg; payload: the byte written
  ``SERIAL_RX``    channel = port id; payload: the bytes one ``read_into`` returned
  ``SERIAL_TX``    channel = port id; payload: the bytes written to the port
  ``CAN_RX``       channel = 0; payload ``<IB`` arbitration id, flags (1 extended,
                   2 remote, 4 error), then the data
  ``ANALOG``       channel = source id; payload: little-endian float64 values
  ``MARK``         channel = 0; payload: UTF-8 JSON (run start, stop, notes)
  ===============  =================================================================

  ``status`` is the driver :class:`drivers.types.Status` value (0 = OK).

Power loss: the file is only ever appended to, and each record carries its
own length and CRC, so a file cut anywhere (power loss mid-write) reads back
every record before the cut (``LogContents.truncated`` says the end was cut), and
never raises for a short file. A damaged record inside the file (flipped bits in
its header, payload or CRC) costs that record only: :func:`read_log`
resynchronises on the next intact record (a known kind, a length that fits, a
matching CRC; issue 18) and lists the skipped bytes in ``LogContents.damaged``. Buffered bytes are written every ``flush_bytes`` or
``flush_interval_s`` of sensor time (and at close); ``fsync=True`` also syncs
them to the medium at each flush.

Write failures (disk full, I/O error) never reach the driver being recorded:
:meth:`SensorLog.flush` catches the ``OSError``, counts it
(``SensorLog.write_errors``, ``last_error``) and keeps the unwritten bytes
in memory (up to ``max_buffer_bytes``; records that do not fit are dropped
whole and counted in ``dropped_records``) to retry at the next flush. The log
knows exactly how many bytes reached the file (unbuffered writes; after an
error ``tell()``, else the file is truncated back to that length), so a retry
continues the stream where it stopped and never leaves a torn record in the
middle of the file. ``unwritten_records`` counts what is still only in memory.

Recording points (no driver change): :class:`RecordingI2cBus` wraps the raw
bus (``drivers.i2c.Smbus2Bus`` on hardware, below the retrying layer, so
retries are recorded and replayed too); on an emulated bus,
``EmulatedI2cBus.on_transaction(log.i2c_callback(...))`` records the same
thing; :class:`RecordingPort` wraps a serial port (``read_into``/``write``);
:class:`RecordingCanLink` wraps a CAN link (``recv``) and can mirror every
frame into a python-can log file (``.asc``/``.blf``/candump ``.log``) too.

``python -m flight.app.recorder --config FILE --record DIR [--duration S]
[--simulated-clock]`` runs the flight application exactly as
``python -m flight`` does and writes ``DIR/sensors.hsl``. This module
imports only the standard library (the wiring in :func:`main` imports the
application lazily).
"""

from __future__ import annotations

import json
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

__all__ = ["MAGIC", "FORMAT_VERSION", "Kind", "Record", "LogContents", "SensorLog", "read_log",
           "RecordingI2cBus", "RecordingPort", "RecordingCanLink", "decode_can", "LOG_NAME"]

MAGIC = b"HSATLOG\0"
FORMAT_VERSION = 1
LOG_NAME = "sensors.hsl"
_HDR = struct.Struct("<HI")
_REC = struct.Struct("<BBHqI")
_CRC = struct.Struct("<I")
_CAN = struct.Struct("<IB")
MAX_PAYLOAD = 1 << 20
_NOT_READY = 5
"""``drivers.types.Status.NOT_READY`` (this module imports no driver code)."""


class Kind(IntEnum):
    I2C_READ = 1
    I2C_WRITE = 2
    SERIAL_RX = 3
    SERIAL_TX = 4
    CAN_RX = 5
    ANALOG = 6
    MARK = 7


@dataclass(frozen=True)
class Record:
    kind: int
    status: int
    channel: int
    t_ns: int
    payload: bytes


@dataclass
class LogContents:
    """What :func:`read_log` recovered: metadata, records, and whether the file ended cleanly.

    ``meta_error`` is set (and ``meta`` is None) when the header's metadata is
    corrupt; the records after it are still returned (each has its own CRC).
    ``truncated``/``reason`` describe the end of the record stream (``reason``
    also names a metadata problem and the damaged regions). ``damaged`` lists each
    region skipped inside the stream, ``(start, end, what)`` in bytes: a record that
    failed its checks there, with every intact record after it still returned.
    """

    meta: dict[str, Any] | None
    records: list[Record] = field(default_factory=list)
    damaged: list[tuple[int, int, str]] = field(default_factory=list)
    truncated: bool = False
    reason: str = ""
    valid_bytes: int = 0
    meta_error: str = ""


class SensorLog:
    """Append-only writer of the format above. ``clock()`` -> sensor-clock ns.

    Never raises for a failing medium once open (module docstring): see
    ``write_errors``, ``last_error``, ``dropped_records``, ``unwritten_records``
    and :attr:`ok`.
    """

    def __init__(self, path: str | Path, meta: dict[str, Any], clock, *, flush_bytes: int = 65536,
                 flush_interval_s: float = 1.0, fsync: bool = False,
                 max_buffer_bytes: int = 1 << 23) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        body = json.dumps({"format": "halfsat-sensor-log", "version": FORMAT_VERSION, **meta},
                          sort_keys=True).encode()
        # Unbuffered: each write reports how many bytes reached the file (ours is the buffer).
        self._f = open(self.path, "wb", buffering=0)
        self._buf = bytearray(MAGIC + _HDR.pack(FORMAT_VERSION, len(body)) + body
                              + _CRC.pack(zlib.crc32(body)))
        self.flush_bytes = int(flush_bytes)
        self.flush_interval_ns = int(flush_interval_s * 1e9)
        self.fsync = fsync
        self.max_buffer_bytes = max(int(max_buffer_bytes), len(self._buf))
        self._last_flush_ns: int | None = None
        self._file_bytes = 0  # bytes of the stream known to be in the file
        self._ends: deque = deque()  # stream offsets where the records still in _buf end
        self._failing = False
        self._wedged = False  # file length unknown after an error: no write until resolved
        self.records = 0
        self.write_errors = 0
        self.dropped_records = 0
        self.last_error = ""
        self.flush()

    @property
    def unwritten_records(self) -> int:
        """Records appended but not (completely) in the file yet."""
        return len(self._ends)

    @property
    def ok(self) -> bool:
        """Nothing dropped and nothing pending after an error."""
        return not self.dropped_records and not self._failing

    def append(self, kind: int, status: int, channel: int, payload: bytes = b"",
               t_ns: int | None = None) -> None:
        t = self.clock() if t_ns is None else int(t_ns)
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"record payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
        head = _REC.pack(int(kind), int(status) & 0xFF, int(channel) & 0xFFFF, t, len(payload))
        buf = self._buf
        size = _REC.size + len(payload) + _CRC.size
        if self._failing and len(buf) + size > self.max_buffer_bytes:
            self.dropped_records += 1  # memory bound reached while the medium fails
        else:
            buf += head
            buf += payload
            buf += _CRC.pack(zlib.crc32(payload, zlib.crc32(head)))
            self._ends.append(self._file_bytes + len(buf))
            self.records += 1
        if self._last_flush_ns is None:
            self._last_flush_ns = t
        due = t - self._last_flush_ns >= self.flush_interval_ns
        if due or (len(buf) >= self.flush_bytes and not self._failing):  # failing: retry on time
            self._last_flush_ns = t
            self.flush()

    def mark(self, what: str, **info) -> None:
        self.append(Kind.MARK, 0, 0, json.dumps({"mark": what, **info}, sort_keys=True).encode())

    def analog(self, channel: int, values) -> None:
        vals = [float(v) for v in values]
        self.append(Kind.ANALOG, 0, channel, struct.pack(f"<{len(vals)}d", *vals))

    def can(self, arbitration_id: int, data: bytes, extended: bool = True, t_ns: int | None = None,
            *, remote: bool = False, error: bool = False, status: int = 0) -> None:
        """One received CAN frame (``CAN_RX``: flags 1 extended, 2 remote, 4 error frame)."""
        flags = (1 if extended else 0) | (2 if remote else 0) | (4 if error else 0)
        self.append(Kind.CAN_RX, status, 0, _CAN.pack(arbitration_id, flags) + bytes(data), t_ns)

    def i2c_callback(self, clock_ns=None):
        """A ``EmulatedI2cBus.on_transaction`` callback (its ``t_s`` is ignored for ``clock``)."""
        clock = clock_ns if clock_ns is not None else self.clock

        def cb(_t_s, addr, reg, is_write, data, status):
            self.append(Kind.I2C_WRITE if is_write else Kind.I2C_READ, int(status),
                        (addr << 8) | reg, bytes(data), clock())
        return cb

    def _error(self, exc: BaseException) -> None:
        self.write_errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"[:200]

    def _resync(self) -> None:
        """After a failed write: establish how much of the stream the file holds.

        ``tell()`` gives it (bytes written before the error count as written);
        if that is not available or not plausible, the file is truncated back to
        the length known good, so a retry never appends after a torn record.
        """
        try:
            pos = self._f.tell()
        except (OSError, ValueError, AttributeError):
            pos = None
        fb = self._file_bytes
        if pos is not None and fb <= pos <= fb + len(self._buf):
            self._advance(pos - fb)
            self._wedged = False
            return
        try:
            self._f.truncate(fb)
            self._f.seek(fb)
            self._wedged = False
        except (OSError, ValueError, AttributeError) as exc:
            self._error(exc)
            self._wedged = True

    def _advance(self, n: int) -> None:
        """``n`` more bytes of the buffer are in the file."""
        if n:
            del self._buf[:n]
            self._file_bytes += n
            ends = self._ends
            while ends and ends[0] <= self._file_bytes:
                ends.popleft()

    def flush(self) -> bool:
        """Write the buffer; False (counted, bytes kept) when the medium fails. Never raises."""
        if self._wedged:
            self._resync()
            if self._wedged:
                self._failing = True
                return False
        try:
            while self._buf:
                n = self._f.write(self._buf)
                if not n:  # nothing accepted (non-blocking or a full medium): retry later
                    raise BlockingIOError(0, "write accepted no bytes")
                self._advance(n)
            if self.fsync:
                import os

                os.fsync(self._f.fileno())
        except (OSError, ValueError) as exc:  # ValueError: the file object is closed
            self._error(exc)
            self._resync()
            self._failing = True
            return False
        self._failing = False
        return True

    def close(self) -> None:
        """Flush and close; what could not be written stays counted in ``unwritten_records``."""
        if not self._f.closed:
            self.flush()
            try:
                self._f.close()
            except OSError as exc:
                self._error(exc)


def read_log(path: str | Path) -> LogContents:
    """Every intact record of a log, in order; a cut or corrupt tail ends it (module docstring).

    Raises ``ValueError`` only for a file that is not a halfsat sensor log of this
    version; a header cut short gives ``meta=None``; corrupt metadata gives
    ``meta=None``, ``meta_error`` and the intact records.

    The magic and the version field are outside every CRC, so one flipped bit there
    used to make the whole log unreadable (the fault campaign, issue 18). A magic
    within one byte's worth of bits of ``MAGIC``, or an unknown version, is read as
    a damaged header of this format when at least one intact record of this format
    follows it (a CRC-32 match per record: another format's or another file's bytes
    give none); ``meta_error`` names the damage. Otherwise the ``ValueError`` stands.
    """
    data = Path(path).read_bytes()
    out = LogContents(None)
    if len(data) < len(MAGIC):
        if MAGIC.startswith(data):
            out.truncated, out.reason = True, "header cut"
            return out
        raise ValueError(f"{path}: not a halfsat sensor log")
    refusal, damage = "", []
    if data[:8] != MAGIC:
        refusal = f"{path}: not a halfsat sensor log (magic {data[:8]!r})"
        if _bits_apart(data[:8], MAGIC) > 8:
            raise ValueError(refusal)
        damage.append(f"magic damaged ({data[:8]!r})")
    i = len(MAGIC)
    if len(data) < i + _HDR.size:
        if refusal:
            raise ValueError(refusal)
        out.truncated, out.reason = True, "header cut"
        return out
    version, n = _HDR.unpack_from(data, i)
    if version != FORMAT_VERSION:
        refusal = refusal or (f"{path}: sensor log version {version}, this reader knows "
                              f"{FORMAT_VERSION}")
        damage.append(f"version field reads {version}")
    if damage:
        got = _read_after_header(data, i, n, out)
        if not got.records:
            raise ValueError(refusal)
        what = "header damaged: " + ", ".join(damage) + f"; read as version {FORMAT_VERSION}"
        got.meta_error = f"{what}; {got.meta_error}" if got.meta_error else what
        got.reason = f"{what}; {got.reason}" if got.reason else what
        return got
    return _read_after_header(data, i, n, out)


def _bits_apart(a: bytes, b: bytes) -> int:
    """Number of bit positions in which ``a`` and ``b`` (equal lengths) differ."""
    return sum(bin(x ^ y).count("1") for x, y in zip(a, b, strict=True))


def _read_after_header(data: bytes, i: int, n: int, out: LogContents) -> LogContents:
    """The metadata (length ``n`` after the ``<HI>`` at ``i``) and the records after it."""
    i += _HDR.size
    if len(data) < i + n + _CRC.size:
        # a cut header, or a corrupt metadata length: any intact records are still found
        k = _resync_log(data, memoryview(data), i)
        if k >= len(data):
            out.truncated, out.reason = True, "header cut"
            return out
        out.meta_error = out.reason = "header metadata length beyond the file"
        return _read_records(data, k, out)
    body = data[i:i + n]
    # The records do not need the metadata to be parsed (each carries its length and
    # CRC), so a corrupt metadata block costs the metadata only. A corrupt length
    # field n would put the records' start elsewhere: then the first record fails
    # its CRC and the reader resynchronises on the first intact one.
    start = i + n + _CRC.size
    if _CRC.unpack_from(data, i + n)[0] != zlib.crc32(body):
        out.meta_error = "header CRC mismatch"
        # the length may be the damaged field: the first record is the first intact
        # one after the length field, not after the end it claims (a longer n would
        # skip records; metadata bytes pass as a record only by a CRC collision)
        start = _resync_log(data, memoryview(data), i)
    else:
        try:
            out.meta = json.loads(body)
        except ValueError as exc:  # UnicodeDecodeError and JSONDecodeError
            out.meta_error = f"header metadata not JSON: {exc}"[:200]
        if not isinstance(out.meta, dict) and not out.meta_error:
            out.meta, out.meta_error = None, "header metadata not a JSON object"
    out.reason = out.meta_error
    return _read_records(data, start, out)


def _read_records(data: bytes, i: int, out: LogContents) -> LogContents:
    """The record stream of a log from byte ``i`` into ``out`` (see :func:`read_log`)."""
    recs = out.records
    end = len(data)
    mv = memoryview(data)
    tail = ""
    while i < end:
        j, why = _record_at(data, mv, i)
        if j >= 0:
            kind, status, channel, t_ns, m = _REC.unpack_from(data, i)
            recs.append(Record(kind, status, channel, t_ns, bytes(mv[i + _REC.size:j])))
            i = j + _CRC.size
            continue
        # damaged here: resynchronise on the next intact record (only this one is lost)
        k = _resync_log(data, mv, i + 1)
        if k >= end:
            tail = f"{why} at byte {i}"
            break
        out.damaged.append((i, k, f"{why} at byte {i}"))
        i = k
    out.valid_bytes = i
    if tail:
        out.truncated = True
        out.reason = tail
    if out.damaged:
        d = out.damaged
        skipped = f"{len(d)} damaged region(s) skipped ({sum(b - a for a, b, _ in d)} bytes), " \
                  f"first: {d[0][2]}"
        out.reason = f"{out.reason}; {skipped}" if out.reason else skipped
    if out.meta_error and out.truncated and out.meta_error not in out.reason:
        out.reason = f"{out.meta_error}; {out.reason}"
    return out


_KINDS = frozenset(int(k) for k in Kind)


def _record_at(data: bytes, mv: memoryview, i: int) -> tuple[int, str]:
    """(end of the payload, "") of an intact record at ``i``, else (-1, what is wrong)."""
    end = len(data)
    if end - i < _REC.size:
        return -1, "record header cut"
    m = _REC.unpack_from(data, i)[4]
    j = i + _REC.size + m
    if m > MAX_PAYLOAD or j + _CRC.size > end:
        return -1, "record cut"
    if _CRC.unpack_from(data, j)[0] != zlib.crc32(mv[i:j]):
        return -1, "record CRC mismatch"
    return j, ""


def _resync_log(data: bytes, mv: memoryview, i: int) -> int:
    """Offset of the first intact record at or after ``i`` (a known kind, a length that
    fits, a matching CRC), or ``len(data)``. A false match needs a 32-bit CRC collision.
    (The main loop returns CRC-valid records of unknown kinds, a newer writer's; the
    search only starts at known kinds, which rejects most offsets at one byte compare.)"""
    end = len(data) - _REC.size - _CRC.size
    kinds = _KINDS
    while i <= end:
        if data[i] in kinds and _record_at(data, mv, i)[0] >= 0:
            return i
        i += 1
    return len(data)


class RecordingI2cBus:
    """Wraps a raw I2C bus (``read_block``/``write_byte``/``read_byte``) and logs every call."""

    def __init__(self, bus, log: SensorLog) -> None:
        self.bus = bus
        self.log = log
        self._b = bytearray(1)

    def read_block(self, addr: int, reg: int, n: int, out: bytearray):
        st = self.bus.read_block(addr, reg, n, out)
        self.log.append(Kind.I2C_READ, int(st), (addr << 8) | reg,
                        bytes(out[:n]) if int(st) == 0 else b"")
        return st

    def write_byte(self, addr: int, reg: int, value: int):
        st = self.bus.write_byte(addr, reg, value)
        self.log.append(Kind.I2C_WRITE, int(st), (addr << 8) | reg, bytes((value & 0xFF,)))
        return st

    def read_byte(self, addr: int, reg: int):
        st = self.read_block(addr, reg, 1, self._b)
        return st, (self._b[0] if int(st) == 0 else 0)

    def close(self) -> None:
        close = getattr(self.bus, "close", None)
        if close is not None:
            close()


def decode_can(payload: bytes) -> tuple[int, int, bytes]:
    """A ``CAN_RX`` payload -> (arbitration id, flags, data); ValueError if under 5 bytes."""
    if len(payload) < _CAN.size:
        raise ValueError(f"CAN_RX payload of {len(payload)} bytes (at least {_CAN.size})")
    can_id, flags = _CAN.unpack_from(payload, 0)
    return can_id, flags, bytes(payload[_CAN.size:])


class RecordingCanLink:
    """Wraps a CAN link (``recv(timeout_s) -> (status, msg)``, ``send``) and records what it receives.

    Every received frame (data or error frame) goes into ``log`` as ``CAN_RX``
    (status = the link's status value) and, if ``mirror`` is given, to
    ``mirror.on_message_received`` (a python-can ``Listener`` such as
    ``can.Logger`` / ``ASCWriter`` / ``BLFWriter`` / ``CanutilsLogWriter``:
    the python-can log file beside the sensor log) as a copy whose
    ``timestamp`` is the sensor clock in seconds, so both records carry the same
    time. ``clock_ns`` defaults to the log's clock. Either may be None.
    """

    def __init__(self, link, log: SensorLog | None, mirror=None, clock_ns=None) -> None:
        self.link = link
        self.log = log
        self.mirror = mirror
        self.clock_ns = clock_ns if clock_ns is not None else log.clock
        self.frames = 0

    def recv(self, timeout_s: float = 0.0):
        st, msg = self.link.recv(timeout_s)
        if msg is not None:
            t = self.clock_ns()
            self.frames += 1
            if self.log is not None:
                self.log.can(msg.arbitration_id, bytes(msg.data), bool(msg.is_extended_id), t,
                             remote=bool(msg.is_remote_frame), error=bool(msg.is_error_frame),
                             status=int(st))
            if self.mirror is not None:
                import copy

                m = copy.copy(msg)
                m.timestamp = t * 1e-9
                # log formats number channels (BLF: an unsigned 16-bit field) and
                # python-can takes the trailing digits of a channel *name* as that
                # number (a virtual bus named ...-1e4f91031 overflows it): a name
                # is written as channel 0
                if not isinstance(m.channel, int):
                    m.channel = 0
                self.mirror.on_message_received(m)
        return st, msg

    def send(self, *args, **kwargs):
        return self.link.send(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.link, name)


class RecordingPort:
    """Wraps a serial port (``read_into``/``write``, optional ``open``/``close``) and logs it."""

    def __init__(self, port, log: SensorLog, port_id: int = 0) -> None:
        self.port = port
        self.log = log
        self.port_id = port_id

    def read_into(self, buf: bytearray):
        st, n = self.port.read_into(buf)
        if n or int(st) != _NOT_READY:  # nothing ready is the idle case: not logged
            self.log.append(Kind.SERIAL_RX, int(st), self.port_id, bytes(buf[:n]))
        return st, n

    def write(self, data):
        st = self.port.write(data)
        self.log.append(Kind.SERIAL_TX, int(st) if st is not None else 0, self.port_id,
                        bytes(data))
        return st

    def open(self):
        return self.port.open()

    def close(self) -> None:
        close = getattr(self.port, "close", None)
        if close is not None:
            close()

    def __getattr__(self, name):
        return getattr(self.port, name)


def main(argv: list[str] | None = None) -> int:
    """``python -m flight.app.recorder``: the flight application, recording its sensor streams."""
    import sys

    from flight.config import ConfigError

    from flight.app.cli_types import OneLineParser, positive_float

    ap = OneLineParser(prog="python -m flight.app.recorder",
                                 description="run the flight application and record its raw "
                                             "sensor streams (docs/hil.md)")
    ap.add_argument("--config", required=True, help="vehicle TOML file")
    ap.add_argument("--record", required=True, metavar="DIR", help=f"writes DIR/{LOG_NAME}")
    ap.add_argument("--duration", type=positive_float, default=None, help="seconds of frames")
    ap.add_argument("--simulated-clock", action="store_true")
    ap.add_argument("--fsync", action="store_true", help="fsync at every flush")
    a = ap.parse_args(argv)
    try:
        app, log = recording_app(a.config, a.record, simulated=a.simulated_clock, fsync=a.fsync)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot start: {exc}", file=sys.stderr)
        return 1
    try:
        run_recorded(app, log, a.duration, handle_signals=True)
    finally:
        log.close()
    print(json.dumps({"log": str(log.path), "records": log.records,
                      "write_errors": log.write_errors, "dropped_records": log.dropped_records,
                      "unwritten_records": log.unwritten_records, "last_error": log.last_error}))
    if log.dropped_records or log.unwritten_records:
        print(f"error: {log.dropped_records + log.unwritten_records} records not in the log "
              f"({log.last_error})", file=sys.stderr)
        return 1
    return 0


def run_recorded(app, log: SensorLog, duration_s: float | None, handle_signals: bool = False
                 ) -> None:
    """Start the executive (marking the frame-0 time in the log), run, mark the stop."""
    t0 = app.clock.now_ns()
    app.exe.start(t0)
    log.mark("exec_start", t0_ns=t0)
    try:
        app.run(duration_s, handle_signals=handle_signals)
    finally:
        log.mark("stop", frames=app.exe.frames)


def recording_app(config_path: str, out_dir: str | Path, *, simulated: bool = False,
                  fsync: bool = False, app_cls=None, world=None):
    """The App of ``config_path`` with its I2C, GPS and ``[can]`` streams recorded to
    ``out_dir``.

    Application wiring (imports the drivers like :mod:`flight.app.app`). Returns
    ``(app, log)``.
    """
    from drivers.i2c import RetryingBus, RetryPolicy
    from drivers.imu import Imu
    from flight.app.app import App, load_config
    from flight.fsw.executive import MonotonicClock, SimulatedClock

    text = Path(config_path).read_text(encoding="utf-8")
    cfg = load_config(config_path)
    clock = SimulatedClock() if simulated else MonotonicClock.from_config(cfg["executive"])
    log = SensorLog(Path(out_dir) / LOG_NAME, {"config_text": text, "config_path":
                                               str(config_path), "clock": "simulated" if
                                               simulated else "monotonic",
                                               "t0_ns": clock.now_ns()},
                    clock.now_ns, fsync=fsync)
    app_cls = app_cls or App
    icfg, chip = cfg["imu"], cfg["imu"]["chip"]
    src = str(config_path)
    can_link = None
    if cfg["can"]["enabled"]:  # every received CAN frame into the log (CAN_RX), for replay
        from drivers.can_link import CanLink

        c = cfg["can"]
        can_link = RecordingCanLink(CanLink(c["interface"], c["channel"], c["bitrate"]), log,
                                    clock_ns=clock.now_ns)
    if cfg["vehicle"]["devices"] == "emulated":
        if world is None:
            from flight.app.emulation import BenchWorld
            from flight.env.wmm import MagneticModel

            world = BenchWorld(cfg["emulation"], icfg, cfg["gps"]["rate_hz"],
                               cfg["gps"]["latency_s"], MagneticModel.load())
        world.bus.bus.on_transaction(log.i2c_callback())
        world.gps_port = RecordingPort(world.gps_port, log)
        app = app_cls(cfg, src, clock=clock, world=world, can_link=can_link)
        return app, log
    from drivers.i2c import Smbus2Bus
    from drivers.serial_link import SerialLink

    try:
        raw = Smbus2Bus(icfg["i2c_bus"])
    except OSError as exc:
        raise ConfigError_(src, exc, icfg["i2c_bus"]) from None
    bus = RetryingBus(RecordingI2cBus(raw, log), RetryPolicy(icfg["retries"]))
    imu = Imu(bus, chip, icfg[chip], source=f"{src}:imu.{chip}", clock=lambda: clock.now_ns() * 1e-9)
    port = RecordingPort(SerialLink(cfg["gps"]["port"], cfg["gps"]["baud"]), log)
    return app_cls(cfg, src, clock=clock, imu=imu, gps_port=port, can_link=can_link), log


def ConfigError_(source, exc, n):  # noqa: N802 - builds the App's error for a missing bus
    from flight.config import ConfigError

    return ConfigError(source, "imu.i2c_bus", f"cannot open /dev/i2c-{n}: {exc}")


if __name__ == "__main__":
    import sys

    sys.exit(main())
