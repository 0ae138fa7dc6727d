"""The App's telemetry: the link built from ``[telemetry]``, the 10 Hz
``nav_snapshot`` (filter state and sigmas into the preallocated
:class:`flight.link.telemetry_types.NavSnapshot`) and ``telemetry`` (packing and
sending on the link's schedule). A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from flight.math import frames, quat
from flight.config import ConfigError
from flight.fsw.events import EventRecord, event_text
from flight.nav.mekf import Meas
from flight.link.telemetry_types import GPS_FIX_2D, GPS_FIX_3D, GPS_FIX_NONE, NavSnapshot

from flight.app.status import (
    _UPSET_HOLD_S, _SNAPSHOT_ERRORS, _ST_MAG_INVALID, _ST_GPS_STALE, _ST_UPSET,
    _ST_REPAIR_FAILED, _ST_GYRO_SUSPECT, _ST_ECLIPSE, _ST_CAN_DOWN, _FILTER_INVALID)


class TelemetryTasks:
    """The telemetry link, ``nav_snapshot`` and ``telemetry`` (mixed into App)."""

    def _build_telemetry(self) -> None:
        self.snapshot = NavSnapshot()
        # (filter block, value array, sigma array) of the snapshot, looked up once
        self._snap_errors = tuple((name, getattr(self.snapshot, dst), getattr(self.snapshot, sig))
                                  for name, dst, sig in _SNAPSHOT_ERRORS)
        self.telemetry = None
        self.reboot_requested = False
        dl = self.cfg["downlink"]
        if not dl["enabled"]:
            return
        from flight.link import signing
        from flight.link.store_forward import RecordStore
        from flight.link.telemetry import Telemetry
        from flight.link.telemetry_link import LinkError, RetryingLink

        key_path = Path(dl["key_file"] or self.state_dir / "mission.key")
        if dl["create_key"] and not key_path.exists():
            key_path.parent.mkdir(parents=True, exist_ok=True)
            signing.write_key(key_path, os.urandom(32))
            self.log(f"halfsat: created bench mission key {key_path}")
        try:
            key = signing.load_key(key_path)
        except signing.KeyFileError as exc:
            raise ConfigError(self.source, "downlink.key_file", str(exc)) from None
        tcfg = self.cfg["telemetry"]
        base = self.base_clock  # the uplink's time budget: the executive's clock (issue 17)
        try:
            # a radio that is absent or fails is an alarm and a retry, never fatal (issue 24)
            link = RetryingLink(dl["url"], lambda: base.now_ns() * 1e-9, tcfg["link_retry_s"])
        except LinkError as exc:
            raise ConfigError(self.source, "downlink.url", str(exc)) from None
        self.radio = link
        self._radio_seen = -1
        self._radio_down_since = self.now_s()
        store_dir = Path(dl["store_dir"] or self.state_dir / "telemetry")
        store = RecordStore(store_dir, tcfg["store"]["segment_bytes"],
                            tcfg["store"]["max_segments"])
        self.telemetry = Telemetry(tcfg, link, store, key, store_dir / "state",
                                   clock=self.now_s, budget_clock=lambda: base.now_ns() * 1e-9)
        from flight.link.mavlink import halfsat as mav

        # the command runs in the telemetry task: queue the write, never block the frame
        self.telemetry.register_command(mav.MAV_CMD_HALFSAT_SAVE_CHECKPOINT,
                                        lambda m: mav.MAV_RESULT_ACCEPTED
                                        if self.snapshot_checkpoint()
                                        else mav.MAV_RESULT_FAILED)
        self.telemetry.register_command(mav.MAV_CMD_HALFSAT_RESET_FILTER, self._cmd_reset_filter)
        self.telemetry.register_command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, self._cmd_reboot)
        self._link_params()
        self._event_rec = EventRecord()

    def task_nav_snapshot(self) -> None:
        """Fill the preallocated NavSnapshot for telemetry."""
        s = self.snapshot
        exe = self.exe
        s.t_s = self.now_s()
        s.frames, s.slips, s.skips = exe.frames, exe.slips, exe.skips
        s.cpu_load = exe.cpu_load
        s.jitter_max_us = exe.jitter.max_us
        s.exec_mode = int(exe.mode)
        smp = self.sample
        s.gyro_rad_s[:] = smp.gyro_rad_s
        s.accel_m_s2[:] = smp.accel_m_s2
        s.mag_nt[:] = smp.mag_nt
        s.imu_temp_c = smp.temp_c
        s.imu_ok = self._missed == 0
        s.mag_ok = self._mag_last_ok and s.t_s - self._mag_t < 0.25
        t_good = self._good_fix_rx_t
        s.gps_fix_age_s = s.t_s - t_good if t_good == t_good else math.nan
        st = 0  # plain ints: an IntFlag operation costs ~1 us
        if not s.mag_ok:
            st |= _ST_MAG_INVALID
        if self.gps_stale:
            st |= _ST_GPS_STALE
        if s.t_s - self._upset_t < _UPSET_HOLD_S:
            st |= _ST_UPSET
        if self._repair_failed:
            st |= _ST_REPAIR_FAILED
        if self._gyro_suspect:
            st |= _ST_GYRO_SUSPECT
        if self.att_schedule.in_eclipse:
            st |= _ST_ECLIPSE
        if self.can_status_bit:
            st |= _ST_CAN_DOWN
        s.app_status = self.app_status = st
        s.status_word = s.app_status
        fix = self.fix
        if fix is not None:
            s.gps_lat_rad = math.radians(fix.lat_deg)
            s.gps_lon_rad = math.radians(fix.lon_deg)
            s.gps_alt_m = fix.alt_msl_m
            s.gps_vel_ned_m_s[:] = fix.v_ned_m_s
            s.gps_sats = max(fix.sats_used, 0)
            s.gps_hdop = fix.hdop
            s.gps_fix_type = GPS_FIX_3D if fix.mode == 3 else (GPS_FIX_2D if fix.mode == 2
                                                                else GPS_FIX_NONE)
            s.gps_ok = self._fix_usable(fix) and not self.gps_stale
        mk = self.mekf
        s.time_valid = math.isfinite(self.offset_s) and mk is not None
        if mk is None:
            return
        mk_status = int(mk.status)
        s.status_word = mk_status | s.app_status
        s.filter_valid = self.initialized and not mk_status & _FILTER_INVALID
        if s.time_valid:
            sow = self._gps_sow0 + s.t_s + self.offset_s
            weeks = math.floor(sow / 604800.0)
            s.gps_week = self._gps_week0 + int(weeks)
            s.gps_tow_s = sow - weeks * 604800.0
        if not self.initialized:
            return
        s.q_body_eci[:] = mk.q_body_eci
        s.r_eci_m[:] = mk.position_eci_m
        s.v_eci_m_s[:] = mk.velocity_eci_m_s
        P = mk.covariance
        ia, ir, iv = mk.index["att"], mk.index["r"], mk.index["v"]
        s.p_att_rad2[...] = P[ia, ia]
        s.p_r_eci_m2[...] = P[ir, ir]
        s.p_v_eci_m2_s2[...] = P[iv, iv]
        np.subtract(smp.gyro_rad_s, mk.sensor_error("b_g"), out=s.omega_body_rad_s)
        eo = self._eo  # at the filter time (the filter's own one is at its last update)
        eo.update(mk.jd_tt(mk.t_s), self._jd_ut1_0 + mk.t_s / 86400.0)
        np.matmul(eo.ecef_to_gcrf.T, mk.position_eci_m, out=s.r_ecef_m)
        lat, lon, h = frames.ecef_to_geodetic_scalar(s.r_ecef_m[0], s.r_ecef_m[1], s.r_ecef_m[2])
        s.lat_rad, s.lon_rad, s.alt_m = lat, lon, h
        frames.ned_to_ecef_matrix(lat, lon, out=self._c_ned)
        # A(ned <- eci) = C^T R^T; q_body_ned = q_body_eci (x) q(ned <- eci)^*
        np.matmul(self._c_ned.T, eo.ecef_to_gcrf.T, out=self._a_ned_eci)
        quat.from_dcm(self._a_ned_eci, out=self._q_tmp)
        quat.conjugate(self._q_tmp, out=self._q_tmp)
        quat.multiply(mk.q_body_eci, self._q_tmp, out=s.q_body_ned)
        for name, dst, sig in self._snap_errors:
            dst[:] = mk.sensor_error(name)
            if name in mk.index:
                mk.sigma(name, out=sig)
        s.innov_ratio_pos = mk.innovation(Meas.POSITION).test_ratio
        s.innov_ratio_vel = mk.innovation(Meas.VELOCITY).test_ratio
        s.innov_ratio_quat = mk.innovation(Meas.QUATERNION).test_ratio
        s.innov_ratio_vector = mk.innovation(Meas.VECTOR).test_ratio

    def task_telemetry(self) -> None:
        tlm = self.telemetry
        if tlm is None:
            return
        if self.radio.changes != self._radio_seen:
            self._radio_changed()
        rec = self._event_rec
        for _ in range(self.cfg["downlink"]["max_events_per_tick"]):
            if not self.events.pop_into(rec):
                break
            tlm.event(f"{event_text(rec.code)} {rec.arg}", rec.severity)  # rate-limited
        s = self.snapshot
        s.jitter_p50_us = self.exe.jitter.percentile_us(50)
        s.jitter_p99_us = self.exe.jitter.percentile_us(99)
        tlm.tick(s, self.now_s())

    def _radio_changed(self) -> None:
        """The radio went up or down (or is down at boot): journal, systemd STATUS= and an
        event (stored on board with everything sent, so the ground sees it in the backlog).
        Fault path: allocation allowed."""
        from flight.link.mavlink import halfsat as mav

        r, tlm = self.radio, self.telemetry
        self._radio_seen = r.changes
        now = self.now_s()
        if r.up:
            if r.failures:
                msg = (f"radio link up after {now - self._radio_down_since:.0f} s down "
                       f"({r.failures} failures)")
                self.log(f"halfsat: {msg}")
                self.notifier.status(msg)
                tlm.event(msg, mav.MAV_SEVERITY_NOTICE)
            return
        self._radio_down_since = now
        msg = f"radio link down: {r.last_error}; estimating, retry every {r.retry_s:g} s"
        self.log(f"halfsat: {msg}")
        self.notifier.status(msg)
        self.counters["radio_down"] = self.counters.get("radio_down", 0) + 1
        tlm.event(msg, mav.MAV_SEVERITY_ALERT)
