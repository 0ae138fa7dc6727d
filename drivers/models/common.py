"""Base register file and conversion helpers for the device models."""

from __future__ import annotations

import math


def to_counts(value: float, counts_per_unit: float, lo: int = -32768, hi: int = 32767) -> int:
    """Quantise a physical value to a two's-complement ADC count, clipped at [lo, hi].

    Rounds to nearest (an ideal mid-tread quantiser); non-finite input clips
    to the rail of its sign (NaN reads 0, like a reset register).
    """
    x = value * counts_per_unit
    if x != x:  # NaN
        return 0
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return math.floor(x + 0.5)  # an int already


def put_le16(regs: bytearray, i: int, v: int) -> None:
    v &= 0xFFFF
    regs[i] = v & 0xFF
    regs[i + 1] = v >> 8


def put_be16(regs: bytearray, i: int, v: int) -> None:
    v &= 0xFFFF
    regs[i] = v >> 8
    regs[i + 1] = v & 0xFF


class Periodic:
    """Fires at a fixed period as model time advances (output data rate)."""

    __slots__ = ("period_s", "phase_s")

    def __init__(self) -> None:
        self.period_s = 0.0
        self.phase_s = 0.0

    def set_rate(self, hz: float) -> None:
        self.period_s = 1.0 / hz if hz > 0 else 0.0

    def advance(self, dt_s: float) -> int:
        """Advance by ``dt_s``; return how many sample instants passed."""
        if self.period_s <= 0.0:
            return 0
        self.phase_s += dt_s
        n = 0
        while self.phase_s >= self.period_s - 1e-12:
            self.phase_s -= self.period_s
            n += 1
        return n


class RegisterModel:
    """A byte-addressed register file served over I2C.

    Subclasses set reset values in :meth:`reset`, and override
    :meth:`read_reg` (side effects such as clear-on-read),
    :meth:`write_reg` (read-only registers, self-clearing bits) and
    :meth:`next_reg` (auto-increment rule) as their datasheet requires.
    """

    def __init__(self, size: int = 256):
        self.regs = bytearray(size)
        self.gyro_rad_s = [0.0, 0.0, 0.0]
        self.accel_m_s2 = [0.0, 0.0, 0.0]
        self.mag_nt = [0.0, 0.0, 0.0]
        self.temp_c = 25.0
        self.writes: list[tuple[int, int]] = []  # (reg, value) as written, for tests
        self.reset()

    def reset(self) -> None:
        for i in range(len(self.regs)):
            self.regs[i] = 0

    # --- I2C side
    def read_reg(self, reg: int) -> int:
        return self.regs[reg]

    def write_reg(self, reg: int, value: int) -> None:
        self.regs[reg] = value

    def next_reg(self, reg: int) -> int:
        return (reg + 1) % len(self.regs)

    def i2c_read(self, reg: int, out: bytearray, n: int) -> None:
        r = reg
        for i in range(n):
            out[i] = self.read_reg(r)
            r = self.next_reg(r)

    def i2c_write(self, reg: int, value: int) -> None:
        self.writes.append((reg, value))
        self.write_reg(reg, value)

    # --- physics side
    def set_truth(self, gyro_rad_s=None, accel_m_s2=None, mag_nt=None, temp_c=None,
                  latch: bool = True) -> None:
        """Set the physical inputs (chip axes, SI; temperature in deg C)."""
        # (unpacked by hand: three generator expressions per call were a tenth of the HIL
        # world's cost; the same values, and the same ValueError unless three are given)
        if gyro_rad_s is not None:
            x, y, z = gyro_rad_s
            v = self.gyro_rad_s
            v[0], v[1], v[2] = float(x), float(y), float(z)
        if accel_m_s2 is not None:
            x, y, z = accel_m_s2
            v = self.accel_m_s2
            v[0], v[1], v[2] = float(x), float(y), float(z)
        if mag_nt is not None:
            x, y, z = mag_nt
            v = self.mag_nt
            v[0], v[1], v[2] = float(x), float(y), float(z)
        if temp_c is not None:
            self.temp_c = float(temp_c)
        if latch:
            self.latch()

    def latch(self) -> None:
        """Produce one new sample of every powered sensor now."""

    def advance(self, dt_s: float) -> None:
        """Advance model time, producing samples at the configured data rates."""
