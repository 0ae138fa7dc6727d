"""The halfsat live ground station: receive, authenticate, log, number records, command.

* Transport: ``udpin:``/``udpout:`` UDP sockets or a serial device through
  ``pymavlink.mavutil`` (:mod:`ground.ports`); packets are framed and checked with
  :mod:`flight.link.signing` and decoded with the halfsat dialect module generated from
  ``flight/link/mavlink/halfsat.xml``.
* Telemetry log: every packet the station accepts (with a key: authenticated ones only)
  goes to a standard ``.tlog`` (:mod:`ground.tlog`).
* Store and forward (ground half, see ``flight/link/store_forward.py``): live packets
  are numbered with their on-board record numbers by :class:`ground.records.RecordTracker`,
  and :meth:`Station.request_backlog` asks for exactly the missing ones.
* Commanding: COMMAND_LONG (:mod:`ground.commands`) and PARAM_SET/REQUEST signed with
  the mission key (:mod:`flight.link.signing`), with a persistent signing timestamp.
* Every accepted live message updates a :class:`ground.view_state.ViewState`, which the
  web viewer shows; :class:`ground.replay.Replay` plays a tlog into one instead.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from pathlib import Path

from flight.link import signing
from flight.link.mavlink import halfsat as mav
from ground.commands import GCS_COMPID, GCS_SYSID, encode_command
from ground.ports import _open_port
from ground.records import RecordTracker
from ground.tlog import TlogWriter
from ground.view_state import ViewState

__all__ = ["Station"]


class Station:
    """Live ground station on one connection (UDP socket or pymavlink serial).

    ``key``: mission key bytes. With it, every downlink packet must carry a valid
    signature made with the *downlink* key derived from it (and a fresh timestamp):
    anything else (unsigned, wrong key, replayed, our own system id) is counted in
    :attr:`rejected` by reason, shown as the ``auth`` alarm, and never updates the
    view, acknowledges a command, fills the backlog or reaches the tlog. Commands
    are signed with the *uplink* key. Without a key the station is a monitor: it
    shows what arrives, unauthenticated (a standing alarm says so), and cannot
    command.

    ``peer``: ``HOST:PORT`` of the spacecraft for ``udpin`` (commands go there
    only); without it the station replies to the first sender of authenticated
    downlink, pinned while it keeps sending (:class:`_UdpPort`; every change is
    printed on stderr and counted in ``peer_changes``). ``state_dir``: where the uplink signing timestamp persists.
    """

    def __init__(self, connect: str, key: bytes | None = None, tlog: str | Path | None = None,
                 state_dir: str | Path | None = None, baud: int = 57600, link_id: int = 0,
                 target_system: int = 1, limits: dict | None = None, peer: str | None = None):
        self.conn = _open_port(connect, baud, peer)
        self.peer_changes = 0
        self.key = key
        self.target_system = target_system
        self.tlog = TlogWriter(tlog) if tlog else None
        self.state = ViewState(limits)
        self.tracker = RecordTracker()
        self._parser = mav.MAVLink(None)
        self._framer = signing.UplinkFramer(signing.framer_table(mav.mavlink_map),
                                            own_sysid=GCS_SYSID, require_signed=key is not None,
                                            count_unsigned=True)  # unsigned downlink: an alarm
        self._enc = mav.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._ts = None
        self.downlink_auth = (signing.UplinkVerifier(key, direction=signing.DOWNLINK,
                                                     own_sysid=GCS_SYSID) if key else None)
        if key is not None:
            sd = Path(state_dir or Path.home() / ".local" / "state" / "halfsat-ground")
            sd.mkdir(parents=True, exist_ok=True)
            self._ts = signing.TimestampStore(sd / "uplink_timestamp")
            if self._ts.restore_error:  # replaced, never fatal: say so once
                print(f"ground: signing timestamp reset: {self._ts.restore_error}",
                      file=sys.stderr)
            signing.prepare_signer(self._enc, key, link_id, direction=signing.UPLINK)
        self.live_compid: int | None = None
        self.backlog_received = 0
        self.bad_packets = 0
        self.rejected = dict.fromkeys(("unsigned", "signature", "replay", "reflected",
                                       "malformed"), 0)
        self._next_link_stats = 0.0
        self._acks: collections.deque = collections.deque(maxlen=64)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tx_lock = threading.Lock()
        self.state.set_link(authenticated=key is not None)

    # ------------------------------------------------------------ receive
    def start(self) -> Station:
        self._thread = threading.Thread(target=self._run, name="ground-rx", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.tlog:
            self.tlog.close()
        self.conn.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.poll()
            time.sleep(0.002)

    _REASON = {signing.UNSIGNED: "unsigned", signing.BAD_SIGNATURE: "signature",
               signing.REPLAY: "replay", signing.REFLECTED: "reflected",
               signing.MALFORMED: "malformed"}

    def poll(self) -> int:
        """Read and handle whatever is waiting (bounded); return packets handled."""
        n = 0
        for _ in range(256):
            try:
                data = self.conn.recv()
            except OSError:
                return n
            if not data:
                return n
            t_rx = time.time()
            for frame, status in self._framer.feed(data, time.monotonic(), self.conn.datagrams):
                n += self.receive(frame, status, t_rx)
        return n

    def receive(self, frame: bytes, status: int = signing.ACCEPT, t_rx: float | None = None) -> int:
        """One framed packet (:class:`flight.link.signing.UplinkFramer` status): authenticate,
        decode, handle. Returns 1 if it was handled, 0 if rejected."""
        t_rx = time.time() if t_rx is None else t_rx
        auth = self.downlink_auth
        if status == signing.ACCEPT and auth is not None:
            status = auth.check(frame)
        elif status != signing.ACCEPT and auth is not None:
            auth.count(status)
        if status != signing.ACCEPT:
            if status == signing.MALFORMED and auth is None:
                self.bad_packets += 1
            self.rejected[self._REASON[status]] += 1
            self.state.set_link(auth_fail=sum(self.rejected.values()))
            return 0
        try:
            m = self._parser.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - CRC-valid but undecodable: count it
            self.bad_packets += 1
            return 0
        if auth is not None and self.conn.confirm():  # authenticated: the spacecraft
            self.peer_changes += 1
            print(f"ground: spacecraft address now {self.conn.peer[0]}:{self.conn.peer[1]} "
                  f"(learned from signed downlink; --peer pins it)", file=sys.stderr)
        self.handle(m, t_rx, authenticated=auth is not None)
        return 1

    def handle(self, m, t_rx: float, authenticated: bool = False) -> None:
        """One decoded packet: log, number, fold into the view.

        With a key, only packets :meth:`receive` authenticated may come here
        (``authenticated=True``); anything else is rejected and counted.
        """
        if m.get_type() == "BAD_DATA":
            self.bad_packets += 1
            return
        if self.downlink_auth is not None and not authenticated:
            self.rejected["unsigned"] += 1
            self.state.set_link(auth_fail=sum(self.rejected.values()))
            return
        buf = bytes(m.get_msgbuf())
        if self.tlog:
            self.tlog.write(buf, t_rx)
        typ = m.get_type()
        if typ == "HALFSAT_BACKLOG_RECORD":
            inner = bytes(m.data[:m.len])
            if self.tracker.backlog(m.record_seq, inner):
                self.backlog_received += 1
            return
        if self.live_compid is None and typ == "HEARTBEAT":
            self.live_compid = m.get_srcComponent()
        if m.get_srcComponent() == (self.live_compid or 1):
            anchor = m.record_seq if typ == "HALFSAT_NAV_STATE" else None
            self.tracker.live(m.get_seq(), buf, t_rx, anchor)
        self.state.update(m, t_rx)
        if typ in ("COMMAND_ACK", "PARAM_VALUE"):
            with self._cv:
                self._acks.append(m)
                self._cv.notify_all()
        a = self.downlink_auth
        tr = self.tracker
        link = {"records": len(tr.records), "missing": tr.missing_count,
                "duplicates": tr.duplicates, "backlog_received": self.backlog_received,
                "auth_ok": a.accepted if a else None,
                "auth_fail": sum(self.rejected.values()) if a else None}
        if t_rx >= self._next_link_stats:  # the 10 s loss window: twice a second is enough
            self._next_link_stats = t_rx + 0.5
            link["loss_pct"] = tr.recent_loss_pct()
        self.state.set_link(**link)

    # ------------------------------------------------------------ transmit
    def send(self, msg) -> bytes:
        """Sign (mission key) and send one message; returns the packet."""
        if self._ts is None:
            raise RuntimeError("no mission key: uplink must be signed (give --key FILE)")
        with self._tx_lock:
            self._enc.signing.timestamp = self._ts.next()
            buf = bytes(msg.pack(self._enc))
            self.conn.write(buf)
        return buf

    def _wait(self, pred, timeout: float):
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                for m in list(self._acks):
                    if pred(m):
                        self._acks.remove(m)
                        return m
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)

    def wait_link(self, timeout: float) -> bool:
        """Wait until a packet from the spacecraft has arrived (UDP learns its address).

        At once True when the spacecraft's address is configured (``udpout:``, ``--peer``,
        serial): the station may speak first (a spacecraft on ``udpin`` downlinks only to
        a sender that has signed a packet)."""
        if getattr(self.conn, "fixed", True):
            return True
        end = time.monotonic() + timeout
        while self.state.last_rx is None and time.monotonic() < end:
            time.sleep(0.01)
        return self.state.last_rx is not None

    def _logged_send(self, msg, name: str, args, command: int | None):
        """Send ``msg``, recorded in the command log (:meth:`ViewState.log_command`)
        before it goes, so its answer always finds it; a send error is its result."""
        entry = self.state.log_command(name, args, command)
        try:
            self.send(msg)
        except (OSError, RuntimeError) as exc:
            self.state.command_done(entry, f"not sent: {exc}")
            raise
        return entry

    def command(self, name: str, args=(), timeout: float = 3.0):
        """Send a named command; return its COMMAND_ACK message or None on timeout.
        Logged with its result in the command log (``ViewState.commands``)."""
        msg = encode_command(name, args, self.target_system)
        if not self.wait_link(timeout):
            self.state.command_done(self.state.log_command(name, args, msg.command),
                                    "not sent: no link")
            return None
        with self._cv:
            self._acks.clear()
        entry = self._logged_send(msg, name, args, msg.command)
        ack = self._wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == msg.command,
                         timeout)
        if ack is None:
            self.state.command_done(entry, f"no ACK in {timeout:g} s")
        return ack

    def set_param(self, name: str, value: float, timeout: float = 3.0):
        """PARAM_SET; return the echoed PARAM_VALUE (shows the value really in use) or None."""
        if not self.wait_link(timeout):
            return None
        entry = self._logged_send(
            mav.MAVLink_param_set_message(self.target_system, 0, name.encode()[:16],
                                          float(value), mav.MAV_PARAM_TYPE_REAL32),
            "param_set", [name, f"{float(value):g}"], None)
        pv = self._wait(lambda m: m.get_type() == "PARAM_VALUE"
                        and m.param_id.rstrip("\x00") == name, timeout)
        if pv is None:
            self.state.command_done(entry, f"no PARAM_VALUE in {timeout:g} s")
        return pv

    def request_params(self) -> None:
        self.send(mav.MAVLink_param_request_list_message(self.target_system, 0))

    def request_backlog(self, max_ranges: int = 8) -> list[tuple[int, int]]:
        """Ask for every missing record range (up to ``max_ranges``); return them."""
        gaps = self.tracker.missing()[:max_ranges]
        for a, b in gaps:
            self._logged_send(encode_command("request_backlog", [a, b], self.target_system),
                              "request_backlog", [a, b], mav.MAV_CMD_HALFSAT_REQUEST_BACKLOG)
        return gaps
