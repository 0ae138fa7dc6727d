"""TDK InvenSense ICM-20948 9-axis IMU driver (gyro, accelerometer, AK09916 magnetometer).

Source: ICM-20948 datasheet DS-000189 rev 1.3: register map (sections 7-13),
gyro / accel / magnetometer specification tables 1-3, axis orientation
figure. Register facts used are listed in :mod:`drivers.models.icm20948_model`.

Magnetometer access: through the ICM's own I2C master, not bypass.
The AK09916 sits on the ICM's auxiliary bus. In bypass mode
(INT_PIN_CFG.BYPASS_EN) the host would address it directly at 0x0C, costing
a second burst read per sample plus the ST2 read that releases its data
lock, with the magnetometer sampled at the host's read time. With the
master, SLV0 copies ST1..ST2 (9 bytes) into EXT_SLV_SENS_DATA at every gyro
sample, so ONE 23-byte burst from ACCEL_XOUT_H returns accel, gyro,
temperature and magnetometer sampled on the same internal clock, the host
bus sees a single device, and the AK09916's data protection is released by
the master, not by host code that might be interrupted. One-off AK09916
accesses (soft reset, WIA2 identity, CNTL2 mode) go through SLV4.

Start-up sequence (:meth:`Icm20948.start`): bank 0, WHO_AM_I = 0xEA check,
DEVICE_RESET, wake with CLKSEL = 1 (auto-select PLL, needed for full gyro
performance), all axes on, no duty cycling (LP_CONFIG = 0); bank 2:
ODR_ALIGN_EN, sample-rate dividers, GYRO_CONFIG_1 / ACCEL_CONFIG (DLPF,
full scale, FCHOICE = 1); bank 3: I2C_MST_CTRL (stop between reads,
345.6 kHz); bank 0: I2C_MST_EN; AK09916 soft reset, WIA2 = 0x09 check,
continuous mode; SLV0 read of ST1..ST2; read-back check of the
configuration registers; bank 0 stays selected for the cyclic reads.

Read path (:meth:`Icm20948.read`, allocation-free): INT_STATUS_1 (clears
on read) -> NOT_READY if RAW_DATA_0_RDY is clear, else one burst read;
scaling (datasheet sensitivities, g = 9.80665 m/s^2, 0.15 uT/LSB):
gyro rad/s, accel m/s^2, field nT, temperature (raw/333.87 + 21) deg C.
The magnetometer is new when the copied ST1.DRDY is set or the copied data
differ from the last delivered vector (the master copies at the gyro rate,
faster than the AK09916 measures, so DRDY alone would miss a sample the
master fetched one gyro period before the host read); otherwise the sample
carries MAG_STALE with the previous field.

Axes: the AK09916's Y and Z point opposite to the accel / gyro Y and Z
(datasheet axis figure), so the magnetometer is first rotated into the
package frame (x, -y, -z); then the configured ``axes`` map takes the
package frame to the IMU case frame (default identity).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping
from typing import Any

from drivers.i2c import I2cBus
from drivers.imu_common import (
    DEG_TO_RAD,
    G0_M_S2,
    IDENTITY_AXES,
    NT_PER_UT,
    AxisMap,
    IdentityError,
    VectorMonitor,
    axis_map_check,
    fs_count,
)
from drivers.types import ImuSample, SampleFlags, Status
from flight.config import Field, non_negative, one_of, validate

__all__ = ["Icm20948", "SCHEMA", "GYRO_DLPF_CODE", "ACCEL_DLPF_CODE", "achieved_odr_hz"]

CHIP = "ICM-20948"
WHO_AM_I_VALUE = 0xEA
AK09916_ADDR = 0x0C
AK09916_WIA2_VALUE = 0x09

# bank select
REG_BANK_SEL = 0x7F
# bank 0
WHO_AM_I, USER_CTRL, LP_CONFIG, PWR_MGMT_1, PWR_MGMT_2 = 0x00, 0x03, 0x05, 0x06, 0x07
I2C_MST_STATUS, INT_STATUS_1, ACCEL_XOUT_H = 0x17, 0x1A, 0x2D
# bank 2
GYRO_SMPLRT_DIV, GYRO_CONFIG_1, ODR_ALIGN_EN = 0x00, 0x01, 0x09
ACCEL_SMPLRT_DIV_1, ACCEL_SMPLRT_DIV_2, ACCEL_CONFIG = 0x10, 0x11, 0x14
# bank 3
I2C_MST_CTRL, I2C_SLV0_ADDR, I2C_SLV0_REG, I2C_SLV0_CTRL = 0x01, 0x03, 0x04, 0x05
I2C_SLV4_ADDR, I2C_SLV4_REG, I2C_SLV4_CTRL, I2C_SLV4_DO, I2C_SLV4_DI = 0x13, 0x14, 0x15, 0x16, 0x17
# AK09916
AK_WIA2, AK_ST1, AK_CNTL2, AK_CNTL3 = 0x01, 0x10, 0x31, 0x32

GYRO_FS_SEL = {250: 0, 500: 1, 1000: 2, 2000: 3}
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
ACCEL_FS_SEL = {2: 0, 4: 1, 8: 2, 16: 3}
ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
# 3-dB bandwidth (Hz) -> DLPFCFG, with FCHOICE = 1 (datasheet GYRO_CONFIG_1 / ACCEL_CONFIG tables)
GYRO_DLPF_CODE = {196.6: 0, 151.8: 1, 119.5: 2, 51.2: 3, 23.9: 4, 11.6: 5, 5.7: 6, 361.4: 7}
ACCEL_DLPF_CODE = {246.0: 1, 111.4: 2, 50.4: 3, 23.9: 4, 11.5: 5, 5.7: 6, 473.0: 7}
AK_MODE = {10.0: 0x02, 20.0: 0x04, 50.0: 0x06, 100.0: 0x08}
BASE_RATE_HZ = 1125.0
TEMP_LSB_PER_C, TEMP_ROOM_C = 333.87, 21.0
AK_NT_PER_LSB = 0.15 * NT_PER_UT
AK_LIMIT = 32752
ODR_TOLERANCE = 0.05


def _divider(odr_hz: float) -> int:
    return max(0, min(255, round(BASE_RATE_HZ / odr_hz - 1.0)))


def achieved_odr_hz(odr_hz: float) -> float:
    """Output data rate actually produced for a requested one: 1125 Hz / (1 + div)."""
    return BASE_RATE_HZ / (1 + _divider(odr_hz))


def _odr_check(odr_hz: float) -> str | None:
    if odr_hz <= 0:
        return "must be > 0"
    got = achieved_odr_hz(odr_hz)
    if abs(got - odr_hz) > ODR_TOLERANCE * odr_hz:
        return (f"not reachable within {ODR_TOLERANCE:.0%}: rates are 1125/(1+n) Hz, n = 0..255; "
                f"nearest is {got:.2f}")
    return None


SCHEMA: dict[str, Any] = {
    "address": Field(int, 0x69, check=one_of(0x68, 0x69), doc="7-bit I2C address (AD0 low 0x68, high 0x69)"),
    "odr_hz": Field(float, 100.0, check=_odr_check, unit="Hz",
                    doc="gyro and accel output data rate; nearest 1125/(1+n) is used"),
    "gyro_fs_dps": Field(int, 500, check=one_of(*GYRO_FS_SEL), unit="deg/s"),
    "gyro_dlpf_hz": Field(float, 51.2, check=one_of(*GYRO_DLPF_CODE), unit="Hz",
                          doc="gyro DLPF 3-dB bandwidth (datasheet table)"),
    "accel_fs_g": Field(int, 4, check=one_of(*ACCEL_FS_SEL), unit="g"),
    "accel_dlpf_hz": Field(float, 50.4, check=one_of(*ACCEL_DLPF_CODE), unit="Hz",
                           doc="accel DLPF 3-dB bandwidth (datasheet table)"),
    "mag_enabled": Field(bool, True),
    "mag_odr_hz": Field(float, 100.0, check=one_of(*AK_MODE), unit="Hz",
                        doc="AK09916 continuous measurement mode 1-4"),
    "axes": Field(list, IDENTITY_AXES, item=str, length=3, check=axis_map_check,
                  doc="package axes -> IMU case axes, e.g. ['+y', '+x', '-z']"),
    "stuck_count": Field(int, 50, check=non_negative,
                         doc="identical raw vectors in a row flagged stuck (0: off)"),
}

try:
    from drivers._imu_core import icm20948_decode as _decode_c
except ImportError:  # extension not built: the Python decode below (slower, the same samples)
    _decode_c = None

_BE7 = struct.Struct(">7h")
_LE3 = struct.Struct("<3h")
_INVALID_IMU = SampleFlags.GYRO_INVALID | SampleFlags.ACCEL_INVALID
# Every SampleFlags value, built once: the cyclic read combines the bits as plain ints
# (IntFlag's own | costs ~2 us a call, three per read) and looks the member up here.
_FLAGS = tuple(SampleFlags(i) for i in range(2 * max(int(f) for f in SampleFlags)))
_MAG_STALE = int(SampleFlags.MAG_STALE)
_MAG_SATURATED = int(SampleFlags.MAG_SATURATED)
_MAG_TAKEN = 1 << 16  # icm20948_decode: a new magnetometer vector was taken


class Icm20948:
    """ICM-20948 + AK09916 on an :class:`~drivers.i2c.I2cBus` (see module docstring).

    ``config``: mapping validated against :data:`SCHEMA` (``ConfigError``
    names ``source`` and the key). ``sleep``: delay function (emulated
    runs pass a no-op). ``clock``: sample time stamp, seconds, monotonic.
    """

    def __init__(self, bus: I2cBus, config: Mapping[str, Any] | None = None, *,
                 source: str = "<icm20948 config>", sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg = validate(config or {}, SCHEMA, source)
        self.bus = bus
        self.addr = cfg["address"]
        self.sleep = sleep
        self.clock = clock
        self.has_mag = cfg["mag_enabled"]
        self.odr_hz = achieved_odr_hz(cfg["odr_hz"])
        case = AxisMap(cfg["axes"])
        self._axes = case
        self._mag_axes = AxisMap(["+x", "-y", "-z"]).then(case)
        gfs, afs = cfg["gyro_fs_dps"], cfg["accel_fs_g"]
        self.gyro_rad_s_per_lsb = DEG_TO_RAD / GYRO_LSB_PER_DPS[gfs]
        self.accel_m_s2_per_lsb = G0_M_S2 / ACCEL_LSB_PER_G[afs]
        self.mag_nt_per_lsb = AK_NT_PER_LSB
        n = cfg["stuck_count"]
        self.gyro_monitor = VectorMonitor(fs_count(gfs, GYRO_LSB_PER_DPS[gfs]), n,
                                          SampleFlags.GYRO_SATURATED, SampleFlags.GYRO_STUCK)
        self.accel_monitor = VectorMonitor(fs_count(afs, ACCEL_LSB_PER_G[afs]), n,
                                           SampleFlags.ACCEL_SATURATED, SampleFlags.ACCEL_STUCK)
        self.mag_monitor = VectorMonitor(AK_LIMIT, n, SampleFlags.MAG_SATURATED,
                                         SampleFlags.MAG_STUCK)
        self._status = bytearray(1)
        self._n_burst = 23 if self.has_mag else 14
        self._burst = bytearray(23)
        self._bank: int | None = None
        self._mag_last = [0, 0, 0]
        self._mag_seen = False
        self.started = False
        #: the burst decoded in one compiled call (drivers/_imu_core.c); None: in Python
        #: (the reference, :meth:`_decode_py`). Set to None to use the Python decode.
        self.decode_c = _decode_c
        mag_axes = self._mag_axes
        self._plan = (self.gyro_monitor, self.accel_monitor, self.mag_monitor, self._mag_last,
                      case.perm + case.perm + mag_axes.perm,
                      case.sign + case.sign + mag_axes.sign
                      + (self.gyro_rad_s_per_lsb, self.accel_m_s2_per_lsb, self.mag_nt_per_lsb))

    # ------------------------------------------------------------ bus helpers
    def _select(self, bank: int) -> Status:
        if self._bank == bank:
            return Status.OK
        st = self.bus.write_byte(self.addr, REG_BANK_SEL, bank << 4)
        self._bank = bank if st == Status.OK else None
        return st

    def _write(self, bank: int, reg: int, value: int) -> Status:
        st = self._select(bank)
        if st == Status.OK:
            st = self.bus.write_byte(self.addr, reg, value)
        return st

    def _read(self, bank: int, reg: int) -> tuple[Status, int]:
        st = self._select(bank)
        if st != Status.OK:
            return st, 0
        return self.bus.read_byte(self.addr, reg)

    def _aux(self, reg: int, value: int | None) -> tuple[Status, int]:
        """One AK09916 transfer through SLV4: write ``value``, or read when ``value`` is None."""
        read = value is None
        steps = [(3, I2C_SLV4_ADDR, AK09916_ADDR | (0x80 if read else 0)), (3, I2C_SLV4_REG, reg)]
        if not read:
            steps.append((3, I2C_SLV4_DO, value))
        steps.append((3, I2C_SLV4_CTRL, 0x80))
        for bank, r, v in steps:
            st = self._write(bank, r, v)
            if st != Status.OK:
                return st, 0
        for _ in range(50):  # SLV4 runs at the master's sample cadence (~10 ms at 100 Hz)
            st, ms = self._read(0, I2C_MST_STATUS)
            if st != Status.OK:
                return st, 0
            if ms & 0x10:
                return Status.NACK, 0
            if ms & 0x40:
                return (self._read(3, I2C_SLV4_DI) if read else (Status.OK, 0))
            self.sleep(0.001)
        return Status.TIMEOUT, 0

    # ------------------------------------------------------------ start-up
    def register_plan(self) -> list[tuple[int, int, int]]:
        """Configuration writes (bank, register, value) after reset and wake, in order."""
        c = self.cfg
        div = _divider(c["odr_hz"])
        gyro_cfg = (GYRO_DLPF_CODE[c["gyro_dlpf_hz"]] << 3) | (GYRO_FS_SEL[c["gyro_fs_dps"]] << 1) | 1
        accel_cfg = (ACCEL_DLPF_CODE[c["accel_dlpf_hz"]] << 3) | (ACCEL_FS_SEL[c["accel_fs_g"]] << 1) | 1
        return [
            (0, PWR_MGMT_2, 0x00),  # all accel and gyro axes on
            (0, LP_CONFIG, 0x00),  # no duty cycling: low-noise mode, master at the gyro rate
            (0, USER_CTRL, 0x00),
            (2, ODR_ALIGN_EN, 0x01),
            (2, GYRO_SMPLRT_DIV, div),
            (2, GYRO_CONFIG_1, gyro_cfg),
            (2, ACCEL_SMPLRT_DIV_1, (div >> 8) & 0x0F),
            (2, ACCEL_SMPLRT_DIV_2, div & 0xFF),
            (2, ACCEL_CONFIG, accel_cfg),
        ]

    def start(self) -> Status:
        """Identity check, reset and configuration. Returns a bus status.

        Raises :class:`~drivers.imu_common.IdentityError` when WHO_AM_I (or
        the AK09916's WIA2) is not the expected value. BAD_DATA means a
        configuration register did not read back as written.
        """
        self.started = False
        self._bank = None
        st, who = self._read(0, WHO_AM_I)
        if st != Status.OK:
            return st
        if who != WHO_AM_I_VALUE:
            raise IdentityError(CHIP, self.addr, WHO_AM_I, WHO_AM_I_VALUE, who)
        st = self._write(0, PWR_MGMT_1, 0x80)  # DEVICE_RESET
        if st != Status.OK:
            return st
        self._bank = None  # reset returns to bank 0; re-select explicitly
        self.sleep(0.1)
        st = self._write(0, PWR_MGMT_1, 0x01)  # wake, CLKSEL = 1
        if st != Status.OK:
            return st
        self.sleep(0.05)
        plan = self.register_plan()
        for bank, reg, value in plan:
            st = self._write(bank, reg, value)
            if st != Status.OK:
                return st
        for bank, reg, value in plan:
            st, got = self._read(bank, reg)
            if st != Status.OK:
                return st
            if got != value:
                return Status.BAD_DATA
        if self.has_mag:
            st = self._start_mag()
            if st != Status.OK:
                return st
        st = self._select(0)
        if st == Status.OK:
            self.gyro_monitor.reset()
            self.accel_monitor.reset()
            self.mag_monitor.reset()
            self._mag_seen = False
            self.started = True
        return st

    def _start_mag(self) -> Status:
        for bank, reg, value in ((3, I2C_MST_CTRL, 0x17),  # I2C_MST_P_NSR, clock 345.6 kHz
                                 (0, USER_CTRL, 0x20)):  # I2C_MST_EN
            st = self._write(bank, reg, value)
            if st != Status.OK:
                return st
        self.sleep(0.01)
        st, _ = self._aux(AK_CNTL3, 0x01)  # SRST
        if st != Status.OK:
            return st
        self.sleep(0.01)
        st, wia2 = self._aux(AK_WIA2, None)
        if st != Status.OK:
            return st
        if wia2 != AK09916_WIA2_VALUE:
            raise IdentityError("AK09916 (on the ICM-20948 auxiliary bus)", AK09916_ADDR, AK_WIA2,
                                AK09916_WIA2_VALUE, wia2)
        st, _ = self._aux(AK_CNTL2, AK_MODE[self.cfg["mag_odr_hz"]])
        if st != Status.OK:
            return st
        for bank, reg, value in ((3, I2C_SLV0_ADDR, 0x80 | AK09916_ADDR),
                                 (3, I2C_SLV0_REG, AK_ST1),
                                 (3, I2C_SLV0_CTRL, 0x80 | 9)):  # EN, ST1..ST2
            st = self._write(bank, reg, value)
            if st != Status.OK:
                return st
        return Status.OK

    # ------------------------------------------------------------ cyclic
    def read(self, sample: ImuSample) -> Status:
        """Fill ``sample`` in place from the newest data; return its status (allocation-free)."""
        if not self.started:
            sample.status = Status.BUS_ERROR
            return Status.BUS_ERROR
        bus, addr = self.bus, self.addr
        st = bus.read_block(addr, INT_STATUS_1, 1, self._status)
        if st == Status.OK:
            if not self._status[0] & 0x01:
                sample.status = Status.NOT_READY
                return Status.NOT_READY
            st = bus.read_block(addr, ACCEL_XOUT_H, self._n_burst, self._burst)
        if st != Status.OK:
            sample.flags = _INVALID_IMU | (SampleFlags.MAG_INVALID if self.has_mag else 0)
            sample.status = st
            return st
        dc = self.decode_c
        if dc is not None:  # the same decode as _decode_py, in one call
            flags = dc(self._burst, sample, self._plan, self.has_mag, self._mag_seen)
            if flags & _MAG_TAKEN:
                self._mag_seen = True
                flags &= ~_MAG_TAKEN
        else:
            flags = self._decode_py(sample)
        sample.has_mag = self.has_mag and self._mag_seen
        sample.t_s = self.clock()
        sample.flags = _FLAGS[flags]
        sample.status = Status.OK
        return Status.OK

    def _decode_py(self, sample: ImuSample) -> int:
        """The burst into ``sample`` (vectors, temperature); its SampleFlags bits as an int
        (the reference of drivers/_imu_core.c's icm20948_decode)."""
        b = self._burst
        ax, ay, az, gx, gy, gz, t = _BE7.unpack_from(b, 0)
        flags = (self.gyro_monitor.update(gx, gy, gz)._value_
                 | self.accel_monitor.update(ax, ay, az)._value_)
        self._axes.apply_scaled(gx, gy, gz, self.gyro_rad_s_per_lsb, sample.gyro_rad_s)
        self._axes.apply_scaled(ax, ay, az, self.accel_m_s2_per_lsb, sample.accel_m_s2)
        sample.temp_c = t / TEMP_LSB_PER_C + TEMP_ROOM_C
        if self.has_mag:
            flags |= self._decode_mag(b, sample)
        return flags

    def _decode_mag(self, b: bytearray, sample: ImuSample) -> int:
        """Magnetometer part of the burst into ``sample``; its SampleFlags bits as an int."""
        mx, my, mz = _LE3.unpack_from(b, 15)
        last = self._mag_last
        drdy = b[14] & 0x01
        changed = mx != last[0] or my != last[1] or mz != last[2]
        if not (drdy or (self._mag_seen and changed)):
            return _MAG_STALE
        self._mag_seen = True
        last[0], last[1], last[2] = mx, my, mz
        flags = self.mag_monitor.update(mx, my, mz)._value_
        if b[22] & 0x08:  # ST2.HOFL: |X|+|Y|+|Z| beyond the measurement range
            flags |= _MAG_SATURATED
        self._mag_axes.apply_scaled(mx, my, mz, self.mag_nt_per_lsb, sample.mag_nt)
        return flags
