"""NMEA 0183 byte-stream decoder: reassembly, checksum, tokenising, per-sentence decoders.

This module turns arbitrary byte chunks from a GPS receiver (serial reads of
any size, files, sockets) into decoded sentence records. It never raises on
bad input: every rejected byte or sentence is counted in :class:`NmeaCounters`
with a reason. Fix assembly (grouping sentences into epochs) lives in
:mod:`drivers.gps`.

Sources for the sentence layouts: NMEA 0183 v4.10/4.11 as documented in the
NMEA protocol chapters of the u-blox M8 Receiver Description incl. Protocol
Specification (UBX-13003221) and the ZED-F9P Interface Description
(UBX-18010854), and, for PUBX,00, the same M8 document's "POSITION (PUBX,00)"
message (its example sentence is used in the tests).

Runtimes: the same file runs on CPython and on MicroPython 1.27 (it is in the board
image, ``deploy/micropython/manifest.txt``): records are ``collections.namedtuple``
subclasses, month lengths are computed here, and numpy is optional. With numpy
(CPython), a buffer of :data:`_PREFIX_XOR_MIN_LINES` lines or more is checksummed from
one prefix-XOR pass; without it every line is folded by :func:`nmea_checksum`. Both
give the same records and counters (``tests/test_micropython.py`` compares the whole
gpsd corpus under MicroPython and without numpy with the CPython decoding).

Framing rules (documented choices)
----------------------------------
* A sentence runs from the *last* ``$`` (or ``!``) before a ``\\n`` up to that
  ``\\n``; every ``\\r``, space and tab right before the ``\\n`` is stripped (CR LF
  is the standard; real receivers send CR CR LF, or pad with blanks, and gpsd reads
  them: issue 18). Bytes before it on the same line
  are counted as ``garbage_bytes``; this resynchronises after a truncated
  sentence without a line end, or after line noise.
* The standard limits a sentence to 82 characters including ``$`` and CR LF;
  real receivers exceed that (u-blox PUBX,03, NMEA 4.11 GSV with signal IDs,
  high-precision modes). Sentences up to :data:`MAX_SENTENCE_BYTES` bytes
  (from ``$`` to the last checksum digit) are accepted; longer ones are
  dropped and counted as ``overlong``. The partial-line buffer is capped at
  the same size, so memory stays bounded whatever the input.
* ``*hh`` checksum (XOR of the bytes between ``$`` and ``*``, two hex digits,
  either case) is verified; a mismatch is ``checksum_rejected``.
* A sentence without ``*hh`` is accepted by default (gpsd does the same; some
  older receivers never send a checksum) and counted as ``no_checksum``; its
  record has ``checked=False`` so the fix assembler can flag the fix. With
  ``require_checksum=True`` such sentences are rejected instead (counted in
  ``checksum_rejected`` too).
* Accepted talkers: GP GN GL GA GB BD QZ (:data:`DEFAULT_TALKERS`); a known
  sentence type from another talker is counted as ``unknown_talker``; any
  other address is ``unknown_type``. Both are dropped.
* A sentence whose fields cannot be decoded (non-numeric numbers, out-of-range
  latitude, missing mandatory fields, bad hemisphere letters) is counted as
  ``malformed`` with a reason ``"TYPE: what"`` in :attr:`NmeaCounters.reasons`.
  Missing *trailing* optional fields (older NMEA versions) are not an error;
  empty numeric fields decode to NaN (floats) or -1 (counts).
* Implausible values are malformed too (a corruption that passed the 8-bit
  checksum, or a receiver bug; the sentence is dropped and counted with the
  field's name as the reason, never used): numbers that are not finite
  (``nan``, ``inf``: Python's ``float`` accepts them, no receiver sends them);
  negative DOPs, speeds, accuracies and sigmas; speeds beyond
  :data:`SPEED_MAX_M_S`; a track outside [0, 360] deg; a
  GSA fix mode other than 1..3; heights outside [:data:`ALT_MIN_M`,
  :data:`ALT_MAX_M`] and geoid separations beyond :data:`GEOID_SEP_MAX_M`;
  time fields that are not strictly ``hhmmss[.frac]`` digits (``000000.5e3``
  is rejected, not read as 00:05:00), and second 60 except at 23:59:60 (the
  only minute a leap second is inserted in UTC); ZDA years outside
  :data:`YEAR_MIN`..:data:`YEAR_MAX`.
* Integer fields (counts, modes, IDs) are strictly plain ASCII digits (Python's
  ``int`` alone also takes ``1_0``, `` 1``, ``+1``); the only sign accepted is
  the minus of ZDA's local zone hours (-13..13). A GGA fix quality outside
  0..:data:`GGA_QUALITY_MAX`, satellites used outside 0..:data:`SATS_USED_MAX`
  and a GSA fix mode outside 1..3 are malformed (the reason names the field).

Size: one sentence grammar: ten sentence types (the nine of :data:`SENTENCE_TYPES` and
u-blox PUBX,00), each a NamedTuple and its parser, sharing about twenty field validators;
a split per sentence would scatter the validators they share.
"""

from __future__ import annotations

import math
from collections import namedtuple

try:  # CPython: one numpy prefix-XOR pass checksums a whole buffer (see feed)
    import numpy as np
    _xor_accumulate = np.bitwise_xor.accumulate
except (ImportError, AttributeError):  # MicroPython (ulab has no ufunc accumulate)
    np = None

__all__ = [
    "MAX_SENTENCE_BYTES", "ALT_MIN_M", "ALT_MAX_M", "GEOID_SEP_MAX_M", "YEAR_MIN", "YEAR_MAX",
    "SPEED_MAX_M_S", "GGA_QUALITY_MAX", "SATS_USED_MAX", "DEFAULT_TALKERS", "SENTENCE_TYPES", "KNOT_M_S", "KMH_M_S",
    "NmeaCounters", "NmeaReader", "nmea_checksum", "parse_sentence",
    "GGA", "RMC", "VTG", "GSA", "GSV", "ZDA", "GNS", "GST", "GLL", "PUBX00", "Satellite",
]

#: Longest accepted sentence, ``$`` through the checksum digits, bytes.
MAX_SENTENCE_BYTES = 256
#: Talkers accepted by default (GPS, multi-GNSS, GLONASS, Galileo, BeiDou x2, QZSS).
DEFAULT_TALKERS = ("GP", "GN", "GL", "GA", "GB", "BD", "QZ")
#: 1 knot = 1852 m / 3600 s exactly (international nautical mile).
KNOT_M_S = 1852.0 / 3600.0
#: 1 km/h in m/s.
KMH_M_S = 1000.0 / 3600.0
#: Plausible height (MSL or above the ellipsoid), metres. The lowest land surface
#: (Dead Sea shore, -430 m MSL) and the geoid's deepest undulation (-106 m) are far
#: above -1000 m; 1e8 m (100 000 km, beyond geostationary orbit) is far above any
#: orbit this vehicle flies, while ~1e300 from a corrupted field would otherwise put
#: an ECEF position at infinity.
ALT_MIN_M = -1000.0
ALT_MAX_M = 1.0e8
#: Plausible geoid separation magnitude, metres (EGM96/EGM2008 undulations lie within
#: -107..+86 m; the margin covers other datums).
GEOID_SEP_MAX_M = 1000.0
#: Years a GPS receiver can mean: GPS time starts 1980-01-06; 2199 leaves a wide
#: margin after the 2-digit RMC century rule (19xx for 80..99) while keeping the date
#: arithmetic (carrying a date past midnight) far from ``datetime``'s year 9999.
YEAR_MIN = 1980
YEAR_MAX = 2199
#: Plausible speed magnitude (horizontal or vertical), m/s: an orbit's speed relative
#: to the rotating Earth stays below ~8 km/s in LEO and the escape speed is 11.2 km/s.
SPEED_MAX_M_S = 20_000.0
#: Largest GGA quality indicator: NMEA 0183 v4.11 defines 0 invalid, 1 GPS (SPS), 2 DGPS,
#: 3 PPS, 4 RTK fixed, 5 RTK float, 6 estimated (dead reckoning), 7 manual input,
#: 8 simulator; anything else is not a fix quality.
GGA_QUALITY_MAX = 8
#: Largest "satellites in use" count: NMEA 0183 GGA/GNS define the field as two digits
#: (``xx``, 00..12 in the original standard, wider with multi-GNSS receivers), so 99.
SATS_USED_MAX = 99

_NAN = math.nan
_INF = math.inf
# feed() checksums the lines of a buffer with one prefix-XOR numpy pass when it holds
# at least this many lines (below that the fixed numpy cost exceeds the saving).
_PREFIX_XOR_MIN_LINES = 6
if np is not None:
    _frombuffer = np.frombuffer
    _uint8 = np.uint8
_MAX_REASONS = 64
_STAR = 0x2A
_LINE_END_BLANKS = b"\r \t"  # CR, space and tab before a line's LF are stripped

# Two hex digits (either case) -> value; anything else is not in the table.
_HEX2: dict = {}
for _v in range(256):
    _hi, _lo = f"{_v:02X}"
    for _a in {_hi, _hi.lower()}:
        for _b in {_lo, _lo.lower()}:
            _HEX2[(_a + _b).encode()] = _v
del _v, _hi, _lo, _a, _b
# Value -> its two upper-case hex digits (the form receivers send), for the fast match.
_HEX_UPPER = tuple(f"{_v:02X}".encode() for _v in range(256))


def nmea_checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the text between ``$`` and ``*``), 0..255.

    Computed by folding the whole body as one big integer (``x ^= x >> k`` for
    k = 1024, 512, ..., 8 bits): after each step the low k bits hold the XOR of
    the two halves, so the low byte ends as the XOR of every byte. Seven C-level
    big-int operations instead of one Python operation per byte.
    """
    x = int.from_bytes(body, "little")
    n = len(body)
    if n > 128:  # longer bodies: start with a wider fold, down to 1024 bits
        k = 2048
        while k < 8 * n:
            k <<= 1
        while k > 1024:
            k >>= 1
            x ^= x >> k
    x ^= x >> 512
    x ^= x >> 256
    x ^= x >> 128
    x ^= x >> 64
    x ^= x >> 32
    x ^= x >> 16
    x ^= x >> 8
    return x & 0xFF


class NmeaCounters:
    """Stream decoder statistics; every dropped byte or sentence lands in one counter.

    ``decoded`` counts sentences turned into records; ``reasons`` maps a short
    reason string (``"GGA: latitude"``, ``"checksum"``...) to a count for the
    ``malformed`` and ``checksum_rejected`` cases.
    """

    __slots__ = ("bytes_in", "decoded", "checksum_rejected", "no_checksum", "unknown_type",
                 "unknown_talker", "malformed", "overlong", "garbage_bytes", "reasons")

    def __init__(self) -> None:
        self.bytes_in = 0
        self.decoded = 0
        self.checksum_rejected = 0
        self.no_checksum = 0
        self.unknown_type = 0
        self.unknown_talker = 0
        self.malformed = 0
        self.overlong = 0
        self.garbage_bytes = 0
        self.reasons: dict[str, int] = {}

    def count_reason(self, reason: str) -> None:
        r = self.reasons
        if reason not in r and len(r) >= _MAX_REASONS:
            reason = "other"  # keep the table bounded whatever the input
        r[reason] = r.get(reason, 0) + 1

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__slots__ if k != "reasons"}
        d["reasons"] = dict(self.reasons)
        return d


# ---------------------------------------------------------------------------
# Decoded sentence records. Units are in the field names; NaN = empty field,
# -1 = empty integer count. ``tod_ms`` is UTC time of day in integer
# milliseconds (-1 when the sentence's time field is empty). ``checked`` is
# True when the sentence carried a valid checksum.
# ---------------------------------------------------------------------------

class GGA(namedtuple("GGA", (
        "talker tod_ms lat_deg lon_deg quality sats_used hdop alt_msl_m geoid_sep_m "
        "dgps_age_s checked"))):
    """Global positioning system fix data. ``alt_msl_m``: antenna height above
    mean sea level (geoid); ``geoid_sep_m``: geoid height above the WGS-84
    ellipsoid (field 11), so HAE = MSL + separation.

    ``quality``: 0 invalid, 1 GPS, 2 DGPS, 3 PPS, 4 RTK fixed, 5 RTK float, 6 DR, 7 manual, 8 sim
    """
    __slots__ = ()


class RMC(namedtuple("RMC", (
        "talker tod_ms valid lat_deg lon_deg speed_m_s track_deg date_ymd magvar_deg mode "
        "checked"))):
    """Recommended minimum data. ``valid`` is status A; ``date_ymd`` None when empty.

    ``magvar_deg``: east positive
    ``mode``: NMEA 2.3+ mode indicator (A D E M S N F R P), "" if absent
    """
    __slots__ = ()


class VTG(namedtuple("VTG", "talker track_deg track_mag_deg speed_m_s mode checked")):
    """Course over ground and ground speed (speed from the knots field, else km/h)."""
    __slots__ = ()


class GSA(namedtuple("GSA", "talker op_mode fix_mode raw_prns pdop hdop vdop system_id checked")):
    """DOP and active satellites. ``fix_mode``: 1 no fix, 2 2D, 3 3D, -1 empty.
    The 12 PRN fields are kept raw and decoded on access of :attr:`prns`.

    ``system_id``: NMEA 4.10+ GNSS system ID, -1 absent
    """
    __slots__ = ()

    @property
    def prns(self) -> tuple:
        """PRNs used in the solution (empty and unparsable fields skipped)."""
        return tuple(p for p in (_int_or(x, -1) for x in self.raw_prns if x) if p >= 0)


class Satellite(namedtuple("Satellite", "prn elevation_deg azimuth_deg snr_dbhz")):
    __slots__ = ()


class GSV(namedtuple("GSV", "talker n_msgs msg_num sats_in_view raw_blocks signal_id checked")):
    """Satellites in view (one part of a multi-sentence group).

    The satellite blocks are kept as raw fields and decoded on access of
    :attr:`sats` (the fix assembler needs only ``sats_in_view``); an empty or
    unparsable number in a block decodes to NaN (-1 for the PRN).

    ``raw_blocks``: the 4*k fields after "satellites in view"
    ``signal_id``: NMEA 4.10+, -1 absent
    """
    __slots__ = ()

    @property
    def sats(self) -> tuple:
        """Tuple of :class:`Satellite` (blocks with an empty PRN are skipped)."""
        b = self.raw_blocks
        out = []
        for i in range(0, len(b) - 3, 4):
            if b[i]:
                out.append(Satellite(_int_or(b[i], -1), _float_or_nan(b[i + 1]),
                                     _float_or_nan(b[i + 2]), _float_or_nan(b[i + 3])))
        return tuple(out)


def _float_or_nan(f: bytes) -> float:
    try:
        x = float(f) if f else _NAN
    except ValueError:
        return _NAN
    return x if x - x == 0.0 else _NAN


def _int_or(f: bytes, default: int) -> int:
    """Plain ASCII digits -> int, anything else (empty, '1_0', ' 1', '+1') -> ``default``."""
    return int(f) if f.isdigit() else default


# Plain-digit integer fields 0..99 ("7" and "07") -> value: the decoders look the usual
# counts up here and fall back to :func:`_count` (which gives the reason) for the rest.
_UINT99 = {b"%d" % _v: _v for _v in range(100)}
_UINT99.update({b"%02d" % _v: _v for _v in range(10)})


def _count(f: bytes, name: str, hi: int, lo: int = 0) -> int:
    """An integer field: plain ASCII digits in [lo, hi]; -1 when empty; else
    ValueError(name). (``bytes.isdigit`` is ASCII-only; ``int()`` alone would also
    accept '1_0', ' 1', '+1' and '-1'.)"""
    if not f:
        return -1
    if not f.isdigit() or len(f) > 9:
        raise _Bad(name)
    v = int(f)
    if not lo <= v <= hi:
        raise _Bad(name)
    return v


def _required_count(f: bytes, name: str, hi: int, lo: int = 0) -> int:
    """:func:`_count` for a mandatory field: empty is ValueError(name) too."""
    if not f:
        raise _Bad(name)
    return _count(f, name, hi, lo)


def _hex_id(f: bytes, name: str) -> int:
    """NMEA 4.10+ GNSS system / signal ID: one hex digit; -1 when empty."""
    if not f:
        return -1
    if len(f) != 1 or f not in b"0123456789ABCDEFabcdef":
        raise _Bad(name)
    return int(f, 16)


def _num(f: bytes, name: str) -> float:
    """A finite number; NaN when empty; ValueError(name) for ``nan``/``inf``."""
    if not f:
        return _NAN
    x = float(f)
    if x - x != 0.0:  # inf - inf and nan - nan are nan
        raise _Bad(name)
    return x


def _nonneg(f: bytes, name: str) -> float:
    """A finite number >= 0 (DOP, speed, accuracy, sigma); NaN when empty."""
    if not f:
        return _NAN
    x = float(f)
    if not 0.0 <= x < math.inf:  # also false for nan
        raise _Bad(name)
    return x


def _in_range(f: bytes, lo: float, hi: float, name: str, scale: float = 1.0) -> float:
    """A number times ``scale`` within [lo, hi]; NaN when empty; ValueError(name) outside
    (also for nan/inf, which fail the comparison)."""
    if not f:
        return _NAN
    x = float(f) * scale
    if not lo <= x <= hi:
        raise _Bad(name)
    return x


def _speed(f: bytes, scale: float, lo: float = 0.0) -> float:
    """A speed field times ``scale`` (to m/s) in [lo, SPEED_MAX_M_S]; NaN when empty."""
    return _in_range(f, lo, SPEED_MAX_M_S, "speed", scale)


def _alt(f: bytes) -> float:
    """A height in [ALT_MIN_M, ALT_MAX_M] (module docstring); NaN when empty."""
    return _in_range(f, ALT_MIN_M, ALT_MAX_M, "altitude")


def _sep(f: bytes) -> float:
    """A geoid separation within +-GEOID_SEP_MAX_M; NaN when empty."""
    return _in_range(f, -GEOID_SEP_MAX_M, GEOID_SEP_MAX_M, "geoid separation")


def _track(f: bytes, name: str = "track") -> float:
    """A course in [0, 360] degrees; NaN when empty."""
    return _in_range(f, 0.0, 360.0, name)


class ZDA(namedtuple("ZDA", "talker tod_ms date_ymd zone_h zone_min checked")):
    """UTC time and date. ``date_ymd`` None when the date fields are empty."""
    __slots__ = ()


class GNS(namedtuple("GNS", (
        "talker tod_ms lat_deg lon_deg mode sats_used hdop alt_msl_m geoid_sep_m "
        "dgps_age_s checked"))):
    """GNSS fix data (multi-constellation GGA). ``mode`` one letter per system."""
    __slots__ = ()


class GST(namedtuple("GST", (
        "talker tod_ms rms_m semi_major_m semi_minor_m orientation_deg sigma_lat_m "
        "sigma_lon_m sigma_alt_m checked"))):
    """Pseudorange error statistics: 1-sigma errors in metres."""
    __slots__ = ()


class GLL(namedtuple("GLL", "talker tod_ms lat_deg lon_deg valid mode checked")):
    """Geographic position (decoded as a position source; not in the issue's list)."""
    __slots__ = ()


class PUBX00(namedtuple("PUBX00", (
        "tod_ms lat_deg lon_deg alt_hae_m nav_stat h_acc_m v_acc_m speed_m_s track_deg "
        "v_down_m_s diff_age_s hdop vdop tdop sats_used checked"))):
    """u-blox proprietary POSITION (PUBX,00). ``alt_hae_m`` is altRef, the height
    above the user datum ellipsoid (WGS-84 unless reconfigured); SOG (km/h in the
    sentence) is given in m/s; ``v_down_m_s`` is vVel, positive downwards.

    ``nav_stat``: NF DR G2 G3 D2 D3 RK TT
    """
    __slots__ = ()


# ---------------------------------------------------------------------------
# Field helpers. They raise _Bad (a ValueError) with a short reason; the reader
# turns that into a "malformed" count. Any other ValueError comes from float() or
# int() on a field that is not a number (its message differs between CPython and
# MicroPython): the reason is then "not a number".
# ---------------------------------------------------------------------------


class _Bad(ValueError):
    """A field that is not what the sentence layout allows; the message is the reason."""


def _days_in_month(y: int, m: int) -> int:
    """Days in month ``m`` of year ``y``, Gregorian calendar (leap: divisible by 4, but
    not by 100 unless by 400; ISO 8601 / the proleptic rule of Python's ``calendar``)."""
    if m == 2:
        return 29 if (y % 4 == 0 and (y % 100 != 0 or y % 400 == 0)) else 28
    return 30 if m in (4, 6, 9, 11) else 31

# One-entry memo of _tod: the timed sentences of one epoch (GGA, RMC, GLL, GST, ZDA...)
# repeat the same time field, so most calls are a bytes comparison. The pair is
# replaced in one assignment (safe if several readers run in threads); failures
# (ValueError) are not memoised.
_tod_last: tuple = (None, -1)


def _tod(f: bytes) -> int:
    """``hhmmss[.sss]`` -> UTC milliseconds of day; -1 for an empty field."""
    global _tod_last
    k, v = _tod_last
    if f == k:
        return v
    v = _tod_parse(f)
    _tod_last = (f, v)
    return v


def _tod_parse(f: bytes) -> int:
    if not f:
        return -1
    # Strictly hhmmss[.frac] ASCII digits: float() alone would accept exponents
    # ("000000.5e3"), underscores and spaces.
    if not f[:6].isdigit() or (len(f) > 6 and (f[6] != 0x2E or not (
            len(f) == 7 or f[7:].isdigit()))):
        raise _Bad("time")
    x = float(f)
    i = int(x)
    hh = i // 10000
    mm = i // 100 % 100
    ms = round((x - (i - i % 100)) * 1000.0)  # seconds part, exact to the millisecond
    # Second 60 exists only at 23:59:60 (a leap second is inserted at the end of a UTC day).
    if hh > 23 or mm > 59 or ms >= 61000 or (ms >= 60000 and (hh != 23 or mm != 59)):
        raise _Bad("time")
    return hh * 3600000 + mm * 60000 + ms


def _angle(f: bytes, h: bytes, pos: bytes, neg: bytes, limit: float, name: str) -> float:
    """``[d]ddmm.mmmm`` + hemisphere -> degrees (``pos`` positive); NaN when empty."""
    if not f:
        return _NAN
    x = float(f)
    d = x // 100.0
    v = d + (x - d * 100.0) / 60.0
    if h == neg:
        v = -v
    elif h != pos:
        raise _Bad(name + " hemisphere")
    if not -limit <= v <= limit or x - d * 100.0 >= 60.0:
        raise _Bad(name)
    return v


def _lat(f: bytes, h: bytes) -> float:
    """``ddmm.mmmm`` + N/S -> degrees (N positive); NaN when empty."""
    return _angle(f, h, b"N", b"S", 90.0, "latitude")


def _lon(f: bytes, h: bytes) -> float:
    """``dddmm.mmmm`` + E/W -> degrees (E positive); NaN when empty."""
    return _angle(f, h, b"E", b"W", 180.0, "longitude")


_DATE6_MEMO: dict = {}  # valid date fields seen recently (the date changes once a day)


def _date6(f: bytes):
    """RMC ``ddmmyy`` -> (year, month, day) or None. Two-digit years 80..99 are
    19xx, else 20xx (a receiver cannot report a date before GPS existed)."""
    if not f:
        return None
    d = _DATE6_MEMO.get(f)
    if d is not None:
        return d
    d = _date6_parse(f)
    if len(_DATE6_MEMO) >= 32:  # bounded whatever the input
        _DATE6_MEMO.clear()
    _DATE6_MEMO[f] = d
    return d


def _date6_parse(f: bytes):
    if len(f) != 6 or not f.isdigit():
        raise _Bad("date")
    dd = int(f[0:2])
    mo = int(f[2:4])
    yy = int(f[4:6])
    y = 1900 + yy if yy >= 80 else 2000 + yy
    if not (1 <= mo <= 12 and 1 <= dd <= _days_in_month(y, mo)):
        raise _Bad("date")
    return (y, mo, dd)


try:
    _new = tuple.__new__  # builds a record without the namedtuple __new__ frame (2-3x faster)
except AttributeError:  # MicroPython: no tuple.__new__
    def _new(cls, values):
        return cls(*values)


def _get(fields: list, i: int) -> bytes:
    return fields[i] if i < len(fields) else b""


# ---------------------------------------------------------------------------
# Decoders: fields[0] is the address (e.g. b"GPGGA"). Each returns a record.
# ---------------------------------------------------------------------------

# The decoders check fields in layout order (the first bad one is the reason); the
# common forms are decoded inline (a table look-up for counts, a comparison chain for
# ranges) and anything else goes through the field helpers above, which raise.

def _gga(f, t, ok):
    n = len(f)
    if n < 10:
        raise _Bad("too few fields")
    tod = _tod(f[1])
    lat = _angle(f[2], f[3], b"N", b"S", 90.0, "latitude")
    lon = _angle(f[4], f[5], b"E", b"W", 180.0, "longitude")
    q = _UINT99.get(f[6], -2)
    if not 0 <= q <= GGA_QUALITY_MAX:
        q = _count(f[6], "fix quality", GGA_QUALITY_MAX)
    su = _UINT99.get(f[7])
    if su is None:
        su = _count(f[7], "satellites used", SATS_USED_MAX)
    x = f[8]
    if x:
        hdop = float(x)
        if not 0.0 <= hdop < _INF:
            raise _Bad("hdop")
    else:
        hdop = _NAN
    x = f[9]
    if x:
        alt = float(x)
        if not ALT_MIN_M <= alt <= ALT_MAX_M:
            raise _Bad("altitude")
    else:
        alt = _NAN
    sep = _sep(f[11]) if n > 11 else _NAN
    age = _nonneg(f[13], "dgps age") if n > 13 else _NAN
    return _new(GGA, (t, tod, lat, lon, q, su, hdop, alt, sep, age, ok))


def _rmc(f, t, ok):
    if len(f) < 10:
        raise _Bad("too few fields")
    st = f[2]
    if st not in (b"A", b"V", b""):
        raise _Bad("status")
    sp = f[7]
    tr = f[8]
    mv = _get(f, 10)
    if mv:
        mvv = _num(mv, "magnetic variation")  # some receivers send 999.9 for unknown
        mvd = _get(f, 11)
        if mvd == b"W":
            mvv = -mvv
    else:
        mvv = _NAN
    return _new(RMC, (t, _tod(f[1]), st == b"A", _lat(f[3], f[4]), _lon(f[5], f[6]),
               _speed(sp, KNOT_M_S), _track(tr),
               _date6(f[9]), mvv, _get(f, 12).decode("ascii", "replace"), ok))


def _vtg(f, t, ok):
    n = len(f)
    if n >= 9 and f[2] in (b"T", b""):
        tr, tm, kn, kh = f[1], f[3], f[5], f[7]
        mode = f[9].decode("ascii", "replace") if n > 9 else ""
    elif n >= 5:  # pre-2.0 layout: track true, track magnetic, knots, km/h
        tr, tm, kn, kh = f[1], f[2], f[3], f[4]
        mode = ""
    else:
        raise _Bad("too few fields")
    if kn:
        sp = _speed(kn, KNOT_M_S)
    elif kh:
        sp = _speed(kh, KMH_M_S)
    else:
        sp = _NAN
    return _new(VTG, (t, _track(tr), _track(tm), sp, mode, ok))


_GSA_MODE = {b"1": 1, b"2": 2, b"3": 3}
_OP_MODE = {b"A": "A", b"M": "M"}


def _gsa(f, t, ok):
    n = len(f)
    if n < 18:
        raise _Bad("too few fields")
    mode = _GSA_MODE.get(f[2])
    if mode is None:
        mode = _count(f[2], "fix mode", 3, 1)
    dop = []
    for i, name in _GSA_DOPS:
        x = f[i]
        if x:
            x = float(x)
            if not 0.0 <= x < _INF:
                raise _Bad(name)
            dop.append(x)
        else:
            dop.append(_NAN)
    sid = _hex_id(f[18], "system id") if n > 18 and f[18] else -1
    op = _OP_MODE.get(f[1])
    if op is None:
        op = f[1].decode("ascii", "replace")
    return _new(GSA, (t, op, mode, tuple(f[3:15]), dop[0], dop[1], dop[2], sid, ok))


_GSA_DOPS = ((15, "pdop"), (16, "hdop"), (17, "vdop"))


def _gsv(f, t, ok):
    n = len(f)
    if n < 4:
        raise _Bad("too few fields")
    extra = (n - 4) & 3
    if extra == 1:  # NMEA 4.10 signal ID after the satellite blocks
        sid = _hex_id(f[-1], "signal id")
        n -= 1
    elif extra == 0:
        sid = -1
    else:
        raise _Bad("satellite block")
    get = _UINT99.get
    nm = get(f[1])
    mn = get(f[2])
    sv = get(f[3])
    if nm is None or mn is None or sv is None:  # not all plain 0..99: check each, in order
        nm = _required_count(f[1], "number of messages", 999_999_999)
        mn = _required_count(f[2], "message number", 999_999_999)
        sv = _count(f[3], "satellites in view", 999_999_999)
    return _new(GSV, (t, nm, mn, sv, tuple(f[4:n]), sid, ok))


def _zda(f, t, ok):
    if len(f) < 5:
        raise _Bad("too few fields")
    d, m, y = f[2], f[3], f[4]
    if d and m and y:
        if not (d.isdigit() and m.isdigit() and y.isdigit()):
            raise _Bad("date")
        dd, mo, yy = int(d), int(m), int(y)
        if not (len(y) == 4 and YEAR_MIN <= yy <= YEAR_MAX and 1 <= mo <= 12
                and 1 <= dd <= _days_in_month(yy, mo)):
            raise _Bad("date")
        date = (yy, mo, dd)
    else:
        date = None
    zh = _get(f, 5)
    zm = _get(f, 6)
    # Local zone hours -13..+13 (a minus sign, never a plus, as in the gpsd logs), minutes 0..59.
    h = -_count(zh[1:], "zone", 13) if zh[:1] == b"-" and len(zh) > 1 else _count(zh, "zone", 13)
    return _new(ZDA, (t, _tod(f[1]), date, 0 if not zh else h,
                      max(_count(zm, "zone", 59), 0), ok))


def _gns(f, t, ok):
    if len(f) < 10:
        raise _Bad("too few fields")
    return _new(GNS, (t, _tod(f[1]), _lat(f[2], f[3]), _lon(f[4], f[5]),
               f[6].decode("ascii", "replace"), _count(f[7], "satellites used", SATS_USED_MAX),
               _nonneg(f[8], "hdop"), _alt(f[9]),
               _sep(f[10]) if len(f) > 10 else _NAN,
               _nonneg(f[11], "dgps age") if len(f) > 11 else _NAN, ok))


def _gst(f, t, ok):
    if len(f) < 9:
        raise _Bad("too few fields")
    # rms, semi-major, semi-minor, orientation (an angle, may be negative), 3 sigmas
    v = [_num(x, "orientation") if i == 3 else _nonneg(x, "sigma")
         for i, x in enumerate(f[2:9])]
    return _new(GST, (t, _tod(f[1]), v[0], v[1], v[2], v[3], v[4], v[5], v[6], ok))


def _gll(f, t, ok):
    if len(f) < 5:
        raise _Bad("too few fields")
    st = _get(f, 6)
    return _new(GLL, (t, _tod(_get(f, 5)), _lat(f[1], f[2]), _lon(f[3], f[4]),
               st == b"A", _get(f, 7).decode("ascii", "replace"), ok))


def _pubx00(f, t, ok):
    if len(f) < 19:
        raise _Bad("too few fields")
    # hAcc vAcc SOG COG vVel diffAge HDOP VDOP TDOP
    v = [_nonneg(f[9], "h_acc"), _nonneg(f[10], "v_acc"), _speed(f[11], KMH_M_S),
         _track(f[12]), _speed(f[13], 1.0, -SPEED_MAX_M_S), _nonneg(f[14], "diff age"),
         _nonneg(f[15], "hdop"), _nonneg(f[16], "vdop"), _nonneg(f[17], "tdop")]
    sp = v[2]
    n = _count(f[18], "satellites used", SATS_USED_MAX)
    return _new(PUBX00, (_tod(f[2]), _lat(f[3], f[4]), _lon(f[5], f[6]),
                  _alt(f[7]), f[8].decode("ascii", "replace"),
                  v[0], v[1], sp, v[3], v[4], v[5], v[6], v[7], v[8], n, ok))


_DECODERS = {b"GGA": _gga, b"RMC": _rmc, b"VTG": _vtg, b"GSA": _gsa, b"GSV": _gsv,
             b"ZDA": _zda, b"GNS": _gns, b"GST": _gst, b"GLL": _gll}
#: Standard sentence types decoded (GLL beyond the issue's list, as a position source).
SENTENCE_TYPES = tuple(k.decode() for k in _DECODERS)


def _build_dispatch(talkers) -> dict:
    table = {}
    for tk in talkers:
        tb = tk.encode("ascii")
        if len(tb) != 2:
            raise ValueError(f"talker must be two letters, got {tk!r}")
        for st, fn in _DECODERS.items():
            table[tb + st] = (fn, tk)
    return table


class NmeaReader:
    """Incremental NMEA 0183 stream decoder (bytes in, sentence records out).

    ``feed(chunk)`` accepts any split of the byte stream and returns the list
    of records for every sentence completed by this chunk, in stream order.
    It never raises for bad input; see the module docstring for the rules and
    :attr:`counters` for what was dropped and why.
    """

    __slots__ = ("counters", "require_checksum", "_tail", "_dispatch", "_talkers")

    def __init__(self, talkers=DEFAULT_TALKERS, require_checksum: bool = False) -> None:
        self.counters = NmeaCounters()
        self.require_checksum = bool(require_checksum)
        self._tail = b""
        self._talkers = tuple(talkers)
        self._dispatch = _build_dispatch(self._talkers)

    def reset(self) -> None:
        """Drop any partial sentence (e.g. after reopening the port); counters persist."""
        self._tail = b""

    def feed(self, data: bytes) -> list:
        """Consume ``data`` (bytes-like); return the records completed by it."""
        out: list = []
        c = self.counters
        c.bytes_in += len(data)
        if self._tail:
            data = self._tail + bytes(data)
        elif not isinstance(data, bytes):
            data = bytes(data)
        lines = data.split(b"\n")
        tail = lines.pop()  # after the last line end: partial sentence (or b"")
        if len(lines) >= _PREFIX_XOR_MIN_LINES and np is not None:
            # Prefix XOR of the whole buffer in one numpy pass (px[i] = data[0] ^ ... ^
            # data[i]): a body's checksum is then px[last] ^ px[byte before it].
            px = _xor_accumulate(_frombuffer(data, _uint8)).tobytes()
        else:
            px = None
        dispatch = self._dispatch
        hex2 = _HEX2
        hex_upper = _HEX_UPPER
        checksum = nmea_checksum
        append = out.append
        p = 0  # offset of the next line in data
        for line in lines:
            lp = p
            p += len(line) + 1
            # CR, any number of them (a current multi-GNSS receiver sends CR CR LF), and
            # blanks before the line end are not part of the sentence (gpsd ignores them)
            line = line.rstrip(_LINE_END_BLANKS)
            n = len(line)
            s = line.rfind(b"$")
            if s:  # not at the start of the line: garbage before it, or none at all
                if s < 0:
                    s = line.rfind(b"!")  # encapsulation sentence (AIS...): unknown type
                    if s < 0:
                        c.garbage_bytes += n
                        continue
                c.garbage_bytes += s
            if n - s > MAX_SENTENCE_BYTES:
                c.overlong += 1
                continue
            if n - s >= 4 and line[n - 3] == _STAR:
                body = line[s + 1:n - 3]
                x = checksum(body) if px is None else px[lp + n - 4] ^ px[lp + s]
                digits = line[n - 2:n]
                if digits != hex_upper[x]:  # not the usual upper-case match: look closer
                    want = hex2.get(digits)
                    if want is None:
                        c.malformed += 1
                        c.count_reason("checksum digits")
                        continue
                    if x != want:
                        c.checksum_rejected += 1
                        c.count_reason("checksum")
                        continue
                ok = True
            else:
                body = line[s + 1:n]
                if body.find(b"*") >= 0:
                    c.malformed += 1
                    c.count_reason("checksum field")
                    continue
                if self.require_checksum:
                    c.checksum_rejected += 1
                    c.count_reason("no checksum")
                    continue
                c.no_checksum += 1
                ok = False
            fields = body.split(b",")
            addr = fields[0]
            entry = dispatch.get(addr)
            if entry is None:
                if addr == b"PUBX" and len(fields) > 1 and fields[1] == b"00":
                    entry = (_pubx00, "PUBX")
                else:
                    if len(addr) == 5 and addr[2:] in _DECODERS:
                        c.unknown_talker += 1
                    else:
                        c.unknown_type += 1
                    continue
            try:
                append(entry[0](fields, entry[1], ok))
            except (ValueError, IndexError, OverflowError, UnicodeError) as exc:
                c.malformed += 1
                # int()/float() messages quote the field (and differ between runtimes):
                # one reason for all of them keeps the table bounded and portable
                msg = str(exc) if isinstance(exc, _Bad) or not isinstance(exc, ValueError) \
                    else "not a number"
                c.count_reason(f"{addr[2:].decode() if entry[1] != 'PUBX' else 'PUBX'}: {msg}")
        if len(tail) > MAX_SENTENCE_BYTES:
            # No line end within the limit: keep only a possible sentence start.
            d = max(tail.rfind(b"$"), tail.rfind(b"!"))
            if d >= 0 and len(tail) - d <= MAX_SENTENCE_BYTES:
                dropped = tail[:d]
                tail = tail[d:]
            else:
                dropped = tail
                tail = b""
            if dropped[:1] in (b"$", b"!"):
                c.overlong += 1
            else:
                c.garbage_bytes += len(dropped)
        self._tail = tail
        c.decoded += len(out)
        return out


def parse_sentence(line, talkers=DEFAULT_TALKERS):
    """Decode one complete sentence (str or bytes, line end optional).

    Non-flight convenience API: returns the record, or raises ``ValueError``
    naming the reason (checksum, unknown type, malformed field).
    """
    if isinstance(line, str):
        line = line.encode("ascii")
    line = bytes(line).rstrip(b"\r\n") + b"\r\n"
    r = NmeaReader(talkers)
    recs = r.feed(line)
    if recs:
        return recs[0]
    c = r.counters
    if c.reasons:
        raise ValueError(f"rejected sentence {line!r}: {next(iter(c.reasons))}")
    if c.unknown_type or c.unknown_talker:
        raise ValueError(f"unknown sentence type or talker in {line!r}")
    raise ValueError(f"no sentence found in {line!r}")
