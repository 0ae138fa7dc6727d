"""Health monitor: task heartbeats, critical tasks, SAFE mode and watchdog gating.

The executive isolates faults (it catches a raising task, counts it and
disables it after N consecutive failures: :mod:`flight.fsw.executive`); this
module judges them. It is itself a task, declared in the rate-group table
like any other (F Prime's health component is pinged by a rate group)::

    health = Health(clock, heartbeats=[("imu_read", 0.05, 0.5), ...],
                    critical=["imu_read", "propagate"], notifier=Notifier())
    exe = Executive([..., ("health", 10, 5, [("health", health.run)])], clock)
    health.bind(exe)

Each run it checks, for every entry of the heartbeat table, the age of the
task's heartbeat (the clock time of its last successful completion, set by
the executive): older than ``warn_s`` -> WARN, older than ``fatal_s`` ->
FATAL, with one event per state change (HEARTBEAT_WARN / HEARTBEAT_FATAL /
HEARTBEAT_OK). A *critical* task is healthy while it is enabled and its
heartbeat is not FATAL (WARN is still healthy: it is the early notice).

When a critical task becomes unhealthy:

* the executive's ``mode`` goes to ``Mode.SAFE`` (event MODE_SAFE naming the
  task) and stays there until commanded back (:meth:`command_nominal`), so
  the ground sees that it happened even if the task recovers;
* the systemd watchdog is no longer petted (event WATCHDOG_HELD). If the task
  does not recover within ``WatchdogSec``, systemd kills and restarts the
  service (Restart=on-failure), which restores the filter from its last
  checkpoint. List as critical only tasks whose failure a restart can cure
  (a bus hung in a bad state, a wedged driver), not a sensor that is simply
  absent.

Petting resumes (WATCHDOG_RESUMED) as soon as every critical task is healthy
again. The pet interval is the notifier's (half of ``WATCHDOG_USEC``);
:meth:`bind` refuses a health rate slower than that interval.

Integrity (issue 18). The values that steer the monitor between its runs (each
entry's heartbeat state, warn and fatal limits and critical flag; the monitor's
critical-healthy flag, last pet time, pet interval and send-ok flag) are sealed with a
kept copy (:class:`flight.fsw.scalar_seal.ScalarSeal`) at the end of every run and of
every legitimate write (:meth:`bind`, :meth:`set_limits`), and verified at the start of
the next run, before any is used: a flipped bit (a fatal limit of 0 would enter SAFE mode
and hold the watchdog; a huge last-pet time would stop petting, and systemd would kill
a healthy process) is undone from the copy, counted (``seal_repairs``) and named
(HEALTH_STATE_REPAIRED with the entry's task index, -1 for the monitor's own values;
``last_damaged`` names the attribute). A hit of the copy itself keeps the live values
(the copy's own CRC tells which was hit).

The per-run work loops over fixed tuples and writes ints: no allocation,
except an sd_notify STATUS string on a mode change, and the seals' transient tuples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum

from flight.config import ConfigError, Field, in_range, positive
from flight.fsw.events import EventCode, Severity
from flight.fsw.executive import NS_PER_S, Executive, Mode, Task
from flight.fsw.scalar_seal import ScalarSeal
from flight.fsw.watchdog import Notifier

__all__ = ["Beat", "Health", "SCHEMA", "HEARTBEAT_RANGE_S"]

_WARNING = int(Severity.WARNING)
_ERROR = int(Severity.ERROR)
_CRITICAL = int(Severity.CRITICAL)
_NOTICE = int(Severity.NOTICE)
_INFO = int(Severity.INFO)
_OK, _WARN, _FATAL = 0, 1, 2  # Beat values as plain ints (sealed as int64)
_EV_REPAIRED = int(EventCode.HEALTH_STATE_REPAIRED)
_OWN_SEALED = ("critical_healthy", "_last_pet_ns", "_pet_interval_ns", "_send_ok")
"""The monitor's own steering values under its seal."""
_ENTRY_SEALED = ("state", "warn_ns", "fatal_ns", "critical")
"""Each heartbeat entry's steering values under its seal."""


class Beat(IntEnum):
    """Heartbeat state of one task."""

    OK = 0
    WARN = 1
    FATAL = 2


HEARTBEAT_RANGE_S = (0.001, 600.0)
"""Range of every heartbeat limit (s): a millisecond (a 1 kHz frame) to ten minutes."""

SCHEMA = {
    "critical": Field(list, [], item=str,
                      doc="tasks whose failure stops watchdog petting and enters SAFE mode"),
    "heartbeat_tasks": Field(list, [], item=str, doc="tasks with heartbeat limits"),
    "heartbeat_warn_s": Field(list, [], item=float, check=in_range(*HEARTBEAT_RANGE_S),
                              unit="s"),
    "heartbeat_fatal_s": Field(list, [], item=float, check=in_range(*HEARTBEAT_RANGE_S),
                               unit="s"),
}
"""``[health]`` table: three parallel lists form the heartbeat table (each limit in
:data:`HEARTBEAT_RANGE_S`, ``0 < warn < fatal``: ``flight.app.vehicle_config``)."""


class _Entry:
    __slots__ = ("task", "warn_ns", "fatal_ns", "state", "critical")

    def __init__(self, task: Task, warn_ns: int, fatal_ns: int, critical: bool) -> None:
        self.task = task
        self.warn_ns = int(warn_ns)
        self.fatal_ns = int(fatal_ns)
        self.state = _OK  # a Beat value, kept as a plain int for the seal
        self.critical = bool(critical)


class Health:
    """Heartbeat table, critical-task judgement, SAFE mode and watchdog gating.

    ``heartbeats``: sequence of (task name, warn_s, fatal_s), 0 < warn < fatal.
    ``critical``: task names; each must have a heartbeat entry.
    ``notifier``: a :class:`flight.fsw.watchdog.Notifier` (None: no watchdog).
    """

    def __init__(self, clock, heartbeats: Sequence[tuple[str, float, float]],
                 critical: Sequence[str] = (), notifier: Notifier | None = None) -> None:
        self.clock = clock
        self.notifier = notifier
        seen: set[str] = set()
        self._spec: list[tuple[str, int, int]] = []
        for row in heartbeats:
            if isinstance(row, str) or len(row) != 3:
                raise ValueError(f"heartbeat entry must be (task, warn_s, fatal_s), got {row!r}")
            name, warn_s, fatal_s = row
            if name in seen:
                raise ValueError(f"heartbeat for task {name!r} given twice")
            seen.add(name)
            ok = all(isinstance(v, int | float) and math.isfinite(v) for v in (warn_s, fatal_s))
            if not ok or not 0 < warn_s < fatal_s:
                raise ValueError(f"heartbeat {name!r}: need 0 < warn_s < fatal_s, got "
                                 f"warn_s={warn_s!r}, fatal_s={fatal_s!r}")
            self._spec.append((name, round(warn_s * NS_PER_S), round(fatal_s * NS_PER_S)))
        for name in critical:
            if name not in seen:
                raise ValueError(f"critical task {name!r} has no heartbeat limits; a critical "
                                 f"task must have a heartbeat entry")
        self._critical_names = tuple(critical)
        self.entries: tuple[_Entry, ...] = ()
        self._exe: Executive | None = None
        self.critical_healthy = True
        self.petting = True  # False while held (a critical task unhealthy)
        self.pets = 0
        self.pet_failures = 0
        self.runs = 0
        self._last_pet_ns = 0
        self._send_ok = True
        self._pet_interval_ns = int(notifier.pet_interval_ns) if notifier is not None else 0
        self._seals: tuple[ScalarSeal, ...] = ()
        self.seal_repairs = 0  # sealed values found changed at a run start and restored
        self.seal_detections = 0
        self.last_damaged = ""  # "<task>.<attribute>" or "health.<attribute>" of the last one

    @classmethod
    def from_config(cls, cfg: dict, clock, notifier: Notifier | None = None,
                    source: str = "<config>") -> Health:
        """Build from a validated ``[health]`` table (:data:`SCHEMA`)."""
        names, warn, fatal = cfg["heartbeat_tasks"], cfg["heartbeat_warn_s"], cfg["heartbeat_fatal_s"]
        if not len(names) == len(warn) == len(fatal):
            raise ConfigError(source, "health.heartbeat_tasks",
                              f"heartbeat_tasks, heartbeat_warn_s and heartbeat_fatal_s must "
                              f"have the same length ({len(names)}, {len(warn)}, {len(fatal)})")
        for i, (w, f) in enumerate(zip(warn, fatal, strict=True)):
            if positive(w) or not f > w:
                raise ConfigError(source, f"health.heartbeat_fatal_s[{i}]",
                                  f"need 0 < warn_s < fatal_s, got {w} and {f}")
        for name in cfg["critical"]:
            if name not in names:
                raise ConfigError(source, "health.critical",
                                  f"critical task {name!r} is not in heartbeat_tasks")
        return cls(clock, list(zip(names, warn, fatal, strict=True)), cfg["critical"], notifier)

    def bind(self, exe: Executive) -> None:
        """Resolve task names against the executive; check the health task's rate."""
        entries = []
        for name, warn_ns, fatal_ns in self._spec:
            try:
                task = exe.task(name)
            except KeyError:
                raise ValueError(f"heartbeat table names unknown task {name!r}; tasks: "
                                 f"{', '.join(exe.task_names)}") from None
            entries.append(_Entry(task, warn_ns, fatal_ns, name in self._critical_names))
        own = [t for t in exe.tasks if t.fn == self.run]
        if not own:
            raise ValueError("health.run is not a task in the executive's rate-group table")
        group = exe.group(own[0].group)
        if self._pet_interval_ns and group.divisor * exe.period_ns > self._pet_interval_ns:
            raise ValueError(f"health runs every {group.divisor * exe.period_ns / 1e6:g} ms, "
                             f"slower than the watchdog pet interval "
                             f"{self._pet_interval_ns / 1e6:g} ms (half of WATCHDOG_USEC)")
        self.entries = tuple(entries)
        self._exe = exe
        self._last_pet_ns = int(exe.clock.now_ns() - self._pet_interval_ns)  # pet on first run
        self._seals = (ScalarSeal(self, _OWN_SEALED),
                       *(ScalarSeal(e, _ENTRY_SEALED) for e in self.entries))
        self.seal()

    # ------------------------------------------------------------ integrity

    def seal(self) -> None:
        """Seal the steering values (end of a run; after any legitimate write)."""
        for s in self._seals:
            s.seal()

    def verify(self) -> int:
        """Start of a run: each sealed group against its copy; a changed value is put back
        (or, when the copy was hit, the copy renewed), counted and named in an event.
        Returns the number of groups found changed (0: nothing; no allocation then)."""
        found = 0
        seals = self._seals
        for i in range(len(seals)):
            v = seals[i].verify()
            if v:
                found += 1
                self._repaired(i, v)
        return found

    def _repaired(self, i: int, verdict: int) -> None:
        """Fault path (allocation allowed): count and name a seal finding."""
        s = self._seals[i]
        self.seal_detections += 1
        if verdict == 1:
            self.seal_repairs += 1
        owner = "health" if i == 0 else self.entries[i - 1].task.name
        self.last_damaged = f"{owner}.{s.last_damaged or 'sealed copy'}"
        arg = -1 if i == 0 else self.entries[i - 1].task.index
        self._exe.events.emit(self.clock.now_ns(), _ERROR, _EV_REPAIRED, arg)
        if verdict == 3:  # value and copy both differ from the CRC: keep and re-seal the live one
            s.seal()

    def set_limits(self, entry: _Entry, warn_ns: int, fatal_ns: int) -> None:
        """Change one entry's heartbeat limits (validated by the caller: 0 < warn < fatal),
        and seal them."""
        entry.warn_ns, entry.fatal_ns = int(warn_ns), int(fatal_ns)
        self.seal()

    # ------------------------------------------------------------ the task

    def run(self) -> None:
        """Health task body: judge heartbeats, set mode, pet or hold the watchdog."""
        exe = self._exe
        if exe is None:
            raise RuntimeError("Health.run before Health.bind(executive)")
        self.runs += 1
        if self._seals:
            self.verify()
        now = self.clock.now_ns()
        events = exe.events
        healthy = True
        culprit = -1
        for e in self.entries:
            t = e.task
            age = now - t.last_ok_ns
            if age > e.fatal_ns:
                state = _FATAL
            elif age > e.warn_ns:
                state = _WARN
            else:
                state = _OK
            if state != e.state:
                if state == _FATAL:
                    events.emit(now, _ERROR, int(EventCode.HEARTBEAT_FATAL), t.index)
                elif state == _WARN:
                    events.emit(now, _WARNING, int(EventCode.HEARTBEAT_WARN), t.index)
                else:
                    events.emit(now, _INFO, int(EventCode.HEARTBEAT_OK), t.index)
                e.state = state
            if e.critical and (state == _FATAL or not t.enabled):
                if healthy:
                    culprit = t.index
                healthy = False
        if not healthy and exe.mode != Mode.SAFE:
            exe.mode = Mode.SAFE
            events.emit(now, _CRITICAL, int(EventCode.MODE_SAFE), culprit)
            if self.notifier is not None:
                self.notifier.status(f"SAFE mode: critical task {exe.tasks[culprit].name} "
                                     f"unhealthy")
        if healthy != self.critical_healthy:
            if healthy:
                events.emit(now, _NOTICE, int(EventCode.WATCHDOG_RESUMED), 0)
            else:
                events.emit(now, _CRITICAL, int(EventCode.WATCHDOG_HELD), culprit)
            self.critical_healthy = healthy
        self.petting = healthy
        n = self.notifier
        if healthy and n is not None and n.watchdog_usec:
            if now - self._last_pet_ns >= self._pet_interval_ns:
                if n.pet():
                    self.pets += 1
                    self._last_pet_ns = now
                    self._send_ok = True
                else:
                    self.pet_failures += 1
                    if self._send_ok:  # one event per run of failures
                        events.emit(now, _ERROR, int(EventCode.WATCHDOG_SEND_FAILED),
                                    n.last_errno)
                    self._send_ok = False
        self.seal()

    # ------------------------------------------------------------ commands / telemetry

    def command_nominal(self) -> bool:
        """Command back to NOMINAL; refused (False) while a critical task is unhealthy."""
        exe = self._exe
        if exe is None or not self.critical_healthy:
            return False
        if exe.mode != Mode.NOMINAL:
            exe.mode = Mode.NOMINAL
            exe.events.emit(self.clock.now_ns(), _NOTICE, int(EventCode.MODE_NOMINAL), 0)
            if self.notifier is not None:
                self.notifier.status("NOMINAL mode")
        return True

    def state(self, name: str) -> Beat:
        for e in self.entries:
            if e.task.name == name:
                return Beat(e.state)
        raise KeyError(f"no heartbeat entry for task {name!r}")
