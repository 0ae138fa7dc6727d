"""Flight events: a bounded, preallocated ring of (time, severity, code, argument).

The executive, the health monitor and the application report what happened
(a task failed, frames were skipped, the mode changed) as events that the
telemetry task drains and sends to the ground (F Prime's event port, PX4's
``mavlink_log``). Events are for transitions and faults; continuous values go
in the statistics the telemetry reads directly.

Design (no allocation on the cyclic path):

* Four parallel Python lists of fixed length hold the records; ``emit`` writes
  ints into the next slot and never grows anything.
* A record carries no string: the *code* is an int whose text is a constant
  string in :data:`EVENT_TEXT` (the text id is the code itself), and the
  *argument* is an int (a task index, a frame count), so telemetry can name the
  task from the executive's task table.
* When the ring is full the oldest record is overwritten and ``overwritten``
  counts the loss, so the ground knows it missed events.

Severities use the syslog / MAVLink ``MAV_SEVERITY`` numbering (0 = emergency
... 7 = debug; RFC 5424 section 6.2.1), so telemetry and journald map them
one to one.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Severity", "EventCode", "EVENT_TEXT", "EventRecord", "EventLog", "register_text",
           "event_text"]


class Severity(IntEnum):
    """Syslog / MAVLink MAV_SEVERITY levels (RFC 5424 section 6.2.1)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class EventCode(IntEnum):
    """Event codes of the executive, health monitor and watchdog (1..99).

    Application components register their own codes from 100 up with
    :func:`register_text`.
    """

    EXEC_STARTED = 1  # arg: frame period in microseconds
    EXEC_STOPPED = 2  # arg: frames executed
    FRAME_SLIP = 3  # arg: frame index; first slip after an on-time frame
    FRAMES_SKIPPED = 4  # arg: number of frames dropped after max_catchup
    EXEC_TABLE_REPAIRED = 5  # arg: group index; its divisor/offset differed from the sealed table
    EXEC_STATE_REPAIRED = 6  # arg: frame index; the frame index / timeline were inconsistent
    TASK_FAILED = 10  # arg: task index; the task raised
    TASK_DISABLED = 11  # arg: task index; consecutive-failure limit reached
    TASK_ENABLED = 12  # arg: task index; re-enabled by command
    HEARTBEAT_WARN = 20  # arg: task index; heartbeat older than its warn limit
    HEARTBEAT_FATAL = 21  # arg: task index; heartbeat older than its fatal limit
    HEARTBEAT_OK = 22  # arg: task index; heartbeat back within limits
    HEALTH_STATE_REPAIRED = 23  # arg: task index of the hit heartbeat entry, -1 the monitor's own
    MODE_SAFE = 30  # arg: task index of the critical task that caused it
    MODE_NOMINAL = 31  # arg: 0; by command
    WATCHDOG_HELD = 40  # arg: task index; petting stopped, systemd will restart us
    WATCHDOG_RESUMED = 41  # arg: 0
    WATCHDOG_SEND_FAILED = 42  # arg: errno of the failed send (0 if unknown)


EVENT_TEXT: dict[int, str] = {
    EventCode.EXEC_STARTED: "executive started",
    EventCode.EXEC_STOPPED: "executive stopped",
    EventCode.FRAME_SLIP: "frame slip: frame work ran past the next frame start",
    EventCode.FRAMES_SKIPPED: "frames skipped after bounded catch-up",
    EventCode.EXEC_TABLE_REPAIRED: "rate table upset: group divisor/offset restored",
    EventCode.EXEC_STATE_REPAIRED: "schedule upset: frame index rebuilt from the timeline",
    EventCode.TASK_FAILED: "task raised an exception",
    EventCode.TASK_DISABLED: "task disabled after consecutive failures",
    EventCode.TASK_ENABLED: "task re-enabled",
    EventCode.HEARTBEAT_WARN: "task heartbeat late (warn limit)",
    EventCode.HEARTBEAT_FATAL: "task heartbeat lost (fatal limit)",
    EventCode.HEARTBEAT_OK: "task heartbeat back within limits",
    EventCode.HEALTH_STATE_REPAIRED: "health monitor state upset: restored from its sealed copy",
    EventCode.MODE_SAFE: "entered SAFE mode: critical task unhealthy",
    EventCode.MODE_NOMINAL: "returned to NOMINAL mode by command",
    EventCode.WATCHDOG_HELD: "watchdog petting stopped: critical task unhealthy",
    EventCode.WATCHDOG_RESUMED: "watchdog petting resumed",
    EventCode.WATCHDOG_SEND_FAILED: "sd_notify send failed",
}
"""Constant text of each code (the text id is the code)."""


def register_text(code: int, text: str) -> None:
    """Register the constant text of an application event code (>= 100), at init."""
    if not isinstance(code, int) or code < 100:
        raise ValueError(f"application event codes must be ints >= 100, got {code!r}")
    if code in EVENT_TEXT and EVENT_TEXT[code] != text:
        raise ValueError(f"event code {code} already registered as {EVENT_TEXT[code]!r}")
    EVENT_TEXT[code] = text


def event_text(code: int) -> str:
    """Text of an event code ("unknown event code" if it was never registered)."""
    return EVENT_TEXT.get(code, "unknown event code")


class EventRecord:
    """One event, filled in place by :meth:`EventLog.pop_into` (preallocate one)."""

    __slots__ = ("t_ns", "severity", "code", "arg")

    def __init__(self) -> None:
        self.t_ns = 0
        self.severity = 0
        self.code = 0
        self.arg = 0

    @property
    def text(self) -> str:
        return event_text(self.code)


class EventLog:
    """Bounded ring of events; ``emit`` allocates nothing, oldest is overwritten."""

    __slots__ = ("capacity", "_t", "_sev", "_code", "_arg", "_head", "_size", "emitted",
                 "overwritten")

    def __init__(self, capacity: int = 256) -> None:
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"event capacity must be a positive int, got {capacity!r}")
        self.capacity = capacity
        self._t = [0] * capacity
        self._sev = [0] * capacity
        self._code = [0] * capacity
        self._arg = [0] * capacity
        self._head = 0  # index of the oldest record
        self._size = 0
        self.emitted = 0  # events emitted since construction
        self.overwritten = 0  # events lost because the ring was full

    def __len__(self) -> int:
        return self._size

    def emit(self, t_ns: int, severity: int, code: int, arg: int = 0) -> None:
        """Record one event (flight path: writes four preallocated slots)."""
        cap = self.capacity
        if self._size == cap:
            i = self._head
            self._head = (i + 1) % cap
            self.overwritten += 1
        else:
            i = (self._head + self._size) % cap
            self._size += 1
        self._t[i] = t_ns
        self._sev[i] = severity
        self._code[i] = code
        self._arg[i] = arg
        self.emitted += 1

    def pop_into(self, rec: EventRecord) -> bool:
        """Move the oldest event into ``rec``; False when the ring is empty."""
        if self._size == 0:
            return False
        i = self._head
        rec.t_ns = self._t[i]
        rec.severity = self._sev[i]
        rec.code = self._code[i]
        rec.arg = self._arg[i]
        self._head = (i + 1) % self.capacity
        self._size -= 1
        return True

    def drain(self) -> list[tuple[int, int, int, int]]:
        """All pending events as (t_ns, severity, code, arg), oldest first.

        Convenience for tests and ground tools; allocates (not for the cyclic path).
        """
        out = []
        rec = EventRecord()
        while self.pop_into(rec):
            out.append((rec.t_ns, rec.severity, rec.code, rec.arg))
        return out
