"""The App's boot and checkpoints: the checkpoint layout, warm start (restore and
plausibility) or cold start with its reason, and the 1 Hz ``checkpoint`` task
(staging into the writer's image, write reports). A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from drivers.gps import GPS_CONFIG_SCHEMA, ublox_config_messages
from drivers.types import Status
from flight.fsw.checkpoint import Layout, RestoreStatus, SaveStatus
from flight.fsw.events import Severity
from flight.nav.mekf import BLOCK_SIZES
from flight.nav.mekf_config import BLOCK_NAMES
from flight.fsw.param_guard import restore_plausibility
from flight.math.timesys import Epoch

from flight.app.status import (
    AppEvent, _FILTER_INVALID)

_IMPLAUSIBLE = {"epoch": RestoreStatus.IMPLAUSIBLE_EPOCH, "time": RestoreStatus.IMPLAUSIBLE_TIME,
                "state": RestoreStatus.IMPLAUSIBLE_STATE,
                "attitude": RestoreStatus.IMPLAUSIBLE_ATTITUDE,
                "covariance": RestoreStatus.IMPLAUSIBLE_COVARIANCE,
                "sensor_error": RestoreStatus.IMPLAUSIBLE_SENSOR_ERROR}


def _checkpoint_layout(n: int) -> Layout:
    fields: list[tuple[str, tuple[int, ...]]] = [("epoch_tai_j2000_s", ()), ("t_s", ()),
                                                ("r", (3,)), ("v", (3,)), ("q", (4,))]
    fields += [(b, (BLOCK_SIZES[b],)) for b in BLOCK_NAMES]
    fields.append(("P", (n, n)))
    return Layout(fields)


class Boot:
    """Warm / cold start and the ``checkpoint`` task (mixed into App)."""

    def _checkpoint_plausible(self, payload) -> tuple[RestoreStatus, str] | None:
        """The checkpoint's content judged against this filter's configuration (boot)."""
        verdict = restore_plausibility(payload, self.mekf)
        if verdict is None:
            return None
        return _IMPLAUSIBLE[verdict[0]], verdict[1]

    def _boot(self) -> None:
        os.makedirs(os.path.dirname(os.path.abspath(self.ckpt_path)), exist_ok=True)
        st = self.imu.start()
        if st != Status.OK:
            self.events.emit(self.clock.now_ns(), int(Severity.ERROR),
                             AppEvent.IMU_START_FAILED, int(st))
            self.log(f"halfsat: IMU start-up failed: {Status(st).name}")
        if self.world is None and hasattr(self.gps_port, "open"):
            gst = self.gps_port.open()
            if gst != Status.OK:
                self.log(f"halfsat: GPS port {self.cfg['gps']['port']} not open: "
                         f"{Status(gst).name} (retried by the driver)")
        if self.cfg["gps"]["configure_receiver"]:
            gcfg = {k: self.cfg["gps"][k] for k in GPS_CONFIG_SCHEMA}
            for msg in ublox_config_messages(gcfg, self.source):
                self.gps_port.write(msg)
        # provisional filter epoch: the emulation start, or the wall clock (UTC)
        if self.world is not None:
            provisional = self.world.start
        else:
            provisional = Epoch.from_iso(time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                       time.gmtime(self.wall_clock_ns() / 1e9)))
        self._make_filter(provisional)
        if self.cfg["checkpoint"]["enabled"]:
            self.warm_start()
        else:
            self._cold(RestoreStatus.NO_FILE)

    def warm_start(self) -> bool:
        """Restore from the checkpoint; on any failure start cold and say why (event, log)."""
        ck = self.cfg["checkpoint"]
        self.checkpoint.remove_stale_temp()
        status, payload = self.checkpoint.restore(self.wall_clock_ns(), ck["max_age_s"])
        if payload is None:
            if self.checkpoint.last_detail and status >= RestoreStatus.IMPLAUSIBLE_EPOCH:
                self.log(f"halfsat: checkpoint {self.checkpoint.path} implausible: "
                         f"{self.checkpoint.last_detail}")
            self._cold(status)
            return False
        provisional = self.filter_epoch
        try:
            return self._warm(status, payload)
        except (ValueError, ArithmeticError) as exc:  # a check above missed something
            self.log(f"halfsat: checkpoint restore failed ({type(exc).__name__}: {exc})")
            self.checkpoint.last_detail = f"{type(exc).__name__}: {exc}"[:200]
            self._make_filter(provisional)
            self.initialized = False
            self.offset_s = self._offset_copy = math.nan
            self._cold(RestoreStatus.IMPLAUSIBLE_STATE)
            return False

    def _warm(self, status: RestoreStatus, payload: dict) -> bool:
        saved_t_ns, seq = self.checkpoint.restored_t_ns, self.checkpoint.restored_sequence
        epoch = Epoch.from_tai_j2000_s(payload["epoch_tai_j2000_s"])
        if epoch.minus(self.filter_epoch) != 0.0:
            self._make_filter(epoch)  # same layout (it depends on the blocks, not the epoch)
            self.checkpoint.sequence = seq
        mk = self.mekf
        # initialize() validates r, v, q and sets a fresh filter's bookkeeping (no previous
        # gyro sample: the reboot gap breaks the second-order coupling); the saved sensor
        # errors and covariance then go in through the filter's state API.
        mk.initialize(payload["t_s"], payload["r"], payload["v"], payload["q"])
        state = mk.state()
        for b in BLOCK_NAMES:
            state[b] = payload[b]
        for k in ("r", "v", "q", "P"):  # exactly as saved (initialize() re-normalises q)
            state[k] = payload[k]
        mk.restore_state(state)
        self._filter_leave()
        gap_s = (self.wall_clock_ns() - saved_t_ns) / 1e9
        self._set_offset(payload["t_s"] + max(gap_s, 0.0) - self.now_s())
        self._prop_t = math.nan
        self.initialized = True
        self.start_kind = "warm"
        t = self.clock.now_ns()
        self.events.emit(t, int(Severity.NOTICE), AppEvent.WARM_START, seq)
        self.events.emit(t, int(Severity.INFO), AppEvent.FILTER_INITIALIZED, 1)
        self.log(f"halfsat: warm start from {self.checkpoint.path} ({status.name}, sequence "
                 f"{seq}, saved {gap_s:.1f} s ago)")
        return True

    def _cold(self, reason: RestoreStatus) -> None:
        self.start_kind = "cold"
        self.cold_reason = RestoreStatus(reason)
        self.events.emit(self.clock.now_ns(), int(Severity.NOTICE), AppEvent.COLD_START,
                         int(reason))
        self.log(f"halfsat: cold start ({RestoreStatus(reason).name}): waiting for a GPS fix "
                 f"and a TRIAD attitude")

    def filter_healthy(self) -> bool:
        mk = self.mekf
        return (self.initialized and mk is not None
                and not int(mk.status) & _FILTER_INVALID)

    def _stage_checkpoint(self) -> dict[str, np.ndarray] | None:
        """Copy the filter state into the writer's staging image (no allocation), or None."""
        if not (self.cfg["checkpoint"]["enabled"] and self.filter_healthy()):
            return None
        mk = self.mekf
        v = self.ckpt_writer.staging()
        v["epoch_tai_j2000_s"][0] = self.filter_epoch.tai_j2000_s
        v["t_s"][0] = mk.t_s
        np.copyto(v["r"], mk.position_eci_m)
        np.copyto(v["v"], mk.velocity_eci_m_s)
        np.copyto(v["q"], mk.q_body_eci)
        for b in BLOCK_NAMES:
            np.copyto(v[b], mk.sensor_error(b))
        np.copyto(v["P"], mk.covariance)
        return v

    def snapshot_checkpoint(self) -> bool:
        """Cyclic path: snapshot the state and queue it for the background writer.

        False when there is no valid state to save. The write result arrives
        later (counters, CHECKPOINT_FAILED event from :meth:`task_checkpoint`).
        """
        if self._stage_checkpoint() is None:
            return False
        return self.ckpt_writer.submit(self.wall_clock_ns())

    def _report_checkpoint_writes(self) -> None:
        """Turn the writer's counters into app counters and events (cyclic thread)."""
        w = self.ckpt_writer
        if w is None:
            return
        seen = self._ckpt_seen
        written, failed = w.written, w.failed
        if written != seen[0]:
            self.counters["checkpoints"] += written - seen[0]
            seen[0] = written
        if failed != seen[1]:
            self.counters["checkpoint_failures"] += failed - seen[1]
            seen[1] = failed
            self.events.emit(self.clock.now_ns(), int(Severity.ERROR),
                             AppEvent.CHECKPOINT_FAILED, int(w.last_status))
        self.counters["checkpoints_replaced"] = w.replaced

    def save_checkpoint(self) -> SaveStatus | None:
        """Write the filter state now, synchronously (shutdown; None: no valid state)."""
        if self._stage_checkpoint() is None:
            return None
        st = self.ckpt_writer.save_now(self.wall_clock_ns())
        self._report_checkpoint_writes()
        return st

    def task_checkpoint(self) -> None:
        self._report_checkpoint_writes()
        now = self.now_s()
        if now - self._last_ckpt_t < self.cfg["checkpoint"]["period_s"]:
            return
        if self.snapshot_checkpoint():
            self._last_ckpt_t = now
