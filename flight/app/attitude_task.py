"""The App's 5 Hz attitude task: magnetometer calibration, gravity / sun vectors,
TRIAD or the eclipse schedule, the attitude update and the cold initialisation
of the filter. A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations

import math

import numpy as np

from flight.env import gravity
from flight.math import frames, quat
from flight.nav.attitude_measurement import MeasStatus
from flight.nav.attitude_schedule import Action, Transition
from flight.fsw.events import Severity

from flight.app.status import (
    AppEvent, _REINIT)


class AttitudeTask:
    """The ``attitude`` task and the cold initialisation (mixed into App)."""

    def task_attitude(self) -> None:
        if self.mekf is None or not math.isfinite(self.offset_s):
            return
        if not math.isfinite(self._r_fix_ecef[0]):
            return
        t_mono = self._mag_t
        if not self.now_s() - t_mono <= 0.25:
            self.counters["attitude_mag_invalid"] += 1
            self.last_meas_status = MeasStatus.MAG_INVALID
            return
        t_f = t_mono + self.offset_s
        mk = self.mekf
        # the entry check before the first read of the filter: the measurement is built from
        # its position, epoch and status, so a flip since the last operation's exit seal must
        # be found (and this epoch skipped) before it goes into the TRIAD, not after
        if self._filter_enter():
            return
        # Where the magnetic field is evaluated: once the filter runs, its own
        # position at the measurement time (the last GPS fix ages: 60 s of outage in
        # LEO is ~0.6 deg of TRIAD error the filter would never see); before that,
        # the fix, but only while it is fresh.
        # The filter's Earth orientation is that of its last update (at most one GPS
        # period old: ~100 m along the ECEF equator, < 1 nT of modelled field).
        r_ecef = self._r_triad_ecef
        # While re-initialising (upset, time jump) the filter's own position may be
        # garbage (NaN after an upset): a fresh fix is preferred, then a finite one.
        fresh = t_f - self._fix_t_filter <= self.cfg["gps"]["max_fix_age_s"]
        reinit = self.initialized and int(mk.status) & _REINIT
        if self.initialized and not (reinit and fresh):
            mk.eo.vec_to_ecef(mk.position_eci_m, r_ecef)
        elif fresh:
            r_ecef[:] = self._r_fix_ecef
        else:
            self.counters["triad_failures"] += 1
            self.last_meas_status = MeasStatus.POSITION_INVALID
            return
        st = self.att_meas.build(self._mag_body, r_ecef, mk.jd_tt(t_f),
                                 self._jd_ut1_0 + t_f / 86400.0,
                                 self._year0 + t_f / (365.25 * 86400.0), t_mono,
                                 self._q_ned, self._q_gcrf, self._p_att)
        self.last_meas_status = st
        sched = self.att_schedule
        tr = sched.step(st, t_f)
        if tr:
            self._eclipse_event(tr, t_f)
        if st != MeasStatus.OK:
            self.counters["triad_failures"] += 1
            if (self.initialized and sched.action(st) == Action.MAGNETOMETER
                    and not int(mk.status) & _REINIT):
                if sched.update_magnetometer(mk, self.att_meas, t_f, self._mag_body):
                    self.counters["mag_vector_updates"] += 1
                else:
                    self.counters["mag_vector_rejected"] += 1
                self._filter_leave()
            return
        if not self.initialized:
            self._cold_initialize(t_f)
            return
        am = self.att_meas  # the TRIAD's sensitivity to each sensor's error (consider blocks)
        if mk.update_quaternion(t_f, self._q_gcrf, "inertial", cov_rad2=self._p_att,
                                sens=am.sensitivity if am.sensitivity_valid else None):
            self.counters["quat_updates"] += 1
        else:
            self.counters["quat_rejected"] += 1
        self._filter_leave()

    def _eclipse_event(self, transition: int, t_f: float) -> None:
        """ECLIPSE_ENTRY / ECLIPSE_EXIT events of an eclipse transition (not per frame)."""
        sched = self.att_schedule
        if transition == Transition.ENTRY:
            self.counters["eclipse_entries"] += 1
            self.events.emit(self.clock.now_ns(), int(Severity.NOTICE), AppEvent.ECLIPSE_ENTRY,
                             1 if sched.use_magnetometer else 0)
        else:
            self.events.emit(self.clock.now_ns(), int(Severity.NOTICE), AppEvent.ECLIPSE_EXIT,
                             round(t_f - sched.entry_t_s))

    def _cold_initialize(self, t_f: float) -> None:
        """First good fix + first good TRIAD attitude -> filter start (init path).

        The fix is valid at its own time t_fix, the attitude at the magnetometer
        time t_f (later by up to max_fix_age_s). The fix is carried to t_f with
        the measured acceleration a = A^T f + g(r) (the accelerometer sample in
        the TRIAD attitude plus the gravity model), which is right on the bench
        (the ground pushes: f = -g, so a is the small inertial acceleration of the
        rotating site) and in orbit (f ~ 0, a = g: ~0.9 m/s of velocity in 0.1 s
        that holding the fix would miss).
        """
        mk = self.mekf
        t_fix = self._fix_t_filter
        jd_tt = mk.jd_tt(t_fix)
        jd_ut1 = self._jd_ut1_0 + t_fix / 86400.0
        v_ecef = self._v_fix_ecef if math.isfinite(self._v_fix_ecef[0]) else np.zeros(3)
        r_i, v_i = frames.ecef_to_gcrf(self._r_fix_ecef, v_ecef, jd_tt, jd_ut1)
        dt = t_f - t_fix
        if math.isfinite(dt) and 0.0 < dt <= self.cfg["gps"]["max_fix_age_s"]:
            f_body = np.asarray(self.sample.accel_m_s2, dtype=float)
            a_i = quat.to_dcm(self._q_gcrf).T @ f_body
            if np.all(np.isfinite(a_i)):
                pole = frames.ecef_to_gcrf_matrix(jd_tt, jd_ut1)[:, 2]
                a_i = a_i + gravity.gravity_inertial(r_i, pole, mk.gravity_degree)
                r_i = r_i + v_i * dt + 0.5 * a_i * dt * dt
                v_i = v_i + a_i * dt
        mk.initialize(t_f, r_i, v_i, self._q_gcrf)
        self._filter_leave()
        self._prop_t = math.nan  # the App's copy of the filter time starts again
        self.initialized = True
        self.events.emit(self.clock.now_ns(), int(Severity.INFO), AppEvent.FILTER_INITIALIZED, 0)
