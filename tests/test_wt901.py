"""WT901 serial IMU: framing, checksum, scaling, assembly, commands, device model.

References are the WitMotion WT901 datasheet (v20-0702, sections 5.1-5.2)
formulas, evaluated here from raw integers the test itself packs with
``struct`` - never the driver's own output.
"""

import math
import os
import struct
import time
import tty

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from drivers import wt901
from drivers.models.wt901_model import Wt901Model
from drivers.serial_link import SerialLink
from drivers.types import ImuSample, SampleFlags, Status
from flight.config import ConfigError
from tests.alloc import measure

G0 = 9.80665
int16 = st.integers(-32768, 32767)


def pkt(ptype, words):
    """Independent packet builder: datasheet 5.1 layout, SUM = low byte of the first 10."""
    body = struct.pack("<BB4h", 0x55, ptype, *words)
    return body + bytes([sum(body) & 0xFF])


def group(acc, gyr, mag, temp=2500):
    return pkt(0x51, (*acc, temp)) + pkt(0x52, (*gyr, 330)) + pkt(0x54, (*mag, temp))


class Recorder(wt901.Wt901Decoder):
    """Decoder that also records every frame it accepted (test seam)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.got = []

    def _frame(self, t, p):
        self.got.append(bytes(self._buf[p - 2:p + 9]))
        super()._frame(t, p)


def drain(dec):
    out = []
    while True:
        s = ImuSample()
        if dec.pop(s) == Status.NOT_READY:
            return out
        out.append(s)


# ---------------------------------------------------------------- scaling


@given(acc=st.tuples(int16, int16, int16), gyr=st.tuples(int16, int16, int16),
       mag=st.tuples(int16, int16, int16), temp=int16,
       mag_lsb=st.floats(1.0, 1000.0), g=st.floats(9.7, 9.9))
def test_scaling_matches_datasheet_formulas(acc, gyr, mag, temp, mag_lsb, g):
    """REQ-WT-SCALE: a = raw/32768*16 g, w = raw/32768*2000 deg/s, T = raw/100, H = raw*LSB."""
    dec = wt901.Wt901Decoder(g_m_s2=g, mag_nt_per_lsb=mag_lsb, accel_stuck_samples=0)
    assert dec.feed(group(acc, gyr, mag, temp)) == 1
    (s,) = drain(dec)
    for k in range(3):
        assert math.isclose(s.accel_m_s2[k], acc[k] / 32768 * 16 * g, rel_tol=1e-15, abs_tol=0)
        assert math.isclose(s.gyro_rad_s[k], math.radians(gyr[k] / 32768 * 2000),
                            rel_tol=1e-15, abs_tol=0)
        assert math.isclose(s.mag_nt[k], mag[k] * mag_lsb, rel_tol=1e-15, abs_tol=0)
    assert math.isclose(s.temp_c, temp / 100, rel_tol=1e-15)
    # saturated: at the int16 rail, |raw| >= 32767
    assert bool(s.flags & SampleFlags.ACCEL_SATURATED) == any(abs(v) >= 32767 for v in acc)
    assert bool(s.flags & SampleFlags.GYRO_SATURATED) == any(abs(v) >= 32767 for v in gyr)
    assert bool(s.flags & SampleFlags.MAG_SATURATED) == any(abs(v) >= 32767 for v in mag)
    assert s.status == Status.OK and s.has_mag


def test_angle_quaternion_time_packets():
    """REQ-WT-AUX: angle raw/32768*180 deg, quaternion raw/32768, time bytes + uint16 ms."""
    dec = wt901.Wt901Decoder()
    dec.feed(pkt(0x53, (16384, -8192, 32767, 0x4E1)) + pkt(0x59, (32767, -16384, 0, 8192)))
    t = bytes((0x55, 0x50, 25, 6, 30, 23, 59, 58)) + struct.pack("<H", 999)
    dec.feed(t + bytes([sum(t) & 0xFF]))
    assert dec.euler_rad == pytest.approx([math.radians(90.0), math.radians(-45.0),
                                           math.radians(32767 / 32768 * 180)], rel=1e-15)
    assert dec.quat_device == pytest.approx([32767 / 32768, -0.5, 0.0, 0.25], rel=1e-15)
    assert dec.device_time == [25, 6, 30, 23, 59, 58, 999]
    assert dec.pending == 0


# ---------------------------------------------------------------- framing


def test_checksum_rejection_is_counted_and_resyncs():
    """REQ-WT-SUM: a packet with a wrong SUM is dropped and counted; the next is decoded."""
    good = group((1, 2, 3), (4, 5, 6), (7, 8, 9))
    bad = bytearray(good[:11])
    bad[10] ^= 0x01
    dec = Recorder()
    dec.feed(b"\x00\x12\x55\x55\xff" + bytes(bad) + good)
    assert dec.checksum_errors >= 1
    assert dec.got == [good[0:11], good[11:22], good[22:33]]
    assert dec.samples == 1


def test_garbage_then_packets():
    dec = Recorder()
    noise = bytes(range(256)) * 2
    g = group((100, -100, 2048), (0, 1, -1), (300, 200, -100))
    dec.feed(noise + g + noise + g)
    assert dec.got.count(g[0:11]) == 2 and dec.samples == 2


# noise that by itself cannot contain a header byte
_noise_bytes = st.binary(max_size=30).map(lambda b: bytes(x for x in b if x != 0x55))


@st.composite
def _packet(draw):
    t = draw(st.sampled_from([0x50, 0x51, 0x52, 0x53, 0x54, 0x59, 0x56]))
    return pkt(t, draw(st.tuples(int16, int16, int16, int16)))


@st.composite
def _noise(draw):
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return draw(_noise_bytes)
    p = bytearray(draw(_packet()))
    if kind == 1:  # truncated packet
        return bytes(p[:draw(st.integers(1, 10))])
    k = draw(st.integers(1, 10))  # corrupted: one byte changed, header kept
    p[k] = (p[k] + draw(st.integers(1, 255))) & 0xFF
    return bytes(p)


def _false_frames(stream, starts):
    """Independent oracle: positions where noise alone forms a frame that passes SUM."""
    bad = []
    for i in range(len(stream) - 10):
        if i in starts or stream[i] != 0x55 or not 0x50 <= stream[i + 1] <= 0x5A:
            continue
        if sum(stream[i:i + 10]) & 0xFF == stream[i + 10]:
            bad.append(i)
    return bad


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(items=st.lists(st.tuples(_noise(), _packet()), max_size=12), tail=_noise(),
       chunk=st.integers(1, 40))
def test_every_valid_packet_recovered_from_noisy_stream(items, tail, chunk):
    """REQ-WT-RESYNC: noise, truncated and corrupted packets never hide a valid packet.

    Excluded by ``assume``: streams where the noise itself happens to form a
    frame passing the 8-bit SUM (the protocol cannot tell those apart).
    """
    stream = bytearray()
    starts, packets = set(), []
    for noise, p in items:
        stream += noise
        starts.add(len(stream))
        packets.append(p)
        stream += p
    stream += tail
    assume(not _false_frames(stream, starts))
    dec = Recorder(queue_len=64)
    for i in range(0, len(stream), chunk):
        dec.feed(stream[i:i + chunk])
    assert dec.got == packets
    assert dec.frames_ok == len(packets)


def test_split_at_every_byte_boundary():
    """REQ-WT-CHUNK: the same packets whatever the chunking (every 2-way split, byte-wise)."""
    g1 = group((1, -2, 3), (-4, 5, -6), (7, -8, 9))
    g2 = group((-1000, 2000, 16384), (32767, -32768, 0), (0x55, 0x5555, -0x55))
    stream = b"\x55\x51\x00" + g1 + b"\xaa\x55" + g2 + pkt(0x53, (1, 2, 3, 4))
    expected = [g1[i:i + 11] for i in (0, 11, 22)] + [g2[i:i + 11] for i in (0, 11, 22)]
    expected.append(pkt(0x53, (1, 2, 3, 4)))
    for k in range(len(stream) + 1):
        dec = Recorder()
        dec.feed(stream[:k])
        dec.feed(stream[k:])
        assert dec.got == expected, k
        assert dec.samples == 2
    dec = Recorder()
    for b in stream:
        dec.feed(bytes([b]))
    assert dec.got == expected


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2000), n=st.integers(-1, 2100))
def test_random_bytes_never_raise(data, n):
    """REQ-WT-ROBUST: arbitrary input gives counters, never an exception."""
    dec = wt901.Wt901Decoder(queue_len=4, buffer_len=64)
    dec.feed(data, min(n, len(data)))
    drain(dec)
    assert dec.checksum_errors >= 0 and dec.pending == 0
    assert dec.frames_ok * 11 <= len(data)


# ---------------------------------------------------------------- assembly


def test_group_boundary_and_lost_packets():
    """REQ-WT-GROUP: one sample per burst; a lost closing packet or part is flagged."""
    dec = wt901.Wt901Decoder()
    acc, gyr, mag = (10, 20, 30), (1, 2, 3), (5, 6, 7)
    dec.feed(group(acc, gyr, mag))
    assert dec.pending == 1                       # closed by the mag packet (highest TYPE)
    # burst with the mag packet lost: closed only when the next burst's accel arrives
    dec.feed(pkt(0x51, (*acc, 0)) + pkt(0x52, (*gyr, 0)))
    assert dec.pending == 1
    dec.feed(pkt(0x51, (*acc, 0)))
    assert dec.pending == 2
    dec.feed(pkt(0x54, (*mag, 0)))                # this burst lost its gyro packet
    s = drain(dec)
    assert [x.status for x in s] == [Status.OK, Status.OK, Status.BAD_DATA]
    assert s[1].flags & SampleFlags.MAG_STALE and not s[1].has_mag
    assert s[2].flags & SampleFlags.GYRO_INVALID and s[2].has_mag
    # without mag in the outputs the gyro packet closes the group
    dec = wt901.Wt901Decoder(mask=wt901.outputs_mask(["accel", "gyro"]))
    dec.feed(pkt(0x51, (*acc, 0)) + pkt(0x52, (*gyr, 0)))
    (s,) = drain(dec)
    assert s.status == Status.OK and not s.has_mag and not s.flags


def test_axis_map_applied():
    """REQ-WT-AXES: case axis i = signed module axis from the ``axes`` config."""
    dec = wt901.Wt901Decoder(axes=["+y", "-x", "-z"])
    dec.feed(group((100, 200, 300), (1, 2, 3), (7, 8, 9)))
    (s,) = drain(dec)
    k = 16 / 32768 * G0
    assert list(s.accel_m_s2) == pytest.approx([200 * k, -100 * k, -300 * k], rel=1e-15)
    assert list(s.mag_nt) == pytest.approx([800.0, -700.0, -900.0], rel=1e-15)


def test_stuck_detection():
    """REQ-WT-STUCK: N bit-identical raw accel triples in a row set ACCEL_STUCK."""
    dec = wt901.Wt901Decoder(accel_stuck_samples=5, mag_stuck_samples=3, queue_len=16)
    for _ in range(6):
        dec.feed(group((1, 2, 3), (0, 0, 0), (9, 9, 9)))
    s = drain(dec)
    assert [bool(x.flags & SampleFlags.ACCEL_STUCK) for x in s] == [False] * 4 + [True] * 2
    assert [bool(x.flags & SampleFlags.MAG_STUCK) for x in s] == [False] * 2 + [True] * 4
    assert not any(x.flags & SampleFlags.GYRO_STUCK for x in s)  # gyro check off by default
    dec.feed(group((1, 2, 4), (0, 0, 0), (9, 9, 9)))
    (x,) = drain(dec)
    assert not x.flags & SampleFlags.ACCEL_STUCK


def test_queue_overrun_keeps_newest():
    dec = wt901.Wt901Decoder(queue_len=2, accel_stuck_samples=0)
    for k in range(5):
        dec.feed(group((k, 0, 0), (0, 0, 0), (0, 0, 0)))
    s = drain(dec)
    assert dec.overruns == 3
    assert [x.accel_m_s2[0] / (16 / 32768 * G0) for x in s] == pytest.approx([3, 4])


def test_decoder_allocates_nothing_per_cycle():
    """REQ-WT-ALLOC: feed + pop of a 200 Hz burst leaves no net allocation."""
    dec = wt901.Wt901Decoder(accel_stuck_samples=0)
    data = bytearray(group((1, 2, 3), (4, 5, 6), (7, 8, 9)) + b"\x00\x55\x01")
    out = ImuSample()

    def cycle():
        dec.feed(data)
        dec.pop(out)

    net, peak = measure(cycle, 2000)
    assert net <= 64
    assert peak < 2000


# ---------------------------------------------------------------- commands


def test_command_bytes_match_datasheet():
    """REQ-WT-CMD: FF AA REG DATAL DATAH with the datasheet 5.2.8-5.2.10 codes."""
    assert wt901.UNLOCK == bytes.fromhex("FFAA6988B5")
    assert wt901.SAVE == bytes.fromhex("FFAA000000")
    assert wt901.cmd_rate(200) == bytes.fromhex("FFAA030B00")
    assert wt901.cmd_rate(10) == bytes.fromhex("FFAA030600")
    assert wt901.cmd_rate(0.2) == bytes.fromhex("FFAA030100")
    assert wt901.cmd_baud(115200) == bytes.fromhex("FFAA040600")
    assert wt901.cmd_baud(9600) == bytes.fromhex("FFAA040200")
    assert wt901.cmd_baud(921600) == bytes.fromhex("FFAA040900")
    # RSW: bit0 0x50 time ... bit4 0x54 mag, bit9 0x59 quaternion (RSWH bit 1)
    assert wt901.cmd_outputs(["accel", "gyro", "angle", "mag"]) == bytes.fromhex("FFAA021E00")
    assert wt901.cmd_outputs(["accel", "gyro", "mag", "quat"]) == bytes.fromhex("FFAA021602")
    with pytest.raises(ValueError, match="not supported"):
        wt901.cmd_rate(300)
    with pytest.raises(ValueError, match="unknown WT901 output"):
        wt901.cmd_outputs(["accel", "compass"])


def test_config_errors_name_the_key():
    link = SerialLink("loop://", 9600)
    with pytest.raises(ConfigError, match="rate_hz.*bit/s"):
        wt901.Wt901(link, {"rate_hz": 200.0})          # 3 packets at 200 Hz need 66 kbit/s
    with pytest.raises(ConfigError, match="outputs"):
        wt901.Wt901(link, {"outputs": ["accel", "gyro", "compass"]})
    with pytest.raises(ConfigError, match="set_baud"):
        wt901.Wt901(link, {"set_baud": 12345})
    drv = wt901.Wt901(link, {"rate_hz": 200.0, "set_baud": 115200})
    assert drv.configuration_commands()[-1] == bytes.fromhex("FFAA040600")


# ---------------------------------------------------------------- device model


def _model_pump(model, master, dt):
    out = memoryview(model.advance(dt))
    deadline = time.monotonic() + 2.0
    while len(out) and time.monotonic() < deadline:   # the master may take a partial write
        try:
            out = out[os.write(master, out):]
        except BlockingIOError:
            time.sleep(0.001)
    try:
        host = os.read(master, 4096)
    except BlockingIOError:
        host = b""
    if host:
        reply = model.feed(host)
        if reply:
            os.write(master, reply)


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    name = os.ttyname(slave)
    yield master, name
    os.close(master)
    os.close(slave)


def _run(drv, model, master, seconds, dt=0.005):
    samples = []
    for _ in range(round(seconds / dt)):
        _model_pump(model, master, dt)
        time.sleep(0.0005)
        drv.poll()
        while True:
            s = ImuSample()
            if drv.read(s) == Status.NOT_READY:
                break
            samples.append(s)
    deadline = time.monotonic() + 30.0            # let the last bytes arrive: a condition, with
    while time.monotonic() < deadline:            # a bound only a stalled machine reaches
        if len(samples) >= round(seconds / dt):
            break
        time.sleep(0.002)
        drv.poll()
        s = ImuSample()
        while drv.read(s) != Status.NOT_READY:
            samples.append(s)
            s = ImuSample()
    return samples


def test_driver_configures_model_over_pty(pty_pair):
    """REQ-WT-MODEL: configure() over a pty changes the model's rate and outputs; the
    samples carry the model's truth quantised per the datasheet."""
    master, name = pty_pair
    model = Wt901Model(rate_hz=10.0, baud=115200)
    truth = ((0.5, -1.0, 2.0), (0.3, -0.2, 9.81), (21000.0, -4000.0, 43000.0), 36.6)
    model.set_truth(*truth)
    link = SerialLink(name, 115200)
    drv = wt901.Wt901(link, {"rate_hz": 200.0, "outputs": ["accel", "gyro", "mag"],
                             "command_gap_s": 0.0, "accel_stuck_samples": 0},
                      sleep=lambda s: None)
    assert drv.start() == Status.OK
    deadline = time.monotonic() + 5.0             # the pty delivers asynchronously
    while model.commands_applied < 2 and time.monotonic() < deadline:
        _model_pump(model, master, 0.0)
        time.sleep(0.001)
    assert model.rate_hz == 200.0 and model.rsw == 0x16
    assert model.commands_applied == 2 and model.commands_ignored == 0
    samples = _run(drv, model, master, 0.25)
    ok = [s for s in samples if s.status == Status.OK]
    assert len(ok) >= 49                              # 200 Hz for 0.25 s of model time
    s = ok[-1]
    gl, al = math.radians(2000 / 32768), 16 / 32768 * G0
    assert list(s.gyro_rad_s) == pytest.approx([round(v / gl) * gl for v in truth[0]],
                                               rel=1e-14)
    assert list(s.accel_m_s2) == pytest.approx([round(v / al) * al for v in truth[1]],
                                               rel=1e-14)
    assert list(s.mag_nt) == pytest.approx([round(v / 100) * 100 for v in truth[2]])
    assert s.temp_c == pytest.approx(36.6)
    assert drv.decoder.checksum_errors == 0 and drv.decoder.overruns == 0
    drv.close()


def test_poll_backpressure_keeps_every_sample():
    """REQ-WT-BACKPRESSURE: a backlog larger than the ring is delivered without loss."""
    link = SerialLink("loop://", 921600)
    drv = wt901.Wt901(link, {"configure": False, "rate_hz": 200.0, "queue_len": 4,
                             "accel_stuck_samples": 0})
    drv.start()
    m = Wt901Model(rate_hz=200.0, baud=921600, rsw=0x16)
    link.write(m.advance(0.5))                       # 100 bursts waiting at once
    got, s = 0, ImuSample()
    for _ in range(200):
        drv.poll()
        while drv.read(s) == Status.OK:
            got += 1
    assert got == 100 and drv.decoder.overruns == 0


def test_model_requires_unlock_and_obeys_rate_and_outputs():
    m = Wt901Model(rate_hz=10.0, baud=115200)
    m.feed(wt901.cmd_rate(100))
    assert m.rate_hz == 10.0 and m.commands_ignored == 1   # locked: ignored
    m.feed(b"\x00\xff" + wt901.UNLOCK + b"\x13" + wt901.cmd_rate(100))
    assert m.rate_hz == 100.0
    data = m.advance(1.0)
    assert len(data) == 100 * 4 * 11                        # bursts at t = 0, 0.01 ... 0.99
    m.feed(wt901.UNLOCK + wt901.cmd_outputs(["accel", "gyro"]))
    dec = Recorder(mask=m.rsw)
    dec.feed(m.advance(0.1))
    assert {f[1] for f in dec.got} == {0x51, 0x52} and dec.samples == 10
    m.feed(wt901.UNLOCK + wt901.SAVE)
    assert m.saved == (0x06, 0x09, 115200)


def test_model_reduces_rate_at_low_baud():
    m = Wt901Model(rate_hz=200.0, baud=9600, require_unlock=False)
    data = m.advance(1.0)
    assert len(data) <= 9600 // 10 + 44                      # cannot exceed the line rate
    m.feed(wt901.cmd_baud(115200))
    assert m.baud == 115200 and m.effective_rate_hz() == 200.0


def test_model_saturates_like_the_device():
    m = Wt901Model(rate_hz=10.0, rsw=0x16)
    m.set_truth((0.0, 50.0, 0.0), (0.0, 0.0, -20 * G0), (0.0, 0.0, 0.0), 25.0)
    dec = wt901.Wt901Decoder()
    dec.feed(m.advance(0.1))
    (s,) = drain(dec)
    assert s.flags & SampleFlags.GYRO_SATURATED and s.flags & SampleFlags.ACCEL_SATURATED
    assert s.accel_m_s2[2] == pytest.approx(-16 * G0)


def test_model_over_loop_url():
    """REQ-WT-LOOP: model bytes through pyserial's loop:// into the driver."""
    link = SerialLink("loop://", 115200)
    drv = wt901.Wt901(link, {"configure": False, "rate_hz": 100.0, "accel_stuck_samples": 0})
    assert drv.start() == Status.OK
    m = Wt901Model(rate_hz=100.0, baud=115200, rsw=0x16)
    m.set_truth((0.01, 0.02, -0.03), (0.0, 0.0, G0), (1e4, 2e4, -3e4), 20.0)
    got = []
    for _ in range(20):
        assert link.write(b"\x00\x55\x01" + m.advance(0.01)) == Status.OK
        drv.poll()
        s = ImuSample()
        while drv.read(s) != Status.NOT_READY:
            got.append(list(s.mag_nt))
    assert len(got) >= 19
    assert got[-1] == pytest.approx([1e4, 2e4, -3e4])
    assert drv.decoder.checksum_errors == 0
    drv.close()
