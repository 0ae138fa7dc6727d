"""Register-level model of the TDK InvenSense ICM-20948 and its AK09916.

Source: ICM-20948 datasheet DS-000189 rev 1.3 (register map, sections 7-13,
sensitivity tables 1-3) and the AK09916 section of the same document.

ICM-20948 (7-bit address 0x68 with AD0 low, 0x69 with AD0 high):

* four user banks of 128 registers, selected by REG_BANK_SEL (0x7F in every
  bank, USER_BANK in bits 5:4);
* reset values: WHO_AM_I 0xEA, PWR_MGMT_1 0x41 (asleep, auto clock),
  LP_CONFIG 0x40, GYRO_CONFIG_1 0x01, ACCEL_CONFIG 0x01, others 0;
* DEVICE_RESET (PWR_MGMT_1 bit 7) restores them and self-clears;
* while SLEEP is set, writes other than PWR_MGMT_1 and REG_BANK_SEL are
  ignored (the behaviour users report when configuring an asleep part; the
  model is strict so that a driver configuring before waking fails here);
* output registers big-endian: ACCEL_XOUT_H 0x2D .. GYRO_ZOUT_L 0x38,
  TEMP_OUT_H/L 0x39/0x3A, EXT_SLV_SENS_DATA_00.. 0x3B..;
* sensitivities: gyro 131 / 65.5 / 32.8 / 16.4 LSB/(deg/s) for FS_SEL 0..3
  (+-250..2000 deg/s); accel 16384 / 8192 / 4096 / 2048 LSB/g for +-2..16 g;
  temperature (TEMP_OUT - 0)/333.87 + 21 deg C;
* sample rates: gyro 1125 Hz / (1 + GYRO_SMPLRT_DIV), accel 1125 Hz /
  (1 + ACCEL_SMPLRT_DIV[11:0]) with the DLPF on (FCHOICE = 1; the datasheet
  rounds the base to "1.1 kHz", its tables use 1125/11 = 102.3 Hz);
  9 kHz / 4.5 kHz with FCHOICE = 0;
* INT_STATUS_1 bit 0 RAW_DATA_0_RDY_INT, cleared by reading it;
* I2C master (USER_CTRL bit 5 I2C_MST_EN): SLV0 (bank 3, 0x03..0x06) reads
  I2C_SLV0_LENG bytes from the auxiliary device at every gyro sample into
  EXT_SLV_SENS_DATA; SLV4 (0x13..0x17) performs one byte transfer when
  I2C_SLV4_EN is written and sets I2C_SLV4_DONE (bit 6) or I2C_SLV4_NACK
  (bit 4) in I2C_MST_STATUS (bank 0, 0x17, cleared on read).

AK09916 (address 0x0C on the ICM's auxiliary bus): WIA1 0x48, WIA2 0x09;
ST1 (0x10) DRDY bit 0, DOR bit 1; HXL..HZH 0x11..0x16 little-endian; ST2
(0x18) HOFL bit 3; CNTL2 (0x31) MODE 0 power-down, 1 single, 2/4/6/8
continuous 10/20/50/100 Hz; CNTL3 (0x32) SRST. 0.15 uT/LSB, output clipped
at +-32752, HOFL when |X|+|Y|+|Z| >= 4912 uT. DRDY and DOR clear when ST2 or
a data register is read. Auto-increment 00-01-02-03-10-..-18-00 and 30-32-30.

Axes: the AK09916's X is the package X, its Y and Z point opposite to the
accelerometer / gyro Y and Z (datasheet axis-orientation figure).
``set_truth`` takes the field in the package (accel/gyro) axes and rotates
it into the AK09916's axes.
"""

from __future__ import annotations

import math
import struct

from drivers.models.common import Periodic, RegisterModel, to_counts

__all__ = ["Icm20948Model", "Ak09916Model", "AK09916_ADDR"]

AK09916_ADDR = 0x0C
_G0 = 9.80665
_RAD_TO_DEG = 180.0 / math.pi

# ---------------------------------------------------------------- AK09916

_AK_WIA1, _AK_WIA2, _AK_ST1, _AK_HXL, _AK_ST2, _AK_CNTL2, _AK_CNTL3 = (
    0x00, 0x01, 0x10, 0x11, 0x18, 0x31, 0x32)
_AK_MODE_HZ = {0x02: 10.0, 0x04: 20.0, 0x06: 50.0, 0x08: 100.0}
_AK_UT_PER_LSB = 0.15
_AK_COUNTS_PER_NT = 1.0 / (1000.0 * _AK_UT_PER_LSB)
_AK_LIMIT = 32752
# three 16-bit two's-complement words: the bytes put_le16 / put_be16 write one by one
_LE3 = struct.Struct("<3h")
_BE3 = struct.Struct(">3h")
_BE1 = struct.Struct(">h")


class Ak09916Model(RegisterModel):
    """AK09916 magnetometer die (see module docstring). Truth in AK axes."""

    def __init__(self) -> None:
        self._clock = Periodic()
        super().__init__(256)

    def reset(self) -> None:
        super().reset()
        self.regs[_AK_WIA1] = 0x48
        self.regs[_AK_WIA2] = 0x09
        self._clock.set_rate(0.0)

    def next_reg(self, reg: int) -> int:
        if reg == 0x03:
            return 0x10
        if reg == 0x18:
            return 0x00
        if reg == 0x32:
            return 0x30
        return reg + 1

    def read_reg(self, reg: int) -> int:
        v = self.regs[reg]
        if _AK_HXL <= reg <= _AK_ST2:
            self.regs[_AK_ST1] = 0
        return v

    def i2c_read(self, reg: int, out: bytearray, n: int) -> None:
        """As :meth:`RegisterModel.i2c_read`; a burst inside ST1..ST2 (the SLV0 read at
        every gyro sample) is copied at once: ST1 is read before the clear a data or
        ST2 read makes, exactly as byte by byte."""
        end = reg + n
        if _AK_ST1 <= reg and end <= _AK_ST2 + 1 and 0 < n <= len(out):
            regs = self.regs
            out[:n] = regs[reg:end]
            if end > _AK_HXL:
                regs[_AK_ST1] = 0
            return
        super().i2c_read(reg, out, n)

    def write_reg(self, reg: int, value: int) -> None:
        if reg == _AK_CNTL2:
            mode = value & 0x1F
            self.regs[_AK_CNTL2] = mode
            self._clock.set_rate(_AK_MODE_HZ.get(mode, 0.0))
            if mode == 0x01:  # single measurement, then back to power-down
                self.measure()
                self.regs[_AK_CNTL2] = 0
        elif reg == _AK_CNTL3:
            if value & 0x01:
                self.reset()
        # everything else is read-only or "do not access"

    @property
    def continuous(self) -> bool:
        return self.regs[_AK_CNTL2] in _AK_MODE_HZ

    def measure(self) -> None:
        b = self.mag_nt
        k = _AK_COUNTS_PER_NT
        regs = self.regs
        _LE3.pack_into(regs, _AK_HXL, to_counts(b[0], k, -_AK_LIMIT, _AK_LIMIT),
                       to_counts(b[1], k, -_AK_LIMIT, _AK_LIMIT),
                       to_counts(b[2], k, -_AK_LIMIT, _AK_LIMIT))
        hofl = (abs(b[0]) + abs(b[1]) + abs(b[2])) / 1000.0 >= 4912.0
        regs[_AK_ST2] = 0x08 if hofl else 0x00
        dor = 0x02 if regs[_AK_ST1] & 0x01 else 0x00
        regs[_AK_ST1] = 0x01 | dor

    def latch(self) -> None:
        if self.continuous:
            self.measure()

    def advance(self, dt_s: float) -> None:
        for _ in range(self._clock.advance(dt_s)):
            self.measure()


# ---------------------------------------------------------------- ICM-20948

_BANK_SEL = 0x7F
# bank 0
_WHO_AM_I, _USER_CTRL, _LP_CONFIG, _PWR_MGMT_1, _PWR_MGMT_2 = 0x00, 0x03, 0x05, 0x06, 0x07
_I2C_MST_STATUS, _INT_STATUS_1 = 0x17, 0x1A
_ACCEL_XOUT_H, _GYRO_XOUT_H, _TEMP_OUT_H, _EXT_SLV_SENS_DATA_00 = 0x2D, 0x33, 0x39, 0x3B
# bank 2
_GYRO_SMPLRT_DIV, _GYRO_CONFIG_1, _ACCEL_SMPLRT_DIV_1, _ACCEL_SMPLRT_DIV_2, _ACCEL_CONFIG = (
    0x00, 0x01, 0x10, 0x11, 0x14)
# bank 3
_SLV0_ADDR, _SLV0_REG, _SLV0_CTRL = 0x03, 0x04, 0x05
_SLV4_ADDR, _SLV4_REG, _SLV4_CTRL, _SLV4_DO, _SLV4_DI = 0x13, 0x14, 0x15, 0x16, 0x17

_GYRO_LSB_PER_DPS = (131.0, 65.5, 32.8, 16.4)
_ACCEL_LSB_PER_G = (16384.0, 8192.0, 4096.0, 2048.0)
_TEMP_LSB_PER_C, _TEMP_ROOM_C = 333.87, 21.0


class Icm20948Model(RegisterModel):
    """ICM-20948 with an :class:`Ak09916Model` on its auxiliary I2C bus."""

    def __init__(self) -> None:
        self.banks = [bytearray(128) for _ in range(4)]
        self.bank = 0
        self.ak = Ak09916Model()
        self.aux = {AK09916_ADDR: self.ak}
        self._gclock = Periodic()
        self._aclock = Periodic()
        self._aux_buf = bytearray(16)
        super().__init__(0)

    # --- register file
    def reset(self) -> None:
        for b in self.banks:
            for i in range(128):
                b[i] = 0
        self.bank = 0
        b0, b2 = self.banks[0], self.banks[2]
        b0[_WHO_AM_I] = 0xEA
        b0[_LP_CONFIG] = 0x40
        b0[_PWR_MGMT_1] = 0x41
        b2[_GYRO_CONFIG_1] = 0x01
        b2[_ACCEL_CONFIG] = 0x01
        self._update_rates()

    def reg(self, bank: int, reg: int) -> int:
        """Register value (test / HIL inspection, no side effects)."""
        return self.banks[bank][reg]

    def next_reg(self, reg: int) -> int:
        return (reg + 1) & 0x7F

    def i2c_read(self, reg: int, out: bytearray, n: int) -> None:
        """As :meth:`RegisterModel.i2c_read`; a burst that touches no register with a
        read side effect (REG_BANK_SEL, and in bank 0 I2C_MST_STATUS and INT_STATUS_1,
        cleared on read) and does not wrap is copied at once (the output registers)."""
        r = reg & 0x7F
        end = r + n
        if (end <= _BANK_SEL and 0 < n <= len(out)
                and (self.bank or r > _INT_STATUS_1 or end <= _I2C_MST_STATUS)):
            out[:n] = self.banks[self.bank][r:end]
            return
        super().i2c_read(reg, out, n)

    def read_reg(self, reg: int) -> int:
        reg &= 0x7F
        if reg == _BANK_SEL:
            return self.bank << 4
        b = self.banks[self.bank]
        v = b[reg]
        if self.bank == 0 and reg in (_INT_STATUS_1, _I2C_MST_STATUS):
            b[reg] = 0
        return v

    @property
    def asleep(self) -> bool:
        return bool(self.banks[0][_PWR_MGMT_1] & 0x40)

    def write_reg(self, reg: int, value: int) -> None:
        reg &= 0x7F
        if reg == _BANK_SEL:
            self.bank = (value >> 4) & 0x03
            return
        bank = self.bank
        if bank == 0 and reg == _PWR_MGMT_1:
            if value & 0x80:
                self.reset()
                return
            self.banks[0][_PWR_MGMT_1] = value & 0x7F
            return
        if self.asleep:
            return
        if bank == 0 and reg in (_WHO_AM_I, _I2C_MST_STATUS, _INT_STATUS_1) or (
                bank == 0 and _ACCEL_XOUT_H <= reg <= 0x52):
            return  # read-only
        if bank == 0 and reg == _USER_CTRL:
            value &= ~0x02  # I2C_MST_RST self-clears
        self.banks[bank][reg] = value
        if bank == 2:
            self._update_rates()
        if bank == 3 and reg == _SLV4_CTRL and value & 0x80:
            self._slv4_transfer()

    def _update_rates(self) -> None:
        b2 = self.banks[2]
        g = 1125.0 / (1 + b2[_GYRO_SMPLRT_DIV]) if b2[_GYRO_CONFIG_1] & 1 else 9000.0
        div_a = ((b2[_ACCEL_SMPLRT_DIV_1] & 0x0F) << 8) | b2[_ACCEL_SMPLRT_DIV_2]
        a = 1125.0 / (1 + div_a) if b2[_ACCEL_CONFIG] & 1 else 4500.0
        self._gclock.set_rate(g)
        self._aclock.set_rate(a)

    @property
    def gyro_odr_hz(self) -> float:
        return 1.0 / self._gclock.period_s

    @property
    def accel_odr_hz(self) -> float:
        return 1.0 / self._aclock.period_s

    # --- auxiliary I2C master
    @property
    def _master_on(self) -> bool:
        return bool(self.banks[0][_USER_CTRL] & 0x20) and not self.asleep

    def _slv4_transfer(self) -> None:
        b3 = self.banks[3]
        b3[_SLV4_CTRL] &= 0x7F  # I2C_SLV4_EN clears when the transfer is done
        if not self._master_on:
            return  # master off: no transfer, no DONE
        addr = b3[_SLV4_ADDR] & 0x7F
        dev = self.aux.get(addr)
        status = 0x40  # I2C_SLV4_DONE
        if dev is None:
            status |= 0x10  # I2C_SLV4_NACK
        elif b3[_SLV4_ADDR] & 0x80:
            dev.i2c_read(b3[_SLV4_REG], self._aux_buf, 1)
            b3[_SLV4_DI] = self._aux_buf[0]
        else:
            dev.i2c_write(b3[_SLV4_REG], b3[_SLV4_DO])
        self.banks[0][_I2C_MST_STATUS] |= status

    def _slv0_read(self) -> None:
        b3 = self.banks[3]
        ctrl = b3[_SLV0_CTRL]
        b0 = self.banks[0]  # _master_on, inlined: this runs at every gyro sample
        if not (ctrl & 0x80 and b3[_SLV0_ADDR] & 0x80 and b0[_USER_CTRL] & 0x20
                and not b0[_PWR_MGMT_1] & 0x40):
            return
        n = ctrl & 0x0F
        dev = self.aux.get(b3[_SLV0_ADDR] & 0x7F)
        if dev is None:
            b0[_I2C_MST_STATUS] |= 0x01  # I2C_SLV0_NACK
            return
        dev.i2c_read(b3[_SLV0_REG], self._aux_buf, n)
        b0[_EXT_SLV_SENS_DATA_00:_EXT_SLV_SENS_DATA_00 + n] = self._aux_buf[:n]

    # --- physics
    def set_truth(self, gyro_rad_s=None, accel_m_s2=None, mag_nt=None, temp_c=None,
                  latch: bool = True) -> None:
        """Truth in the package (accel / gyro) axes; the field goes to the AK09916 rotated."""
        if mag_nt is not None:  # the AK09916's Y and Z point the other way
            x, y, z = mag_nt
            v = self.ak.mag_nt
            v[0], v[1], v[2] = float(x), -float(y), -float(z)
        super().set_truth(gyro_rad_s, accel_m_s2, mag_nt, temp_c, latch=latch)

    def _latch_accel(self) -> None:
        b0 = self.banks[0]
        if b0[_PWR_MGMT_1] & 0x40 or b0[_PWR_MGMT_2] & 0x38:  # asleep, or accel axes off
            return
        k = _ACCEL_LSB_PER_G[(self.banks[2][_ACCEL_CONFIG] >> 1) & 3] / _G0
        a = self.accel_m_s2
        _BE3.pack_into(b0, _ACCEL_XOUT_H, to_counts(a[0], k), to_counts(a[1], k),
                       to_counts(a[2], k))
        b0[_INT_STATUS_1] |= 0x01

    def _latch_gyro(self) -> None:
        b0 = self.banks[0]
        if b0[_PWR_MGMT_1] & 0x40 or b0[_PWR_MGMT_2] & 0x07:  # asleep, or gyro axes off
            return
        k = _GYRO_LSB_PER_DPS[(self.banks[2][_GYRO_CONFIG_1] >> 1) & 3] * _RAD_TO_DEG
        g = self.gyro_rad_s
        _BE3.pack_into(b0, _GYRO_XOUT_H, to_counts(g[0], k), to_counts(g[1], k),
                       to_counts(g[2], k))
        if not b0[_PWR_MGMT_1] & 0x08:  # TEMP_DIS
            _BE1.pack_into(b0, _TEMP_OUT_H, to_counts(self.temp_c - _TEMP_ROOM_C, _TEMP_LSB_PER_C))
        b0[_INT_STATUS_1] |= 0x01
        self._slv0_read()

    def latch(self) -> None:
        self.ak.latch()
        self._latch_accel()
        self._latch_gyro()

    def advance(self, dt_s: float) -> None:
        self.ak.advance(dt_s)
        for _ in range(self._aclock.advance(dt_s)):
            self._latch_accel()
        for _ in range(self._gclock.advance(dt_s)):
            self._latch_gyro()
