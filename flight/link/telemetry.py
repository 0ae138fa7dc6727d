"""MAVLink 2 telemetry downlink and signed commanding uplink.

What goes down (rates in the ``[telemetry.rates_hz]`` config table; field by
field in ``docs/icd.md``): standard common.xml messages where they fit
(HEARTBEAT with the custom modes of :mod:`flight.link.mavlink.modes`, SYS_STATUS, ATTITUDE,
ATTITUDE_QUATERNION, ATTITUDE_QUATERNION_COV, HIGHRES_IMU, GPS_RAW_INT,
ESTIMATOR_STATUS, TIMESYNC, STATUSTEXT events, COMMAND_ACK, PARAM_VALUE) and
the halfsat dialect (``flight/link/mavlink/halfsat.xml``) for the orbital state:
HALFSAT_NAV_STATE, HALFSAT_IMU_ERRORS, HALFSAT_AIDING_ERRORS,
HALFSAT_EXEC_STATS, HALFSAT_BACKLOG_RECORD. Packets are encoded by the
mavgen-generated dialect module (pymavlink's encoder) and signed with the
mission key (:mod:`flight.link.signing`).

Store and forward: every packet sent by the live component is recorded in the
:class:`flight.link.store_forward.RecordStore`; its MAVLink ``seq`` byte is the low
byte of its 32-bit record number and HALFSAT_NAV_STATE carries the full
number of itself, so the ground numbers every record it receives and finds
the gaps. MAV_CMD_HALFSAT_REQUEST_BACKLOG downlinks a range again, in order,
wrapped in HALFSAT_BACKLOG_RECORD from a separate component id (its own
``seq`` space), within a byte budget that leaves the live set alone.

Uplink: only MAVLink 2 packets signed with the uplink key (derived from the
mission key, :func:`flight.link.signing.derive_key`; the downlink is signed with the
other direction's key) are acted upon; unsigned, wrong-key, replayed, reflected
(our own system id) and malformed packets are rejected, counted
(HALFSAT_EXEC_STATS, SYS_STATUS errors_comm and errors_count1..4) and reported
(STATUSTEXT, at most one per kind per 10 s). Accepted: COMMAND_LONG (answered
by COMMAND_ACK), the parameter protocol (PARAM_REQUEST_LIST, PARAM_REQUEST_READ,
PARAM_SET, answered by PARAM_VALUE), TIMESYNC and the mission protocol's requests
(an empty mission, uploads DENIED); the standard requests QGroundControl and MAVProxy
make (REQUEST_MESSAGE, AUTOPILOT_VERSION, GET_HOME_POSITION, GET_MESSAGE_INTERVAL) get
the documented answers of ``docs/icd.md`` section 4. The framer discards every other
message id by its header, before any CRC.

Uplink work per call is bounded (``uplink_budget_bytes``, ``uplink_budget_ms``,
:attr:`Telemetry.MAX_READS` datagrams). A UDP datagram is first judged in O(1) by
its first bytes (:meth:`flight.link.signing.UplinkFramer.screen`; a genuine station
sends one packet per datagram, at its start): refused headers and single frames
cost no byte budget, so a flood is drained at the socket's rate until the time
budget or MAX_READS, the rest waits for the next tick; other datagrams are
scanned while the byte budget lasts (a datagram larger than what is left is cut,
past the time budget the rest of a datagram is dropped unexamined) and drained
unscanned after. Hitting the budget is counted (:attr:`Telemetry.budget_hits`,
``budget_dropped_bytes``) and reported (STATUSTEXT, at most one per 10 s).

Quaternion convention: the filter's JPL ``[x, y, z, w]`` with ``A(q)`` mapping
the reference frame to body is converted to MAVLink's scalar-first Hamilton
quaternion (rotating body vectors into the reference frame) in one place,
:func:`flight.link.mavlink_attitude.q_mavlink_from_jpl`.

Rate of the cyclic call: :meth:`Telemetry.tick` is meant for a slow rate group
(1 to 10 Hz). It allocates transient Python objects (the generated encoder
builds a message object per packet) but holds no growing state: the
allocation test checks zero net growth per cycle.

What lives where: this module is the service (:class:`Telemetry`: scheduling, the
uplink, commands, parameters, events, the service budget). The ``[telemetry]`` schema
and loader are in :mod:`flight.link.telemetry_config`, the attitude conversions in
:mod:`flight.link.mavlink_attitude`, the packet-size and bandwidth estimate in
:mod:`flight.link.bandwidth`, the message builders in :mod:`flight.link.downlink_messages`.
The names of ``__all__`` stay importable from here, the one place callers take the
telemetry service and its config from.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

from flight.link import signing
from flight.link.bandwidth import bandwidth_estimate, packet_bytes
from flight.link.downlink_messages import build_message
from flight.link.mavlink import halfsat as mav
from flight.link.mavlink_attitude import euler_cov_from_body_cov, q_mavlink_from_jpl
from flight.link.params import ParamTable
from flight.link.store_forward import RecordStore
from flight.link.telemetry_config import (MAX_RATE_HZ, MESSAGES, SCHEMA, load_config,
                                          validate_config)
from flight.link.telemetry_types import NavSnapshot

__all__ = [
    "SCHEMA", "MESSAGES", "load_config", "validate_config", "q_mavlink_from_jpl",
    "euler_cov_from_body_cov", "bandwidth_estimate", "packet_bytes", "Telemetry",
    "MAX_BACKLOG_PACKET",
]

STATUSTEXT_CHARS = 50
"""Characters in one STATUSTEXT packet."""
MAX_EVENT_CHARS = 200
"""Longest event text downlinked (4 chunks); longer texts are cut."""
SW_VERSION = (0, 1, 0)
"""Flight software version in AUTOPILOT_VERSION (setup.cfg's ``version``)."""
MAX_BACKLOG_PACKET = 249
"""Largest stored packet HALFSAT_BACKLOG_RECORD can carry (its data[] length)."""


def _name16(s: str) -> bytes:
    return s.encode("ascii")[:16]


class Telemetry:
    """Downlink scheduler, store-and-forward recorder and signed-uplink handler.

    ``cfg``: validated ``telemetry`` dict (:func:`load_config`). ``link``: an
    object with ``write(bytes)`` and non-blocking ``read() -> bytes``
    (:mod:`flight.link.telemetry_link`). ``store``: the on-board record store.
    ``key``: the 32-byte mission key. ``budget_clock``: seconds, the clock of the uplink's
    time budget (default :func:`time.perf_counter`; the App gives its executive clock).
    ``state_dir``: where the outgoing signing
    timestamp and the uplink replay state persist. ``params``: the table the
    parameter protocol serves (telemetry adds its TLM_* rate parameters).

    The application registers its commands with :meth:`register_command`
    (MAV_CMD_HALFSAT_RESET_FILTER, MAV_CMD_HALFSAT_SAVE_CHECKPOINT,
    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN); MAV_CMD_SET_MESSAGE_INTERVAL and
    MAV_CMD_HALFSAT_REQUEST_BACKLOG are served here.
    """

    REJECT_REPORT_S = 10.0
    UPLINK_IDS = (mav.MAVLink_command_long_message.id, mav.MAVLink_param_request_list_message.id,
                  mav.MAVLink_param_request_read_message.id, mav.MAVLink_param_set_message.id,
                  mav.MAVLink_timesync_message.id, mav.MAVLink_mission_request_list_message.id,
                  mav.MAVLink_mission_count_message.id, mav.MAVLink_mission_clear_all_message.id,
                  mav.MAVLink_mission_request_int_message.id,
                  mav.MAVLink_mission_request_message.id)
    """Message ids the uplink acts on; the framer drops every other id by its header."""
    MIN_READS = 8
    """Reads per tick that the time budget cannot stop (the byte budget still bounds them):
    a few commands always get through on a loaded machine."""
    MAX_READS = 512
    """Datagrams per tick at most (the bound on the simulated clock, where the time budget
    never runs out): 5120/s at 10 Hz, above a 1000/s flood of any kind."""

    def __init__(self, cfg: dict, link, store: RecordStore, key: bytes, state_dir: str | Path,
                 params: ParamTable | None = None, clock=time.monotonic,
                 budget_clock=time.perf_counter):
        self.cfg = cfg
        self.link = link
        self.store = store
        self._key = key
        state = Path(state_dir)
        state.mkdir(parents=True, exist_ok=True)
        booted_before = (state / "downlink_timestamp").exists()
        self._ts = signing.TimestampStore(state / "downlink_timestamp")
        # a lost or corrupt replay state restarts above the best time the board has: the
        # reservation of its own signing clock (above every downlink timestamp it sent)
        self.verifier = signing.UplinkVerifier(key, state / "uplink_state.json",
                                               direction=signing.UPLINK, own_sysid=cfg["sysid"],
                                               floor_ts=self._ts.previous_ceiling,
                                               expect_state=booted_before)
        self._framer = signing.UplinkFramer(
            signing.framer_table(mav.mavlink_map, self.UPLINK_IDS), own_sysid=cfg["sysid"],
            partial_timeout_s=cfg["uplink_partial_timeout_s"])
        # UDP: a datagram is a unit; serial links say ``datagrams = False`` (a byte stream)
        self._datagrams = bool(getattr(link, "datagrams", True))
        self._budget_bytes = cfg["uplink_budget_bytes"]
        self._budget_s = cfg["uplink_budget_ms"] * 1e-3
        self.budget_hits = 0
        self.budget_dropped_bytes = 0
        self.persist_errors = 0
        self._last_budget_report = -1e9
        self._enc = mav.MAVLink(None, srcSystem=cfg["sysid"], srcComponent=cfg["compid"])
        self._enc_backlog = mav.MAVLink(None, srcSystem=cfg["sysid"],
                                        srcComponent=cfg["backlog_compid"])
        if cfg["sign_downlink"]:
            for enc in (self._enc, self._enc_backlog):
                signing.prepare_signer(enc, key, cfg["link_id"], direction=signing.DOWNLINK)
        self._dec = mav.MAVLink(None)
        self._clock = clock
        # the uplink's time budget runs on the executive's clock (seconds): real time on the
        # OBC, simulated time in HIL runs, which stay deterministic (the byte budget holds)
        self._budget_clock = budget_clock
        self.params = params if params is not None else ParamTable()
        self.rates_hz = dict(cfg["rates_hz"])
        self._default_rates = dict(cfg["rates_hz"])
        self._next_due = dict.fromkeys(self.rates_hz, 0.0)
        self._by_msgid = {MESSAGES[k][0].id: k for k in MESSAGES}
        for k, (_cls, pname) in MESSAGES.items():
            self.params.add(pname, self.rates_hz[k], 0.0, MAX_RATE_HZ, unit="Hz",
                            doc=f"telemetry rate of {k.upper()}", on_set=self._on_rate_param)
        self._commands = {
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda m: self._queue_ok(self._autopilot_version()),
            # a spacecraft has no home: a documented refusal, not "unknown command"
            mav.MAV_CMD_GET_HOME_POSITION: lambda m: mav.MAV_RESULT_DENIED,
            mav.MAV_CMD_HALFSAT_REQUEST_BACKLOG: self._cmd_backlog,
        }
        self._service: deque = deque()          # queued (encoder, message) pairs
        self._backlog: deque = deque()           # pending (first, last) ranges
        self._backlog_iter = None
        self._tokens = cfg["service_bytes_s"]  # one second of answers at boot
        self._event_tokens = float(cfg["event_burst"])
        self.events_dropped = 0
        self._events_unreported = 0
        self._last_drop_report = -1e9
        self._event_id = 0
        self.service_dropped = 0
        self._last_tick = None
        self._last_reject_report = [-1e9] * 6
        self.write_errors = 0
        self.sent_packets = 0
        self.sent_bytes = 0
        self.timesync_rtt_s = float("nan")
        self._now = 0.0
        self._snap: NavSnapshot | None = None
        for err in (self._ts.restore_error, self.verifier.restore_error):
            if err:  # a corrupt state file at boot: fresh file, named in an event
                self.event(f"state reset: {err}", mav.MAV_SEVERITY_WARNING)
        self._params_path = state / "params.json"
        self.param_persist_errors = 0
        self.restore_params()

    # ------------------------------------------------------------ parameter persistence
    def restore_params(self, report: bool = True) -> int:
        """Apply the values saved by signed PARAM_SETs (``<state_dir>/params.json``).

        Each value goes through :meth:`ParamTable.set`, the path a PARAM_SET takes: the
        range and the application's callback (a rate that would saturate the link is
        refused), so a file cannot bring in what the uplink could not. Refused values,
        and a file that is not a JSON object of finite numbers, are named in an event;
        the defaults stay. Names not (yet) registered are kept in the file: the
        application calls this again after registering its own parameters. Returns the
        number of values applied. ``report=False``: refusals are not reported (a first
        pass of two, for limits that depend on each other).
        """
        saved = self._read_saved_params()
        n = 0
        for name, value in saved.items():
            p = self.params.get(name)
            if p is None or p.value == value:
                continue
            ok, why = self.params.set(name, value)
            if ok:
                n += 1
            elif report:
                self.event(f"saved parameter refused: {why}", mav.MAV_SEVERITY_WARNING)
        return n

    def _read_saved_params(self) -> dict:
        import json

        try:
            raw = json.loads(self._params_path.read_text(encoding="ascii"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as exc:
            self.event(f"state reset: params.json: {exc}", mav.MAV_SEVERITY_WARNING)
            return {}
        if not isinstance(raw, dict) or not all(
                isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(v) for k, v in raw.items()):
            self.event("state reset: params.json: not an object of finite numbers",
                       mav.MAV_SEVERITY_WARNING)
            return {}
        return {k: float(v) for k, v in raw.items()}

    def _persist_params(self) -> None:
        """Write every parameter's value atomically (tmp file, fsync, rename): a power
        cut leaves the old file or the new one, never a torn one."""
        import json

        saved = self._read_saved_params() if self._params_path.exists() else {}
        saved.update({p.name: p.value for p in self.params})
        try:
            signing._atomic_write(self._params_path, json.dumps(saved, sort_keys=True))
        except OSError as exc:
            self.param_persist_errors += 1
            self.event(f"parameters not saved: {exc.strerror or exc}", mav.MAV_SEVERITY_ERROR)

    # ------------------------------------------------------------ commands, params
    def register_command(self, command_id: int, fn) -> None:
        """``fn(msg) -> MAV_RESULT`` or ``(MAV_RESULT, result_param2)``, called for COMMAND_LONG."""
        self._commands[command_id] = fn

    def _on_rate_param(self, name: str, value: float) -> bool:
        key = next(k for k, (_c, p) in MESSAGES.items() if p == name)
        return self._set_rate(key, value)

    def _set_rate(self, key: str, hz: float) -> bool:
        trial = dict(self.cfg, rates_hz=dict(self.rates_hz, **{key: hz}))
        est = bandwidth_estimate(trial)
        if est["live_bytes_s"] + est["service_bytes_s"] > est["capacity_bytes_s"]:
            self.event(f"rate {key}={hz:g} Hz refused: would saturate the link", mav.MAV_SEVERITY_WARNING)
            return False
        self.rates_hz[key] = hz
        self._next_due[key] = self._now
        self.params.set_quiet(MESSAGES[key][1], hz)
        return True

    def _cmd_set_interval(self, m):
        key = self._by_msgid.get(int(m.param1))
        if key is None:
            return mav.MAV_RESULT_DENIED
        us = m.param2
        hz = 0.0 if us < 0 else (self._default_rates[key] if us == 0 else 1e6 / us)
        if hz > MAX_RATE_HZ:
            return mav.MAV_RESULT_DENIED
        return mav.MAV_RESULT_ACCEPTED if self._set_rate(key, hz) else mav.MAV_RESULT_DENIED

    def _cmd_get_interval(self, m):
        key = self._by_msgid.get(int(m.param1))
        if key is None:
            return mav.MAV_RESULT_DENIED
        hz = self.rates_hz[key]
        self._queue(mav.MAVLink_message_interval_message(
            MESSAGES[key][0].id, -1 if hz <= 0.0 else int(round(1e6 / hz))))
        return mav.MAV_RESULT_ACCEPTED

    def _queue_ok(self, msg) -> int:
        self._queue(msg)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, m):
        """MAV_CMD_REQUEST_MESSAGE: AUTOPILOT_VERSION or any live message
        once (from the last snapshot); HOME_POSITION and anything else: DENIED."""
        msgid = int(m.param1) if math.isfinite(m.param1) else -1
        if msgid == mav.MAVLink_autopilot_version_message.id:
            return self._queue_ok(self._autopilot_version())
        key = self._by_msgid.get(msgid)
        if key is not None and self._snap is not None:
            return self._queue_ok(self._build(key, self._snap))
        return mav.MAV_RESULT_DENIED

    def _autopilot_version(self):
        """AUTOPILOT_VERSION: MAVLink 2, float parameters, the mission protocol (an empty
        mission, refused uploads); flight_sw_version from the package version
        (common.xml: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE)."""
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        major, minor, patch = SW_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | mav.FIRMWARE_VERSION_TYPE_DEV
        return mav.MAVLink_autopilot_version_message(
            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.cfg["sysid"])

    def _mission(self, m, t: str) -> None:
        """The mission protocol, politely: the spacecraft holds no mission (count 0), a
        clear is accepted (there is nothing to clear), an upload is DENIED (docs/icd.md)."""
        mtype = int(getattr(m, "mission_type", 0))
        src = (m.get_srcSystem(), m.get_srcComponent())
        if t == "MISSION_REQUEST_LIST":
            self._queue(mav.MAVLink_mission_count_message(*src, 0, mtype))
            return
        result = {"MISSION_CLEAR_ALL": mav.MAV_MISSION_ACCEPTED,
                  "MISSION_COUNT": mav.MAV_MISSION_DENIED}.get(t, mav.MAV_MISSION_INVALID_SEQUENCE)
        self._queue(mav.MAVLink_mission_ack_message(*src, result, mtype))

    def _cmd_backlog(self, m):
        vals = (m.param1, m.param2, m.param3, m.param4)
        if not all(0 <= v <= 65535 and v == int(v) for v in vals):
            return mav.MAV_RESULT_DENIED
        first = (int(vals[0]) << 16) | int(vals[1])
        last = (int(vals[2]) << 16) | int(vals[3])
        if last < first:
            return mav.MAV_RESULT_DENIED
        n = self.store.count_range(first, last)
        if first < self.store.oldest:
            self.event(f"backlog {first}..{min(first + (last - first), self.store.oldest - 1)} "
                       "no longer held on board", mav.MAV_SEVERITY_WARNING)
        self._backlog.append((first, last))
        return mav.MAV_RESULT_ACCEPTED, n

    # ------------------------------------------------------------ sending
    def _send(self, msg, recorded: bool = True) -> int:
        """Encode, sign, record (live stream) and write one message; return its record number."""
        enc = self._enc if recorded else self._enc_backlog
        rec_no = self.store.next if recorded else -1
        if recorded:
            enc.seq = rec_no & 0xFF
            if msg.get_type() == "HALFSAT_NAV_STATE":
                msg.record_seq = rec_no & 0xFFFFFFFF
        if self.cfg["sign_downlink"]:
            enc.signing.timestamp = self._ts.next()
        buf = msg.pack(enc)
        if recorded:
            self.store.append(buf)
        try:
            self.link.write(buf)
        except OSError:
            self.write_errors += 1  # radio / network down: the record keeps it for the backlog
        self.sent_packets += 1
        self.sent_bytes += len(buf)
        return rec_no

    def event(self, text: str, severity: int = 6) -> bool:
        """Downlink a STATUSTEXT event now, within the event budget; False if it was dropped.

        ``severity``: MAV_SEVERITY_* (default INFO). Events are rate-limited by a token
        bucket (``events_per_s`` packets per second, ``event_burst`` at once): what
        :func:`bandwidth_estimate` counts is what can be sent. A dropped event is counted
        (:attr:`events_dropped`) and reported in an ``events dropped: N`` summary, at
        most one per 10 s, sent ahead of the next event when the budget allows. Texts longer than 50 characters (up to
        :data:`MAX_EVENT_CHARS`) go as chunks with a common non-zero STATUSTEXT ``id`` and
        ``chunk_seq`` 0, 1, ... (common.xml: a NUL in the text ends the sequence, so a
        text of an exact multiple of 50 gets an empty last chunk); an event goes whole
        or not at all.
        """
        raw = text.encode("ascii", "replace")[:MAX_EVENT_CHARS]
        if (self._events_unreported and self._event_tokens >= 1.0
                and self._now - self._last_drop_report >= self.REJECT_REPORT_S):
            note = f"events dropped: {self._events_unreported} (rate limit)".encode()
            self._events_unreported = 0
            self._last_drop_report = self._now
            self._event_tokens -= 1.0
            self._send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, note))
        n = 1 if len(raw) <= STATUSTEXT_CHARS else len(raw) // STATUSTEXT_CHARS + 1
        if self._event_tokens < n:
            self.events_dropped += 1
            self._events_unreported += 1
            return False
        self._event_tokens -= n
        if n == 1:
            self._send(mav.MAVLink_statustext_message(severity, raw))
            return True
        self._event_id = self._event_id % 0xFFFF + 1  # 1..65535: 0 means "not chunked"
        for i in range(n):
            self._send(mav.MAVLink_statustext_message(
                severity, raw[i * STATUSTEXT_CHARS:(i + 1) * STATUSTEXT_CHARS], self._event_id, i))
        return True

    def _queue(self, msg, backlog: bool = False) -> None:
        """Queue an answer for the service budget (bounded: beyond it, dropped and counted)."""
        if len(self._service) >= self.cfg["service_queue"]:
            self.service_dropped += 1
            return
        self._service.append((msg, backlog))

    # ------------------------------------------------------------ cyclic entry
    def tick(self, snap: NavSnapshot, now_s: float | None = None) -> None:
        """Serve the uplink, send due telemetry from ``snap``, drain service traffic.

        ``now_s``: monotonic seconds (default: the clock given at construction).
        """
        now = self._clock() if now_s is None else now_s
        self._now = now
        self._snap = snap
        self.poll_uplink()
        for key, hz in self.rates_hz.items():
            if hz <= 0.0 or now < self._next_due[key]:
                continue
            self._send(self._build(key, snap))
            nd = self._next_due[key] + 1.0 / hz
            self._next_due[key] = nd if nd > now else now + 1.0 / hz
        self._drain_service(now)

    def _drain_service(self, now: float) -> None:
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        self._event_tokens = min(self._event_tokens + dt * self.cfg["events_per_s"],
                                 float(self.cfg["event_burst"]))
        budget = self.cfg["service_bytes_s"]
        self._tokens = min(self._tokens + dt * budget, max(budget, 300.0))
        for _ in range(1000):
            if self._tokens <= 0.0:
                return
            if self._service:
                msg, backlog = self._service.popleft()
                before = self.sent_bytes
                self._send(msg, recorded=not backlog)
                self._tokens -= self.sent_bytes - before
                continue
            item = self._next_backlog_record()
            if item is None:
                return
            rec_no, data = item
            if len(data) > MAX_BACKLOG_PACKET:
                continue  # cannot happen with the dialect's messages; guarded all the same
            body = data + bytes(MAX_BACKLOG_PACKET - len(data))
            before = self.sent_bytes
            self._send(mav.MAVLink_halfsat_backlog_record_message(rec_no, len(data), body),
                       recorded=False)
            self._tokens -= self.sent_bytes - before

    def _next_backlog_record(self):
        for _ in range(len(self._backlog) + 1):
            if self._backlog_iter is None:
                if not self._backlog:
                    return None
                first, last = self._backlog.popleft()
                self._backlog_iter = self.store.read_range(first, last)
            item = next(self._backlog_iter, None)
            if item is not None:
                return item
            self._backlog_iter = None
        return None

    # ------------------------------------------------------------ builders
    def _build(self, key: str, s: NavSnapshot):
        return build_message(key, s, self.verifier, self.store, self._now)

    # ------------------------------------------------------------ uplink
    def poll_uplink(self) -> None:
        """Read pending uplink bytes within the budget; act on every packet signed for the uplink.

        Cost: the framer's scan is bounded per byte, header-rejected packets cost no
        CRC and no hash; at most ``uplink_budget_bytes`` bytes are scanned, and the loop
        stops when ``uplink_budget_ms`` passed on the budget clock (after
        :attr:`MIN_READS` reads) or after :attr:`MAX_READS` datagrams (module docstring).
        The replay state is written once per call, before any accepted packet is
        acted upon (one fsync per tick with commands, not one per command).
        """
        accepted: list[bytes] = []
        try:
            self._read_uplink(accepted)
        finally:
            if accepted:
                try:
                    self.verifier.persist()
                except OSError as exc:
                    # the operator must still be able to command a full or failing disk;
                    # the cost, a replay window for these commands after a reboot, is reported
                    self.persist_errors += 1
                    self.event(f"uplink state not saved: {exc.strerror or exc}",
                               mav.MAV_SEVERITY_ERROR)
                for frame in accepted:
                    self._dispatch(frame)

    def _read_uplink(self, accepted: list) -> None:
        clock = self._budget_clock
        t_end = clock() + self._budget_s
        left = self._budget_bytes
        framer, now, dgram = self._framer, self._now, self._datagrams
        reads = dropped = 0
        while True:
            if ((left <= 0 and not dgram) or reads >= self.MAX_READS
                    or (reads >= self.MIN_READS and clock() >= t_end)):
                self._budget_hit()
                return
            reads += 1
            try:
                data = self.link.read()
            except OSError:
                return
            if not data:
                if not dgram and framer.held:  # expire a stale partial frame
                    self._handle_frames(framer.feed(b"", now, False), accepted)
                return
            if dgram:
                # O(1) by the first bytes, before the datagram costs any budget: a flood of
                # implausible datagrams is drained at the socket's rate, not the budget's
                verdict = framer.screen(data)
                if verdict == signing.ACCEPT:
                    # exactly one frame: one CRC and one hash at C speed, bounded by the
                    # time budget and MAX_READS, not charged to the byte budget
                    self._handle_frames(framer.feed(data, now, True), accepted)
                    continue
                if verdict not in (signing.NOISE, signing.SCAN):
                    self._handle_frames(((b"", verdict),), accepted)
                    continue
                if left <= 0:  # past the byte budget: drained unexamined, the drain goes on
                    if not dropped:
                        self._budget_hit()
                    dropped += 1
                    self.budget_dropped_bytes += len(data)
                    continue
            if len(data) > left:
                self.budget_dropped_bytes += len(data) - left
                data = data[:left]
            left -= len(data)
            cut = framer.cut_bytes
            # the first candidate of a datagram is always examined: a genuine command at
            # the head of the queue gets through on a loaded machine
            self._handle_frames(framer.feed(data, now, dgram, t_end, clock), accepted)
            if framer.cut_bytes != cut:
                self.budget_dropped_bytes += framer.cut_bytes - cut

    def _handle_frames(self, frames, accepted: list) -> None:
        verifier = self.verifier
        for frame, status in frames:
            if status == signing.ACCEPT:
                status = verifier.check(frame, persist=False)
            else:
                verifier.count(status)
            if status == signing.ACCEPT:
                confirm = getattr(self.link, "confirm_peer", None)
                if confirm is not None and confirm():  # udpin: reply only to a signer
                    self.event("downlink peer changed", mav.MAV_SEVERITY_NOTICE)
                accepted.append(frame)
            else:
                self._report_reject(status)

    def _budget_hit(self) -> None:
        self.budget_hits += 1
        if self._now - self._last_budget_report < self.REJECT_REPORT_S:
            return
        self._last_budget_report = self._now
        self.event(f"uplink budget hit x{self.budget_hits}, "
                   f"{self.budget_dropped_bytes} B cut", mav.MAV_SEVERITY_WARNING)

    _REJECT_TEXT = {signing.UNSIGNED: "unsigned", signing.BAD_SIGNATURE: "bad signature",
                    signing.REPLAY: "replayed", signing.MALFORMED: "malformed",
                    signing.REFLECTED: "reflected"}

    def _report_reject(self, verdict: int) -> None:
        if self._now - self._last_reject_report[verdict] < self.REJECT_REPORT_S:
            return
        self._last_reject_report[verdict] = self._now
        v = self.verifier
        self.event(f"uplink rejected ({self._REJECT_TEXT[verdict]}): u{v.rej_unsigned} "
                   f"s{v.rej_signature} r{v.rej_replay} m{v.rej_malformed} "
                   f"o{v.rej_reflected}", mav.MAV_SEVERITY_WARNING)

    def _dispatch(self, frame: bytes) -> None:
        try:
            m = self._dec.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - a signed but undecodable packet is malformed
            self.verifier.rej_malformed += 1
            return
        t = m.get_type()
        sysid = self.cfg["sysid"]
        if t == "COMMAND_LONG":
            if m.target_system not in (0, sysid):
                return
            self._handle_command(m)
        elif t == "PARAM_REQUEST_LIST":
            if m.target_system in (0, sysid):
                for i in range(len(self.params)):
                    self._queue(self._param_value(i))
        elif t == "PARAM_REQUEST_READ":
            if m.target_system in (0, sysid):
                i = m.param_index
                if i < 0:
                    i = self.params.index_of(self._param_name(m.param_id))
                if self.params.by_index(i) is not None:
                    self._queue(self._param_value(i))
        elif t == "PARAM_SET":
            if m.target_system in (0, sysid):
                name = self._param_name(m.param_id)
                ok, why = self.params.set(name, m.param_value)
                if not ok:
                    self.event(f"PARAM_SET refused: {why}", mav.MAV_SEVERITY_WARNING)
                else:  # only signed packets reach here: the saved values are the operator's
                    self._persist_params()
                i = self.params.index_of(name)
                if i >= 0:
                    self._queue(self._param_value(i))
        elif t.startswith("MISSION_"):
            if m.target_system in (0, sysid):
                self._mission(m, t)
        elif t == "TIMESYNC":
            now_ns = int(self._now * 1e9)
            if m.tc1 == 0:
                self._queue(mav.MAVLink_timesync_message(now_ns, m.ts1))
            elif m.ts1 > 0:
                self.timesync_rtt_s = (now_ns - m.ts1) * 1e-9

    @staticmethod
    def _param_name(pid) -> str:
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.split("\x00", 1)[0]

    def _param_value(self, i: int):
        p = self.params.by_index(i)
        return mav.MAVLink_param_value_message(_name16(p.name), p.value,
                                               mav.MAV_PARAM_TYPE_REAL32, len(self.params), i)

    def _handle_command(self, m) -> None:
        fn = self._commands.get(m.command)
        result, p2 = mav.MAV_RESULT_UNSUPPORTED, 0
        if fn is not None:
            try:
                r = fn(m)
            except Exception as exc:  # the handler failed: report it, never crash the loop
                self.event(f"command {m.command} failed: {exc}", mav.MAV_SEVERITY_ERROR)
                r = mav.MAV_RESULT_FAILED
            result, p2 = (r if isinstance(r, tuple) else (r, 0))
        self._queue(mav.MAVLink_command_ack_message(m.command, result, 0, int(p2),
                                                    m.get_srcSystem(), m.get_srcComponent()))
