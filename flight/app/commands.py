"""The App's ground commands and parameters: the filter's tunables and the heartbeat
thresholds as link parameters, RESET_FILTER and REBOOT. A mixin of
:class:`flight.app.app.App`.
"""

from __future__ import annotations

from flight.fsw import health
from flight.nav import mekf_config

FILTER_PARAMS = (
    ("NAV_Q_ACC", "process_noise.accel_m_s2_per_sqrt_hz",
     "accelerometer white noise density (velocity random walk)"),
    ("NAV_Q_GYRO", "process_noise.gyro_rad_s_per_sqrt_hz",
     "gyro white noise density (angle random walk)"),
    ("NAV_Q_GBIAS", "process_noise.gyro_bias_rad_s2_per_sqrt_hz",
     "gyro bias random walk density (needs b_g estimated)"),
    ("NAV_Q_ABIAS", "process_noise.accel_bias_m_s3_per_sqrt_hz",
     "accelerometer bias random walk density (needs b_a estimated)"),
    ("NAV_R_POS", "measurement_sigma.gps_position_m", "GPS position sigma per axis"),
    ("NAV_R_VEL", "measurement_sigma.gps_velocity_m_s", "GPS velocity sigma per axis"),
    ("NAV_GATE_POS", "gate.gps_position_sigma", "GPS position gate (equivalent sigmas)"),
    ("NAV_GATE_VEL", "gate.gps_velocity_sigma", "GPS velocity gate (equivalent sigmas)"),
    ("NAV_GATE_QUAT", "gate.quaternion_sigma", "attitude (TRIAD) gate (equivalent sigmas)"),
    ("NAV_GATE_VEC", "gate.vector_sigma", "magnetometer vector gate (equivalent sigmas)"),
)
"""(parameter, ``[mekf]`` key, meaning) of the filter's tunables: every
:data:`flight.nav.mekf_config.TUNABLES` key but ``measurement_sigma.quaternion_rad``, which
the App never uses (its attitude updates carry the TRIAD's own covariance, built from the
``[attitude_measurement]`` sensor sigmas): a parameter that changes nothing would mislead."""
APP_UNUSED_TUNABLES = ("measurement_sigma.quaternion_rad",)


class Commands:
    """Link parameters and ground commands (mixed into App)."""

    def _link_params(self) -> None:
        """Register the App's parameters (the filter's tunables, the heartbeat limits),
        then apply the saved values (:meth:`Telemetry.restore_params`)."""
        self._filter_params()
        self._health_params()
        # two passes: a saved pair that moves both limits past each other applies in any order
        self.telemetry.restore_params(report=False)
        self.telemetry.restore_params()

    def _filter_params(self) -> None:
        """The filter's tunables as MAVLink parameters (:data:`FILTER_PARAMS`), in the unit
        of their ``[mekf]`` key, with the range of its schema field
        (:attr:`flight.config.Field.bounds`) and validated as the config is
        (:func:`flight.nav.mekf_config.with_value`); applied by :meth:`_set_filter_param`."""
        tlm = self.telemetry
        for name, key, doc in FILTER_PARAMS:
            f = mekf_config.field(key)
            table, k = key.split(".")
            lo, hi = f.bounds
            tlm.params.add(name, self.cfg["mekf"][table][k], lo, hi, unit=f.unit,
                           doc=f"{doc} ([mekf] {key})",
                           on_set=lambda n, v, key=key: self._set_filter_param(key, v))

    def _set_filter_param(self, key: str, value: float) -> bool:
        """Apply a tunable: to the running filter (and its guard's reference and CRC:
        :meth:`ParamGuard.apply_parameter`) inside the filter-operation discipline, and to
        the App's ``[mekf]`` table, from which a rebuilt filter (new epoch, warm start) is
        made. Raises ConfigError/ValueError to refuse (nothing changed)."""
        mekf_cfg = mekf_config.with_value(self.cfg["mekf"], key, value, "PARAM_SET")
        mk = self.mekf
        if mk is not None:
            self._filter_enter()  # (an upset found here is handled first, as at any entry)
            try:
                if self.guard is not None:
                    self.guard.apply_parameter(key, value)
                else:
                    mk.retune(mekf_config.with_value(mk.config, key, value, "PARAM_SET"))
            finally:
                self._filter_leave()
        # a new dict: the caller's config (tests build several Apps from one) stays as loaded
        self.cfg = dict(self.cfg, mekf=mekf_cfg)
        return True

    def _health_params(self) -> None:
        """The health monitor's heartbeat limits as MAVLink parameters ``HBW_<TASK>`` (warn)
        and ``HBF_<TASK>`` (fatal), seconds, validated as ``[health]`` is (0 < warn <
        fatal, within the schema's :data:`flight.fsw.health.HEARTBEAT_RANGE_S`); a change
        applies at the next health run and persists (signed PARAM_SET only)."""
        tlm = self.telemetry
        lo, hi = health.SCHEMA["heartbeat_warn_s"].bounds
        for i, e in enumerate(self.health.entries):
            tag = e.task.name.upper()[:12]
            if tlm.params.index_of(f"HBW_{tag}") >= 0:
                tag = f"{tag[:9]}{i:03d}"  # two tasks share 12 characters: number them
            tlm.params.add(f"HBW_{tag}", e.warn_ns * 1e-9, lo, hi, unit="s",
                           doc=f"heartbeat warn limit of task {e.task.name}",
                           on_set=lambda n, v, e=e: self._set_heartbeat(e, v, None))
            tlm.params.add(f"HBF_{tag}", e.fatal_ns * 1e-9, lo, hi, unit="s",
                           doc=f"heartbeat fatal limit of task {e.task.name}",
                           on_set=lambda n, v, e=e: self._set_heartbeat(e, None, v))

    def _set_heartbeat(self, e, warn_s, fatal_s) -> bool:
        w = e.warn_ns * 1e-9 if warn_s is None else warn_s
        f = e.fatal_ns * 1e-9 if fatal_s is None else fatal_s
        if not 0.0 < w < f:
            raise ValueError(f"need 0 < warn < fatal, got {w:g} s and {f:g} s")
        self.health.set_limits(e, round(w * 1e9), round(f * 1e9))  # sealed with them
        return True

    def _cmd_reset_filter(self, m) -> int:
        """MAV_CMD_HALFSAT_RESET_FILTER: the filter's restart request (re-initialised from
        the next fix + TRIAD, as after an upset); TEMPORARILY_REJECTED before the first init."""
        from flight.link.mavlink import halfsat as mav

        if not (self.initialized and self.mekf is not None):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._request_filter_reinit()
        self.counters["ground_resets"] = self.counters.get("ground_resets", 0) + 1
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_reboot(self, m) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: param1 = 1 stops the executive after this frame
        through its normal path (final checkpoint, ports closed, systemd told) and the process
        exits with :data:`REBOOT_EXIT_STATUS`, which the unit restarts; 0 does nothing
        (common.xml); shutdown (2) and bootloader (3) are DENIED on a spacecraft."""
        from flight.link.mavlink import halfsat as mav

        action = m.param1
        if action == 0:
            return mav.MAV_RESULT_ACCEPTED
        if action != 1:
            return mav.MAV_RESULT_DENIED
        self.reboot_requested = True
        self.exe.request_stop()
        return mav.MAV_RESULT_ACCEPTED
