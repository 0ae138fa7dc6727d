"""What the web viewer shows: :class:`ViewState`, message by message, as JSON.

The latest values of each panel, the plot history, limit alarms (latched until
acknowledged, :data:`ALARM_LIMITS`), the event history, the ground track and the
command log (docs/telemetry_ground.md, "Operator panels"). Fed by
:class:`ground.station.Station` live and by :class:`ground.replay.Replay` from a tlog;
served by :mod:`ground.viewer.server`.
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time

from flight.link.mavlink import halfsat as mav
from ground.modes import mode_name

__all__ = ["ViewState", "ALARM_LIMITS", "SEVERITY", "euler_deg"]

ALARM_LIMITS = {
    "att_sigma3_deg": 10.0,     # any body axis 3-sigma attitude uncertainty above this
    "innov_ratio": 1.0,         # any innovation test ratio above this (measurement rejected)
    "cpu_load": 0.8,            # executive CPU load fraction
    "loss_pct": 10.0,           # recent packet loss from record numbers
    "stale_s": 5.0,             # no packet for this long
}
"""Default limit alarms of the viewer (override with ``ViewState(limits=...)``)."""


def euler_deg(q) -> list[float]:
    """Roll, pitch, yaw in degrees of a MAVLink [w, x, y, z] quaternion (z-y-x)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)]


def _clean(x):
    """JSON-safe: NaN/inf -> None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    return x


SEVERITY = {v: e.name.removeprefix("MAV_SEVERITY_").lower()
            for v, e in mav.enums["MAV_SEVERITY"].items() if v < 8}
"""MAV_SEVERITY value -> name (0 emergency ... 7 debug), as the viewer shows them."""


def _result_name(result: int) -> str:
    e = mav.enums["MAV_RESULT"].get(result)
    return e.name.removeprefix("MAV_RESULT_") if e is not None else f"result {result}"


class ViewState:
    """What the viewer shows, updated message by message (thread-safe).

    Besides the latest values: the event history (:attr:`EVENTS` STATUSTEXTs and
    ground events, numbered), the ground track (:attr:`TRACK` sub-satellite points),
    latched alarms (:meth:`alarm_states`: an alarm stays until acknowledged,
    :meth:`acknowledge`) and the command log (:meth:`log_command`: every command and
    parameter change sent, completed by its COMMAND_ACK / PARAM_VALUE).
    """

    HISTORY = 600
    """Points of plot history kept, so a page opened late or after a seek has its plots."""
    EVENTS = 1000
    """Events kept for the history panel (spacecraft STATUSTEXT and ground events)."""
    TRACK = 6000
    """Ground-track points kept (one per HALFSAT_NAV_STATE: an orbit at 1 Hz)."""
    COMMANDS = 200
    """Command-log entries kept."""
    SNAPSHOT_EVENTS = 20
    """Newest events in each snapshot (the page merges them by number; /history has all)."""

    def __init__(self, limits: dict | None = None):
        self.limits = dict(ALARM_LIMITS, **(limits or {}))
        self._lock = threading.Lock()
        self.epoch = 0
        self._n = 0   # event and command numbers: never reused, also across reset()
        self.commands: collections.deque = collections.deque(maxlen=self.COMMANDS)
        self.acks_log: list[dict] = []
        self.reset()

    def reset(self) -> None:
        with self._lock:
            self.epoch += 1
            self.d = {"t": None, "att": {}, "nav": {}, "err": {}, "health": {}, "exec": {},
                      "gps": {}, "link": {}, "events": [], "params": {}}
            self.last_rx = None
            self._rx = collections.deque()
            self.hist: collections.deque = collections.deque(maxlen=self.HISTORY)
            self.events: collections.deque = collections.deque(maxlen=self.EVENTS)
            self.track: collections.deque = collections.deque(maxlen=self.TRACK)
            self._latched: dict[str, dict] = {}

    def update(self, m, t_rx: float) -> None:
        """Fold one decoded message in; ``t_rx``: receive time (Unix s)."""
        typ = m.get_type()
        with self._lock:
            d = self.d
            self.last_rx = t_rx
            self._rx.append((t_rx, len(m.get_msgbuf())))
            while self._rx and self._rx[0][0] < t_rx - 10.0:
                self._rx.popleft()
            if hasattr(m, "time_usec") and typ != "GPS_RAW_INT":
                d["t"] = m.time_usec * 1e-6
            if typ == "ATTITUDE_QUATERNION_COV":
                d["att"].update(q=list(m.q), euler_deg=euler_deg(m.q),
                                rates_dps=[math.degrees(v) for v in
                                           (m.rollspeed, m.pitchspeed, m.yawspeed)],
                                euler_sigma3_deg=[3 * math.degrees(math.sqrt(v))
                                                  if v == v and v >= 0 else None
                                                  for v in (m.covariance[0], m.covariance[4],
                                                            m.covariance[8])])
                nav, att = d["nav"], d["att"]
                self.hist.append((m.time_usec * 1e-6, list(m.q), att["euler_deg"],
                                  max(att.get("sigma3_deg") or [float("nan")]),
                                  max(nav.get("r_sigma3_m") or [float("nan")]),
                                  100 * max(nav.get("v_sigma3_m_s") or [float("nan")])))
            elif typ == "HALFSAT_NAV_STATE":
                d["att"]["sigma3_deg"] = [3 * math.degrees(v) for v in m.att_sigma]
                d["att"]["q_eci"] = list(m.q_eci)
                d["nav"].update(r_eci_m=list(m.r_eci), v_eci_m_s=list(m.v_eci),
                                r_sigma3_m=[3 * v for v in m.r_sigma],
                                v_sigma3_m_s=[3 * v for v in m.v_sigma],
                                lat_deg=m.lat * 1e-7, lon_deg=m.lon * 1e-7, alt_km=m.alt * 1e-6,
                                record=m.record_seq, gps_week=m.gps_week,
                                gps_tow_s=m.gps_tow_ms * 1e-3)
                d["health"].update(innov=list(m.innov_ratio), status=m.status)
                d["nav"]["t_s"] = m.time_usec * 1e-6
                self.track.append((m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7))
            elif typ == "HALFSAT_IMU_ERRORS":
                d["err"].update(
                    gyro_bias_dps=[math.degrees(v) for v in m.gyro_bias],
                    gyro_bias_sigma3_dps=[3 * math.degrees(v) for v in m.gyro_bias_sigma],
                    accel_bias=list(m.accel_bias),
                    accel_bias_sigma3=[3 * v for v in m.accel_bias_sigma],
                    gyro_scale=list(m.gyro_scale), accel_scale=list(m.accel_scale))
            elif typ == "HALFSAT_AIDING_ERRORS":
                d["err"].update(
                    quat_bias_deg=[math.degrees(v) for v in m.quat_bias],
                    quat_bias_sigma3_deg=[3 * math.degrees(v) for v in m.quat_bias_sigma],
                    gps_pos_bias=list(m.gps_pos_bias),
                    gps_pos_bias_sigma3=[3 * v for v in m.gps_pos_bias_sigma],
                    gps_vel_bias=list(m.gps_vel_bias),
                    gps_vel_bias_sigma3=[3 * v for v in m.gps_vel_bias_sigma])
            elif typ == "HALFSAT_EXEC_STATS":
                d["exec"].update({k: getattr(m, k) for k in (
                    "frames", "slips", "skips", "cpu_load", "jitter_p50", "jitter_p99",
                    "jitter_max", "mode", "uplink_ok", "rej_unsigned", "rej_signature",
                    "rej_replay", "rej_malformed", "record_oldest", "record_next")})
            elif typ == "ESTIMATOR_STATUS":
                d["health"].update(est_flags=m.flags, pos_horiz_acc_m=m.pos_horiz_accuracy,
                                   pos_vert_acc_m=m.pos_vert_accuracy)
            elif typ == "SYS_STATUS":
                d["health"].update(sensors_present=m.onboard_control_sensors_present,
                                   sensors_health=m.onboard_control_sensors_health,
                                   load_pct=m.load / 10.0)
            elif typ == "GPS_RAW_INT":
                d["gps"].update(fix=m.fix_type, sats=m.satellites_visible,
                                lat_deg=m.lat * 1e-7, lon_deg=m.lon * 1e-7)
            elif typ == "HEARTBEAT":
                d["health"].update(mav_type=m.type, system_status=m.system_status,
                                   mode=m.custom_mode, mode_name=mode_name(m.custom_mode))
            elif typ == "STATUSTEXT":
                txt = self._statustext(m)
                if txt is not None:
                    ev = self._event(t_rx, m.severity, txt, "spacecraft")
                    d["events"] = (d["events"] + [ev])[-10:]
            elif typ == "PARAM_VALUE":
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                d["params"][pid.rstrip("\x00")] = m.param_value
                self._complete("param_set", pid.rstrip("\x00"), t_rx,
                               result=None, result_name=f"value {m.param_value:g}")
            elif typ == "COMMAND_ACK":
                self._complete("command", m.command, t_rx, result=m.result,
                               result_name=_result_name(m.result),
                               result_param2=m.result_param2)
            self._latch(t_rx)

    def _event(self, t: float, severity: int, text: str, source: str) -> dict:
        """Append one event to the history (lock held)."""
        self._n += 1
        ev = {"n": self._n, "t": t, "severity": int(severity),
              "severity_name": SEVERITY.get(int(severity), str(severity)), "text": text,
              "source": source}
        self.events.append(ev)
        return ev

    # ------------------------------------------------------------ command log
    def log_command(self, name: str, args, command: int | None, t: float | None = None) -> dict:
        """Record a command (``command``: its MAV_CMD id) or parameter change
        (``name`` ``param_set``, ``args`` [NAME, value]) about to be sent; the entry is
        completed when its COMMAND_ACK / PARAM_VALUE arrives (:meth:`update`) or by
        :meth:`command_done`. Returns the entry."""
        with self._lock:
            self._n += 1
            e = {"n": self._n, "t": time.time() if t is None else t, "name": name,
                 "args": [str(a) for a in args], "command": command, "result": None,
                 "result_name": "pending", "result_param2": None, "ack_t": None}
            self.commands.append(e)
            return e

    def _complete(self, kind: str, key, t_rx: float, **fields) -> None:
        """Complete the oldest pending log entry this ACK / echo answers (lock held)."""
        for e in self.commands:
            if e["result_name"] != "pending":
                continue
            if (kind == "command" and e["command"] == key) or (
                    kind == "param_set" and e["name"] == "param_set" and e["args"][0] == key):
                e.update(fields, ack_t=t_rx)
                return

    def command_done(self, entry: dict, why: str) -> None:
        """An entry that got no answer: ``why`` (a timeout, a send error) becomes its result."""
        with self._lock:
            if entry["result_name"] == "pending":
                entry["result_name"] = why

    MAX_PENDING_TEXTS = 16

    def _statustext(self, m) -> str | None:
        """The event text of a STATUSTEXT, long texts joined from their chunks.

        common.xml: ``id`` 0 is a whole text; otherwise chunks share ``id``, carry
        ``chunk_seq`` 0, 1, ... and the one with a NUL (shorter than 50) is the last.
        Returns None while a text is incomplete. At most 16 texts wait for chunks (the
        oldest is given up, its chunks shown as they are, marked ``[incomplete]``).
        """
        txt = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
        ended = "\x00" in txt or len(txt) < 50
        txt = txt.split("\x00", 1)[0]
        tid = int(getattr(m, "id", 0) or 0)
        if tid == 0:
            return txt
        pend = self.__dict__.setdefault("_pending_texts", {})
        parts = pend.pop(tid, {})  # re-inserted last: dict order is the age order
        parts[int(getattr(m, "chunk_seq", 0))] = txt
        if not ended:
            pend[tid] = parts
            if len(pend) > self.MAX_PENDING_TEXTS:
                old = pend.pop(next(iter(pend)))
                return "".join(old[k] for k in sorted(old)) + " [incomplete]"
            return None
        if sorted(parts) != list(range(len(parts))):
            return "".join(parts[k] for k in sorted(parts)) + " [incomplete]"
        return "".join(parts[k] for k in sorted(parts))

    def set_link(self, **kw) -> None:
        with self._lock:
            self.d["link"].update(kw)

    def alarms(self, now: float) -> list[dict]:
        """The alarm conditions that hold now: ``name`` (the kind), ``key`` (one alarm,
        e.g. ``innovation:GPS pos``) and ``text``."""
        lim, d, out = self.limits, self.d, []

        def alarm(name, text, sub=None):
            out.append({"name": name, "key": name if sub is None else f"{name}:{sub}",
                        "text": text})

        s3 = d["att"].get("sigma3_deg") or []
        if any(v is not None and v == v and v > lim["att_sigma3_deg"] for v in s3):
            alarm("attitude", f"attitude 3-sigma > {lim['att_sigma3_deg']} deg")
        innov = d["health"].get("innov") or []
        names = ("GPS pos", "GPS vel", "quaternion", "vector")
        for name, v in zip(names, innov, strict=False):
            if v == v and v > lim["innov_ratio"]:
                alarm("innovation", f"{name} innovation ratio {v:.2f}", name)
        cpu = d["exec"].get("cpu_load")
        if cpu is not None and cpu == cpu and cpu > lim["cpu_load"]:
            alarm("cpu", f"CPU load {100 * cpu:.0f}%")
        if d["exec"].get("slips"):
            alarm("slips", f"{d['exec']['slips']} frame slips")
        rej = sum(d["exec"].get(k, 0) for k in ("rej_unsigned", "rej_signature", "rej_replay"))
        if rej:
            alarm("uplink", f"{rej} uplink packets rejected")
        ln = d["link"]
        if ln.get("auth_fail"):
            alarm("auth", f"{ln['auth_fail']} unauthenticated downlink packets rejected",
                  "rejected")
        if ln.get("authenticated") is False:
            alarm("auth", "downlink not authenticated (no key)", "no key")
        loss = d["link"].get("loss_pct")
        if loss is not None and loss > lim["loss_pct"]:
            alarm("loss", f"packet loss {loss:.0f}%")
        if self.last_rx is not None and now - self.last_rx > lim["stale_s"]:
            alarm("stale", f"no telemetry for {now - self.last_rx:.0f} s")
        return out

    def alarm_states(self, now: float) -> list[dict]:
        """Latched alarms (lock held): one entry per ``key`` from the first time its
        condition held until it is acknowledged *and* no longer holds. ``active``: the
        condition holds now; ``acked``: acknowledged; ``since``: when it was raised (the
        clock of ``now``: Unix s live, log time in a replay). Latched at every message
        and every snapshot, so an alarm nobody watched still waits for its acknowledgement."""
        self._latch(now)
        return [dict(e) for e in self._latched.values()]

    def _latch(self, now: float) -> None:
        now_keys = set()
        for a in self.alarms(now):
            now_keys.add(a["key"])
            e = self._latched.get(a["key"])
            if e is None:
                e = self._latched[a["key"]] = dict(a, since=now, acked=False, acked_t=None)
            e.update(text=a["text"], active=True)
        for k in [k for k, e in self._latched.items() if k not in now_keys]:
            if self._latched[k]["acked"]:
                del self._latched[k]
            else:
                self._latched[k]["active"] = False

    def acknowledge(self, key: str, now: float | None = None, who: str = "viewer") -> dict:
        """The operator acknowledges alarm ``key``: logged as a ground event (and in
        :attr:`acks_log`); a cleared alarm goes, an active one stays, marked acknowledged,
        until its condition ends. ValueError for an alarm that is not raised."""
        now = time.time() if now is None else now
        with self._lock:
            e = self._latched.get(key)
            if e is None:
                raise ValueError(f"no raised alarm {key!r}")
            if not e["acked"]:
                e.update(acked=True, acked_t=now)
                state = "active" if e["active"] else "cleared"
                entry = {"t": now, "key": key, "text": e["text"], "state": state, "who": who}
                self.acks_log.append(entry)
                self._event(now, mav.MAV_SEVERITY_NOTICE,
                            f"alarm acknowledged ({state}, by {who}): {e['text']}", "ground")
            if not e["active"]:
                del self._latched[key]
            return dict(e)

    def history(self) -> str:
        """History JSON for a page opened late or after a seek: {"epoch", "t", "q",
        "euler_deg", "sigma3": [att deg, pos m, vel cm/s], "track": {"t", "lat_deg",
        "lon_deg"}, "events": every kept event}."""
        with self._lock:
            h = list(self.hist)
            tr = list(self.track)
            events = list(self.events)
            epoch = self.epoch
        return json.dumps(_clean({"epoch": epoch, "t": [p[0] for p in h],
                                  "q": [p[1] for p in h], "euler_deg": [p[2] for p in h],
                                  "sigma3": [[p[3], p[4], p[5]] for p in h],
                                  "track": {"t": [p[0] for p in tr], "lat_deg": [p[1] for p in tr],
                                            "lon_deg": [p[2] for p in tr]},
                                  "events": events}))

    def snapshot(self, now: float | None = None, extra: dict | None = None) -> str:
        """The viewer JSON (one SSE event)."""
        now = time.time() if now is None else now
        with self._lock:
            rx = list(self._rx)
            out = dict(self.d, epoch=self.epoch, alarms=self.alarm_states(now),
                       events=list(self.events)[-self.SNAPSHOT_EVENTS:],
                       commands=list(self.commands)[-50:])
            out["link"] = dict(self.d["link"], rx_pkts_s=len(rx) / 10.0,
                               rx_bytes_s=sum(n for _, n in rx) / 10.0,
                               age_s=None if self.last_rx is None else now - self.last_rx)
            if extra:
                out.update(extra)
            return json.dumps(_clean(out))
