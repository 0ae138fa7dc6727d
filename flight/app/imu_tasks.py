"""The 100 Hz IMU tasks of the App: ``imu_read`` (sample checks, gyro stuck-axis and
saturation monitor, magnetometer validity) and ``propagate`` (the MEKF time update,
IMU gaps). A mixin of :class:`flight.app.app.App`; its state is built there.
"""

from __future__ import annotations

import math

from drivers.types import Status
from flight.fsw.events import Severity
from flight.nav.magcal import MagStatus
from flight.nav.mekf import MekfStatus

from flight.app.status import (
    _MAG_ZERO_NT, AppEvent, _GYRO_BAD, _GYRO_STUCK, GYRO_AXIS_STUCK_SAMPLES, _IMU_INVALID,
    _MAG_STALE, _MAG_FLAG_INVALID, _REINIT, _NOT_PROPAGATED, SensorDataLost)


class ImuTasks:
    """The 100 Hz ``imu_read`` and ``propagate`` tasks (mixed into App)."""

    def task_imu_read(self) -> None:
        s = self.sample
        st = self.imu.read(s)
        flags = int(s.flags)
        if st == Status.OK and not flags & _IMU_INVALID:
            self.counters["imu_ok"] += 1
            self._missed = 0
            self._imu_fresh = True
            self._gyro_check(s)
            self.att_meas.push_accel(s.t_s, s.accel_m_s2)
            if s.has_mag and not flags & _MAG_STALE:
                m = s.mag_nt
                x, y, z = float(m[0]), float(m[1]), float(m[2])
                # NaN/Inf fail apply(); a zero raw field is a dead or unpowered chip
                if (flags & _MAG_FLAG_INVALID or x * x + y * y + z * z < _MAG_ZERO_NT ** 2
                        or self.mag_cal.apply(m, self._mag_body) != MagStatus.OK):
                    self._mag_invalid()
                else:
                    self._mag_t = s.t_s
                    self._mag_last_ok = True
            return
        self._imu_fresh = False
        if st == Status.NOT_READY:
            self.counters["imu_not_ready"] += 1
        else:
            self.counters["imu_errors"] += 1
        self._missed += 1
        if self._missed >= self.cfg["imu"]["max_missed_reads"]:
            raise SensorDataLost(f"no good IMU sample in {self._missed} reads (last {st!r})")

    def _gyro_check(self, s) -> None:
        """A saturated or stuck gyro makes the propagated attitude unknown: re-acquire it.

        Saturated (the driver's GYRO_SATURATED: the rate is beyond full scale, so the
        rotation is not measured) or stuck (the driver's GYRO_STUCK for the triple, or one
        axis repeating for GYRO_AXIS_STUCK_SAMPLES samples): the filter is held in
        re-initialisation while the gyro is suspect, so no attitude measurement is fused
        into a state the bad gyro has rotated (a fused part would land in the
        measurement-bias estimate b_q, which nothing observes apart from the attitude,
        and stay there), and it restarts from the first GPS fix and TRIAD attitude once the
        gyro is good again. One GYRO_SUSPECT event per run of suspect samples.
        """
        flags = int(s.flags)
        g = s.gyro_rad_s
        last, same = self._gyro_last, self._gyro_same
        for i in range(3):
            v = float(g[i])
            if v == last[i]:
                same[i] += 1
                if same[i] >= GYRO_AXIS_STUCK_SAMPLES - 1:
                    flags |= _GYRO_STUCK
            else:
                last[i] = v
                same[i] = 0
        if not flags & _GYRO_BAD:
            self._gyro_suspect = False
            return
        c = self.counters
        c["gyro_suspect_samples"] += 1
        if not self._gyro_suspect:
            self._gyro_suspect = True
            c["gyro_suspect"] += 1
            self.events.emit(self.clock.now_ns(), int(Severity.WARNING), AppEvent.GYRO_SUSPECT,
                             flags & _GYRO_BAD)
        if self.initialized and self.mekf is not None:
            self._request_filter_reinit()  # again each sample: completes only after the fault

    def _mag_invalid(self) -> None:
        """Count an unusable magnetometer sample; one event per run of them."""
        c = self.counters
        c["mag_invalid"] += 1
        if self._mag_last_ok or c["mag_invalid"] == 1:
            self.events.emit(self.clock.now_ns(), int(Severity.WARNING), AppEvent.MAG_INVALID,
                             c["mag_invalid"])
        self._mag_last_ok = False

    def task_propagate(self) -> None:
        if not (self._imu_fresh and self.initialized):
            return
        self._imu_fresh = False
        s = self.sample
        t = s.t_s + self.offset_s
        mk = self.mekf
        self._filter_enter()
        g = self.guard
        if g is not None:
            g.motion_begin()
        st = int(mk.propagate(t, s.gyro_rad_s, s.accel_m_s2))
        if g is not None and not st & _NOT_PROPAGATED:
            bad = g.motion_plausible()  # a flip inside the propagate's work (docs/faults.md)
            if bad:
                self._on_upset(bad)
        self._filter_leave()
        if st & _NOT_PROPAGATED:
            if st & (_REINIT | int(MekfStatus.NOT_INITIALIZED)):
                self._prop_t = math.nan
            return
        gap, self._prop_t = t - self._prop_t, t
        if gap > 1.5 * mk.dt_nominal_s:
            self._imu_gap(gap)

    def _imu_gap(self, gap_s: float) -> None:
        """The filter bridged ``gap_s`` without IMU samples: re-acquire the attitude if the
        coast is worse than its covariance (fault path).

        Across a gap the filter holds the first sample after it, so the coasted rotation
        carries that one sample's noise for the whole gap, ``sigma_sample gap`` with
        ``sigma_sample = sqrt(q_gyro / dt)`` (0.175 rad/s per sample in the paper
        scenario), while the filter's covariance grows only by ``q_gyro gap`` (white
        noise). Once that exceeds the smallest attitude sigma (gaps beyond ~0.1 s here:
        0.5 s of NaN gyro or Inf accelerometer leave 0.1-0.3 rad that every attitude
        measurement is then gated against, for up to ~30 s), the attitude is re-acquired
        like after a saturated gyro (see :meth:`_gyro_check`).
        """
        mk = self.mekf
        mk.sigma("att", out=self._sig_att)
        if gap_s * math.sqrt(mk.q_gyro / mk.dt_nominal_s) > float(self._sig_att.min()):
            self.counters["imu_gap_reinits"] += 1
            self._request_filter_reinit()
