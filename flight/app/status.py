"""Application event codes, status bits and the constants the App's tasks share.

:class:`AppEvent` (codes >= 100, texts registered at import), :class:`AppStatus` (bits
16..23 of the telemetry status word), :data:`APP_SCALARS` (the App's sealed steering
values), the flag masks of the cyclic tasks as plain ints, :class:`SensorDataLost`.
"""

from __future__ import annotations

from enum import IntFlag

from drivers.gps import FixFlags
from drivers.types import SampleFlags
from flight.fsw.events import register_text
from flight.nav.mekf import MekfStatus
from flight.fsw.param_guard import Upset

CHECKPOINT_SCHEMA_VERSION = 1
_OFFSET_LEAK_S_PER_S = 2e-4  # clock-offset estimator leak (follows 200 ppm drift)
_REBUILD_EPOCH_S = 86400.0  # a fix farther than this from the filter epoch rebuilds the filter
_NS = 1_000_000_000
REBOOT_EXIT_STATUS = 75
"""Exit status after a commanded reboot (EX_TEMPFAIL; deploy/halfsat.service restarts on it)."""
_UPSET_HOLD_S = 1.0  # AppStatus.UPSET stays set this long after a detection (telemetry sees it)
_MAG_ZERO_NT = 1.0  # a raw field below this norm is a dead chip (Earth: 20 000..65 000 nT)


_SNAPSHOT_ERRORS = (("b_g", "b_g_rad_s", "sig_b_g_rad_s"), ("s_g", "s_g", "sig_s_g"),
                    ("gamma_g", "gamma_g", "sig_gamma_g"), ("b_a", "b_a_m_s2", "sig_b_a_m_s2"),
                    ("s_a", "s_a", "sig_s_a"), ("gamma_a", "gamma_a", "sig_gamma_a"),
                    ("b_q", "b_q_rad", "sig_b_q_rad"), ("b_p", "b_p_m", "sig_b_p_m"),
                    ("b_v", "b_v_m_s", "sig_b_v_m_s"))
"""(filter block, NavSnapshot value field, NavSnapshot sigma field)."""


class AppEvent:
    """Application event codes (>= 100, texts registered at import)."""

    COLD_START = 100  # arg: RestoreStatus (why the checkpoint was not used)
    WARM_START = 101  # arg: checkpoint sequence number
    FILTER_INITIALIZED = 102  # arg: 0 cold, 1 warm
    CHECKPOINT_FAILED = 103  # arg: SaveStatus
    TIME_SYNC = 104  # arg: first sensor-clock to GPS-time lock, offset error in ms
    TIME_RESYNC = 105  # arg: jump in ms
    FILTER_REBUILT = 106  # arg: 0 (new epoch from the first fix)
    IMU_START_FAILED = 107  # arg: Status
    GPS_STALE = 108  # arg: fix age in ms when the state was entered
    GPS_FRESH = 109  # arg: length of the silence in ms (age of the previous fix)
    UPSET_DETECTED = 110  # arg: flight.fsw.param_guard.Upset bits
    PARAMS_REPAIRED = 111  # arg: 1 repaired, 0 the reference copy is upset too
    MAG_INVALID = 112  # arg: number of invalid samples so far (first of a run of them)
    GYRO_SUSPECT = 113  # arg: SampleFlags of the sample (GYRO_STUCK also for one stuck axis)
    ECLIPSE_ENTRY = 114  # arg: 1 magnetometer-only attitude updates follow, 0 none
    ECLIPSE_EXIT = 115  # arg: length of the eclipse in s (as seen by the attitude task)
    CAN_DOWN = 116  # arg: bus errors so far ([can] bus missing, error, bus-off: retried)
    CAN_UP = 117  # arg: bus errors so far


for _code, _text in (
        (AppEvent.COLD_START, "cold start: no valid checkpoint (arg: RestoreStatus)"),
        (AppEvent.WARM_START, "warm start from checkpoint (arg: sequence)"),
        (AppEvent.FILTER_INITIALIZED, "filter initialised (arg: 0 cold, 1 warm)"),
        (AppEvent.CHECKPOINT_FAILED, "checkpoint write failed (arg: SaveStatus)"),
        (AppEvent.TIME_SYNC, "sensor clock locked to GPS time"),
        (AppEvent.TIME_RESYNC, "sensor clock re-synchronised to GPS time (arg: ms)"),
        (AppEvent.FILTER_REBUILT, "filter rebuilt on the GPS epoch"),
        (AppEvent.IMU_START_FAILED, "IMU start-up failed (arg: Status)"),
        (AppEvent.GPS_STALE, "GPS stale: no usable fix (arg: age ms)"),
        (AppEvent.GPS_FRESH, "GPS fix again (arg: silence ms)"),
        (AppEvent.UPSET_DETECTED, "memory upset detected (arg: Upset bits)"),
        (AppEvent.PARAMS_REPAIRED, "filter parameters repaired (arg: 1 ok)"),
        (AppEvent.MAG_INVALID, "magnetometer sample invalid (arg: count)"),
        (AppEvent.GYRO_SUSPECT, "gyro saturated or stuck: attitude re-acquired (arg: flags)"),
        (AppEvent.ECLIPSE_ENTRY, "eclipse: no sun vector (arg: 1 magnetometer updates)"),
        (AppEvent.ECLIPSE_EXIT, "eclipse ended: sun vector again (arg: length s)"),
        (AppEvent.CAN_DOWN, "CAN bus down: retrying (arg: bus errors)"),
        (AppEvent.CAN_UP, "CAN bus up (arg: bus errors)")):
    register_text(_code, _text)


class AppStatus(IntFlag):
    """Application status bits, ORed into the telemetry status word above the filter's.

    ``flight.nav.mekf.MekfStatus`` uses bits 0..11 of the 32-bit status word
    (HALFSAT_NAV_STATE.status); the application owns bits 16..23.
    """

    OK = 0
    MAG_INVALID = 1 << 16  # last magnetometer sample NaN/Inf/zero, or none within 0.25 s
    GPS_STALE = 1 << 17  # no usable fix for longer than gps.stale_after_s
    UPSET = 1 << 18  # the upset guard found an upset in the last frame (see counters)
    REPAIR_FAILED = 1 << 19  # parameter repair impossible: reference copy upset too (latched)
    GYRO_SUSPECT = 1 << 20  # last gyro sample saturated or an axis stuck (filter re-acquiring)
    ECLIPSE = 1 << 21  # the attitude task sees the sun hidden (flight.nav.attitude_schedule)
    CAN_DOWN = 1 << 22  # the [can] bus is down (missing, error, bus-off), being retried


_ST_MAG_INVALID = int(AppStatus.MAG_INVALID)
_ST_GPS_STALE = int(AppStatus.GPS_STALE)
_ST_UPSET = int(AppStatus.UPSET)
_ST_REPAIR_FAILED = int(AppStatus.REPAIR_FAILED)
_ST_GYRO_SUSPECT = int(AppStatus.GYRO_SUSPECT)
_ST_ECLIPSE = int(AppStatus.ECLIPSE)
_ST_CAN_DOWN = int(AppStatus.CAN_DOWN)
_GYRO_BAD = int(SampleFlags.GYRO_SATURATED | SampleFlags.GYRO_STUCK)
_GYRO_STUCK = int(SampleFlags.GYRO_STUCK)
GYRO_AXIS_STUCK_SAMPLES = 10
"""One gyro axis repeating the same reading on this many consecutive samples is stuck.
The driver's monitor only flags the whole triple; a single frozen axis (a dead ADC
channel) shows as an exactly repeated count on that axis. Real MEMS noise is several
LSB per sample (paper scenario 0.175 rad/s = ~165 LSB at +-2000 deg/s; ICM-20948
datasheet 0.015 deg/s/sqrt(Hz) = ~2.5 LSB at +-2000 deg/s, 100 Hz), so a genuine run
of 10 equal counts has a probability below ~2e-9 per sample and axis."""
_PARAM_CRC = int(Upset.PARAM_CRC)
_SCALAR_SEAL = int(Upset.SCALAR_SEAL)
_BAD_TIME = int(Upset.IMPLAUSIBLE_TIME)
_BAD_SCALAR = int(Upset.IMPLAUSIBLE_SCALAR)
_NOT_STATE = _PARAM_CRC | _SCALAR_SEAL | _BAD_TIME | _BAD_SCALAR
APP_SCALARS = ("offset_s", "_offset_copy", "_offset_t", "_sync_gap_s", "initialized", "_prop_t",
               "_guard_frame", "_guard_inv_every", "_upset_t", "_repair_failed", "_fix_t_filter",
               "_mag_t", "_last_ckpt_t", "_missed", "_good_fix_rx_t", "_fix_rx_t", "gps_stale",
               "_gyro_suspect", "_fix_new", "_imu_fresh", "_mag_last_ok", "_jd_ut1_0", "_year0",
               "_gps_sow0", "_gps_week0", "att_schedule.in_eclipse", "att_schedule.entry_t_s",
               "att_schedule.use_magnetometer")
"""The App's own steering values under its scalar seal (issue 18): the sensor-to-filter
clock offset, the initialised flag, the guard's period and phase, the times the tasks
gate on, the filter epoch's UT1 date, decimal year and GPS week / seconds (the field
model and the telemetry time), and the attitude schedule's eclipse state (which update
the attitude epochs take, and the eclipse events). Sealed at the frame end, verified at
the next frame start."""
_TIME_AHEAD_S = 1.0
"""Filter time allowed ahead of the executive clock (now + offset): the offset estimator
only lowers the clock by its leak (2e-4 s/s) between fixes, a fix raises it."""
# SampleFlags / FixFlags / MekfStatus tests of the cyclic tasks as plain ints: an IntFlag
# | or & costs ~1 us (it builds a new member), a dozen of them per frame
_IMU_INVALID = int(SampleFlags.GYRO_INVALID | SampleFlags.ACCEL_INVALID)
_MAG_STALE = int(SampleFlags.MAG_STALE)
_MAG_FLAG_INVALID = int(SampleFlags.MAG_INVALID)
_FIX_NEED = int(FixFlags.TIME | FixFlags.DATE | FixFlags.ECEF)
_FIX_VEL_DOWN = int(FixFlags.VEL_DOWN)
_FIX_VEL_HORIZ = int(FixFlags.VEL_HORIZ)
_FILTER_INVALID = int(MekfStatus.NOT_INITIALIZED | MekfStatus.REINIT_PENDING
                      | MekfStatus.DIVERGED)
_REINIT = int(MekfStatus.REINIT_PENDING)
_NO_INVARIANTS = int(MekfStatus.NOT_INITIALIZED | MekfStatus.REINIT_PENDING)
_NOT_PROPAGATED = int(MekfStatus.IMU_INVALID | MekfStatus.TIME_BACKWARDS | MekfStatus.TIME_JUMP
                      | MekfStatus.REINIT_PENDING | MekfStatus.NOT_INITIALIZED)


class SensorDataLost(RuntimeError):
    """A critical sensor gave no good sample for too long (reported to health)."""
