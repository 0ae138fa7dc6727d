"""DroneCAN (UAVCAN v0) GNSS fix and magnetometer decoding from raw CAN frames.

Our own decoder, independent of the ``dronecan`` package (which the tests
use as the reference encoder/decoder), so the flight image needs only
python-can. Sources: DroneCAN specification, "CAN bus transport layer" and
"Data structure description language" chapters (dronecan.github.io/
Specification), and the DSDL files of the messages:

=================================================  =====  ==================
message                                            DTID   signature
=================================================  =====  ==================
uavcan.equipment.gnss.Fix2                         1063   0xCA41E7000F37435F
uavcan.equipment.gnss.Fix (deprecated, still sent) 1060   0x54C1572B9E07F297
uavcan.equipment.ahrs.MagneticFieldStrength2       1002   0xB6AC0C442430297E
uavcan.equipment.ahrs.MagneticFieldStrength        1001   0xE2A7D4A9460BC2F2
=================================================  =====  ==================

Transport (classic CAN 2.0B, 29-bit identifiers): message frame ID =
priority[28:24] | data type ID[23:8] | service_not_message[7] = 0 |
source node ID[6:0] (0 = anonymous). The last data byte is the tail byte:
start_of_transfer[7], end_of_transfer[6], toggle[5], transfer_id[4:0].
A single-frame transfer carries up to 7 payload bytes. A multi-frame
transfer starts with the transfer CRC (CRC-16-CCITT-FALSE: poly 0x1021,
init 0xFFFF, no reflection, no final XOR; seeded with the data type
signature as 8 little-endian bytes, then run over the payload), little
endian, then 5 payload bytes; every other frame 7; every frame but the last
is full (8 bytes); the toggle starts at 0 and alternates.

Reassembly rules (each violation is a BAD_DATA status and a named counter,
and the partial transfer is dropped): a continuation frame without an
active transfer from that node and type, or with another transfer ID
(``missing_frames``); a toggle out of sequence (``toggle_errors``: a single
lost frame always shows up here); a short non-final frame or an oversized
transfer (``malformed``); a CRC mismatch (``crc_errors``); a gap longer
than ``transfer_timeout_s`` between frames (``timeouts``). Frames of other
types, service frames and anonymous frames are ignored (``ignored``) with
status NOT_READY, as are frames that continue a transfer correctly.

Serialisation (DSDL): fields are packed in declaration order, bit-level
MSB-first; a field wider than 8 bits is stored as little-endian bytes
whose last, partial byte holds the high bits right-aligned. A dynamic
array carries a ceil(log2(max+1))-bit length prefix, except the last field
of the top-level message when its elements are at least 8 bits wide (tail
array optimisation): its length is what remains of the payload.

Units out (SI): latitude / longitude rad (from deg * 1e8), heights m
(from mm), velocity m/s, NED as the message defines ``ned_velocity``;
Fix2's optional ECEF block position m (from mm) and velocity m/s;
covariances m^2, (m/s)^2, m^2/s; magnetic field nT (from gauss, 1 G =
1e5 nT; the message gives the sensor's body frame), covariance nT^2.
Covariance arrays follow the UAVCAN matrix convention (specification,
"Application level conventions", "Matrix representation"): length 0 =
unknown (NaN matrix), 1 = scalar variance on the diagonal, N = diagonal,
N(N+1)/2 = symmetric, upper-right triangle row-major (21 for Fix2's 6x6, 6
for the magnetometer's 3x3), N^2 = full row-major matrix; any other length
is kept raw with the matrix NaN.
Timestamps: ``timestamp_us`` (network-synchronised, 0 = unknown) and
``gnss_timestamp_us`` in the time scale named by ``gnss_time_standard``
(0 none, 1 TAI, 2 UTC, 3 GPS), microseconds since 1970-01-01.

CAN FD transfers (no tail array optimisation, padding) are not decoded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.can_link import CanLink
from drivers.types import Status

__all__ = ["DTID_FIX", "DTID_FIX2", "DTID_MAG", "DTID_MAG2", "SIGNATURES", "crc16",
           "signature_crc", "GnssFix", "MagField", "DronecanDecoder", "DronecanReceiver",
           "NT_PER_GAUSS"]

DTID_MAG = 1001
DTID_MAG2 = 1002
DTID_FIX = 1060
DTID_FIX2 = 1063

SIGNATURES: dict[int, int] = {
    DTID_FIX2: 0xCA41E7000F37435F,
    DTID_FIX: 0x54C1572B9E07F297,
    DTID_MAG2: 0xB6AC0C442430297E,
    DTID_MAG: 0xE2A7D4A9460BC2F2,
}
"""Data type signatures (from the DSDL definitions; checked against ``dronecan``)."""

_MAX_PAYLOAD = {DTID_FIX2: 222, DTID_FIX: 79, DTID_MAG2: 26, DTID_MAG: 25}
"""Largest serialised payload (bytes, ceil of the DSDL max bit length)."""

NT_PER_GAUSS = 1.0e5
_DEG_1E8_TO_RAD = math.pi / 180.0 * 1e-8


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF, start: int = 0,
          end: int = -1) -> int:
    """CRC-16-CCITT-FALSE of ``data[start:end]`` (check value of b"123456789": 0x29B1)."""
    if end < 0:
        end = len(data)
    t = _CRC_TABLE
    for i in range(start, end):
        crc = ((crc << 8) & 0xFFFF) ^ t[(crc >> 8) ^ data[i]]
    return crc


def signature_crc(signature: int) -> int:
    """Transfer CRC seed: CRC over the 64-bit signature as little-endian bytes."""
    return crc16(signature.to_bytes(8, "little"))


_SEED = {k: signature_crc(v) for k, v in SIGNATURES.items()}


# ---------------------------------------------------------------- scalars


def f16_value(h: int) -> float:
    """IEEE 754 binary16 bits -> float."""
    sign = -1.0 if h & 0x8000 else 1.0
    e = (h >> 10) & 0x1F
    m = h & 0x3FF
    if e == 0:
        return sign * math.ldexp(m, -24)
    if e == 31:
        return sign * math.inf if m == 0 else math.nan
    return sign * math.ldexp(m | 0x400, e - 25)


def f32_value(u: int) -> float:
    """IEEE 754 binary32 bits -> float."""
    sign = -1.0 if u & 0x80000000 else 1.0
    e = (u >> 23) & 0xFF
    m = u & 0x7FFFFF
    if e == 0:
        return sign * math.ldexp(m, -149)
    if e == 255:
        return sign * math.inf if m == 0 else math.nan
    return sign * math.ldexp(m | 0x800000, e - 150)


class _Reader:
    """Sequential DSDL field reader over a payload; sets ``short`` instead of raising."""

    __slots__ = ("buf", "bits", "off", "short")

    def __init__(self) -> None:
        self.buf: Any = b""
        self.bits = 0
        self.off = 0
        self.short = False

    def reset(self, buf: Any, nbytes: int) -> None:
        self.buf = buf
        self.bits = nbytes * 8
        self.off = 0
        self.short = False

    @property
    def remaining(self) -> int:
        return self.bits - self.off

    def u(self, n: int) -> int:
        off = self.off
        if off + n > self.bits:
            self.short = True
            self.off = self.bits
            return 0
        self.off = off + n
        b0 = off >> 3
        b1 = (off + n + 7) >> 3
        x = int.from_bytes(self.buf[b0:b1], "big")
        x = (x >> ((b1 << 3) - off - n)) & ((1 << n) - 1)
        if n <= 8:
            return x
        full = n >> 3
        r = n & 7
        out = 0
        for i in range(full):
            out |= ((x >> (n - 8 * (i + 1))) & 0xFF) << (8 * i)
        if r:
            out |= (x & ((1 << r) - 1)) << (8 * full)
        return out

    def s(self, n: int) -> int:
        v = self.u(n)
        return v - (1 << n) if v >> (n - 1) else v

    def f16(self) -> float:
        return f16_value(self.u(16))

    def f32(self) -> float:
        return f32_value(self.u(32))


# ---------------------------------------------------------------- outputs


def _fill_cov(raw: list[float], n_raw: int, dim: int, scale: float, out: np.ndarray) -> None:
    """UAVCAN packed square matrix -> full ``dim`` x ``dim`` matrix ``out`` (times ``scale``).

    DroneCAN specification, "Application level conventions", "Matrix representation":
    1 element = scalar matrix, ``dim`` = diagonal, ``dim (dim + 1) / 2`` = symmetric
    matrix given by its upper-right triangle in row-major order, ``dim^2`` = full matrix
    in row-major order. Any other length (0 included: the spec's zero matrix is no usable
    covariance, and receivers send it for "unknown") gives a NaN matrix.
    """
    if n_raw == 1:
        out.fill(0.0)
        for i in range(dim):
            out[i, i] = raw[0] * scale
    elif n_raw == dim:
        out.fill(0.0)
        for i in range(dim):
            out[i, i] = raw[i] * scale
    elif n_raw == dim * (dim + 1) // 2:
        k = 0
        for i in range(dim):
            for j in range(i, dim):
                v = raw[k] * scale
                out[i, j] = v
                out[j, i] = v
                k += 1
    elif n_raw == dim * dim:
        for i in range(dim):
            for j in range(dim):
                out[i, j] = raw[i * dim + j] * scale
    else:
        out.fill(math.nan)


class GnssFix:
    """Latest GNSS fix from Fix2 (1063) or Fix (1060), preallocated and filled in place.

    ``cov_pv`` is the 6x6 position/velocity covariance (m^2, (m/s)^2, m^2/s)
    in the order [pos x3, vel x3] as the message sends it; Fix (1060) has no
    cross terms (zeros). ``ecef_cov`` likewise for Fix2's ECEF block.
    """

    __slots__ = ("t_s", "source_node", "dtid", "count", "timestamp_us", "gnss_timestamp_us",
                 "gnss_time_standard", "num_leap_seconds", "lat_rad", "lon_rad",
                 "h_ellipsoid_m", "h_msl_m", "v_ned_m_s", "sats_used", "fix_status", "mode",
                 "sub_mode", "pdop", "cov_len", "cov_raw", "cov_pv", "has_ecef", "r_ecef_m",
                 "v_ecef_m_s", "ecef_cov_len", "ecef_cov_raw", "ecef_cov")

    STATUS_NO_FIX, STATUS_TIME_ONLY, STATUS_2D_FIX, STATUS_3D_FIX = 0, 1, 2, 3

    def __init__(self) -> None:
        self.t_s = math.nan
        self.source_node = 0
        self.dtid = 0
        self.count = 0
        self.timestamp_us = 0
        self.gnss_timestamp_us = 0
        self.gnss_time_standard = 0
        self.num_leap_seconds = 0
        self.lat_rad = math.nan
        self.lon_rad = math.nan
        self.h_ellipsoid_m = math.nan
        self.h_msl_m = math.nan
        self.v_ned_m_s = np.full(3, math.nan)
        self.sats_used = 0
        self.fix_status = 0
        self.mode = 0
        self.sub_mode = 0
        self.pdop = math.nan
        self.cov_len = 0
        self.cov_raw = [0.0] * 36
        self.cov_pv = np.full((6, 6), math.nan)
        self.has_ecef = False
        self.r_ecef_m = np.full(3, math.nan)
        self.v_ecef_m_s = np.full(3, math.nan)
        self.ecef_cov_len = 0
        self.ecef_cov_raw = [0.0] * 36
        self.ecef_cov = np.full((6, 6), math.nan)


class MagField:
    """Latest magnetometer reading (MagneticFieldStrength2 / MagneticFieldStrength).

    ``b_nt``: field in the sensor's body frame, nT; ``cov_nt2``: 3x3 nT^2.
    ``sensor_id`` is -1 for the older message, which has none.
    """

    __slots__ = ("t_s", "source_node", "dtid", "count", "sensor_id", "b_nt", "cov_len",
                 "cov_raw", "cov_nt2")

    def __init__(self) -> None:
        self.t_s = math.nan
        self.source_node = 0
        self.dtid = 0
        self.count = 0
        self.sensor_id = -1
        self.b_nt = np.full(3, math.nan)
        self.cov_len = 0
        self.cov_raw = [0.0] * 9
        self.cov_nt2 = np.full((3, 3), math.nan)


# ---------------------------------------------------------------- reassembly


class _Slot:
    __slots__ = ("active", "dtid", "src", "tid", "toggle", "crc", "buf", "n", "t_last")

    def __init__(self) -> None:
        self.active = False
        self.dtid = -1
        self.src = -1
        self.tid = 0
        self.toggle = 0
        self.crc = 0
        self.buf = bytearray(256)
        self.n = 0
        self.t_last = -math.inf


class DronecanDecoder:
    """Reassembles and decodes DroneCAN GNSS and magnetometer messages.

    :meth:`feed` returns OK when a transfer completed and decoded (then
    ``last_dtid`` / ``last_source`` say which; :attr:`fix` or :attr:`mag`
    holds it), NOT_READY for an accepted continuation frame or an ignored
    frame, BAD_DATA for a rejected frame or transfer (see module docstring
    for the counters). Never raises for frame content.
    """

    def __init__(self, n_slots: int = 8, transfer_timeout_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._slots = [_Slot() for _ in range(n_slots)]
        self._single = bytearray(8)
        self._reader = _Reader()
        self._clock = clock
        self.transfer_timeout_s = transfer_timeout_s
        self.fix = GnssFix()
        self.mag = MagField()
        self.last_dtid = 0
        self.last_source = 0
        self.frames = 0
        self.transfers_ok = 0
        self.crc_errors = 0
        self.toggle_errors = 0
        self.missing_frames = 0
        self.malformed = 0
        self.timeouts = 0
        self.ignored = 0

    # ------------------------------------------------------------ frames

    def feed_message(self, msg: Any, t_s: float | None = None) -> Status:
        """Feed a ``can.Message``."""
        if msg.is_error_frame or msg.is_remote_frame or getattr(msg, "is_fd", False):
            self.frames += 1
            self.ignored += 1
            return Status.NOT_READY
        return self.feed(msg.arbitration_id, msg.data, msg.is_extended_id, t_s)

    def _find(self, dtid: int, src: int) -> _Slot | None:
        for s in self._slots:
            if s.active and s.dtid == dtid and s.src == src:
                return s
        return None

    def _claim(self, dtid: int, src: int, t_s: float) -> _Slot:
        """A slot for a new transfer: this key's, a free one, or the stalest."""
        best = self._slots[0]
        for s in self._slots:
            if s.active and s.dtid == dtid and s.src == src:
                return s
            if not s.active or t_s - s.t_last > self.transfer_timeout_s:
                return s
            if s.t_last < best.t_last:
                best = s
        return best

    def feed(self, can_id: int, data: bytes | bytearray, extended: bool = True,
             t_s: float | None = None) -> Status:
        """Feed one classic CAN frame (identifier, 0..8 data bytes)."""
        self.frames += 1
        if t_s is None:
            t_s = self._clock()
        if not extended or can_id & 0x80 or not can_id & 0x7F:
            self.ignored += 1  # 11-bit frame, service frame or anonymous message
            return Status.NOT_READY
        dtid = (can_id >> 8) & 0xFFFF
        seed = _SEED.get(dtid)
        if seed is None:
            self.ignored += 1
            return Status.NOT_READY
        src = can_id & 0x7F
        n = len(data)
        if n < 1 or n > 8:
            self.malformed += 1
            return Status.BAD_DATA
        tail = data[n - 1]
        sot = tail & 0x80
        eot = tail & 0x40
        toggle = (tail >> 5) & 1
        tid = tail & 0x1F
        slot = self._find(dtid, src)
        if sot:
            if slot is not None:
                slot.active = False  # superseded: the previous transfer lost its end
                self.missing_frames += 1
            if toggle:
                self.toggle_errors += 1
                return Status.BAD_DATA
            if eot:
                buf = self._single
                buf[0:n - 1] = data[0:n - 1]
                return self._decode(dtid, src, buf, n - 1, t_s)
            if n != 8:
                self.malformed += 1
                return Status.BAD_DATA
            slot = self._claim(dtid, src, t_s)
            slot.active = True
            slot.dtid = dtid
            slot.src = src
            slot.tid = tid
            slot.toggle = 1
            slot.crc = data[0] | (data[1] << 8)
            slot.buf[0:5] = data[2:7]
            slot.n = 5
            slot.t_last = t_s
            return Status.NOT_READY
        if slot is None or slot.tid != tid:
            if slot is not None:
                slot.active = False
            self.missing_frames += 1
            return Status.BAD_DATA
        if t_s - slot.t_last > self.transfer_timeout_s:
            slot.active = False
            self.timeouts += 1
            return Status.BAD_DATA
        if toggle != slot.toggle:
            slot.active = False
            self.toggle_errors += 1
            return Status.BAD_DATA
        m = n - 1
        if (not eot and n != 8) or slot.n + m > _MAX_PAYLOAD[dtid]:
            slot.active = False
            self.malformed += 1
            return Status.BAD_DATA
        slot.buf[slot.n:slot.n + m] = data[0:m]
        slot.n += m
        slot.toggle ^= 1
        slot.t_last = t_s
        if not eot:
            return Status.NOT_READY
        slot.active = False
        if crc16(slot.buf, seed, 0, slot.n) != slot.crc:
            self.crc_errors += 1
            return Status.BAD_DATA
        return self._decode(dtid, src, slot.buf, slot.n, t_s)

    # ------------------------------------------------------------ messages

    def _decode(self, dtid: int, src: int, buf: bytearray, n: int, t_s: float) -> Status:
        r = self._reader
        r.reset(buf, n)
        if dtid == DTID_FIX2 or dtid == DTID_FIX:
            ok = self._fix(r, dtid == DTID_FIX2)
            out: GnssFix | MagField = self.fix
        else:
            ok = self._mag(r, dtid == DTID_MAG2)
            out = self.mag
        if not ok:
            self.malformed += 1
            return Status.BAD_DATA
        out.t_s = t_s
        out.source_node = src
        out.dtid = dtid
        out.count += 1
        self.last_dtid = dtid
        self.last_source = src
        self.transfers_ok += 1
        return Status.OK

    @staticmethod
    def _cov_array(r: _Reader, max_len: int, tao: bool, raw: list[float]) -> int:
        """Read a float16[<=max_len] array into ``raw``; -1 if malformed."""
        if tao:
            rem = r.remaining
            if rem % 16 >= 8:
                return -1
            count = rem // 16
        else:
            count = r.u(max_len.bit_length())
        if count > max_len:
            return -1
        for i in range(count):
            raw[i] = r.f16()
        return -1 if r.short else count

    def _fix(self, r: _Reader, fix2: bool) -> bool:
        """Fix2 / Fix fields; the fix is updated only if the whole payload is well formed
        (the raw covariance scratch lists may be overwritten either way)."""
        ts = r.u(56)
        gts = r.u(56)
        std = r.u(3)
        r.u(13 if fix2 else 5)
        leap = r.u(8)
        lon = r.s(37)
        lat = r.s(37)
        h_ell = r.s(27)
        h_msl = r.s(27)
        if fix2:
            vn, ve, vd = r.f32(), r.f32(), r.f32()
        else:
            vn, ve, vd = r.f16(), r.f16(), r.f16()
        sats = r.u(6)
        status = r.u(2)
        f = self.fix
        if fix2:
            mode = r.u(4)
            sub_mode = r.u(6)
            ncov = self._cov_array(r, 36, False, f.cov_raw)
            pdop = r.f16()
            if ncov < 0 or r.short:
                return False
            has_ecef = r.remaining >= 8
            if has_ecef:
                vx, vy, vz = r.f32(), r.f32(), r.f32()
                px, py, pz = r.s(36), r.s(36), r.s(36)
                r.u(6)
                necov = self._cov_array(r, 36, False, f.ecef_cov_raw)
                if necov < 0 or r.short or r.remaining >= 8:
                    return False  # the array holds at most one element
        else:
            mode = sub_mode = 0
            pdop = r.f16()
            r.u(4)
            npos = self._cov_array(r, 9, False, f.cov_raw)
            if npos < 0:
                return False
            vel_raw = f.ecef_cov_raw  # scratch: Fix has no ECEF block
            nvel = self._cov_array(r, 9, True, vel_raw)
            if nvel < 0 or r.short:
                return False
            has_ecef = False
        if abs(lat) > 90 * 10**8 or abs(lon) > 180 * 10**8:
            return False
        f.timestamp_us = ts
        f.gnss_timestamp_us = gts
        f.gnss_time_standard = std
        f.num_leap_seconds = leap
        f.lat_rad = lat * _DEG_1E8_TO_RAD
        f.lon_rad = lon * _DEG_1E8_TO_RAD
        f.h_ellipsoid_m = h_ell * 1e-3
        f.h_msl_m = h_msl * 1e-3
        v = f.v_ned_m_s
        v[0] = vn
        v[1] = ve
        v[2] = vd
        f.sats_used = sats
        f.fix_status = status
        f.mode = mode
        f.sub_mode = sub_mode
        f.pdop = pdop
        if fix2:
            f.cov_len = ncov
            if ncov == 0:
                f.cov_pv.fill(math.nan)
            else:
                _fill_cov(f.cov_raw, ncov, 6, 1.0, f.cov_pv)
            f.has_ecef = has_ecef
            if has_ecef:
                f.r_ecef_m[0] = px * 1e-3
                f.r_ecef_m[1] = py * 1e-3
                f.r_ecef_m[2] = pz * 1e-3
                w = f.v_ecef_m_s
                w[0] = vx
                w[1] = vy
                w[2] = vz
                f.ecef_cov_len = necov
                if necov == 0:
                    f.ecef_cov.fill(math.nan)
                else:
                    _fill_cov(f.ecef_cov_raw, necov, 6, 1.0, f.ecef_cov)
            else:
                f.r_ecef_m.fill(math.nan)
                f.v_ecef_m_s.fill(math.nan)
                f.ecef_cov_len = 0
                f.ecef_cov.fill(math.nan)
        else:
            # Fix: separate 3x3 position and velocity blocks; no cross terms given
            f.cov_len = npos + nvel
            c = f.cov_pv
            c.fill(0.0)
            if npos:
                _fill_cov(f.cov_raw, npos, 3, 1.0, c[0:3, 0:3])
            else:
                c[0:3, 0:3] = math.nan
            if nvel:
                _fill_cov(vel_raw, nvel, 3, 1.0, c[3:6, 3:6])
            else:
                c[3:6, 3:6] = math.nan
            f.has_ecef = False
            f.r_ecef_m.fill(math.nan)
            f.v_ecef_m_s.fill(math.nan)
            f.ecef_cov_len = 0
            f.ecef_cov.fill(math.nan)
        return True

    def _mag(self, r: _Reader, mag2: bool) -> bool:
        sensor_id = r.u(8) if mag2 else -1
        bx, by, bz = r.f16(), r.f16(), r.f16()
        m = self.mag
        n = self._cov_array(r, 9, True, m.cov_raw)
        if n < 0 or r.short:
            return False
        m.sensor_id = sensor_id
        b = m.b_nt
        b[0] = bx * NT_PER_GAUSS
        b[1] = by * NT_PER_GAUSS
        b[2] = bz * NT_PER_GAUSS
        m.cov_len = n
        if n == 0:
            m.cov_nt2.fill(math.nan)
        else:
            _fill_cov(m.cov_raw, n, 3, NT_PER_GAUSS * NT_PER_GAUSS, m.cov_nt2)
        return True


class DronecanReceiver:
    """A :class:`CanLink` feeding a :class:`DronecanDecoder` (cyclic use).

    ``fix_updates`` / ``mag_updates`` count the decoded fixes and field readings;
    ``fix_t_s`` / ``mag_t_s`` are the clock times of the frames that completed the
    latest of each. Subclasses see every data frame first in :meth:`_frame`.
    """

    def __init__(self, link: CanLink, decoder: DronecanDecoder | None = None) -> None:
        self.link = link
        self.decoder = decoder or DronecanDecoder()
        self.fix_updates = 0
        self.mag_updates = 0
        self.fix_t_s = math.nan
        self.mag_t_s = math.nan

    def _frame(self, msg: Any) -> Status:
        """One received data frame into the decoder (its status)."""
        return self.decoder.feed_message(msg)

    def poll(self, max_frames: int = 64) -> Status:
        """Drain up to ``max_frames`` frames; OK if a fix or a field reading completed.

        Returns BUS_ERROR if the link failed, NOT_READY if nothing new decoded.
        """
        got = False
        dec = self.decoder
        for _ in range(max_frames):
            st, msg = self.link.recv(0.0)
            if st == Status.NOT_READY:
                break
            if st != Status.OK:
                if msg is None:
                    return st
                continue  # error frame: counted by the link
            if self._frame(msg) == Status.OK:
                got = True
                if dec.last_dtid in (DTID_FIX, DTID_FIX2):
                    self.fix_updates += 1
                    self.fix_t_s = dec.fix.t_s
                else:
                    self.mag_updates += 1
                    self.mag_t_s = dec.mag.t_s
        return Status.OK if got else Status.NOT_READY
