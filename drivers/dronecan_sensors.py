"""DroneCAN GNSS fix and magnetometer in the App's own sensor interfaces.

* :func:`fill_gps_fix`: a decoded ``Fix2`` / ``Fix`` (:class:`drivers.dronecan.GnssFix`)
  -> the :class:`drivers.gps.GpsFix` the serial receiver produces, filled in place,
  so the App's fix rules (flags, 2D/3D mode, age, staleness, time sync) apply unchanged.
* :class:`CanMagImu`: an IMU whose magnetometer is the latest decoded
  ``MagneticFieldStrength(2)`` (:class:`drivers.dronecan.MagField`): the App's
  magnetometer checks (zero field, NaN, calibration, MAG_STALE) apply unchanged.

Time (Fix2 DSDL, ``gnss_time_standard``): UTC = the timestamp; TAI: UTC = TAI -
``num_leap_seconds`` - 10 s; GPS: UTC = GPS - ``num_leap_seconds`` + 9 s (both need
``num_leap_seconds`` > 0, i.e. known); NONE, or a zero timestamp: no time, so no
usable fix. Timestamps are microseconds since 1970-01-01 in that scale (POSIX days
of 86 400 s). Position: the ECEF block when present (Fix2's heights are int27 mm and
saturate at +/-67.1 km, so in orbit only the ECEF block carries the position; lat,
lon and height are then computed from it, WGS-84, Vermeille 2004 via
:func:`flight.math.frames.ecef_to_geodetic_scalar`); otherwise the geodetic
position, refused when a height is saturated. Velocity: ``ned_velocity`` (m/s,
NED, all three axes). Accuracy: ``eph_m`` = sqrt(P_NN + P_EE) and ``epv_m`` =
sqrt(P_DD) when the covariance diagonal is known (Fix2 gives it in NED as
``ned_velocity``).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.dronecan import GnssFix, MagField
from drivers.gps import FixFlags, GpsFix
from drivers.types import SampleFlags, Status
from flight.math import frames

__all__ = ["H_SATURATED_M", "gnss_utc_us", "civil_from_days", "fill_gps_fix", "CanMagImu"]

H_SATURATED_M = ((1 << 26) - 1) * 1e-3
"""Largest |height| Fix2 carries (int27 mm), m: a height this large is saturated."""

_US_PER_DAY = 86_400_000_000
_FLAGS_POS = int(FixFlags.TIME | FixFlags.DATE | FixFlags.LATLON | FixFlags.ALT_HAE
                 | FixFlags.ALT_MSL | FixFlags.ECEF)
_FLAGS_VEL = int(FixFlags.VEL_HORIZ | FixFlags.VEL_DOWN | FixFlags.SPEED | FixFlags.TRACK)
_FLAGS: dict[int, FixFlags] = {}
_MAG_BITS = int(SampleFlags.MAG_STALE | SampleFlags.MAG_INVALID | SampleFlags.MAG_SATURATED
                | SampleFlags.MAG_STUCK)
_MAG_STALE = int(SampleFlags.MAG_STALE)


def gnss_utc_us(f: GnssFix) -> int:
    """UTC microseconds since 1970 of a fix's ``gnss_timestamp`` (-1: unknown)."""
    us = f.gnss_timestamp_us
    std = f.gnss_time_standard
    if not us:
        return -1
    if std == 2:
        return us
    leap = f.num_leap_seconds
    if leap <= 0:
        return -1
    if std == 1:
        return us - (leap + 10) * 1_000_000
    if std == 3:
        return us - (leap - 9) * 1_000_000
    return -1


def civil_from_days(z: int) -> tuple[int, int, int]:
    """Days since 1970-01-01 -> (y, m, d), proleptic Gregorian (H. Hinnant, "chrono-
    Compatible Low-Level Date Algorithms", civil_from_days)."""
    z += 719468
    era = z // 146097
    doe = z - era * 146097
    yoe = (doe - doe // 1460 + doe // 36524 - doe // 146096) // 365
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    d = doy - (153 * mp + 2) // 5 + 1
    m = mp + 3 if mp < 10 else mp - 9
    return yoe + era * 400 + (m <= 2), m, d


def fill_gps_fix(f: GnssFix, out: GpsFix, r_buf: np.ndarray) -> bool:
    """Fill ``out`` from the decoded fix ``f``; False (``out`` untouched) when the fix
    has no usable time or position (no fix / time only, unknown time scale, a
    saturated height without the ECEF block, non-finite values).

    ``r_buf``: the caller's preallocated 3-vector, which becomes ``out``'s ECEF
    position (``out.r_ecef_m``).
    """
    status = f.fix_status
    if status < GnssFix.STATUS_2D_FIX:
        return False
    utc_us = gnss_utc_us(f)
    if utc_us < 0:
        return False
    if f.has_ecef:
        x, y, z = float(f.r_ecef_m[0]), float(f.r_ecef_m[1]), float(f.r_ecef_m[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return False
        lat, lon, h = frames.ecef_to_geodetic_scalar(x, y, z)
        h_msl = h - (f.h_ellipsoid_m - f.h_msl_m) if abs(f.h_msl_m) < H_SATURATED_M else h
    else:
        lat, lon, h = f.lat_rad, f.lon_rad, f.h_ellipsoid_m
        if not abs(h) < H_SATURATED_M:
            return False
        x, y, z = frames.geodetic_to_ecef_scalar(lat, lon, h)
        h_msl = f.h_msl_m
    days, us_of_day = divmod(utc_us, _US_PER_DAY)
    out.date_ymd = civil_from_days(days)
    out.tod_ms = us_of_day // 1000
    out.time_utc = ""
    out.lat_deg = math.degrees(lat)
    out.lon_deg = math.degrees(lon)
    out.alt_hae_m = h
    out.alt_msl_m = h_msl
    out.geoid_sep_m = h - h_msl
    r_buf[0] = x
    r_buf[1] = y
    r_buf[2] = z
    out._r_ecef_m = r_buf
    out._v_ecef_m_s = None
    flags = _FLAGS_POS
    v = f.v_ned_m_s
    vn, ve, vd = float(v[0]), float(v[1]), float(v[2])
    out.v_ned_m_s[0] = vn
    out.v_ned_m_s[1] = ve
    out.v_ned_m_s[2] = vd
    if math.isfinite(vn) and math.isfinite(ve) and math.isfinite(vd):
        flags |= _FLAGS_VEL
        out.speed_m_s = math.hypot(vn, ve)
        out.track_deg = math.degrees(math.atan2(ve, vn)) % 360.0
        out.climb_m_s = -vd
    else:
        out.speed_m_s = out.track_deg = out.climb_m_s = math.nan
    out.mode = 3 if status == GnssFix.STATUS_3D_FIX else 2
    out.quality = 1
    out.sats_used = f.sats_used
    out.sats_visible = -1
    out.hdop = out.vdop = math.nan
    out.pdop = f.pdop
    if math.isfinite(f.pdop):
        flags |= int(FixFlags.DOP)
    c = f.cov_pv
    pnn, pee, pdd = float(c[0, 0]), float(c[1, 1]), float(c[2, 2])
    if math.isfinite(pnn + pee) and pnn >= 0.0 and pee >= 0.0:
        out.eph_m = math.sqrt(pnn + pee)
        flags |= int(FixFlags.EPH)
    else:
        out.eph_m = math.nan
    if math.isfinite(pdd) and pdd >= 0.0:
        out.epv_m = math.sqrt(pdd)
        flags |= int(FixFlags.EPV)
    else:
        out.epv_m = math.nan
    ff = _FLAGS.get(flags)
    if ff is None:
        ff = _FLAGS[flags] = FixFlags(flags)  # memo: a handful of combinations
    out.flags = ff
    return True


class CanMagImu:
    """The App's IMU with the magnetometer replaced by the DroneCAN one.

    ``read(sample)`` reads the chip, then puts the latest decoded field
    (``mag``: a :class:`drivers.dronecan.MagField`, nT in the sensor frame) into
    ``sample.mag_nt`` if it is new since the last read, else sets MAG_STALE (as a
    chip without a new magnetometer sample does); the chip's own magnetometer flags
    are cleared. ``accept()`` (callable -> bool, optional) gates a new reading
    (e.g. on its source node); a refused one counts in ``refused``.
    """

    def __init__(self, imu, mag: MagField, accept=None) -> None:
        self.imu = imu
        self.mag = mag
        self.accept = accept
        self._seen = 0
        self.refused = 0
        self.used = 0

    def start(self) -> Status:
        return self.imu.start()

    def read(self, sample) -> Status:
        st = self.imu.read(sample)
        if st != Status.OK:
            return st
        m = self.mag
        fl = int(sample.flags) & ~_MAG_BITS
        if m.count != self._seen:
            self._seen = m.count
            if self.accept is None or self.accept():
                np.copyto(sample.mag_nt, m.b_nt)
                self.used += 1
            else:
                self.refused += 1
                fl |= _MAG_STALE
        else:
            fl |= _MAG_STALE
        sample.has_mag = self.used > 0
        sample.flags = SampleFlags(fl)
        return st

    def __getattr__(self, name):
        return getattr(self.imu, name)
