"""CAN in record/replay (hil.loop.can_replay): DroneCAN frames -> python-can log files -> replay.

References: the ``dronecan`` package decodes the frames we emit (independent of
our decoder); python ``datetime`` for the POSIX time tags; wire quantisation
bounds of the DSDL types (1 mm, 1e-8 deg, float32, float16) against the values
put in; the scenario truth and the filter's own 3-sigma for the HIL loop.
"""

import datetime as dt
import math
import uuid

import dronecan
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can_link import CanLink
from drivers.dronecan import DTID_FIX2, DTID_MAG2, DronecanDecoder
from drivers.types import Status
from flight.math import frames
from flight.app.recorder import LOG_NAME, RecordingCanLink, SensorLog, _NOT_READY, decode_can
from flight.math.timesys import Epoch
from hil.loop import can_replay as cr
from hil.loop import replay as rp


def _links():
    ch = f"halfsat-test-{uuid.uuid4().hex}"
    a, b = CanLink("virtual", ch), CanLink("virtual", ch)
    assert a.open() == Status.OK and b.open() == Status.OK
    return a, b


def _reference(frames_):
    fr = [dronecan.transport.Frame(i, d) for i, d in frames_]
    t = dronecan.transport.Transfer()
    t.from_frames(fr)
    return t.payload


def test_recorder_constants_match_the_driver_types():
    assert _NOT_READY == int(Status.NOT_READY)
    with pytest.raises(ValueError, match="CAN_RX payload"):
        decode_can(b"\x01\x02")


@given(st.integers(946_684_800 * 1_000_000, 4_102_444_799 * 1_000_000))
def test_posix_time_tag_round_trip_against_datetime(us):
    ep = cr.unix_us_to_utc(us)
    ref = dt.datetime(1970, 1, 1) + dt.timedelta(microseconds=us)
    y, mo, d, h, mi, s = ep.utc_calendar()
    assert (y, mo, d, h, mi) == (ref.year, ref.month, ref.day, ref.hour, ref.minute)
    assert s == pytest.approx(ref.second + ref.microsecond / 1e6, abs=2e-6)
    assert abs(cr.utc_to_unix_us(ep) - us) <= 1


@settings(max_examples=15, deadline=None)
@given(lat=st.floats(-80, 80), lon=st.floats(-179, 179), h=st.floats(-100, 8e5),
       v=st.lists(st.floats(-8e3, 8e3), min_size=3, max_size=3),
       b=st.lists(st.floats(-6e4, 6e4), min_size=3, max_size=3))
def test_emulated_frames_decode_to_the_values_put_in(lat, lon, h, v, b):
    """REQ-CAN-ENC: Fix2 / MagneticFieldStrength2 frames carry the emulated values to wire
    precision; dronecan's own decode of the frames agrees."""
    r = frames.geodetic_to_ecef(math.radians(lat), math.radians(lon), h)
    utc = Epoch.from_utc(2025, 6, 1, 12, 0, 7.4)
    ff = cr.fix2_frames(utc, r, v, 3.0, 0.1, tid=5)
    ref = _reference(ff)
    dec = DronecanDecoder(clock=lambda: 0.0)
    st_ = [dec.feed(i, d) for i, d in ff]
    assert st_[-1] == Status.OK and dec.last_dtid == DTID_FIX2
    f = dec.fix
    assert np.max(np.abs(f.r_ecef_m - r)) <= 0.5e-3 + 1e-9
    assert np.allclose(f.v_ecef_m_s, v, rtol=2**-24, atol=1e-30)
    assert f.v_ecef_m_s.tolist() == list(ref.ecef_position_velocity[0].velocity_xyz)
    assert math.degrees(f.lat_rad) == pytest.approx(ref.latitude_deg_1e8 / 1e8, abs=1e-12)
    if h < cr.H_MAX_M:
        back = frames.geodetic_to_ecef(f.lat_rad, f.lon_rad, f.h_ellipsoid_m)
        assert np.linalg.norm(back - r) < 3e-3  # 1e-8 deg (1.1 mm) x2 + 0.5 mm height
    else:  # int27 mm saturates (67.1 km): the DSDL limit, orbit needs the ECEF block
        assert f.h_ellipsoid_m == pytest.approx(((1 << 26) - 1) / 1000, abs=1e-9)
    c = frames.ned_to_ecef_matrix(f.lat_rad, f.lon_rad)
    assert np.allclose(c @ f.v_ned_m_s, v, atol=1e-3 * (1 + np.abs(v).max()) * 1e-3 + 2e-3)
    assert cr.unix_us_to_utc(f.gnss_timestamp_us).minus(utc) == pytest.approx(0, abs=1e-6)
    assert f.gnss_time_standard == 2 and f.fix_status == 3 and f.num_leap_seconds == 27  # DSDL: TAI - UTC - 10
    assert f.cov_pv[0, 0] == pytest.approx(9.0, rel=1e-3)
    mf = cr.mag2_frames(b, tid=1)
    assert [dec.feed(i, d) for i, d in mf][-1] == Status.OK and dec.last_dtid == DTID_MAG2
    assert np.allclose(dec.mag.b_nt, b, rtol=2**-11, atol=6e-3)  # float16 gauss
    assert dec.mag.b_nt.tolist() == pytest.approx(
        [x * 1e5 for x in _reference(mf).magnetic_field_ga], rel=1e-12)


def _decoded(dec, msgs_or_link, t_s=0.0):
    """Feed every frame; the sequence of completed transfers as plain tuples."""
    out = []
    for m in msgs_or_link:
        if dec.feed_message(m, t_s) == Status.OK:
            if dec.last_dtid == DTID_FIX2:
                f = dec.fix
                out.append(("fix", dec.last_source, f.gnss_timestamp_us, f.lat_rad, f.lon_rad,
                            f.h_ellipsoid_m, *f.v_ned_m_s, *f.r_ecef_m, *f.v_ecef_m_s))
            else:
                out.append(("mag", dec.last_source, *dec.mag.b_nt))
    return out


def _drain(link):
    while True:
        st_, m = link.recv(0.0)
        if m is None:
            return
        yield m


@pytest.mark.parametrize("suffix", cr.FORMATS)
def test_live_bus_record_replays_to_the_same_decoded_sequence(tmp_path, suffix):
    """REQ-CAN-LOG: emulated frames on a live virtual bus, recorded into the sensor log and a
    python-can file, replayed onto another virtual bus: our decoder sees the same sequence."""
    rng = np.random.default_rng(3)
    t_ns = [0]
    log = SensorLog(tmp_path / LOG_NAME, {"info": "can test"}, lambda: t_ns[0])
    mirror = cr.can_log_writer(tmp_path / f"can{suffix}")
    tx, rx = _links()
    rec = RecordingCanLink(rx, log, mirror=mirror)
    live = []
    dec = DronecanDecoder(clock=lambda: t_ns[0] * 1e-9)
    utc0 = Epoch.from_utc(2025, 6, 1, 0, 0, 0.0)
    for k in range(12):
        t_ns[0] = 1_000_000_000 + k * 200_000_000
        r = frames.geodetic_to_ecef(0.3 + 0.01 * k, 1.1, 4e5) + rng.normal(0, 3, 3)
        v = rng.normal(0, 4e3, 3)
        for i, d in cr.fix2_frames(utc0.plus(0.2 * k), r, v, 3.0, 0.1, tid=k):
            assert tx.send(i, d) == Status.OK
        for i, d in cr.mag2_frames(rng.normal(0, 3e4, 3), tid=k):
            assert tx.send(i, d) == Status.OK
        live += _decoded(dec, _drain(rec), t_ns[0] * 1e-9)
    log.close()
    mirror.stop()
    assert len(live) == 24 and rec.frames > 24
    msgs = cr.read_can_log(tmp_path / f"can{suffix}")
    assert len(msgs) == rec.frames
    # replay onto a fresh virtual bus through CanLink into the decoder, on the recorded times
    ptx, prx = _links()
    player = cr.CanPlayer(msgs, ptx, start_s=1.0)
    replayed = []
    dec2 = DronecanDecoder(clock=lambda: 0.0)
    for k in range(12):
        now = 1.0 + 0.2 * k
        player.pump(now)
        replayed += _decoded(dec2, _drain(prx), now)
    assert player.done and player.sent == rec.frames
    assert replayed == live
    # the sensor log's CAN records, exported with the tool, decode the same way too
    out = tmp_path / f"exported{suffix}"
    assert cr.export_can_log(tmp_path, out) == rec.frames
    assert _decoded(DronecanDecoder(clock=lambda: 0.0), cr.read_can_log(out)) == live
    for link in (tx, rx, ptx, prx):
        link.close()


def test_bad_can_log_names_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        cr.can_log_writer(tmp_path / "x.txt")
    with pytest.raises(ValueError, match="no such"):
        cr.read_can_log(tmp_path / "missing.blf")


def test_hil_loop_on_can_gnss_and_magnetometer_and_its_replay(tmp_path):
    """REQ-CAN-HIL: the App flies the paper orbit with GPS and magnetometer on DroneCAN
    (emulated frames over a virtual bus, decoded by drivers.dronecan, adapted for the App);
    errors inside 3 sigma of the truth; the recording replays to the same estimates."""
    from hil.loop.replay import replay_log, summary

    out = rp.run_can_scenario("paper", duration_s=12.0, record_dir=tmp_path,
                              can_log=tmp_path / "can.blf")
    sens = out.extra["sensors"]
    assert out.extra["frames_rx"] == out.extra["frames_sent"] > 500
    assert sens.fixes >= 55 and sens.fixes_unusable == 0
    assert out.app.counters["quat_updates"] > 40 and out.app.counters["pos_updates"] > 40
    s = summary(out)["final"]
    for e, b in ((s["attitude_error_deg"], s["attitude_3sigma_deg"]),
                 (s["position_error_m"], s["position_3sigma_m"]),
                 (s["velocity_error_m_s"], s["velocity_3sigma_m_s"])):
        assert all(abs(x) <= y for x, y in zip(e, b, strict=True)), (e, b)
    assert len(cr.read_can_log(tmp_path / "can.blf")) == out.extra["frames_rx"]
    rep = replay_log(tmp_path)
    assert rep.extra["i2c_mismatches"] == 0
    assert rep.digest == out.digest
    assert np.array_equal(np.array(rep.rows), np.array(out.rows))


def test_mirror_survives_a_channel_name_ending_in_digits(tmp_path):
    """python-can numbers a named channel by its trailing digits; BLF holds 16 bits."""
    import can

    from drivers.types import Status
    from flight.app.recorder import RecordingCanLink

    msg = can.Message(arbitration_id=0x10042715, data=bytes(8), is_extended_id=True,
                      channel="halfsat-test-9b0c5e1e4f9103187")

    class OneFrame:
        def recv(self, timeout_s=0.0):
            return Status.OK, msg

    path = tmp_path / "m.blf"
    writer = can.BLFWriter(str(path))
    link = RecordingCanLink(OneFrame(), None, mirror=writer, clock_ns=lambda: 10**9)
    st, got = link.recv()
    writer.stop()
    assert st == Status.OK and got is msg and msg.channel.endswith("187")  # caller's untouched
    back = list(can.BLFReader(str(path)))
    assert len(back) == 1 and back[0].arbitration_id == 0x10042715
