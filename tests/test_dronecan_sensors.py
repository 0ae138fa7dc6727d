"""drivers.dronecan_sensors: a decoded DroneCAN fix as the App's GpsFix.

References: the Fix2 DSDL's time-scale relations (UTC = TAI - num_leap_seconds - 10 s,
UTC = GPS - num_leap_seconds + 9 s) with TAI - UTC = 37 s since 2017-01-01 (IERS
Bulletin C), Python's datetime for the calendar, astropy's WGS-84 for geodetic <->
ECEF; the messages are built and framed by the ``dronecan`` package.
"""

import datetime as dt
import math

import dronecan
import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import EarthLocation

from drivers import dronecan as dc
from drivers.dronecan_sensors import fill_gps_fix
from drivers.gps import FixFlags, GpsFix
from tests.test_dronecan import feed_all, frames_of

GNSS = dronecan.uavcan.equipment.gnss
UTC = dt.datetime(2025, 6, 1, 12, 34, 56, 250_000, tzinfo=dt.UTC)
TAI_MINUS_UTC_S = 37


def _decoded(msg):
    dec = dc.DronecanDecoder()
    assert feed_all(dec, frames_of(msg, 21, 1))[-1] == dc.Status.OK
    return dec.fix


def _fix2(std, usec, leap, **kw):
    base = dict(latitude_deg_1e8=4_885_660_000, longitude_deg_1e8=235_220_000,
                height_ellipsoid_mm=80_000, height_msl_mm=35_000, status=3,
                ned_velocity=[1.0, -2.0, 0.5], covariance=[4.0, 9.0, 16.0, 0.1, 0.1, 0.1],
                gnss_time_standard=std, num_leap_seconds=leap)
    base.update(kw)
    m = GNSS.Fix2(**base)
    m.gnss_timestamp.usec = usec
    return m


@pytest.mark.parametrize("scale", ["utc", "tai", "gps"])
def test_time_scales_give_the_same_utc(scale):
    posix_us = round(UTC.timestamp() * 1e6)
    leap = TAI_MINUS_UTC_S - 10  # the DSDL's num_leap_seconds (27)
    std, us = {"utc": (2, posix_us), "tai": (1, posix_us + TAI_MINUS_UTC_S * 10**6),
               "gps": (3, posix_us + (TAI_MINUS_UTC_S - 19) * 10**6)}[scale]
    out = GpsFix()
    assert fill_gps_fix(_decoded(_fix2(std, us, leap)), out, np.zeros(3))
    assert out.date_ymd == (UTC.year, UTC.month, UTC.day)
    assert out.tod_ms == ((UTC.hour * 60 + UTC.minute) * 60 + UTC.second) * 1000 + 250
    want = FixFlags.TIME | FixFlags.DATE | FixFlags.ECEF | FixFlags.VEL_HORIZ | FixFlags.VEL_DOWN
    assert out.flags & want == want and out.mode == 3
    assert out.eph_m == pytest.approx(math.sqrt(4.0 + 9.0), rel=1e-3)
    assert out.epv_m == pytest.approx(4.0, rel=1e-3)


@pytest.mark.parametrize("std,leap,status", [(0, 27, 3), (3, 0, 3), (1, 0, 3), (2, 27, 1),
                                             (2, 27, 0)])
def test_no_time_scale_unknown_leap_seconds_or_no_fix_is_unusable(std, leap, status):
    out = GpsFix()
    us = round(UTC.timestamp() * 1e6)
    assert not fill_gps_fix(_decoded(_fix2(std, us, leap, status=status)), out, np.zeros(3))
    assert out.flags == FixFlags.NONE  # untouched


def test_geodetic_position_against_astropy():
    out, r = GpsFix(), np.zeros(3)
    assert fill_gps_fix(_decoded(_fix2(2, round(UTC.timestamp() * 1e6), 27)), out, r)
    loc = EarthLocation.from_geodetic(2.3522 * u.deg, 48.8566 * u.deg, 80.0 * u.m,
                                      ellipsoid="WGS84")
    want = [loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)]
    assert np.allclose(out.r_ecef_m, want, atol=2e-3) and out.r_ecef_m is r
    assert out.alt_msl_m == pytest.approx(35.0) and out.geoid_sep_m == pytest.approx(45.0)


def test_orbit_fix_uses_the_ecef_block_and_saturated_heights_without_it_are_refused():
    """500 km up: Fix2's int27 mm heights saturate (67.1 km); the ECEF block carries the
    position, and lat/lon/height come from it (astropy's WGS-84 inverse)."""
    loc = EarthLocation.from_geodetic(-70.0 * u.deg, 35.0 * u.deg, 500e3 * u.m,
                                      ellipsoid="WGS84")
    r_mm = [round(loc.x.to_value(u.m) * 1e3), round(loc.y.to_value(u.m) * 1e3),
            round(loc.z.to_value(u.m) * 1e3)]
    sat = (1 << 26) - 1
    m = _fix2(2, round(UTC.timestamp() * 1e6), 27, height_ellipsoid_mm=sat,
              height_msl_mm=sat, latitude_deg_1e8=35 * 10**8, longitude_deg_1e8=-70 * 10**8)
    out = GpsFix()
    assert not fill_gps_fix(_decoded(m), out, np.zeros(3))  # no ECEF block: no height
    m.ecef_position_velocity = [GNSS.ECEFPositionVelocity(
        velocity_xyz=[7000.0, 0.0, 0.0], position_xyz_mm=r_mm, covariance=[])]
    assert fill_gps_fix(_decoded(m), out, np.zeros(3))
    assert np.array_equal(out.r_ecef_m, np.array(r_mm) * 1e-3)
    assert out.lat_deg == pytest.approx(35.0, abs=1e-7)  # 1 mm rounding of the ECEF block
    assert out.lon_deg == pytest.approx(-70.0, abs=1e-7)
    assert out.alt_hae_m == pytest.approx(500e3, abs=1e-3)
