"""The downlink budget counts everything sent (issue 24, item 2).

An event storm (40 events/s, short and long texts, as a failing sensor makes), a
ground asking for every parameter and a backlog replay, and a stream of commands all
at once: the bytes on the wire, grouped by the time they were written, stay under a
9600 bit/s 8N1 radio (960 B/s) in every 10 s window. The bytes are decoded by
pymavlink's stock decoder (not halfsat code) to check the chunked texts come back whole.
"""

import os

from pymavlink.dialects.v20 import common as stock

from flight.link import signing, telemetry
from flight.link.mavlink import halfsat as mav
from flight.link.store_forward import RecordStore
from tests.telemetry_fixtures import FakeLink, filled_snapshot

MISSION = os.urandom(32)


class TimedLink(FakeLink):
    """FakeLink that stamps every written packet with the simulated time."""

    def __init__(self):
        super().__init__()
        self.now = 0.0
        self.stamped = []

    def write(self, b):
        super().write(b)
        self.stamped.append((self.now, bytes(b)))


def _uplink():
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    signing.prepare_signer(enc, MISSION, 0, direction=signing.UPLINK)
    ts = [signing.signing_time_now()]

    def pack(msg):
        ts[0] += 1
        enc.signing.timestamp = ts[0]
        return bytes(msg.pack(enc))
    return pack


def _decode(packets):
    dec = stock.MAVLink(None)
    dec.signing.secret_key = None
    out = []
    for _, b in packets:
        for m in dec.parse_buffer(b) or []:
            out.append(m)
    return out


def _storm(tmp_path, seconds=120.0, tick_hz=10.0):
    cfg = telemetry.validate_config({"telemetry": {}})
    assert cfg["link_bit_s"] == 9600.0 and cfg["bits_per_byte"] == 10.0
    link = TimedLink()
    tlm = telemetry.Telemetry(cfg, link, RecordStore(tmp_path / "rec"), MISSION, tmp_path / "st")
    up = _uplink()
    snap = filled_snapshot()
    texts = ["GPS fix rejected 7",
             "magnetometer invalid: field magnitude 91234 nT outside 20000..70000 nT, "
             "sample dropped 3",                                   # 2 chunks
             "x" * 100]                                            # 100 chars: 3 chunks
    n_ticks = int(seconds * tick_hz)
    for k in range(n_ticks):
        now = k / tick_hz
        link.now = now
        if k == 5:
            link.inbox.append(up(mav.MAVLink_param_request_list_message(1, 0)))
            link.inbox.append(up(mav.MAVLink_command_long_message(
                1, 0, mav.MAV_CMD_HALFSAT_REQUEST_BACKLOG, 0, 0, 0, 0, 2000, 0, 0, 0)))
        if k % 5 == 0:  # 2 commands/s, each answered
            link.inbox.append(up(mav.MAVLink_command_long_message(
                1, 0, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)))
        for j in range(4):  # 40 events/s
            tlm.event(texts[(k + j) % 3], mav.MAV_SEVERITY_WARNING)
        tlm.tick(snap, now)
    return cfg, tlm, link


def test_downlink_stays_under_9600_bit_s_during_an_event_storm(tmp_path):
    cfg, tlm, link = _storm(tmp_path)
    cap = cfg["link_bit_s"] / cfg["bits_per_byte"]  # 960 B/s
    per_s = [0] * 121
    for t, b in link.stamped:
        per_s[int(t)] += len(b)
    windows = [sum(per_s[i:i + 10]) / 10.0 for i in range(0, 111)]
    assert max(windows) <= cap, max(windows)
    total = sum(per_s) / 120.0
    assert total <= cap
    # the storm was real: most events dropped and counted, the drops reported
    assert tlm.events_dropped > 0.8 * 40 * 120
    msgs = _decode(link.stamped)
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any(m.text.startswith("events dropped:") for m in texts)
    # the service traffic still flowed within its budget: every parameter, the backlog
    assert sum(1 for m in msgs if m.get_type() == "PARAM_VALUE") >= len(tlm.params)
    backlog = sum(1 for _, b in link.stamped if int.from_bytes(b[7:10], "little") == 44904)
    assert backlog > 20  # HALFSAT_BACKLOG_RECORD (not in the stock dialect: by its header)
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert len(acks) >= 200


def test_long_event_texts_arrive_whole_in_chunks(tmp_path):
    """STATUSTEXT id / chunk_seq (common.xml): reassembled by id, the NUL ends the text."""
    cfg = telemetry.validate_config({"telemetry": {}})
    link = TimedLink()
    tlm = telemetry.Telemetry(cfg, link, RecordStore(tmp_path / "rec"), MISSION, tmp_path / "st")
    long_text = ("checkpoint write failed: /var/lib/halfsat/checkpoint.bin: "
                 "No space left on device (errno 28), retry in 5 s")
    assert 50 < len(long_text) <= 150
    exact = "y" * 100
    for text in (long_text, exact, "short"):
        assert tlm.event(text, mav.MAV_SEVERITY_ERROR)
    texts = [m for m in _decode(link.stamped) if m.get_type() == "STATUSTEXT"]
    by_id = {}
    for m in texts:
        by_id.setdefault(m.id, []).append(m)
    whole = [m.text for m in by_id.pop(0)]
    assert whole == ["short"]
    joined = []
    for tid, chunks in by_id.items():
        assert tid != 0 and [c.chunk_seq for c in chunks] == list(range(len(chunks)))
        joined.append("".join(c.text for c in chunks))
    assert joined == [long_text, exact]
    # the ground station joins them the same way
    from ground.view_state import ViewState

    gs = ViewState()
    for m in texts:
        gs.update(m, 0.0)
    assert [e["text"] for e in gs.d["events"]] == [long_text, exact, "short"]
