"""Ground station: UDP round trip to a tlog read by mavlogdump, link loss and backlog, CLI.

Independent references: pymavlink's ``mavlogdump.py`` (run as a subprocess,
with the halfsat dialect made importable) reads the tlog; the on-board record
store is the truth the ground archive is compared with.
"""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pymavlink
import pytest

from flight.link import signing, telemetry
from flight.link.mavlink import halfsat as mav
from flight.link.store_forward import RecordStore
from flight.link.telemetry_link import UdpLink
from ground.records import RecordTracker
from ground.station import Station
from ground.tlog import read_tlog
from tests.telemetry_fixtures import filled_snapshot

REPO = Path(__file__).resolve().parents[1]
KEY = bytes(range(1, 33))


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dialect_env(tmp_path):
    """Environment in which pymavlink tools find ``--dialect halfsat`` (no install needed).

    A ``sitecustomize`` on PYTHONPATH appends ``flight/link/mavlink`` to the package
    path of ``pymavlink.dialects.v20``, so ``import pymavlink.dialects.v20.halfsat``
    loads the committed generated module.
    """
    d = tmp_path / "site"
    d.mkdir(exist_ok=True)
    (d / "sitecustomize.py").write_text(
        "import pymavlink.dialects.v20 as _d\n"
        f"_d.__path__.append({str(REPO / 'flight' / 'link' / 'mavlink')!r})\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(d), str(REPO)]), MAVLINK20="1")
    return env


class DropLink:
    """Wraps a link; while ``cut`` the radio loses every packet (no error on board)."""

    def __init__(self, inner):
        self.inner, self.cut = inner, False

    def write(self, b):
        if not self.cut:
            self.inner.write(b)

    def read(self):
        return b"" if self.cut else self.inner.read()


def make_flight(tmp_path, port, cfg=None):
    link = DropLink(UdpLink("127.0.0.1", port))
    cfg = cfg or telemetry.validate_config({"telemetry": {"service_bytes_s": 3000.0}})
    store = RecordStore(tmp_path / "rec", segment_bytes=4096, max_segments=64)
    t = telemetry.Telemetry(cfg, link, store, KEY, tmp_path / "fstate")
    t.register_command(mav.MAV_CMD_HALFSAT_RESET_FILTER, lambda m: mav.MAV_RESULT_ACCEPTED)
    return t, link, store


def run(t, s, t0, t1, dt=0.1, sleep=0.001):
    n = int(round((t1 - t0) / dt))
    for i in range(n):
        now = t0 + i * dt
        s.t_s = now
        t.tick(s, now)
        time.sleep(sleep)
    return t1


def wait_for(pred, timeout=60.0):  # a condition wait: the bound is for a stalled machine only
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_round_trip_udp_tlog_mavlogdump(tmp_path):
    """REQ-GND-TLOG: flight -> UDP loopback -> ground -> tlog; mavlogdump decodes every packet."""
    port = free_port()
    tlog = tmp_path / "flight.tlog"
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, tlog=tlog, state_dir=tmp_path / "g").start()
    try:
        t, _link, store = make_flight(tmp_path, port)
        run(t, filled_snapshot(), 0.0, 12.0)
        assert wait_for(lambda: len(st.tracker.records) >= store.next)
    finally:
        st.stop()
    packets = read_tlog(tlog)
    assert len(packets) == store.next
    assert st.downlink_auth.accepted == store.next  # every packet authentic (mission key)
    out = subprocess.run([sys.executable, str(Path(pymavlink.__file__).parent / "tools" /
                                              "mavlogdump.py"), "--dialect", "halfsat", str(tlog)],
                         env=dialect_env(tmp_path), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    assert len(lines) == len(packets)
    assert not [ln for ln in lines if "BAD_DATA" in ln or "UNKNOWN" in ln]
    names = {ln.split()[2] for ln in lines}
    want = {c.msgname for c, _ in telemetry.MESSAGES.values()}
    assert want <= names
    nav = next(ln for ln in lines if "HALFSAT_NAV_STATE" in ln)
    assert "r_eci" in nav and "record_seq" in nav


def test_link_loss_backlog_fills_every_gap_in_order(tmp_path):
    """REQ-SF: cut the link, request the backlog: every record on the ground, in order, once."""
    port = free_port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    try:
        t, link, store = make_flight(tmp_path, port)
        s = filled_snapshot()
        now = run(t, s, 0.0, 10.0)
        link.cut = True
        now = run(t, s, now, 25.0, sleep=0.0)           # 15 s outage
        link.cut = False
        now = run(t, s, now, 30.0)
        assert wait_for(lambda: st.tracker.missing())
        gaps = st.request_backlog()
        assert gaps and gaps[0][0] > 0
        for _ in range(40):                              # bounded: 4 s virtual per round
            now = run(t, s, now, now + 4.0)
            if wait_for(lambda: not st.tracker.missing() and len(st.tracker.records) >= store.next,
                        0.5):
                break
        run(t, s, now, now + 0.2)                     # flight stops sending: snapshot the truth
        assert wait_for(lambda: len(st.tracker.records) == store.next)
    finally:
        st.stop()
    truth = list(store.read_range(0, store.next - 1))
    got = st.tracker.ordered()
    assert [n for n, _ in got] == list(range(store.next))      # all, in order, no duplicates
    assert got == truth                                        # byte for byte
    assert st.backlog_received == sum(b - a + 1 for a, b in gaps)


def test_record_tracker_resolves_after_outage_via_anchor():
    """Packets after an outage wait for the HALFSAT_NAV_STATE anchor, then get numbered."""
    tr = RecordTracker(gap_timeout_s=1.0)
    tr.live(0, b"\x00", 0.0, anchor=0)
    for n in range(1, 10):
        tr.live(n & 0xFF, bytes([n]), float(n) * 0.1)
    # outage of 1000 records; packets 1010, 1011 arrive before the anchor 1012
    tr.live(1010 & 0xFF, b"a", 100.0)
    tr.live(1011 & 0xFF, b"b", 100.1)
    assert 1010 not in tr.records
    tr.live(1012 & 0xFF, b"c", 100.2, anchor=1012)
    assert tr.records[1010] == b"a" and tr.records[1011] == b"b" and tr.records[1012] == b"c"
    assert tr.missing() == [(10, 1009)]
    assert tr.backlog(10, b"x") and not tr.backlog(10, b"x")
    # unsynced packets separated by another outage are dropped, never misnumbered
    tr.live(7, b"p", 500.0)
    tr.live(9, b"q", 600.0)
    tr.live(10, b"r", 600.1, anchor=2058)  # 2058 & 0xFF == 10
    assert tr.records[2057] == b"q" and b"p" not in tr.records.values()
    assert tr.duplicates == 1


def _ground_command_while_flying(t, port, keyfile, tmp_path, each_tick=lambda: None,
                                 period_s=0.05):
    """Run `python -m ground command ... reset_filter` against ``t`` ticking on its own
    thread (``each_tick`` called after every tick); returns the CompletedProcess."""
    stop = threading.Event()

    def fly():
        s = filled_snapshot()
        t0 = time.monotonic()
        while not stop.is_set() and time.monotonic() - t0 < 30:
            now = time.monotonic() - t0
            s.t_s = now
            t.tick(s, now)
            each_tick()
            time.sleep(period_s)  # the spacecraft's tick rate, not a wait for a condition

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    try:
        return subprocess.run([sys.executable, "-m", "ground", "command", "--connect",
                               f"udpin:127.0.0.1:{port}", "--key", str(keyfile), "--state-dir",
                               str(tmp_path / "g"), "--timeout", "8", "reset_filter"],
                              cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                              capture_output=True, text=True, timeout=60)
    finally:
        stop.set()
        th.join(5)


def test_cli_command_prints_ack(tmp_path):
    """REQ-GND-CLI: `python -m ground command` sends one signed command and prints the ACK."""
    port = free_port()
    keyfile = signing.write_key(tmp_path / "mission.key", KEY)
    t, _link, _store = make_flight(tmp_path, port)
    out = _ground_command_while_flying(t, port, keyfile, tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "COMMAND_ACK" in out.stdout and "MAV_RESULT_ACCEPTED" in out.stdout
    assert t.verifier.accepted >= 1 and t.verifier.rej_unsigned == 0


def test_cli_refuses_world_readable_key(tmp_path):
    keyfile = signing.write_key(tmp_path / "mission.key", KEY)
    os.chmod(keyfile, 0o644)
    out = subprocess.run([sys.executable, "-m", "ground", "command", "--connect",
                          f"udpin:127.0.0.1:{free_port()}", "--key", str(keyfile), "reboot"],
                         cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "chmod 600" in out.stderr


def test_cli_refuses_key_inside_the_repository(tmp_path):
    (tmp_path / ".git").mkdir()                       # tmp_path plays a work tree
    keyfile = signing.write_key(tmp_path / "mission.key", KEY)
    out = subprocess.run([sys.executable, "-m", "ground", "command", "--connect",
                          f"udpin:127.0.0.1:{free_port()}", "--key", str(keyfile), "reboot"],
                         cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "outside the repository" in out.stderr


@pytest.mark.parametrize("bad", [["set_message_interval", "HEARTBEAT"], ["nonsense"]])
def test_encode_command_rejects_bad_arguments(bad):
    from ground.commands import encode_command

    with pytest.raises(ValueError):
        encode_command(bad[0], bad[1:])


# ----------------------------------------------------------------------------------------
# Issue 17: the ground trusts only authenticated downlink, commands only its peer.

class Forger:
    """An attacker on the network: sends to the station's port from its own socket."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", port)
        self.unsigned = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.wrong = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        signing.prepare_signer(self.wrong, os.urandom(32), 0, direction=signing.DOWNLINK)
        self.wrong.signing.timestamp = signing.signing_time_now()

    def send(self, msg, enc=None):
        self.sock.sendto(bytes(msg.pack(enc or self.unsigned)), self.dest)

    def pending(self):
        try:
            return self.sock.recv(65535)
        except BlockingIOError:
            return b""


def _forgeries():
    ack = mav.MAVLink_command_ack_message(mav.MAV_CMD_HALFSAT_RESET_FILTER,
                                          mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    nav = mav.MAVLink_halfsat_nav_state_message(
        1, 7, 2400, 1, [1.0, 2.0, 3.0], [0.0] * 3, [1.0, 0, 0, 0], [1.0] * 3, [1.0] * 3,
        [1.0] * 3, [0.0] * 4, 0, 0, 0, 0)
    rec = mav.MAVLink_halfsat_backlog_record_message(5, 3, b"abc" + bytes(246))
    text = mav.MAVLink_statustext_message(6, b"forged event")
    return [ack, nav, rec, text]


def test_forged_downlink_never_updates_state_acks_or_backlog(tmp_path):
    """Unsigned, wrong-key and reflected (the ground's own uplink key and id) downlink:
    rejected and counted, shown as an alarm, never in the view, the ACKs, the backlog."""
    port = free_port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    forger = Forger(port)
    reflect = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    signing.prepare_signer(reflect, KEY, 0, direction=signing.UPLINK)
    reflect.signing.timestamp = signing.signing_time_now()
    try:
        sent = 0
        for m in _forgeries():
            for enc in (None, forger.wrong, reflect):
                forger.send(m, enc)
                sent += 1
        # then the genuine spacecraft: once its packets are in, the forgeries were handled
        t, _link, store = make_flight(tmp_path, port)
        run(t, filled_snapshot(), 0.0, 3.0)
        # one socket queue, in order: the forgeries were handled before these
        assert wait_for(lambda: st.downlink_auth.accepted >= store.next)
    finally:
        st.stop()
    assert not [m for m in st._acks if m.get_type() == "COMMAND_ACK"]
    assert st.tracker.records.get(5) != b"abc" and st.backlog_received == 0
    d = st.state.d
    assert d["nav"]["r_eci_m"] != [1.0, 2.0, 3.0]
    assert not any(e["text"] == "forged event" for e in d["events"])
    assert {"unsigned", "signature", "reflected"} <= {k for k, v in st.rejected.items() if v}
    assert sum(st.rejected.values()) == sent
    assert any(a["name"] == "auth" for a in st.state.alarms(time.time()))


def test_cli_command_ignores_a_forged_ack(tmp_path):
    """A forged COMMAND_ACK made `python -m ground command ... reset_filter` print ACCEPTED
    and exit 0. The genuine spacecraft here has no reset handler (UNSUPPORTED): the CLI
    must report that, whatever the forger sends."""
    port = free_port()
    keyfile = signing.write_key(tmp_path / "mission.key", KEY)
    link = DropLink(UdpLink("127.0.0.1", port))
    t = telemetry.Telemetry(telemetry.validate_config({}), link,
                            RecordStore(tmp_path / "rec"), KEY, tmp_path / "fstate")
    forger = Forger(port)
    ack = _forgeries()[0]

    def forge():
        forger.send(ack)
        forger.send(ack, forger.wrong)

    out = _ground_command_while_flying(t, port, keyfile, tmp_path, forge, period_s=0.02)
    assert "MAV_RESULT_UNSUPPORTED" in out.stdout, out.stdout + out.stderr
    assert out.returncode == 1


def test_commands_go_only_to_the_authenticated_peer(tmp_path):
    """The station sent every signed command to every address that ever sent it a datagram."""
    port = free_port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    stranger = Forger(port)
    try:
        stranger.send(_forgeries()[3])                  # says hello first
        t, _link, store = make_flight(tmp_path, port)
        run(t, filled_snapshot(), 0.0, 1.0)
        assert wait_for(lambda: st.downlink_auth.accepted >= 1)
        st.send(mav.MAVLink_command_long_message(1, 0, mav.MAV_CMD_HALFSAT_RESET_FILTER, 0,
                                                 0, 0, 0, 0, 0, 0, 0))
        for _ in range(100):                            # bounded: until the spacecraft has it
            run(t, filled_snapshot(), 1.0, 1.1)
            if t.verifier.accepted:
                break
        assert t.verifier.accepted == 1
    finally:
        st.stop()
    assert stranger.pending() == b""                   # sent in the same call: it is not here


def _handle_cost(n_records):
    """Python line events of Station.handle for one live packet with ``n_records`` held
    (in the modules it runs through: the station, the record tracker, the view state)."""
    from tests.test_signing import _line_events

    st = Station(f"udpin:127.0.0.1:{free_port()}", key=None)
    try:
        for n in range(n_records):
            if n % 100 != 50:                           # gaps every 100 records
                st.tracker.backlog(n, b"x")
        hb = mav.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        m = mav.MAVLink(None).decode(bytearray(hb.pack(enc)))
        st.handle(m, 1000.0)                            # warm: numbering starts
        return _line_events(lambda: st.handle(m, 1000.1),
                            ("ground/station.py", "ground/records.py", "ground/view_state.py"))
    finally:
        st.conn.close()


def test_backlog_bookkeeping_cost_does_not_grow_with_the_archive():
    """missing() sorted every record on each packet (10.5 ms at 50k records). Counted in
    Python line events (not wall time), the per-packet cost at 50k records is within 1.5x
    of the cost at 1k."""
    small, big = _handle_cost(1000), _handle_cost(50_000)
    assert big <= 1.5 * small, (small, big)


def test_record_tracker_memory_is_bounded_and_gaps_exact():
    tr = RecordTracker(max_records=1000, max_runs=50)
    rng = __import__("random").Random(1)
    truth = set()
    for n in rng.sample(range(20_000), 5000):
        tr.backlog(n, b"r")
        truth.add(n)
    assert len(tr.records) <= 1000 and len(tr._starts) <= 50
    gaps = tr.missing()
    held = set(range(min(truth), max(truth) + 1)) - {x for a, b in gaps for x in range(a, b + 1)}
    assert truth <= held                                # never reports a held record missing
    assert tr.missing_count == sum(b - a + 1 for a, b in gaps)
    # a record that arrives inside a gap already given up is dropped (as a duplicate)
    assert tr.abandoned + tr.missing_count + len(truth) - tr.duplicates == max(truth) - min(truth) + 1
    assert tr.backlog(next(iter(truth)), b"r") is False  # a duplicate, even once evicted
    # exact bookkeeping without the bounds: gaps are the complement of what was received
    tr = RecordTracker()
    for n in rng.sample(range(3000), 1500):
        tr.backlog(n, b"r")
    ks = sorted(tr.records)
    want = [(a + 1, b - 1) for a, b in zip(ks, ks[1:], strict=False) if b > a + 1]
    assert tr.missing() == want and tr.missing_count == sum(b - a + 1 for a, b in want)


def test_station_without_a_key_is_a_monitor_that_says_so(tmp_path):
    """No key: unsigned telemetry shows (an explicit monitor mode), a standing alarm says it
    is unauthenticated, and commanding is refused."""
    port = free_port()
    st = Station(f"udpin:127.0.0.1:{port}", key=None).start()
    try:
        cfg = telemetry.validate_config({"telemetry": {"sign_downlink": False}})
        t, _link, store = make_flight(tmp_path, port, cfg)
        run(t, filled_snapshot(), 0.0, 2.0)
        assert wait_for(lambda: len(st.tracker.records) >= store.next)
    finally:
        st.stop()
    assert st.state.d["nav"]["r_eci_m"] is not None
    assert any(a["text"] == "downlink not authenticated (no key)"
               for a in st.state.alarms(time.time()))
    with pytest.raises(RuntimeError, match="mission key"):
        st.send(mav.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3))


def test_udpout_station_commands_a_udpin_spacecraft_first(tmp_path):
    """A spacecraft on udpin downlinks only to a sender that signed a packet; a station on
    udpout (its address configured) speaks first and gets the ACK."""
    sc = UdpLink("127.0.0.1", 0, listen=True)
    t = telemetry.Telemetry(telemetry.validate_config({}), sc, RecordStore(tmp_path / "rec"),
                            KEY, tmp_path / "fstate")
    t.register_command(mav.MAV_CMD_HALFSAT_RESET_FILTER, lambda m: mav.MAV_RESULT_ACCEPTED)
    st = Station(f"udpout:127.0.0.1:{sc.local_port}", key=KEY, state_dir=tmp_path / "g").start()
    stop = threading.Event()

    def fly():
        s = filled_snapshot()
        t0 = time.monotonic()
        while not stop.is_set() and time.monotonic() - t0 < 30:
            t.tick(s, time.monotonic() - t0)
            time.sleep(0.02)
    th = threading.Thread(target=fly, daemon=True)
    th.start()
    try:
        ack = st.command("reset_filter", timeout=8.0)
    finally:
        stop.set()
        th.join(5)
        st.stop()
        sc.close()
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------- viewer state (issue 24)

def _msg(m):
    """Decode a packed message as the station would (fields as received)."""
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.MAVLink(None).decode(bytearray(m.pack(enc)))


def _exec_stats(cpu_load):
    return _msg(mav.MAVLink_halfsat_exec_stats_message(
        0, 0, 0, 0, cpu_load, 0.0, 0.0, 0.0, 2, 0, 0, 0, 0, 0, 0, 0))


def test_alarm_stays_until_acknowledged_and_the_ack_is_logged():
    from ground.view_state import ViewState

    vs = ViewState(limits={"stale_s": 1e9})    # only the CPU alarm in play
    vs.update(_exec_stats(0.97), 100.0)          # over ALARM_LIMITS["cpu_load"] = 0.8
    vs.update(_exec_stats(0.10), 101.0)          # the condition ended before anyone looked
    (a,) = vs.alarm_states(102.0)
    assert a["key"] == "cpu" and a["since"] == 100.0 and not a["active"] and not a["acked"]
    assert "CPU load 97%" in a["text"]
    assert vs.alarm_states(500.0)[0]["key"] == "cpu"   # still there: not acknowledged
    vs.acknowledge("cpu", now=510.0)
    assert vs.alarm_states(511.0) == []          # cleared and acknowledged: gone
    # acknowledged while active: stays, marked, until the condition ends
    vs.update(_exec_stats(0.9), 520.0)
    vs.acknowledge("cpu", now=521.0)
    (a,) = vs.alarm_states(522.0)
    assert a["active"] and a["acked"] and a["acked_t"] == 521.0
    vs.update(_exec_stats(0.2), 523.0)
    assert vs.alarm_states(524.0) == []
    assert [(e["t"], e["state"]) for e in vs.acks_log] == [(510.0, "cleared"), (521.0, "active")]
    ground = [e for e in vs.events if e["source"] == "ground"]
    assert len(ground) == 2 and "alarm acknowledged (cleared, by viewer): CPU load 97%" in ground[0]["text"]
    with pytest.raises(ValueError, match="no raised alarm"):
        vs.acknowledge("cpu")


def test_event_history_keeps_more_than_the_last_few_with_severity_names():
    from ground.view_state import ViewState

    vs = ViewState()
    for k in range(30):
        vs.update(_msg(mav.MAVLink_statustext_message(k % 8, f"event {k}".encode())), 200.0 + k)
    snap = json.loads(vs.snapshot(now=300.0))
    hist = json.loads(vs.history())["events"]
    assert [e["text"] for e in hist] == [f"event {k}" for k in range(30)]
    assert [e["n"] for e in hist] == sorted({e["n"] for e in hist})      # numbered, in order
    assert [e["text"] for e in snap["events"]] == [f"event {k}" for k in range(10, 30)]
    names = {e["severity"]: e["severity_name"] for e in hist}
    assert names[0] == "emergency" and names[3] == "error" and names[4] == "warning"
    assert names[7] == "debug"


def test_command_log_records_results_timeouts_and_param_echoes(tmp_path):
    """Through a real station and spacecraft telemetry: every command and parameter change
    sent is logged with the result its ACK carried (the flight side's own verdict)."""
    port = free_port()
    t, fl_link, _store = make_flight(tmp_path, port)
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    stop = threading.Event()

    def fly():
        s = filled_snapshot()
        k = 0
        while not stop.is_set():
            t.tick(s, 0.1 * k)
            k += 1
            stop.wait(0.05)

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    try:
        assert st.command("reset_filter", timeout=120).result == mav.MAV_RESULT_ACCEPTED
        ack = st.command("save_checkpoint", timeout=120)      # no handler on this spacecraft
        pv = st.set_param("TLM_NAV_HZ", 3.0, timeout=120)
        assert pv is not None   # the value really in use (the budget may cap it)
        stop.set()
        th.join(30)
        assert not th.is_alive()  # the spacecraft really stopped: no answer can come
        assert st.command("reset_filter", timeout=0.3) is None  # nobody answers now
    finally:
        stop.set()
        st.stop()
        fl_link.inner.close()
    log = list(st.state.commands)
    assert [(c["name"], c["args"]) for c in log] == [
        ("reset_filter", []), ("save_checkpoint", []), ("param_set", ["TLM_NAV_HZ", "3"]),
        ("reset_filter", [])]
    assert log[0]["result"] == mav.MAV_RESULT_ACCEPTED and log[0]["result_name"] == "ACCEPTED"
    assert log[1]["result"] == ack.result and log[1]["result_name"] == \
        mav.enums["MAV_RESULT"][ack.result].name.removeprefix("MAV_RESULT_")
    assert log[2]["result_name"] == f"value {pv.param_value:g}"
    assert log[3]["result_name"] == "no ACK in 0.3 s" and log[3]["ack_t"] is None
    assert all(c["ack_t"] >= c["t"] for c in log[:3])
    assert json.loads(st.state.snapshot())["commands"] == json.loads(json.dumps(log))


def test_package_docstring_names_every_ground_module():
    """ground/__init__'s module list (issue 19) names each module and subpackage of ground/."""
    import ast

    root = Path(__file__).resolve().parent.parent / "ground"
    doc = ast.get_docstring(ast.parse((root / "__init__.py").read_text()))
    names = {p.stem for p in root.glob("*.py") if p.stem != "__init__"}
    names |= {d.name for d in root.iterdir() if (d / "__init__.py").is_file()}
    assert {"station", "view_state", "records", "viewer"} <= names
    assert [n for n in sorted(names) if f"``{n}``" not in doc] == []


def test_every_ground_name_imported_in_the_repository_exists():
    """Every ``from ground.X import Y`` in the tree (bench, hil, tests, ground, also inside
    functions: imports done only when a path runs) names something ``ground.X`` has, so a
    moved name cannot leave a caller behind (bench/telemetry.py imports RecordTracker from
    ground.station, which re-exports it)."""
    import ast
    import importlib

    root = Path(__file__).resolve().parent.parent
    seen, missing = 0, []
    for top in ("bench", "hil", "tests", "ground", "tools"):
        for p in sorted((root / top).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if (isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                        and node.module.split(".")[0] == "ground"):
                    mod = importlib.import_module(node.module)
                    for a in node.names:
                        seen += 1
                        if not hasattr(mod, a.name):
                            try:
                                importlib.import_module(f"{node.module}.{a.name}")
                            except ImportError:
                                missing.append(f"{p.relative_to(root)}:{node.lineno} "
                                               f"{node.module}.{a.name}")
    assert seen >= 20, seen
    assert missing == []
