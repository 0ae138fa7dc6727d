"""ICM-20948 + AK09916 driver against its register-level model.

Independent reference: the tables below are transcribed in this test from
the ICM-20948 datasheet DS-000189 rev 1.3 (GYRO_CONFIG_1 / ACCEL_CONFIG
register descriptions, tables 1-3, sample-rate formula, AK09916 register
descriptions), not imported from the driver or the model. Physical
constants: standard gravity 9.80665 m/s^2; 1 uT = 1000 nT.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.i2c import EmulatedI2cBus, FaultPlan, RetryingBus, RetryPolicy
from drivers.icm20948 import Icm20948
from drivers.imu_common import IdentityError
from drivers.models.icm20948_model import Icm20948Model
from drivers.types import ImuSample, SampleFlags, Status
from flight.config import ConfigError
from tests.alloc import measure

G0 = 9.80665
ADDR = 0x69
# full scale -> (FS_SEL code, sensitivity)
GYRO_FS = {250: (0, 131.0), 500: (1, 65.5), 1000: (2, 32.8), 2000: (3, 16.4)}  # LSB/(deg/s)
ACCEL_FS = {2: (0, 16384.0), 4: (1, 8192.0), 8: (2, 4096.0), 16: (3, 2048.0)}  # LSB/g
# DLPFCFG -> 3-dB bandwidth (Hz), FCHOICE = 1
GYRO_DLPF = {0: 196.6, 1: 151.8, 2: 119.5, 3: 51.2, 4: 23.9, 5: 11.6, 6: 5.7, 7: 361.4}
ACCEL_DLPF = {1: 246.0, 2: 111.4, 3: 50.4, 4: 23.9, 5: 11.5, 6: 5.7, 7: 473.0}
AK_MODE = {10.0: 0b00010, 20.0: 0b00100, 50.0: 0b00110, 100.0: 0b01000}  # continuous modes 1-4
AK_UT_PER_LSB = 0.15
TEMP_SENS, TEMP_OFFSET_C = 333.87, 21.0


def make(config=None, faults=None, attempts=3, model=None):
    model = model or Icm20948Model()
    raw = EmulatedI2cBus({ADDR: model}, faults=faults)
    bus = RetryingBus(raw, RetryPolicy(attempts))
    drv = Icm20948(bus, config or {}, sleep=lambda s: None)
    return drv, model, bus


def started(config=None):
    drv, model, bus = make(config)
    assert drv.start() == Status.OK
    return drv, model


def be16(model, bank, reg):
    v = (model.reg(bank, reg) << 8) | model.reg(bank, reg + 1)
    return v - 65536 if v >= 32768 else v


def le16(regs, i):
    v = regs[i] | (regs[i + 1] << 8)
    return v - 65536 if v >= 32768 else v


# ---------------------------------------------------------------- reset values


def test_model_reset_values_match_datasheet():
    m = Icm20948Model()
    assert m.reg(0, 0x00) == 0xEA  # WHO_AM_I
    assert m.reg(0, 0x06) == 0x41  # PWR_MGMT_1: SLEEP, CLKSEL = 1
    assert m.reg(0, 0x05) == 0x40  # LP_CONFIG: I2C_MST_CYCLE
    assert m.reg(2, 0x01) == 0x01 and m.reg(2, 0x14) == 0x01  # FCHOICE = 1
    assert m.ak.regs[0x00] == 0x48 and m.ak.regs[0x01] == 0x09  # WIA1, WIA2
    out = bytearray(1)
    m.i2c_write(0x7F, 0x20)  # bank 2
    m.i2c_read(0x7F, out, 1)
    assert out[0] == 0x20


def test_model_ignores_config_writes_while_asleep():
    m = Icm20948Model()
    m.i2c_write(0x7F, 0x20)
    m.i2c_write(0x01, 0x07)  # GYRO_CONFIG_1 while asleep
    assert m.reg(2, 0x01) == 0x01


# ---------------------------------------------------------------- configuration registers


@settings(max_examples=40, deadline=None)
@given(gfs=st.sampled_from(sorted(GYRO_FS)), afs=st.sampled_from(sorted(ACCEL_FS)),
       gdlpf=st.sampled_from(sorted(GYRO_DLPF)), adlpf=st.sampled_from(sorted(ACCEL_DLPF)),
       div=st.integers(0, 255), mag=st.sampled_from(sorted(AK_MODE)))
def test_configuration_registers_as_datasheet_requires(gfs, afs, gdlpf, adlpf, div, mag):
    odr = 1125.0 / (1 + div)  # datasheet: ODR = 1.125 kHz / (1 + SMPLRT_DIV) with the DLPF on
    cfg = {"odr_hz": odr, "gyro_fs_dps": gfs, "accel_fs_g": afs,
           "gyro_dlpf_hz": GYRO_DLPF[gdlpf], "accel_dlpf_hz": ACCEL_DLPF[adlpf], "mag_odr_hz": mag}
    drv, m = started(cfg)
    # bank 0
    assert m.reg(0, 0x06) == 0b0000_0001  # PWR_MGMT_1: awake, CLKSEL = 1 (auto PLL)
    assert m.reg(0, 0x07) == 0x00  # PWR_MGMT_2: every accel and gyro axis on
    assert m.reg(0, 0x05) == 0x00  # LP_CONFIG: no duty cycling
    assert m.reg(0, 0x03) == 0b0010_0000  # USER_CTRL: I2C_MST_EN
    # bank 2: GYRO_CONFIG_1 = DLPFCFG[5:3] | FS_SEL[2:1] | FCHOICE[0]
    assert m.reg(2, 0x00) == div
    assert m.reg(2, 0x01) == (gdlpf << 3) | (GYRO_FS[gfs][0] << 1) | 1
    assert m.reg(2, 0x10) == div >> 8 and m.reg(2, 0x11) == div & 0xFF
    assert m.reg(2, 0x14) == (adlpf << 3) | (ACCEL_FS[afs][0] << 1) | 1
    assert m.reg(2, 0x09) == 0x01  # ODR_ALIGN_EN
    # bank 3: master stop-between-reads + 345.6 kHz clock, SLV0 reads AK09916 ST1..ST2
    assert m.reg(3, 0x01) == 0b0001_0111
    assert m.reg(3, 0x03) == 0x80 | 0x0C and m.reg(3, 0x04) == 0x10
    assert m.reg(3, 0x05) == 0x80 | 9
    assert m.ak.regs[0x31] == AK_MODE[mag]
    assert m.bank == 0  # the cyclic reads need bank 0
    assert m.gyro_odr_hz == pytest.approx(odr) and m.accel_odr_hz == pytest.approx(odr)
    assert drv.odr_hz == pytest.approx(odr)


def test_mag_disabled_leaves_master_off():
    drv, m = started({"mag_enabled": False})
    assert m.reg(0, 0x03) == 0x00 and m.reg(3, 0x05) == 0x00 and m.ak.regs[0x31] == 0


@pytest.mark.parametrize("key, value", [("gyro_fs_dps", 300), ("accel_dlpf_hz", 50.0),
                                        ("odr_hz", 800.0), ("address", 0x6A), ("axes", ["+x", "+x", "+z"]),
                                        ("mag_odr_hz", 8.0), ("gyro_fs", 250)])
def test_bad_config_is_a_clear_error(key, value):
    with pytest.raises(ConfigError, match=key):
        Icm20948(EmulatedI2cBus(), {key: value})


# ---------------------------------------------------------------- scaling


vec = st.lists(st.floats(-0.98, 0.98), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(gfs=st.sampled_from(sorted(GYRO_FS)), afs=st.sampled_from(sorted(ACCEL_FS)),
       g=vec, a=vec, b=st.lists(st.floats(-1e5, 1e5), min_size=3, max_size=3),
       temp=st.floats(-40.0, 85.0))
def test_scaling_exact_within_one_lsb(gfs, afs, g, a, b, temp):
    drv, m = started({"gyro_fs_dps": gfs, "accel_fs_g": afs})
    gyro = [x * gfs * math.pi / 180 for x in g]
    accel = [x * afs * G0 for x in a]
    m.set_truth(gyro, accel, b, temp)
    s = ImuSample()
    assert drv.read(s) == Status.OK and s.status == Status.OK
    g_sens = GYRO_FS[gfs][1] * 180 / math.pi  # LSB per rad/s
    a_sens = ACCEL_FS[afs][1] / G0  # LSB per m/s^2
    # the model's registers hold the datasheet counts (big-endian) ...
    for i in range(3):
        assert abs(be16(m, 0, 0x33 + 2 * i) - gyro[i] * g_sens) <= 0.5 + 1e-9
        assert abs(be16(m, 0, 0x2D + 2 * i) - accel[i] * a_sens) <= 0.5 + 1e-9
    # ... and the AK09916's in its own axes (x, -y, -z), little-endian, 0.15 uT/LSB
    for i, sign in enumerate((1, -1, -1)):
        assert abs(le16(m.ak.regs, 0x11 + 2 * i) - sign * b[i] / 1000 / AK_UT_PER_LSB) <= 0.5 + 1e-9
    # ... and the driver returns SI within one LSB
    np.testing.assert_allclose(s.gyro_rad_s, gyro, rtol=0, atol=1 / g_sens)
    np.testing.assert_allclose(s.accel_m_s2, accel, rtol=0, atol=1 / a_sens)
    np.testing.assert_allclose(s.mag_nt, b, rtol=0, atol=AK_UT_PER_LSB * 1000)
    assert abs(s.temp_c - temp) <= 1 / TEMP_SENS
    assert s.has_mag and s.flags == SampleFlags.NONE


def test_axis_map_to_case_frame():
    drv, m = started({"axes": ["+y", "-x", "+z"]})
    m.set_truth([0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [1000.0, 2000.0, 3000.0], 25.0)
    s = ImuSample()
    assert drv.read(s) == Status.OK
    np.testing.assert_allclose(s.gyro_rad_s, [0.2, -0.1, 0.3], atol=2e-4)
    np.testing.assert_allclose(s.accel_m_s2, [2.0, -1.0, 3.0], atol=2e-3)
    np.testing.assert_allclose(s.mag_nt, [2000.0, -1000.0, 3000.0], atol=150.0)


# ---------------------------------------------------------------- data ready, stale magnetometer


def test_data_ready_handling():
    drv, m = started()
    s = ImuSample()
    assert drv.read(s) == Status.NOT_READY  # nothing sampled since reset
    m.set_truth([0, 0, 0.1], [0, 0, G0], [20000, 0, 40000], 20.0)
    assert drv.read(s) == Status.OK
    assert drv.read(s) == Status.NOT_READY and s.status == Status.NOT_READY
    np.testing.assert_allclose(s.accel_m_s2, [0, 0, G0], atol=2e-3)  # sample kept


def test_mag_stale_between_ak09916_measurements():
    drv, m = started({"odr_hz": 100.0, "mag_odr_hz": 10.0})
    s = ImuSample()
    dt = 1.0 / drv.odr_hz
    n_ok = n_new = 0
    for k in range(int(round(drv.odr_hz))):  # one second
        m.set_truth([0.01, 0, 0], [0, 0, G0], [20000 + 10 * k, 100 * k, 40000], 20.0, latch=False)
        m.advance(dt)
        if drv.read(s) == Status.OK:
            n_ok += 1
            n_new += not s.flags & SampleFlags.MAG_STALE
    assert n_ok == int(round(drv.odr_hz))
    assert 9 <= n_new <= 11  # the AK09916 measures at 10 Hz


# ---------------------------------------------------------------- saturation, stuck


def test_saturation_flags():
    drv, m = started({"gyro_fs_dps": 250, "accel_fs_g": 2})
    s = ImuSample()
    m.set_truth([0.99 * 250 * math.pi / 180, 0, 0], [0, 0.99 * 2 * G0, 0], [50000, 0, 0], 20.0)
    assert drv.read(s) == Status.OK and s.flags == SampleFlags.NONE
    m.set_truth([0, -300 * math.pi / 180, 0], [0, 0, 2.5 * G0], [50000, 0, 0], 20.0)
    assert drv.read(s) == Status.OK
    assert s.flags & SampleFlags.GYRO_SATURATED and s.flags & SampleFlags.ACCEL_SATURATED
    assert not s.flags & SampleFlags.MAG_SATURATED
    # AK09916 overflow: |X|+|Y|+|Z| >= 4912 uT sets ST2.HOFL
    m.set_truth([0, 0, 0], [0, 0, G0], [3.0e6, 2.0e6, 0.0], 20.0)
    assert drv.read(s) == Status.OK and s.flags == SampleFlags.MAG_SATURATED


def test_stuck_detection_after_n_identical_samples():
    drv, m = started({"stuck_count": 5})
    s = ImuSample()
    for k in range(1, 8):
        m.set_truth([0.1, 0.2, 0.3], [0, 0, G0], [20000, 0, 40000], 20.0)
        assert drv.read(s) == Status.OK
        stuck = SampleFlags.GYRO_STUCK | SampleFlags.ACCEL_STUCK | SampleFlags.MAG_STUCK
        assert (s.flags & stuck == stuck) == (k >= 5), k
    m.set_truth([0.1, 0.2, 0.31], [0, 0.01, G0], [20100, 0, 40000], 20.0)
    assert drv.read(s) == Status.OK and s.flags == SampleFlags.NONE


# ---------------------------------------------------------------- identity


def test_identity_mismatch_names_expected_and_found():
    m = Icm20948Model()
    m.banks[0][0x00] = 0x71  # an MPU-9250 answers 0x71 at WHO_AM_I
    drv, _, _ = make(model=m)
    with pytest.raises(IdentityError) as exc:
        drv.start()
    msg = str(exc.value)
    assert "ICM-20948" in msg and "0x69" in msg and "0xea" in msg.lower() and "0x71" in msg
    assert (exc.value.expected, exc.value.found) == (0xEA, 0x71)


def test_ak09916_identity_mismatch():
    m = Icm20948Model()
    ak_reset = m.ak.reset

    def wrong_die():
        ak_reset()
        m.ak.regs[0x01] = 0x05

    m.ak.reset = wrong_die
    m.ak.reset()
    drv, _, _ = make(model=m)
    with pytest.raises(IdentityError, match=r"AK09916.*0x09.*"):
        drv.start()


def test_absent_device_is_a_status_not_an_exception():
    drv = Icm20948(RetryingBus(EmulatedI2cBus()), {}, sleep=lambda s: None)
    assert drv.start() == Status.NACK
    s = ImuSample()
    assert drv.read(s) == Status.BUS_ERROR  # not started


def test_mag_missing_on_aux_bus_is_nack():
    m = Icm20948Model()
    m.aux.clear()
    drv, _, _ = make(model=m)
    assert drv.start() == Status.NACK


# ---------------------------------------------------------------- faults


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), rate=st.floats(0.0, 0.4), attempts=st.integers(1, 4))
def test_random_nack_timeout_never_crash_and_good_samples_are_right(seed, rate, attempts):
    drv, m, bus = make(faults=FaultPlan(rate=rate, seed=seed), attempts=attempts)
    st0 = drv.start()
    assert st0 in (Status.OK, Status.NACK, Status.TIMEOUT, Status.BAD_DATA)
    if st0 != Status.OK:
        return
    s = ImuSample()
    for k in range(20):
        gyro = [0.01 * k, -0.02, 0.5]
        m.set_truth(gyro, [0.1, 0.2, G0], [20000 + 300 * k, -3000, 41000], 22.0)
        r = drv.read(s)
        assert r in (Status.OK, Status.NACK, Status.TIMEOUT, Status.NOT_READY)
        assert s.status == r
        if r == Status.OK:
            np.testing.assert_allclose(s.gyro_rad_s, gyro, atol=1 / (65.5 * 180 / math.pi))
            if not s.flags & SampleFlags.MAG_STALE:
                np.testing.assert_allclose(s.mag_nt, [20000 + 300 * k, -3000, 41000], atol=150)
        elif r != Status.NOT_READY:
            assert s.flags & SampleFlags.GYRO_INVALID and s.flags & SampleFlags.ACCEL_INVALID
    p = bus.policy
    assert p.failures <= p.transactions and p.retries <= p.transactions * (attempts - 1)


def test_injected_fault_is_retried_transparently():
    drv, m, bus = make()
    assert drv.start() == Status.OK
    raw = bus.bus
    raw.faults = FaultPlan(at={raw.n_transactions: Status.NACK, raw.n_transactions + 2: Status.TIMEOUT})
    m.set_truth([0.1, 0, 0], [0, 0, G0], [1000, 0, 0], 20.0)
    s = ImuSample()
    assert drv.read(s) == Status.OK
    assert bus.policy.recovered == 2 and bus.policy.failures == 0


# ---------------------------------------------------------------- allocation


def test_read_path_allocation_free():
    drv, m = started()
    m.set_truth([0.1, 0.2, 0.3], [0.1, 0.2, G0], [20000, 1000, 40000], 20.0)
    s = ImuSample()

    def cycle():
        m.banks[0][0x1A] = 0x01  # a new sample is ready (set as the chip would)
        drv.read(s)

    # net: nothing retained per cycle (no growing buffers, lists, caches).
    # peak: the transient Python scalars of decoding one burst (7 int16
    # counts, the unpack tuple, a few floats; about 0.9 KB measured), no arrays.
    measure(cycle, 200)  # warm caches
    net, peak = measure(cycle, 2000)
    assert net <= 64 and peak <= 1536, (net, peak)
    net, peak = measure(lambda: drv.read(s), 2000)  # NOT_READY path
    assert net <= 64 and peak <= 512, (net, peak)


# ------------------------------------------- the compiled decode against the Python one (issue 25)

class _BurstBus:
    """A bus that answers INT_STATUS_1 with data ready and the burst with given bytes."""

    def __init__(self):
        self.burst = bytes(23)

    def read_block(self, addr, reg, n, out):
        if n == 1:
            out[0] = 0x01
        else:
            out[:n] = self.burst[:n]
        return Status.OK


def _burst_stream(rng, n):
    """Random bursts with runs of repeats (stuck), rails (saturation), DRDY and HOFL."""
    out, prev = [], None
    for _ in range(n):
        r = rng.random()
        if prev is not None and r < 0.3:
            b = bytearray(prev)  # the same vectors again (stuck runs)
            b[14] = int(rng.integers(2))  # ST1.DRDY either way
        else:
            b = bytearray(rng.integers(0, 256, 23, dtype=np.uint8).tobytes())
            if r < 0.45:  # a rail: +-32767 / -32768 on some axis
                k = int(rng.integers(7)) * 2
                b[k:k + 2] = (32767 if rng.random() < 0.5 else -32768).to_bytes(2, "big",
                                                                             signed=True)
            b[14] &= 0x01 if rng.random() < 0.5 else 0x00
            b[22] = 0x08 if rng.random() < 0.1 else 0x00
        out.append(bytes(b))
        prev = b
    return out


@pytest.mark.parametrize("config", [{}, {"axes": ["+y", "-x", "+z"], "stuck_count": 3},
                                    {"mag_enabled": False, "stuck_count": 2},
                                    {"gyro_fs_dps": 2000, "accel_fs_g": 16, "stuck_count": 0}])
def test_compiled_decode_gives_the_python_decode_samples_flags_and_monitors(config):
    import drivers.icm20948 as mod

    if mod._decode_c is None:
        pytest.skip("drivers._imu_core not built")
    rng = np.random.default_rng(len(str(config)))
    drivers, samples = [], []
    for compiled in (True, False):
        bus = _BurstBus()
        drv = Icm20948(bus, config, sleep=lambda s: None, clock=lambda: 1.5)
        if not compiled:
            drv.decode_c = None
        drv.started = True
        drivers.append((drv, bus))
        samples.append(ImuSample())
    seen_flags = 0
    for burst in _burst_stream(rng, 400):
        got = []
        for (drv, bus), s in zip(drivers, samples, strict=True):
            bus.burst = burst
            st = drv.read(s)
            got.append((st, int(s.flags), s.has_mag, s.temp_c, s.gyro_rad_s.tobytes(),
                        s.accel_m_s2.tobytes(), s.mag_nt.tobytes(), drv._mag_seen,
                        tuple(drv._mag_last)))
        assert got[0] == got[1]
        seen_flags |= got[0][1]
    for name in ("gyro_monitor", "accel_monitor", "mag_monitor"):
        a, b = (getattr(d, name) for d, _ in drivers)
        assert (a.saturated_total, a.stuck_total, a._repeats, a._last) == \
            (b.saturated_total, b.stuck_total, b._repeats, b._last)
    # the stream exercised saturation and (with a stuck count) stuck runs and a stale field
    assert seen_flags & int(SampleFlags.GYRO_SATURATED | SampleFlags.ACCEL_SATURATED)
    if config.get("stuck_count", 50) and config.get("stuck_count", 50) <= 3:
        assert seen_flags & int(SampleFlags.GYRO_STUCK)
    if config.get("mag_enabled", True):
        assert seen_flags & int(SampleFlags.MAG_STALE)


def test_compiled_decode_of_known_bytes_matches_the_datasheet_scaling():
    import drivers.icm20948 as mod

    if mod._decode_c is None:
        pytest.skip("drivers._imu_core not built")
    bus = _BurstBus()
    drv = Icm20948(bus, {}, sleep=lambda s: None)  # 500 dps, 4 g: 65.5 LSB/dps, 8192 LSB/g
    drv.started = True
    b = bytearray(23)
    b[0:14] = b"".join(v.to_bytes(2, "big", signed=True) for v in (8192, -4096, 0, 655, 0,
                                                                   -131, 3339))
    b[14] = 0x01
    b[15:21] = b"".join(v.to_bytes(2, "little", signed=True) for v in (100, -200, 300))
    bus.burst = bytes(b)
    s = ImuSample()
    assert drv.read(s) == Status.OK
    assert s.accel_m_s2 == pytest.approx([G0, -G0 / 2, 0.0], rel=1e-12)
    assert s.gyro_rad_s == pytest.approx([math.radians(10.0), 0.0, -math.radians(2.0)],
                                         rel=1e-12)
    assert s.temp_c == pytest.approx(3339 / TEMP_SENS + TEMP_OFFSET_C, rel=1e-12)
    # AK09916 axes (x, -y, -z) into the package frame, 0.15 uT/LSB
    assert s.mag_nt == pytest.approx([100 * AK_UT_PER_LSB * 1000, 200 * AK_UT_PER_LSB * 1000,
                                      -300 * AK_UT_PER_LSB * 1000], rel=1e-12)
    assert s.has_mag and int(s.flags) == 0
