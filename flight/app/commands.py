"""The App's ground commands and parameters: heartbeat thresholds as link
parameters, RESET_FILTER and REBOOT. A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations


class Commands:
    """Link parameters and ground commands (mixed into App)."""

    def _health_params(self) -> None:
        """The health monitor's heartbeat limits as MAVLink parameters ``HBW_<TASK>`` (warn)
        and ``HBF_<TASK>`` (fatal), seconds, validated as ``[health]`` is (0 < warn <
        fatal, within :attr:`HEARTBEAT_LIMIT_S`); a change applies at the next health run
        and persists (signed PARAM_SET only, :meth:`Telemetry.restore_params`)."""
        tlm, lo, hi = self.telemetry, *self.HEARTBEAT_LIMIT_S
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
        # two passes: a saved pair that moves both limits past each other applies in any order
        tlm.restore_params(report=False)
        tlm.restore_params()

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
