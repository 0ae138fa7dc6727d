"""The App's DroneCAN bus (``[can]``): the 100 Hz ``can_rx`` task, NodeStatus, alarms.

When ``[can].enabled``, :meth:`CanTasks._build_can` opens the bus (python-can is
imported here only then) as a :class:`drivers.dronecan_node.DronecanNode` (halfsat's
node id, NodeStatus, the dynamic node-id allocator). ``can_rx`` runs first in the imu
group: it reads at most ``[can].max_frames_per_frame`` frames (bounded work per frame;
a flood waits in the bus queue, every rejected frame is counted by the decoder), and

* a decoded GNSS fix from the expected node becomes ``self.fix`` exactly as a serial
  fix does (:func:`drivers.dronecan_sensors.fill_gps_fix`; receive time = the frame's
  sensor-clock time), so ``gps_update`` applies the same rules (usable flags, mode,
  age, time sync, staleness); a fix replaced before ``gps_update`` used it counts in
  ``can_fixes_overwritten``, an unusable one in ``can_fixes_unusable``, one from
  another node in ``can_fixes_foreign``;
* the magnetometer: the IMU is wrapped (:class:`drivers.dronecan_sensors.CanMagImu`)
  so ``imu_read`` sees the CAN field in the IMU sample (the same checks as the I2C
  magnetometer); a reading from another node counts in ``can_mag_foreign``;
* NodeStatus is published every ``1 / status_hz`` s: health OK, WARNING (filter not
  initialised / unhealthy, GPS stale, magnetometer invalid), ERROR (SAFE mode); mode
  INITIALIZATION until the filter is initialised, then OPERATIONAL; the vendor code is
  the App status bits (status word bits 16..31).

A missing interface, a bus error or bus-off closes the bus and retries it every
``[can].retry_s``: never fatal; each change is an event (CAN_DOWN / CAN_UP), a
journal line, systemd STATUS= and the CAN_DOWN status bit (as the radio). A mixin of
:class:`flight.app.app.App`.
"""

from __future__ import annotations

import math

import numpy as np

from flight.fsw.events import Severity
from flight.fsw.executive import Mode
from flight.app.status import AppEvent, AppStatus

from drivers.types import Status

_NOT_READY = Status.NOT_READY
_FIX = 1
_MAG = 2
_WARN_BITS = int(AppStatus.GPS_STALE | AppStatus.MAG_INVALID | AppStatus.GYRO_SUSPECT)


class _NoPort:
    """The GPS port when the GPS is on CAN: no bytes."""

    def open(self):
        return Status.OK

    def close(self) -> None:
        pass

    def write(self, data):
        return Status.OK

    def read_into(self, buf):
        return _NOT_READY, 0


class CanTasks:
    """``[can]``: building the node and the ``can_rx`` task (mixed into App)."""

    can_node = None
    can_status_bit = False  # AppStatus.CAN_DOWN (telemetry)

    def _build_can(self, link=None) -> None:
        """The DroneCAN node of ``[can]`` (``link``: an injected CanLink-like object,
        e.g. a :class:`flight.app.recorder.RecordingCanLink`)."""
        c = self.cfg["can"]
        self.can_node = None
        self.can_gps = self.can_mag = False
        if not c["enabled"]:
            return
        from drivers.can_link import CanLink
        from drivers.dronecan_node import DronecanNode
        from drivers.dronecan_sensors import CanMagImu, fill_gps_fix
        from drivers.gps import GpsFix
        from flight.app.vehicle_config import can_node_id

        if link is None:
            link = CanLink(c["interface"], c["channel"], c["bitrate"])
        self._can_gps_node = can_node_id(c, "gps_node", self.source)
        self._can_mag_node = can_node_id(c, "magnetometer_node", self.source)
        reserved = [n for n in (self._can_gps_node, self._can_mag_node) if n]
        self.can_node = DronecanNode(link, c["node_id"], allocator=c["allocator"],
                                     reserved=reserved, status_hz=c["status_hz"],
                                     retry_s=c["retry_s"], clock=self.now_s,
                                     transfer_timeout_s=c["transfer_timeout_s"])
        self.can_gps, self.can_mag = c["gps"], c["magnetometer"]
        if self.can_gps:
            self.gps_port = _NoPort()  # [gps].port is not used: the fix comes from the bus
        self._fill_gps_fix = fill_gps_fix
        self._can_fix = GpsFix()
        self._can_r = np.zeros(3)
        self._can_seen = 0
        self._can_max = c["max_frames_per_frame"]
        for k in ("can_fixes", "can_fixes_unusable", "can_fixes_foreign",
                  "can_fixes_overwritten", "can_mag_foreign", "can_down"):
            self.counters[k] = 0
        if self.can_mag:
            mag = self.can_node.decoder.mag
            want = self._can_mag_node
            self.imu = CanMagImu(self.imu, mag, accept=(lambda: mag.source_node == want)
                                 if want else None)
        self.can_node.open()  # a failure is reported by the first can_rx, and retried

    def task_can_rx(self) -> None:
        node = self.can_node
        if node is None:
            return
        got = node.poll(self._can_max)
        if node.changes != self._can_seen:
            self._can_changed()
        if got & _FIX and self.can_gps:
            self._can_take_fix()
        if got & _MAG and self.can_mag:
            want = self._can_mag_node
            if want and node.decoder.mag.source_node != want:
                self.counters["can_mag_foreign"] += 1
        if node.status_due():
            node.publish_status(*self._can_health())

    def _can_take_fix(self) -> None:
        f = self.can_node.decoder.fix
        c = self.counters
        want = self._can_gps_node
        if want and f.source_node != want:
            c["can_fixes_foreign"] += 1
            return
        if not self._fill_gps_fix(f, self._can_fix, self._can_r):
            c["can_fixes_unusable"] += 1
            return
        if self._fix_new:
            c["can_fixes_overwritten"] += 1  # gps_update had not used the previous one
        c["can_fixes"] += 1
        self.fix = self._can_fix
        self._fix_new = True
        t = self.can_node.fix_t_s
        self._fix_rx_t = t if math.isfinite(t) else self.now_s()

    def _can_health(self) -> tuple[int, int, int]:
        """(NodeStatus health, mode, vendor code) of halfsat now."""
        st = self.app_status
        if self.exe.mode == Mode.SAFE:
            health = 2
        elif not self.filter_healthy() or st & _WARN_BITS:
            health = 1
        else:
            health = 0
        return health, (0 if self.initialized else 1), (st >> 16) & 0xFFFF

    def _can_changed(self) -> None:
        """The bus went down or up: event, journal, STATUS= (fault path: may allocate)."""
        node = self.can_node
        self._can_seen = node.changes
        t = self.clock.now_ns()
        if node.up:
            self.can_status_bit = False
            self.events.emit(t, int(Severity.NOTICE), AppEvent.CAN_UP, node.bus_errors)
            msg = f"CAN bus {self.cfg['can']['channel']} up"
        else:
            self.can_status_bit = True
            self.counters["can_down"] += 1
            self.events.emit(t, int(Severity.ALERT), AppEvent.CAN_DOWN, node.bus_errors)
            msg = (f"CAN bus {self.cfg['can']['channel']} down: {node.last_error}; "
                   f"estimating, retry every {node.retry_s:g} s")
        self.log(f"halfsat: {msg}")
        self.notifier.status(msg)
