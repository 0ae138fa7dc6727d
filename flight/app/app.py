"""The flight application: drivers -> MEKF -> telemetry on the cyclic executive.

``App(cfg)`` builds everything at initialisation from a validated vehicle
config (:func:`load_config`, schema in :mod:`flight.app.vehicle_config`), then
``run()`` hands control to the executive. ``python -m flight --config FILE``
is the command line (:mod:`flight.__main__`); ``docs/app.md`` is the guide.

Topology: ONE table, :meth:`App.rate_table` (divisors from ``[rates]``)::

    group       rate     tasks, in order
    imu         100 Hz   guard_check (upset guard, frame start) -> can_rx ([can] bus) ->
                         imu_read -> propagate
    gps          20 Hz   gps_read (bytes -> NMEA -> fixes) -> gps_update
    attitude      5 Hz   attitude (mag + calibration + gravity/sun -> TRIAD -> update)
    telemetry    10 Hz   nav_snapshot -> telemetry
    health       10 Hz   health (heartbeats, SAFE mode, watchdog)
    checkpoint    1 Hz   checkpoint (writes every checkpoint.period_s)
    guard       100 Hz   guard_seal (the App's scalar seal, frame end; the filter is
                         sealed at each operation's exit, verified at the next entry)

Time. The IMU samples carry the monotonic sensor clock (``t_mono``). The
filter clock is seconds since the filter epoch (a UTC instant, TAI-uniform),
``t_filter = t_mono + offset``. A GPS fix is valid at its UTC time
``t_fix`` and becomes readable ``latency_s`` later at the earliest; the read
time ``t_rx`` is quantised by the gps group, so each fix gives an upper
bound ``t_fix + latency_s - t_rx`` of the offset error, and the estimator keeps
the largest recent bound (a slowly leaking maximum, which also follows clock
drift). A jump larger than ``resync_threshold_s`` re-synchronises with an
event, and the filter is re-initialised from the next fix and TRIAD attitude
(sensor-error estimates kept, covariance from P0).

Start. Warm start: the checkpoint (atomic, CRC-checked, see
:mod:`flight.fsw.checkpoint`) restores the filter state and covariance exactly,
with the filter clock continued by the wall-clock time elapsed since the save.
If that gap exceeds the filter's ``max_gap_s`` the MEKF itself re-initialises
position, velocity and attitude from the next measurements while keeping the
restored sensor-error estimates. Otherwise (no file, corrupt, stale, from the
future, other layout) cold start: the first good GPS fix fixes the filter
epoch and position/velocity, the first good TRIAD attitude completes the
initialisation. Either way a WARM_START / COLD_START event names the reason
(the :class:`flight.fsw.checkpoint.RestoreStatus` number as its argument).

Failures. A task that raises is isolated by the executive; sensor results are
statuses. ``imu_read`` raises :class:`SensorDataLost` after
``imu.max_missed_reads`` reads without a good sample, so a dead IMU reaches
the health monitor (SAFE mode, watchdog held, systemd restart).

Injection (HIL, tests): ``App(cfg, clock=..., world=..., imu=..., gps_port=...,
wall_clock_ns=...)``; a ``world`` with ``advance_to(t_s)`` is advanced at every
wake-up (:class:`flight.app.emulation.WorldClock`).

Modules. This one builds the App (devices, estimation, executive, the rate table) and
runs it; the tasks and the rest are mixins, one module per concern:
:mod:`flight.app.imu_tasks` (imu_read, propagate), :mod:`flight.app.guard_tasks` (guard
check / seal, upset response), :mod:`flight.app.gps_tasks` (the clock offset, gps_read,
gps_update), :mod:`flight.app.attitude_task` (attitude, cold initialisation),
:mod:`flight.app.telemetry_tasks` (link, nav_snapshot, telemetry),
:mod:`flight.app.commands` (link parameters, ground commands), :mod:`flight.app.boot`
(warm / cold start, checkpoints) and :mod:`flight.app.status` (event codes, status bits,
the sealed scalars). Their state is created here, in ``__init__`` and the builders.
"""

from __future__ import annotations

import calendar
import math
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from drivers.gps import GPS_CONFIG_SCHEMA, GpsReceiver
from drivers.imu import CHIPS, Imu
from drivers.types import ImuSample
from flight.app import vehicle_config
from flight.math import frames
from flight.nav.attitude_measurement import AttitudeMeasurement, MeasStatus
from flight.nav.attitude_schedule import AttitudeSchedule
from flight.fsw.checkpoint import Checkpoint, RestoreStatus, SaveStatus
from flight.fsw.checkpoint_writer import CheckpointWriter
from flight.config import ConfigError
from flight.fsw.executive import Executive, Mode, MonotonicClock, SimulatedClock
from flight.fsw.health import Health
from flight.nav.magcal import MagCorrection
from flight.nav.mekf import Mekf
from flight.fsw.param_guard import ParamGuard, ScalarSeal
from flight.math.timesys import Epoch
from flight.fsw.watchdog import Notifier

from flight.app.status import (  # noqa: F401 (AppEvent ... re-exported: the App's API)
    _FILTER_INVALID, _NO_INVARIANTS, _NOT_PROPAGATED, _NS, _REINIT, APP_SCALARS,
    CHECKPOINT_SCHEMA_VERSION, REBOOT_EXIT_STATUS, AppEvent, AppStatus, SensorDataLost)
from flight.app.boot import Boot, _checkpoint_layout  # noqa: F401 (re-exported: tests, hil)
from flight.app.imu_tasks import ImuTasks
from flight.app.guard_tasks import GuardTasks
from flight.app.gps_tasks import GpsTasks
from flight.app.attitude_task import AttitudeTask
from flight.app.telemetry_tasks import TelemetryTasks
from flight.app.commands import Commands
from flight.app.can_tasks import CanTasks

__all__ = ["App", "AppEvent", "AppStatus", "SensorDataLost", "load_config", "CHECKPOINT_SCHEMA_VERSION"]


def imu_chip_schemas() -> dict[str, Any]:
    return {name: spec["schema"] for name, spec in CHIPS.items()}


def load_config(path: str | Path) -> dict[str, Any]:
    """Load and validate a vehicle TOML file (errors name the file and the key)."""
    return vehicle_config.load(path, imu_chip_schemas(), GPS_CONFIG_SCHEMA)


def config_from_mapping(raw: dict[str, Any], source: str = "<config>") -> dict[str, Any]:
    """Validate a raw vehicle mapping (tests, HIL scenarios)."""
    return vehicle_config.load_mapping(raw, imu_chip_schemas(), GPS_CONFIG_SCHEMA, source)


class _SimWall:
    """Wall clock of a simulated run: the emulation start UTC plus simulated time."""

    def __init__(self, clock, start: Epoch) -> None:
        y, mo, d, h, mi, s = start.utc_calendar()
        self.base_ns = calendar.timegm((y, mo, d, h, mi, 0)) * _NS + round(s * _NS)
        self.clock = clock

    def __call__(self) -> int:
        return self.base_ns + self.clock.now_ns()


class App(ImuTasks, GuardTasks, GpsTasks, AttitudeTask, TelemetryTasks, Commands, Boot,
          CanTasks):
    """The flight application (see the module docstring).

    ``cfg``: validated vehicle config; ``source``: its file name (messages).
    Optional injections: ``clock`` (default MonotonicClock, or SimulatedClock
    when ``simulated``), ``world`` (emulated devices; built from
    ``[emulation]`` when ``vehicle.devices = "emulated"``), ``imu`` (object
    with ``start()`` and ``read(ImuSample)``), ``gps_port`` (``read_into`` /
    ``write``), ``wall_clock_ns`` (checkpoint time base), ``notifier``.
    """

    def __init__(self, cfg: dict[str, Any], source: str = "<config>", *, clock=None,
                 simulated: bool = False, world=None, imu=None, gps_port=None,
                 wall_clock_ns: Callable[[], int] | None = None,
                 notifier: Notifier | None = None, log=None, can_link=None) -> None:
        self.cfg = cfg
        self.source = source
        self.log = log if log is not None else (lambda msg: print(msg, file=sys.stderr))
        ex = cfg["executive"]
        if clock is None:
            clock = SimulatedClock() if simulated else MonotonicClock.from_config(ex)
        self.base_clock = clock
        emulated = cfg["vehicle"]["devices"] == "emulated"
        if world is None and emulated and imu is None:
            from flight.app.emulation import BenchWorld
            from flight.env.wmm import MagneticModel

            try:
                world = BenchWorld(cfg["emulation"], cfg["imu"], cfg["gps"]["rate_hz"],
                                   cfg["gps"]["latency_s"], MagneticModel.load())
            except ValueError as exc:
                key = getattr(exc, "key", "emulation")  # EmulationConfigError names the key
                raise ConfigError(source, key, str(exc)) from None
        self.world = world
        if world is not None:
            from flight.app.emulation import WorldClock

            clock = WorldClock(clock, world)
        self.clock = clock
        if wall_clock_ns is None and isinstance(self.base_clock, SimulatedClock):
            try:
                start = Epoch.from_iso(cfg["emulation"]["start_utc"])
            except ValueError as exc:
                raise ConfigError(source, "emulation.start_utc", str(exc)) from None
            wall_clock_ns = _SimWall(self.base_clock, start)
        elif wall_clock_ns is None:
            wall_clock_ns = time.time_ns
        self.wall_clock_ns = wall_clock_ns
        # vehicle.state_dir = "": a new folder for this run, removed at shutdown (bench
        # configs: a run never depends on what an earlier one left, issue 24)
        self._run_dir = None
        if not cfg["vehicle"]["state_dir"]:
            import tempfile

            self._run_dir = tempfile.mkdtemp(prefix="halfsat-run-")
        self.state_dir = Path(self._run_dir or cfg["vehicle"]["state_dir"])
        self._build_devices(imu, gps_port)
        self._build_estimation()
        self._build_can(can_link)  # [can]: DroneCAN GPS / magnetometer (flight.app.can_tasks)
        self._build_executive(notifier)
        self._build_telemetry()
        self._boot()
        self._app_seal = ScalarSeal(self, APP_SCALARS) if cfg["guard"]["enabled"] else None

    # ------------------------------------------------------------ construction

    def _build_devices(self, imu, gps_port) -> None:
        cfg, icfg, gcfg = self.cfg, self.cfg["imu"], self.cfg["gps"]
        now_s = self.now_s
        if imu is None:
            chip = icfg["chip"]
            if self.world is not None:
                imu = Imu(self.world.bus, chip, icfg[chip], source=f"{self.source}:imu.{chip}",
                          sleep=lambda s: None, clock=now_s)
            else:
                from drivers.i2c import RetryingBus, RetryPolicy, Smbus2Bus

                try:
                    bus = RetryingBus(Smbus2Bus(icfg["i2c_bus"]), RetryPolicy(icfg["retries"]))
                except OSError as exc:
                    raise ConfigError(self.source, "imu.i2c_bus",
                                      f"cannot open /dev/i2c-{icfg['i2c_bus']}: {exc}") from None
                imu = Imu(bus, chip, icfg[chip], source=f"{self.source}:imu.{chip}", clock=now_s)
        self.imu = imu
        if gps_port is None:
            if self.world is not None:
                gps_port = self.world.gps_port
            else:
                from drivers.serial_link import SerialLink

                gps_port = SerialLink(gcfg["port"], gcfg["baud"])
        self.gps_port = gps_port
        self.gps_rx = GpsReceiver(require_checksum=gcfg["require_checksum"], clock_s=self.now_s)
        self.sample = ImuSample()
        self._gps_buf = bytearray(512)
        self.mag_cal = MagCorrection.from_config(cfg["magnetometer"]["calibration"])

    def _build_estimation(self) -> None:
        from flight.env.wmm import MagneticModel

        cfg = self.cfg
        self.field_model = MagneticModel.load()
        self.att_meas = AttitudeMeasurement.from_config(cfg["attitude_measurement"],
                                                        self.field_model, source=self.source)
        # which update per attitude epoch: TRIAD in sunlight, the magnetometer alone in
        # eclipse (mekf.filter.eclipse_attitude), and the eclipse events
        self.att_schedule = AttitudeSchedule.from_config(cfg["mekf"])
        self.mekf: Mekf | None = None
        self.filter_epoch: Epoch | None = None
        self.initialized = False
        self.start_kind = "none"  # "cold" / "warm"
        self.cold_reason = RestoreStatus.NO_FILE
        self.offset_s = math.nan  # t_filter - t_mono
        self._offset_copy = math.nan  # written with offset_s (checked each frame)
        self._offset_t = 0.0
        self._jd_ut1_0 = self._year0 = self._gps_sow0 = 0.0
        self._gps_week0 = 0
        # latest fix (preallocated copies)
        self.fix = None
        self._fix_new = False
        self._fix_t_filter = math.nan
        self._r_fix_ecef = np.full(3, np.nan)
        self._v_fix_ecef = np.full(3, np.nan)
        self._v_ned = np.zeros(3)
        self._c_ned = np.zeros((3, 3))
        self._a_ned_eci = np.zeros((3, 3))
        self._q_tmp = np.zeros(4)
        self._eo = frames.EarthOrientation()
        self._r_triad_ecef = np.zeros(3)
        self._fix_horizontal_only = True
        # IMU / magnetometer
        self._imu_fresh = False
        self._missed = 0
        self._mag_body = np.zeros(3)
        self._mag_t = -math.inf
        self._mag_last_ok = False  # the last magnetometer sample read was usable
        self._omega = np.zeros(3)
        # TRIAD outputs
        self._q_ned = np.zeros(4)
        self._q_gcrf = np.zeros(4)
        self._p_att = np.zeros((3, 3))
        self.last_meas_status = MeasStatus.MAG_INVALID
        self.counters = {"imu_ok": 0, "imu_not_ready": 0, "imu_errors": 0, "fixes": 0,
                         "fixes_rejected": 0, "pos_updates": 0, "vel_updates": 0,
                         "quat_updates": 0, "triad_failures": 0, "checkpoints": 0,
                         "checkpoint_failures": 0, "checkpoints_replaced": 0, "gps_bytes": 0,
                         "time_resyncs": 0, "mag_invalid": 0, "attitude_mag_invalid": 0,
                         "gps_stale_entries": 0, "upsets_detected": 0, "param_repairs": 0,
                         "upset_reinits": 0, "gyro_suspect": 0, "gyro_suspect_samples": 0,
                         "imu_gap_reinits": 0, "scalar_repairs": 0, "upset_restarts": 0,
                         "eclipse_entries": 0, "mag_vector_updates": 0,
                         "mag_vector_rejected": 0, "quat_rejected": 0}
        self._gyro_last = [math.nan, math.nan, math.nan]
        self._gyro_same = [0, 0, 0]
        self._gyro_suspect = False
        self._prop_t = math.nan  # filter time of the last propagated IMU sample
        self._sig_att = np.zeros(3)
        self._fix_rx_t = math.nan
        self._good_fix_rx_t = math.nan  # sensor-clock receive time of the last used fix
        self.gps_stale = False
        self.app_status = 0
        self.guard: ParamGuard | None = None
        self._upset_t = -math.inf
        self._repair_failed = False
        self._guard_frame = 0
        self._guard_inv_every = self._guard_inv_default = 1
        self._scalar_repairs_seen = [0, 0]
        self._app_seal: ScalarSeal | None = None
        # filter time allowed behind the executive clock: the longest IMU gap the filter
        # bridges, the missed reads that end the run, one GPS resync step, and margin
        fr = cfg["executive"]["frame_rate_hz"]
        self._time_behind_s = (cfg["mekf"]["filter"]["max_gap_s"]
                               + cfg["imu"]["max_missed_reads"] / fr
                               + cfg["gps"]["resync_threshold_s"] + 2.0 / fr)
        self._sync_gap_s = 0.0  # between the last two offset syncs (the leak's step bound)
        ck = cfg["checkpoint"]
        self.ckpt_path = ck["path"] or str(self.state_dir / "mekf.ckpt")
        self.checkpoint: Checkpoint | None = None
        self.ckpt_writer: CheckpointWriter | None = None
        self._last_ckpt_t = -math.inf
        self._ckpt_seen = [0, 0]  # writer's written / failed counts already reported

    def _filter_config(self, epoch: Epoch) -> dict[str, Any]:
        m = {k: v for k, v in self.cfg["mekf"].items()}
        m["epoch"] = {"utc": epoch.iso(0), "dut1_s": self.cfg["mekf"]["epoch"]["dut1_s"]}
        return m

    def _make_filter(self, epoch: Epoch) -> None:
        """(Re)build the filter on ``epoch`` (whole UTC second): init time only."""
        epoch = Epoch.from_iso(epoch.iso(0))
        self.mekf = Mekf(self._filter_config(epoch))
        # a new filter gets its own guard (golden parameter copy from the same config)
        self.guard = ParamGuard(self.mekf) if self.cfg["guard"]["enabled"] else None
        self.filter_epoch = epoch
        self._jd_ut1_0 = epoch.jd_ut1(self.cfg["mekf"]["epoch"]["dut1_s"])
        self._year0 = epoch.decimal_year()
        self._gps_week0, self._gps_sow0 = epoch.gps_week_sow()
        if self.checkpoint is None:  # the layout depends on the configured blocks only
            ck = self.cfg["checkpoint"]
            self.checkpoint = Checkpoint(self.ckpt_path, _checkpoint_layout(self.mekf.n),
                                         CHECKPOINT_SCHEMA_VERSION,
                                         keep_previous=ck["keep_previous"],
                                         future_tolerance_s=ck["future_tolerance_s"],
                                         validate=self._checkpoint_plausible)
            self.ckpt_writer = CheckpointWriter(self.checkpoint)

    def rate_table(self) -> list:
        """THE topology: every rate group and its tasks, in execution order."""
        d = vehicle_config.rate_divisors(self.cfg, self.source)
        self._guard_inv_every = self._guard_inv_default = round(
            self.cfg["executive"]["frame_rate_hz"] / self.cfg["guard"]["invariants_hz"])
        # The upset guard brackets every frame: its check is the first task of the frame
        # (the imu group runs every frame, and groups run in table order), the seal the last.
        return [
            ("imu", d["imu"], 0, [("guard_check", self.task_guard_check),
                                  ("can_rx", self.task_can_rx),
                                  ("imu_read", self.task_imu_read),
                                  ("propagate", self.task_propagate)]),
            ("gps", d["gps"], 1 % d["gps"], [("gps_read", self.task_gps_read),
                                            ("gps_update", self.task_gps_update)]),
            ("attitude", d["attitude"], 3 % d["attitude"], [("attitude", self.task_attitude)]),
            ("telemetry", d["telemetry"], 5 % d["telemetry"],
             [("nav_snapshot", self.task_nav_snapshot), ("telemetry", self.task_telemetry)]),
            ("health", d["health"], 7 % d["health"], [("health", self.health.run)]),
            ("checkpoint", d["checkpoint"], 9 % d["checkpoint"],
             [("checkpoint", self.task_checkpoint)]),
            ("guard", d["imu"], 0, [("guard_seal", self.task_guard_seal)]),
        ]

    def _build_executive(self, notifier) -> None:
        cfg = self.cfg
        self.notifier = notifier if notifier is not None else Notifier()
        self.health = Health.from_config(cfg["health"], self.clock, self.notifier, self.source)
        self.exe = Executive.from_config(cfg["executive"], self.rate_table(), self.clock)
        try:
            self.health.bind(self.exe)
        except ValueError as exc:
            raise ConfigError(self.source, "health", str(exc)) from None
        self.events = self.exe.events


    # ------------------------------------------------------------ running

    def run(self, duration_s: float | None = None, handle_signals: bool = False) -> None:
        """Run the executive (``duration_s`` of frames, or until stopped), then shut down."""
        old = {}
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda n, f: self.exe.request_stop())
        self.notifier.ready(f"halfsat {self.cfg['vehicle']['name']}: {self.start_kind} start, "
                            f"{Mode(self.exe.mode).name} mode")  # STATUS= shows the mode
        frames_n = None
        if duration_s is not None:
            frames_n = max(1, round(duration_s * self.cfg["executive"]["frame_rate_hz"]))
        try:
            self.exe.run(max_frames=frames_n)
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            self.shutdown()

    def shutdown(self) -> None:
        """Final checkpoint, close ports, tell systemd."""
        self.notifier.stopping()
        if self.ckpt_writer is not None and not self.ckpt_writer.close():
            self.log("halfsat: checkpoint writer did not finish within 10 s")
        st = self.save_checkpoint()
        if st is not None and st != SaveStatus.OK:
            self.log(f"halfsat: final checkpoint failed: {st.name}")
        close = getattr(self.gps_port, "close", None)
        if close is not None:
            close()
        if self.telemetry is not None:
            self.radio.close()
        if self.can_node is not None:
            self.can_node.close(*self._can_health()[:1])  # NodeStatus OFFLINE, then close
        if self._run_dir is not None:  # the per-run state folder (and its bench key)
            import shutil

            shutil.rmtree(self._run_dir, ignore_errors=True)

    def summary(self) -> dict[str, Any]:
        """Plain-value summary (CLI output, tests)."""
        mk = self.mekf
        out = {"start": self.start_kind, "cold_reason": self.cold_reason.name,
               "initialized": self.initialized, "filter_healthy": self.filter_healthy(),
               "mode": Mode(self.exe.mode).name, "counters": dict(self.counters),
               "executive": {k: v for k, v in self.exe.snapshot().items()
                             if k in ("frames", "slips", "skips", "catchups", "jitter_us",
                                      "cpu_load_total")}}
        if mk is not None and self.initialized:
            out["filter"] = {"t_s": mk.t_s, "status": int(mk.status),
                             "q_body_eci": [float(x) for x in mk.q_body_eci],
                             "sigma_att_deg": [math.degrees(x) for x in mk.sigma("att")],
                             "sigma_r_m": [float(x) for x in mk.sigma("r")]}
        return out
