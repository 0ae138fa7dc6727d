"""The App's clock and its 20 Hz GPS tasks: the sensor-to-filter clock offset
(``now_s``, the leaking-maximum offset estimator, see :mod:`flight.app.app`),
``gps_read`` (bytes -> NMEA -> fixes, staleness) and ``gps_update`` (the position /
velocity update, the filter epoch). A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.types import Status
from flight.math import frames
from flight.fsw.events import Severity
from flight.math.timesys import Epoch

from flight.app.status import (
    _OFFSET_LEAK_S_PER_S, _REBUILD_EPOCH_S, AppEvent, _FIX_NEED, _FIX_VEL_DOWN,
    _FIX_VEL_HORIZ)


class GpsTasks:
    """The App clock and the ``gps_read`` / ``gps_update`` tasks (mixed into App)."""

    def now_s(self) -> float:
        """Sensor clock (s): the executive's clock."""
        return self.clock.now_ns() * 1e-9

    def _set_offset(self, offset_s: float) -> None:
        self.offset_s = self._offset_copy = offset_s
        self._offset_t = self.now_s()

    def _time_sync(self, t_fix_filter: float, t_rx: float) -> None:
        """Offset estimator: the largest recent bound ``t_fix + latency - t_rx`` (leaking).

        A bound above the estimate by more than ``resync_threshold_s``, or
        below it by more than ``max_fix_age_s`` (the sensor clock runs ahead of
        GPS time, e.g. after a warm start with a wrong wall clock), re-synchronises.
        """
        g = self.cfg["gps"]
        bound = t_fix_filter + g["latency_s"] - t_rx
        now = self.now_s()
        if not math.isfinite(self.offset_s):
            self._set_offset(bound)
            self.events.emit(self.clock.now_ns(), int(Severity.INFO), AppEvent.TIME_SYNC, 0)
            return
        cur = self.offset_s - _OFFSET_LEAK_S_PER_S * (now - self._offset_t)
        err = bound - cur
        if err > g["resync_threshold_s"] or err < -g["max_fix_age_s"]:
            self._set_offset(bound)
            self.counters["time_resyncs"] += 1
            # The filter clock jumped: restart from the next fix + TRIAD attitude (the
            # sensor-error estimates are kept; P restarts from P0).
            self.initialized = False
            self.events.emit(self.clock.now_ns(), int(Severity.WARNING), AppEvent.TIME_RESYNC,
                             round(err * 1000))
            return
        self.offset_s = self._offset_copy = max(cur, bound)
        self._sync_gap_s = now - self._offset_t
        self._offset_t = now

    def task_gps_read(self) -> None:
        buf = self._gps_buf
        for _ in range(8):  # bounded: 4 kB per run
            st, n = self.gps_port.read_into(buf)
            if st != Status.OK or n == 0:
                break
            self.counters["gps_bytes"] += n
            for fix in self.gps_rx.feed(bytes(buf[:n])):
                self.fix = fix
                self._fix_new = True
                self._fix_rx_t = self.now_s()
            if n < len(buf):
                break

    def _fix_usable(self, fix) -> bool:
        return (int(fix.flags) & _FIX_NEED) == _FIX_NEED and fix.mode >= self.cfg["gps"]["min_mode"]

    def _gps_staleness(self) -> None:
        """GPS_STALE on entering (no usable fix for ``gps.stale_after_s``), with an event.

        Defined from the first usable fix on (before it, "no fix" is what telemetry
        shows); it is left, with a GPS_FRESH event, by the next usable fix.
        """
        t = self._good_fix_rx_t
        if self.gps_stale or t != t:
            return
        age = self.now_s() - t
        if age > self.cfg["gps"]["stale_after_s"]:
            self.gps_stale = True
            self.counters["gps_stale_entries"] += 1
            self.events.emit(self.clock.now_ns(), int(Severity.WARNING), AppEvent.GPS_STALE,
                             round(age * 1000.0))

    def task_gps_update(self) -> None:
        self._gps_staleness()
        if not self._fix_new:
            return
        self._fix_new = False
        fix = self.fix
        if not self._fix_usable(fix):
            self.counters["fixes_rejected"] += 1
            return
        y, mo, d = fix.date_ymd
        ms = fix.tod_ms
        ep = Epoch.from_utc(y, mo, d, ms // 3_600_000, (ms // 60_000) % 60, (ms % 60_000) / 1000.0)
        if self.mekf is None or (not self.initialized
                                 and abs(ep.minus(self.filter_epoch)) > _REBUILD_EPOCH_S):
            self._make_filter(ep)
            self.offset_s = self._offset_copy = math.nan
            self.events.emit(self.clock.now_ns(), int(Severity.INFO), AppEvent.FILTER_REBUILT, 0)
        t_fix = ep.minus(self.filter_epoch)
        self._time_sync(t_fix, self._fix_rx_t)
        if self.now_s() + self.offset_s - t_fix > self.cfg["gps"]["max_fix_age_s"]:
            self.counters["fixes_rejected"] += 1
            return
        self.counters["fixes"] += 1
        if self.gps_stale:
            self.gps_stale = False
            self.events.emit(self.clock.now_ns(), int(Severity.NOTICE), AppEvent.GPS_FRESH,
                             round((self._fix_rx_t - self._good_fix_rx_t) * 1000.0))
        self._good_fix_rx_t = self._fix_rx_t
        self._fix_t_filter = t_fix
        self._r_fix_ecef[:] = fix.r_ecef_m
        fix_flags = int(fix.flags)
        horizontal_only = not fix_flags & _FIX_VEL_DOWN
        have_vel = bool(fix_flags & _FIX_VEL_HORIZ)
        if have_vel:
            v = self._v_ned
            v[0], v[1] = fix.v_ned_m_s[0], fix.v_ned_m_s[1]
            v[2] = 0.0 if horizontal_only else fix.v_ned_m_s[2]
            frames.ned_to_ecef_matrix(math.radians(fix.lat_deg), math.radians(fix.lon_deg),
                                      out=self._c_ned)
            np.matmul(self._c_ned, v, out=self._v_fix_ecef)
        self._fix_horizontal_only = horizontal_only
        if not self.initialized:
            return
        mk = self.mekf
        # The filter predicts each measurement at its own time (Mekf._rv_at: the
        # state carried back along its acceleration), so the fix goes in as taken.
        # A fix stamped a little after the filter time (clock-offset noise) is
        # fused at the filter time.
        self._filter_enter()
        t_m = min(t_fix, mk.t_s)
        if mk.update_gps_position(t_m, self._r_fix_ecef):
            self.counters["pos_updates"] += 1
        self._filter_leave()
        if have_vel:
            self._filter_enter()
            if mk.update_gps_velocity(t_m, self._v_fix_ecef, horizontal_only=horizontal_only):
                self.counters["vel_updates"] += 1
            self._filter_leave()
