"""DroneCAN decoding against the ``dronecan`` package (independent encoder and decoder).

Reference messages are built and framed by ``dronecan`` (its DSDL
definitions and ``Transfer.to_frames``), sent over a python-can ``virtual``
bus through our :class:`CanLink`, decoded by ours, and compared field by
field with ``dronecan``'s own decode of the same frames.
"""

import math
import uuid

import dronecan
import numpy as np
import pytest
from dronecan.dsdl.common import crc16_from_bytes
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import dronecan as dc
from drivers.can_link import CanLink
from drivers.types import Status
from flight.config import ConfigError

GNSS = dronecan.uavcan.equipment.gnss
AHRS = dronecan.uavcan.equipment.ahrs


def frames_of(msg, node=42, tid=7):
    t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=node, payload=msg)
    return [(f.message_id, bytes(f.bytes)) for f in t.to_frames()]


def reference_decode(frames):
    fr = [dronecan.transport.Frame(i, d) for i, d in frames]
    t = dronecan.transport.Transfer()
    t.from_frames(fr)
    return t.payload


def feed_all(dec, frames, t_s=0.0):
    return [dec.feed(i, d, True, t_s) for i, d in frames]


@pytest.fixture
def vbus():
    ch = f"halfsat-{uuid.uuid4().hex}"
    tx, rx = CanLink("virtual", ch), CanLink("virtual", ch)
    assert tx.open() == Status.OK and rx.open() == Status.OK
    yield tx, rx
    tx.close()
    rx.close()


def _f16(x):
    return float(np.float16(x))


# ---------------------------------------------------------------- constants


def test_type_ids_signatures_and_crc_seed_match_dronecan():
    """REQ-DC-SIG: our DTIDs, signatures and CRC seeds equal the DSDL-derived ones."""
    for dtid, cls in [(dc.DTID_FIX2, GNSS.Fix2), (dc.DTID_FIX, GNSS.Fix),
                      (dc.DTID_MAG2, AHRS.MagneticFieldStrength2),
                      (dc.DTID_MAG, AHRS.MagneticFieldStrength)]:
        t = dronecan.get_dronecan_data_type(cls())
        assert t.default_dtid == dtid
        assert t.get_data_type_signature() == dc.SIGNATURES[dtid]
        assert t.base_crc == dc.signature_crc(dc.SIGNATURES[dtid])
        assert math.ceil(t.get_max_bitlen() / 8) == dc._MAX_PAYLOAD[dtid]


def test_crc16_check_value_and_against_dronecan():
    assert dc.crc16(b"123456789") == 0x29B1  # published CRC-16/CCITT-FALSE check value
    data = bytes(range(200))
    assert dc.crc16(data, 0x1234) == crc16_from_bytes(data, initial=0x1234)


@given(st.integers(0, 0xFFFF))
def test_float16_bits(h):
    ref = np.frombuffer(h.to_bytes(2, "little"), dtype="<f2")[0]
    v = dc.f16_value(h)
    assert (math.isnan(v) and np.isnan(ref)) or v == float(ref)


@given(st.integers(0, 0xFFFFFFFF))
def test_float32_bits(u):
    ref = np.frombuffer(u.to_bytes(4, "little"), dtype="<f4")[0]
    v = dc.f32_value(u)
    assert (math.isnan(v) and np.isnan(ref)) or v == float(ref)


# ---------------------------------------------------------------- messages


finite32 = st.floats(-1e6, 1e6, width=32)
finite16 = st.floats(-6e4, 6e4, width=16)


@st.composite
def fix2_msgs(draw):
    m = GNSS.Fix2(
        longitude_deg_1e8=draw(st.integers(-180 * 10**8, 180 * 10**8)),
        latitude_deg_1e8=draw(st.integers(-90 * 10**8, 90 * 10**8)),
        height_ellipsoid_mm=draw(st.integers(-2**26, 2**26 - 1)),
        height_msl_mm=draw(st.integers(-2**26, 2**26 - 1)),
        ned_velocity=draw(st.lists(finite32, min_size=3, max_size=3)),
        sats_used=draw(st.integers(0, 63)), status=draw(st.integers(0, 3)),
        mode=draw(st.integers(0, 15)), sub_mode=draw(st.integers(0, 63)),
        covariance=draw(st.sampled_from([[], [2.5], [1.0, 2.0, 3.0, 0.5, 0.25, 0.125],
                                         [float(i) for i in range(36)]])),
        pdop=draw(finite16), gnss_time_standard=draw(st.integers(0, 3)),
        num_leap_seconds=draw(st.integers(0, 255)))
    m.timestamp.usec = draw(st.integers(0, 2**56 - 1))
    m.gnss_timestamp.usec = draw(st.integers(0, 2**56 - 1))
    if draw(st.booleans()):
        m.ecef_position_velocity = [GNSS.ECEFPositionVelocity(
            velocity_xyz=draw(st.lists(finite32, min_size=3, max_size=3)),
            position_xyz_mm=draw(st.lists(st.integers(-2**35, 2**35 - 1), min_size=3,
                                          max_size=3)),
            covariance=draw(st.sampled_from([[], [4.0] * 6])))]
    return m


@settings(max_examples=40, deadline=None)
@given(msg=fix2_msgs(), node=st.integers(1, 127), tid=st.integers(0, 31))
def test_fix2_matches_dronecan(msg, node, tid):
    """REQ-DC-FIX2: every Fix2 field, converted to SI, equals dronecan's decode."""
    frames = frames_of(msg, node, tid)
    ref = reference_decode(frames)
    dec = dc.DronecanDecoder()
    st_ = feed_all(dec, frames)
    assert st_[-1] == Status.OK and all(s == Status.NOT_READY for s in st_[:-1])
    f = dec.fix
    assert (dec.last_dtid, dec.last_source, f.count) == (dc.DTID_FIX2, node, 1)
    assert f.timestamp_us == ref.timestamp.usec
    assert f.gnss_timestamp_us == ref.gnss_timestamp.usec
    assert f.gnss_time_standard == ref.gnss_time_standard
    assert f.num_leap_seconds == ref.num_leap_seconds
    assert f.lat_rad == pytest.approx(math.radians(ref.latitude_deg_1e8 / 1e8), rel=1e-15,
                                      abs=1e-300)
    assert f.lon_rad == pytest.approx(math.radians(ref.longitude_deg_1e8 / 1e8), rel=1e-15,
                                      abs=1e-300)
    assert f.h_ellipsoid_m == pytest.approx(ref.height_ellipsoid_mm / 1000, rel=1e-15)
    assert f.h_msl_m == pytest.approx(ref.height_msl_mm / 1000, rel=1e-15)
    assert list(f.v_ned_m_s) == list(ref.ned_velocity)
    assert (f.sats_used, f.fix_status, f.mode, f.sub_mode) == (
        ref.sats_used, ref.status, ref.mode, ref.sub_mode)
    assert f.pdop == ref.pdop
    cov = list(ref.covariance)
    assert f.cov_len == len(cov)
    if len(cov) == 36:
        assert f.cov_pv.ravel().tolist() == cov
    elif len(cov) == 6:
        assert np.array_equal(f.cov_pv, np.diag(cov))
    elif len(cov) == 1:
        assert np.array_equal(f.cov_pv, cov[0] * np.eye(6))
    else:
        assert np.isnan(f.cov_pv).all()
    assert f.has_ecef == bool(len(ref.ecef_position_velocity))
    if f.has_ecef:
        e = ref.ecef_position_velocity[0]
        assert f.r_ecef_m.tolist() == pytest.approx([p / 1000 for p in e.position_xyz_mm],
                                                    rel=1e-15)
        assert f.v_ecef_m_s.tolist() == list(e.velocity_xyz)
        assert f.ecef_cov_len == len(e.covariance)


def test_fix_1060_matches_dronecan():
    m = GNSS.Fix(longitude_deg_1e8=1234567890, latitude_deg_1e8=-3312345678,
                 height_ellipsoid_mm=412345678 // 10, height_msl_mm=41000000,
                 ned_velocity=[7000.0, -1.5, 0.25], sats_used=9, status=3, pdop=2.0,
                 position_covariance=[1.0, 4.0, 9.0], velocity_covariance=[0.01])
    m.gnss_timestamp.usec = 1_234_567_890_123
    frames = frames_of(m, 10, 3)
    ref = reference_decode(frames)
    dec = dc.DronecanDecoder()
    assert feed_all(dec, frames)[-1] == Status.OK
    f = dec.fix
    assert dec.last_dtid == dc.DTID_FIX
    assert f.lat_rad == pytest.approx(math.radians(-33.12345678), rel=1e-15)
    assert list(f.v_ned_m_s) == list(ref.ned_velocity)
    assert f.pdop == ref.pdop and f.sats_used == 9
    assert np.array_equal(f.cov_pv[:3, :3], np.diag([1.0, 4.0, 9.0]))
    assert np.array_equal(f.cov_pv[3:, 3:], np.eye(3) * ref.velocity_covariance[0])
    assert not f.has_ecef


def _mag_roundtrip(old, b, cov, sid, node, tid):
    """(dronecan's decode, ours) of one MagneticFieldStrength (old) / ...2 transfer."""
    if old:
        msg = AHRS.MagneticFieldStrength(magnetic_field_ga=b, magnetic_field_covariance=cov)
    else:
        msg = AHRS.MagneticFieldStrength2(sensor_id=sid, magnetic_field_ga=b,
                                          magnetic_field_covariance=cov)
    frames = frames_of(msg, node, tid)
    dec = dc.DronecanDecoder()
    assert feed_all(dec, frames)[-1] == Status.OK
    return reference_decode(frames), dec.mag


@settings(max_examples=40, deadline=None)
@given(b=st.lists(finite16, min_size=3, max_size=3), sid=st.integers(0, 255),
       cov=st.sampled_from([[], [1e-3], [1e-3, 2e-3, 3e-3], [0.5] * 9]), old=st.booleans())
def test_magnetic_field_matches_dronecan(b, sid, cov, old):
    """REQ-DC-MAG: MagneticFieldStrength(2) in gauss -> nT (1 G = 1e5 nT)."""
    ref, m = _mag_roundtrip(old, b, cov, sid, 99, 30)
    assert m.b_nt.tolist() == [v * 1e5 for v in ref.magnetic_field_ga]
    assert m.sensor_id == (-1 if old else sid)
    assert m.cov_len == len(cov)
    rc = list(ref.magnetic_field_covariance)
    if len(rc) == 3:
        assert np.array_equal(m.cov_nt2, np.diag(rc) * 1e10)
    elif len(rc) == 9:
        assert m.cov_nt2.ravel().tolist() == [v * 1e10 for v in rc]


def _spd(n, rng, scale):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def _from_triangle(values, n):
    """Independent unpacking (numpy's row-major upper triangle, the spec's order)."""
    m = np.zeros((n, n))
    m[np.triu_indices(n)] = values
    return m + np.triu(m, 1).T


@pytest.mark.parametrize("seed", range(5))
def test_fix2_packed_symmetric_covariance_matches_dronecan(seed):
    """REQ-DC-COV: a Fix2 covariance of 21 float16 (6x6 upper triangle, row-major, the
    spec's symmetric-matrix form) decodes to the full symmetric matrix, equal to the one
    built from dronecan's decode of the same frames; also inside the ECEF block."""
    rng = np.random.default_rng(seed)
    p = _spd(6, rng, 0.5)
    tri = [_f16(x) for x in p[np.triu_indices(6)]]
    ecef_tri = [_f16(x) for x in _spd(6, rng, 2.0)[np.triu_indices(6)]]
    m = GNSS.Fix2(latitude_deg_1e8=4_812_345_678, longitude_deg_1e8=-1_234_567_890,
                  status=3, covariance=tri, pdop=1.5)
    m.ecef_position_velocity = [GNSS.ECEFPositionVelocity(
        velocity_xyz=[1.0, 2.0, 3.0], position_xyz_mm=[4_000_000_000, 1, -2],
        covariance=ecef_tri)]
    frames = frames_of(m, 12, seed)
    ref = reference_decode(frames)
    assert len(ref.covariance) == 21
    dec = dc.DronecanDecoder()
    assert feed_all(dec, frames)[-1] == Status.OK
    f = dec.fix
    want = _from_triangle(list(ref.covariance), 6)
    assert f.cov_len == 21
    assert np.array_equal(f.cov_pv, want) and np.array_equal(f.cov_pv, f.cov_pv.T)
    assert np.allclose(f.cov_pv, p, rtol=1e-3)  # float16 of the true matrix
    e = ref.ecef_position_velocity[0]
    assert f.ecef_cov_len == 21
    assert np.array_equal(f.ecef_cov, _from_triangle(list(e.covariance), 6))


@pytest.mark.parametrize("old", [False, True])
def test_magnetic_field_packed_symmetric_covariance_matches_dronecan(old):
    """REQ-DC-COV: a 6-element magnetometer covariance (3x3 upper triangle) decodes to the
    symmetric matrix (gauss^2 -> nT^2), not to NaN."""
    tri = [_f16(x) for x in (4e-6, 1e-6, -5e-7, 9e-6, 2e-7, 1.6e-5)]
    b = [0.2, -0.1, 0.4]
    ref, m = _mag_roundtrip(old, b, tri, 3, 50, 1)
    assert m.cov_len == 6
    want = _from_triangle(list(ref.magnetic_field_covariance), 3) * 1e10
    assert np.allclose(m.cov_nt2, want, rtol=1e-12, atol=0)
    assert np.array_equal(m.cov_nt2, m.cov_nt2.T) and not np.isnan(m.cov_nt2).any()


def test_fix_1060_packed_symmetric_position_covariance():
    """Fix (1060)'s 3x3 blocks use the same convention: 6 elements = upper triangle."""
    tri = [1.0, 0.5, 0.25, 4.0, 0.125, 9.0]
    m = GNSS.Fix(latitude_deg_1e8=1, longitude_deg_1e8=2, status=3,
                 position_covariance=tri, velocity_covariance=[0.01, 0.0, 0.0, 0.02, 0.0, 0.03])
    frames = frames_of(m, 10, 3)
    ref = reference_decode(frames)
    dec = dc.DronecanDecoder()
    assert feed_all(dec, frames)[-1] == Status.OK
    c = dec.fix.cov_pv
    assert np.array_equal(c[:3, :3], _from_triangle(list(ref.position_covariance), 3))
    assert np.array_equal(c[3:, 3:], _from_triangle(list(ref.velocity_covariance), 3))
    assert not c[:3, 3:].any()


def test_over_virtual_bus_with_interleaved_nodes(vbus):
    """REQ-DC-BUS: frames of two nodes interleaved on a python-can virtual bus."""
    tx, rx = vbus
    fa = GNSS.Fix2(latitude_deg_1e8=5_000_000_000, longitude_deg_1e8=1_000_000_000, status=3,
                   sats_used=12, covariance=[1.0] * 6, pdop=1.25)
    fb = AHRS.MagneticFieldStrength2(sensor_id=1, magnetic_field_ga=[0.25, -0.125, 0.5])
    a, b = frames_of(fa, 20, 1), frames_of(GNSS.Fix2(latitude_deg_1e8=-1, status=2), 21, 2)
    for i in range(max(len(a), len(b))):
        for fr in (a, b):
            if i < len(fr):
                assert tx.send(*fr[i]) == Status.OK
    for fr in frames_of(fb, 30, 5):
        tx.send(*fr)
    rcv = dc.DronecanReceiver(rx)
    assert rcv.poll() == Status.OK
    assert (rcv.fix_updates, rcv.mag_updates) == (2, 1)
    f = rcv.decoder.fix                  # node 21's shorter transfer completed first
    assert f.count == 2 and f.source_node == 20 and len(a) > len(b)
    assert f.lat_rad == pytest.approx(math.radians(50.0), rel=1e-15)
    assert rcv.decoder.mag.b_nt.tolist() == [25000.0, -12500.0, 50000.0]
    assert rcv.decoder.crc_errors == rcv.decoder.toggle_errors == 0
    assert rx.frames_rx == len(a) + len(b) + 1
    assert rcv.poll() == Status.NOT_READY


# ---------------------------------------------------------------- rejection


def _fix_frames(tid=4):
    m = GNSS.Fix2(latitude_deg_1e8=4_000_000_000, longitude_deg_1e8=-7_000_000_000,
                  status=3, covariance=[1.0] * 36, pdop=1.0)
    return frames_of(m, 11, tid)


def _then_good(dec):
    assert feed_all(dec, _fix_frames(9))[-1] == Status.OK  # recovers on the next transfer


def test_bad_crc_rejected():
    fr = _fix_frames()
    i, d = fr[3]
    fr[3] = (i, bytes([d[0] ^ 0x10]) + d[1:])
    dec = dc.DronecanDecoder()
    assert feed_all(dec, fr)[-1] == Status.BAD_DATA
    assert dec.crc_errors == 1 and dec.fix.count == 0
    _then_good(dec)


def test_missing_frame_is_toggle_error():
    fr = _fix_frames()
    del fr[4]
    dec = dc.DronecanDecoder()
    out = feed_all(dec, fr)
    assert out[4] == Status.BAD_DATA and dec.toggle_errors == 1
    assert Status.OK not in out and dec.fix.count == 0
    assert dec.missing_frames >= 1           # later frames have no transfer to join
    _then_good(dec)


def test_two_missing_frames_caught_by_crc():
    fr = _fix_frames()
    del fr[4:6]                               # toggle sequence stays consistent
    dec = dc.DronecanDecoder()
    assert feed_all(dec, fr)[-1] == Status.BAD_DATA
    assert dec.crc_errors == 1 and dec.fix.count == 0


def test_missing_first_frame_and_wrong_toggle_and_tid():
    dec = dc.DronecanDecoder()
    fr = _fix_frames()
    assert feed_all(dec, fr[1:])[0] == Status.BAD_DATA
    assert dec.missing_frames >= 1
    fr = _fix_frames()
    i, d = fr[2]
    fr[2] = (i, d[:-1] + bytes([d[-1] ^ 0x20]))
    assert feed_all(dec, fr)[2] == Status.BAD_DATA and dec.toggle_errors == 1
    fr = _fix_frames()
    i, d = fr[2]
    fr[2] = (i, d[:-1] + bytes([(d[-1] & 0xE0) | 0x1F]))
    before = dec.missing_frames
    assert feed_all(dec, fr)[2] == Status.BAD_DATA and dec.missing_frames > before
    assert dec.fix.count == 0
    _then_good(dec)


def test_stale_transfer_times_out():
    fr = _fix_frames()
    dec = dc.DronecanDecoder(transfer_timeout_s=0.5)
    feed_all(dec, fr[:3], t_s=0.0)
    assert feed_all(dec, fr[3:], t_s=1.0)[0] == Status.BAD_DATA
    assert dec.timeouts == 1 and dec.fix.count == 0


def _frame_payload(dtid, payload, node=5, tid=0):
    """Frame an arbitrary payload per the transport spec (CRC from dronecan's routine)."""
    can_id = (16 << 24) | (dtid << 8) | node
    if len(payload) <= 7:
        return [(can_id, payload + bytes([0xC0 | tid]))]
    crc = crc16_from_bytes(payload, initial=dc.signature_crc(dc.SIGNATURES[dtid]))
    data = bytes([crc & 0xFF, crc >> 8]) + payload
    out, toggle = [], 0
    for k in range(0, len(data), 7):
        tail = (0x80 if k == 0 else 0) | (0x40 if k + 7 >= len(data) else 0) | (toggle << 5) | tid
        out.append((can_id, data[k:k + 7] + bytes([tail])))
        toggle ^= 1
    return out


@settings(max_examples=200, deadline=None)
@given(dtid=st.sampled_from(sorted(dc.SIGNATURES)), payload=st.binary(max_size=240))
def test_random_payloads_with_valid_framing(dtid, payload):
    """REQ-DC-ROBUST: any payload gives OK or BAD_DATA; OK agrees with dronecan's decode."""
    dec = dc.DronecanDecoder()
    frames = _frame_payload(dtid, payload)
    out = feed_all(dec, frames)
    assert out[-1] in (Status.OK, Status.BAD_DATA)
    if out[-1] == Status.OK:
        ref = reference_decode(frames)
        if dtid in (dc.DTID_FIX, dc.DTID_FIX2):
            assert dec.fix.sats_used == ref.sats_used
            assert dec.fix.timestamp_us == ref.timestamp.usec
            assert dec.fix.h_msl_m == pytest.approx(ref.height_msl_mm / 1000, rel=1e-15)
        else:
            assert np.array_equal(dec.mag.b_nt, np.array(
                [v * 1e5 for v in ref.magnetic_field_ga]), equal_nan=True)


can_ids = st.one_of(st.integers(0, 2**29 - 1),
                    st.builds(lambda p, t, n: (p << 24) | (t << 8) | n, st.integers(0, 31),
                              st.sampled_from(sorted(dc.SIGNATURES)), st.integers(0, 127)))


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(st.tuples(can_ids, st.binary(max_size=8), st.booleans()), max_size=60))
def test_random_frames_never_raise(frames):
    """REQ-DC-FUZZ: random CAN frames give a status, never an exception."""
    dec = dc.DronecanDecoder(n_slots=2)
    for can_id, data, ext in frames:
        assert dec.feed(can_id, data, ext, 0.0) in (Status.OK, Status.NOT_READY, Status.BAD_DATA)
    assert dec.frames == len(frames)


def test_decoder_has_no_allocation_growth():
    """REQ-DC-ALLOC: reassembly + decode of a 13-frame Fix2 leaves no net allocation."""
    from tests.alloc import measure

    frames = _fix_frames()
    dec = dc.DronecanDecoder()

    def cycle():
        for i, d in frames:
            dec.feed(i, d, True, 0.0)

    # a constant few tens of bytes (interpreter caches) that must not grow with cycles
    net_short, _ = measure(cycle, 200)
    net_long, _ = measure(cycle, 1600)
    assert net_long <= 128 and net_long <= net_short + 32
    assert dec.fix.count > 1800


# ---------------------------------------------------------------- transport


def test_can_link_status_and_config():
    link = CanLink("socketcan", "halfsat-no-such-if")
    assert link.open() == Status.BUS_ERROR and "halfsat-no-such-if" in link.last_error
    assert link.recv() == (Status.BUS_ERROR, None)
    assert link.send(1, b"") == Status.BUS_ERROR
    with pytest.raises(ConfigError, match="'interface'"):
        CanLink.from_config({"interface": "pcan"})
    v = CanLink.from_config({"interface": "virtual", "channel": f"x-{uuid.uuid4().hex}"})
    assert v.open() == Status.OK
    assert v.recv() == (Status.NOT_READY, None)
    assert v.recv(0.01) == (Status.TIMEOUT, None)
    try:
        assert v.send(0x1FFFFFFF + 1, b"12") == Status.BAD_DATA  # not a 29-bit identifier
        assert v.send(0x7FF + 1, b"12", extended=False) == Status.BAD_DATA
        assert v.send(0x100, bytes(9)) == Status.BAD_DATA
        assert v.send(0x100, bytes(8)) == Status.OK and v.frames_tx == 1
    finally:
        v.close()


def test_udp_multicast_interface():
    ch = "239.74.163.2"
    tx, rx = CanLink("udp_multicast", ch), CanLink("udp_multicast", ch)
    if tx.open() != Status.OK or rx.open() != Status.OK:
        pytest.skip(f"udp_multicast unavailable here: {tx.last_error or rx.last_error}")
    try:
        msg = AHRS.MagneticFieldStrength2(sensor_id=2, magnetic_field_ga=[0.5, 0.0, -0.5])
        for fr in frames_of(msg, 33, 0):
            assert tx.send(*fr) == Status.OK
        dec = dc.DronecanDecoder()
        for _ in range(20):
            st_, m = rx.recv(0.2)
            if st_ == Status.OK and dec.feed_message(m) == Status.OK:
                break
        assert dec.mag.b_nt.tolist() == [50000.0, 0.0, -50000.0]
    finally:
        tx.close()
        rx.close()
