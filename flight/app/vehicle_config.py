"""Vehicle configuration: the one schema of the TOML file that ``python -m flight`` runs.

A vehicle file holds one table per component; each table's keys are declared
by the module that owns them, and this module assembles them into one schema
validated by :mod:`flight.config` (unknown keys, wrong types and ranges are a
:class:`~flight.config.ConfigError` naming the file and the dotted key):

=========================  ===================================================
table                      keys declared in
=========================  ===================================================
``[vehicle]``              here: name, ``devices`` (hardware / emulated), state dir
``[executive]``            :data:`flight.fsw.executive.SCHEMA`
``[health]``               :data:`flight.fsw.health.SCHEMA`
``[rates]``                here: rate of every rate group (Hz, divide the frame)
``[imu]``                  here (chip, bus, retries) + the chip driver schemas
``[magnetometer.calibration]``  :data:`flight.nav.magcal.MAGCAL_SCHEMA`
``[gps]``                  here (port, baud, latency, fix rules) + the receiver schema
``[attitude_measurement]`` :data:`flight.nav.attitude_measurement.SCHEMA`
``[mekf]``                 :data:`flight.nav.mekf_config.SCHEMA` (merged over the shipped
                           default; ``epoch.utc`` is set by the application)
``[checkpoint]``           here
``[guard]``                here: upset guard (parameter CRC, state seal, invariant rate)
``[telemetry]``            :data:`flight.link.telemetry.SCHEMA`
``[downlink]``             here: link URL, key file, store directory
``[emulation]``            here: the bench scenario (used when ``devices = "emulated"``)
``[can]``                  here: DroneCAN bus, halfsat's node id, which sensors are on it
=========================  ===================================================

``flight`` never imports ``drivers``, so the chip and receiver tables are
passed in by the caller (:mod:`flight.app.app` passes the driver schemas):
:func:`schema` and :func:`load` take them as arguments.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flight.fsw import executive, health
from flight.link import telemetry, telemetry_link
from flight.nav import attitude_measurement, magcal, mekf_config
from flight.config import (ConfigError, Field, in_range, merge, non_negative, one_of, positive,
                           validate)

__all__ = ["schema", "load", "load_mapping", "rate_divisors", "can_node_id", "RATE_GROUPS",
           "TASK_NAMES", "CAN_INTERFACES",
           "MIN_FRAME_RATE_HZ", "MAX_FRAME_RATE_HZ", "MAX_PERIOD_S"]

RATE_GROUPS = ("imu", "gps", "attitude", "telemetry", "health", "checkpoint")
"""Rate groups of the application (their tasks are in ``flight.app.app.App.rate_table``)."""

TASK_NAMES = ("guard_check", "can_rx", "imu_read", "propagate", "gps_read", "gps_update", "attitude",
              "nav_snapshot", "telemetry", "health", "checkpoint", "guard_seal")
"""Every task of ``flight.app.app.App.rate_table`` (a test keeps the two equal): the names
``[health]`` may use."""

MIN_FRAME_RATE_HZ = 1.0
MAX_FRAME_RATE_HZ = 1000.0
"""``executive.frame_rate_hz`` range: the IMU group runs every frame, and a MEMS IMU
navigation step is 1 ms .. 1 s."""

MAX_PERIOD_S = 3600.0
"""Longest period of any rate (``rates.*_hz``, ``guard.invariants_hz``): a rate must be
in [1/MAX_PERIOD_S, executive.frame_rate_hz] and divide the frame rate. A slower rate
means "never" for the task (an invariant check, a checkpoint, health) and is refused."""

VEHICLE = {
    "name": Field(str, "halfsat"),
    "devices": Field(str, "hardware", check=one_of("hardware", "emulated"),
                     doc="real buses and ports, or the register/byte-level device models"),
    "state_dir": Field(str, "/var/lib/halfsat",
                       doc="checkpoints, telemetry store and signing state live here; "
                           "\"\": a new temporary folder per run, removed at exit (bench)"),
}

RATES = {
    "imu_hz": Field(float, 100.0, check=positive, unit="Hz", doc="IMU read + propagate"),
    "gps_hz": Field(float, 5.0, check=positive, unit="Hz", doc="GPS bytes -> fixes -> updates"),
    "attitude_hz": Field(float, 5.0, check=positive, unit="Hz", doc="TRIAD quaternion update"),
    "telemetry_hz": Field(float, 10.0, check=positive, unit="Hz"),
    "health_hz": Field(float, 10.0, check=positive, unit="Hz"),
    "checkpoint_hz": Field(float, 1.0, check=positive, unit="Hz",
                           doc="checkpoint task rate; it writes every checkpoint.period_s"),
}

IMU = {
    "chip": Field(str, "icm20948"),
    "i2c_bus": Field(int, 1, check=non_negative, doc="/dev/i2c-N"),
    "retries": Field(int, 3, check=in_range(1, 10), doc="attempts per bus transaction"),
    "max_missed_reads": Field(int, 50, check=positive,
                              doc="consecutive reads without a good sample before imu_read "
                                  "reports a failure (health, watchdog)"),
}

GPS = {
    "port": Field(str, "/dev/serial0"),
    "baud": Field(int, 9600, check=positive, unit="bit/s"),
    "configure_receiver": Field(bool, False, doc="send the u-blox rate/sentence setup at start"),
    "require_checksum": Field(bool, False),
    "latency_s": Field(float, 0.1, check=in_range(0.0, 1.0), unit="s",
                       doc="fix time of validity to end of its NMEA burst"),
    "min_mode": Field(int, 3, check=in_range(2, 3), doc="2: accept 2D fixes, 3: 3D only"),
    "max_fix_age_s": Field(float, 0.5, check=positive, unit="s",
                           doc="a fix older than this when read is not used"),
    "resync_threshold_s": Field(float, 0.05, check=positive, unit="s",
                                doc="sensor-clock to GPS-time error that re-synchronises"),
    "stale_after_s": Field(float, 2.0, check=positive, unit="s",
                           doc="no usable fix for longer than this sets GPS_STALE (status "
                               "word, SYS_STATUS GPS health) with an event; must exceed the "
                               "receiver's fix period 1/gps.rate_hz"),
}

GUARD = {
    "enabled": Field(bool, True, doc="upset guard (flight.fsw.param_guard) around every frame"),
    "invariants_hz": Field(float, 10.0, check=positive, unit="Hz",
                           doc="rate of the full invariant set (finite, unit q, P symmetric and "
                               "PD, plausible state: ~50 us on the Pi-class bench); parameter "
                               "CRC and state seal run every frame; must divide the frame rate "
                               "and be >= 1/MAX_PERIOD_S (one check an hour)"),
}

CHECKPOINT = {
    "enabled": Field(bool, True),
    "path": Field(str, "", doc="default: <vehicle.state_dir>/mekf.ckpt"),
    "period_s": Field(float, 10.0, check=positive, unit="s"),
    "max_age_s": Field(float, 600.0, check=positive, unit="s",
                       doc="older checkpoints are a cold start (STALE)"),
    "future_tolerance_s": Field(float, 5.0, check=non_negative, unit="s"),
    "keep_previous": Field(bool, True),
}

DOWNLINK = {
    "enabled": Field(bool, True),
    "url": Field(str, "udpout:127.0.0.1:14550",
                 doc="udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD"),
    "key_file": Field(str, "/etc/halfsat/mission.key",
                      doc="32-byte mission key, hex, mode 0600; \"\": <vehicle.state_dir>/mission.key"),
    "create_key": Field(bool, False, doc="bench only: create a random key file if missing"),
    "store_dir": Field(str, "", doc="default: <vehicle.state_dir>/telemetry"),
    "max_events_per_tick": Field(int, 4, check=positive),
}

EMULATION = {
    "start_utc": Field(str, "2025-06-01T12:00:00Z", doc="UTC at sensor-clock time 0"),
    "lat_deg": Field(float, 48.8566, check=in_range(-90.0, 90.0), unit="deg"),
    "lon_deg": Field(float, 2.3522, check=in_range(-180.0, 180.0), unit="deg"),
    "height_m": Field(float, 35.0, check=in_range(-500.0, 10000.0), unit="m",
                      doc="above the WGS-84 ellipsoid"),
    "geoid_sep_m": Field(float, 45.0, check=in_range(-120.0, 120.0), unit="m",
                         doc="HAE - MSL reported in GGA"),
    "attitude_ypr_deg": Field(list, [30.0, 5.0, -3.0], length=3, unit="deg",
                              doc="yaw, pitch, roll of the IMU case w.r.t. NED (z-y-x)"),
    "gyro_noise_rad_s": Field(float, 0.003, check=non_negative, unit="rad/s"),
    "accel_noise_m_s2": Field(float, 0.01, check=non_negative, unit="m/s^2"),
    "mag_noise_nt": Field(float, 50.0, check=non_negative, unit="nT"),
    "gps_sigma_m": Field(float, 2.0, check=non_negative, unit="m", doc="per axis, NED"),
    "gps_velocity_sigma_m_s": Field(float, 0.03, check=non_negative, unit="m/s"),
    "seed": Field(int, 1),
    "gps_garbage_per_s": Field(float, 0.0, check=non_negative, unit="1/s",
                               doc="bursts of random bytes injected into the NMEA stream"),
}


CAN_INTERFACES = ("socketcan", "slcan", "virtual")

CAN = {
    "enabled": Field(bool, False, doc="a DroneCAN bus (python-can, the 'can' extra); false: "
                                      "python-can is never imported"),
    "interface": Field(str, "socketcan", check=one_of(*CAN_INTERFACES),
                       doc="python-can interface: socketcan (can0, vcan0), slcan (a serial "
                           "adapter, channel = /dev/ttyACM0), virtual (in-process, tests)"),
    "channel": Field(str, "can0"),
    "bitrate": Field(int, 0, check=non_negative, unit="bit/s",
                     doc="0: as the OS set it (socketcan: ip link); slcan needs it"),
    "node_id": Field(int, 10, check=in_range(0, 125),
                     doc="halfsat's node id: publishes NodeStatus and may allocate; 0: "
                         "listen only (no NodeStatus, no allocator)"),
    "allocator": Field(bool, True, doc="serve dynamic node ids (needs node_id > 0)"),
    "gps": Field(bool, False, doc="the GPS fix comes from DroneCAN Fix2 / Fix, not [gps].port"),
    "magnetometer": Field(bool, False,
                          doc="the field comes from DroneCAN MagneticFieldStrength(2), not "
                              "the IMU chip's magnetometer"),
    "gps_node": Field(str, "dynamic",
                      doc="the GPS's node id (\"1\"..\"125\"), or \"dynamic\": any node"),
    "magnetometer_node": Field(str, "dynamic", doc="as gps_node, for the magnetometer"),
    "status_hz": Field(float, 1.0, check=in_range(1.0, 500.0), unit="Hz",
                       doc="NodeStatus rate (the spec: 1 s at most between two)"),
    "max_frames_per_frame": Field(int, 64, check=in_range(1, 4096),
                                  doc="CAN frames read per executive frame (bounded work; "
                                      "the rest wait in the bus queue)"),
    "retry_s": Field(float, 1.0, check=positive, unit="s",
                     doc="reopen a failed or missing interface this often"),
    "transfer_timeout_s": Field(float, 2.0, check=positive, unit="s",
                                doc="a multi-frame transfer with a longer gap is dropped"),
}
"""The ``[can]`` table (README "DroneCAN"; drivers.dronecan_node)."""


def can_node_id(cfg_can: Mapping[str, Any], key: str, source: str = "<config>") -> int:
    """``[can].gps_node`` / ``magnetometer_node`` as an int: 1..125, or 0 = "dynamic"."""
    v = cfg_can[key]
    if v == "dynamic":
        return 0
    if not v.isdigit() or not 1 <= int(v) <= 125:
        raise ConfigError(source, f"can.{key}", f"{v!r}: a node id \"1\"..\"125\" or "
                          "\"dynamic\"")
    return int(v)


def _check_can(c: Mapping[str, Any], source: str) -> None:
    if not c["enabled"]:
        return
    ids = {k: can_node_id(c, k, source) for k in ("gps_node", "magnetometer_node")}
    if c["allocator"] and c["node_id"] == 0:
        raise ConfigError(source, "can.allocator", "the allocator answers with halfsat's node "
                          "id: set can.node_id (1..125) or allocator = false")
    for k, nid in ids.items():
        if nid and nid == c["node_id"]:
            raise ConfigError(source, f"can.{k}", f"node id {nid} is halfsat's own can.node_id")
    if not (c["gps"] or c["magnetometer"]):
        raise ConfigError(source, "can.enabled", "no sensor on the bus: set can.gps and/or "
                          "can.magnetometer = true (or enabled = false)")
    if c["interface"] == "slcan" and not c["bitrate"]:
        raise ConfigError(source, "can.bitrate", "slcan sets the bus bit rate itself: give it "
                          "(e.g. 1000000)")


def schema(imu_chip_schemas: Mapping[str, Mapping[str, Any]],
           gps_receiver_schema: Mapping[str, Any]) -> dict[str, Any]:
    """The full vehicle schema, with the driver-owned tables supplied by the caller."""
    imu = dict(IMU)
    for chip, sub in imu_chip_schemas.items():
        imu[chip] = sub
    mekf = {k: v for k, v in mekf_config.SCHEMA.items() if k != "epoch"}
    mekf["epoch"] = {"dut1_s": mekf_config.SCHEMA["epoch"]["dut1_s"]}
    return {
        "vehicle": VEHICLE,
        "executive": executive.SCHEMA,
        "health": health.SCHEMA,
        "rates": RATES,
        "imu": imu,
        "magnetometer": {"calibration": magcal.MAGCAL_SCHEMA},
        "gps": {**gps_receiver_schema, **GPS},
        "attitude_measurement": attitude_measurement.SCHEMA,
        "mekf": mekf,
        "checkpoint": CHECKPOINT,
        "guard": GUARD,
        "telemetry": telemetry.SCHEMA["telemetry"],
        "downlink": DOWNLINK,
        "emulation": EMULATION,
        "can": CAN,
    }


def _mekf_default_raw() -> dict[str, Any]:
    raw = tomllib.loads(mekf_config.DEFAULT_PATH.read_text(encoding="utf-8"))
    raw["epoch"] = {k: v for k, v in raw["epoch"].items() if k != "utc"}
    return raw


def _check_rate(hz: float, frame: float, key: str, source: str) -> int:
    """Divisor of a rate in [1/MAX_PERIOD_S, frame] that divides the frame rate."""
    if not 1.0 / MAX_PERIOD_S <= hz <= frame:
        raise ConfigError(source, key, f"{hz:g} Hz is outside [1/{MAX_PERIOD_S:g} s, "
                          f"executive.frame_rate_hz = {frame:g} Hz] (a period over "
                          f"{MAX_PERIOD_S:g} s means never)")
    d = frame / hz
    if abs(d - round(d)) > 1e-9 * d:
        raise ConfigError(source, key, f"{hz:g} Hz must divide the frame rate "
                          f"executive.frame_rate_hz = {frame:g} Hz")
    return round(d)


def _check_frame_rate(frame: float, source: str) -> None:
    if not MIN_FRAME_RATE_HZ <= frame <= MAX_FRAME_RATE_HZ:
        raise ConfigError(source, "executive.frame_rate_hz", f"{frame:g} Hz is outside "
                          f"[{MIN_FRAME_RATE_HZ:g}, {MAX_FRAME_RATE_HZ:g}] Hz")


def rate_divisors(cfg: Mapping[str, Any], source: str = "<config>") -> dict[str, int]:
    """Divisor of each rate group: frame rate / group rate, which must be an integer.

    Each rate must lie in [1/:data:`MAX_PERIOD_S`, ``executive.frame_rate_hz``]."""
    frame = cfg["executive"]["frame_rate_hz"]
    _check_frame_rate(frame, source)
    return {g: _check_rate(cfg["rates"][f"{g}_hz"], frame, f"rates.{g}_hz", source)
            for g in RATE_GROUPS}


def _check_health(h: Mapping[str, Any], source: str) -> None:
    """The three parallel heartbeat lists and ``critical`` name real tasks, consistently."""
    names = h["heartbeat_tasks"]
    for key in ("heartbeat_warn_s", "heartbeat_fatal_s"):
        if len(h[key]) != len(names):
            raise ConfigError(source, f"health.{key}", f"{len(h[key])} elements, but "
                              f"health.heartbeat_tasks has {len(names)} (parallel lists)")
    seen: set[str] = set()
    for i, name in enumerate(names):
        if name not in TASK_NAMES:
            raise ConfigError(source, f"health.heartbeat_tasks[{i}]", f"unknown task {name!r}; "
                              f"tasks: {', '.join(TASK_NAMES)}")
        if name in seen:
            raise ConfigError(source, f"health.heartbeat_tasks[{i}]", f"task {name!r} twice")
        seen.add(name)
    for i, (w, f) in enumerate(zip(h["heartbeat_warn_s"], h["heartbeat_fatal_s"], strict=True)):
        if not 0.0 < w < f:
            raise ConfigError(source, f"health.heartbeat_fatal_s[{i}]",
                              f"need 0 < warn_s < fatal_s, got {w:g} and {f:g}")
    for i, name in enumerate(h["critical"]):
        if name not in TASK_NAMES:
            raise ConfigError(source, f"health.critical[{i}]", f"unknown task {name!r}; "
                              f"tasks: {', '.join(TASK_NAMES)}")
        if name not in seen:
            raise ConfigError(source, f"health.critical[{i}]", f"critical task {name!r} is not "
                              "in health.heartbeat_tasks")


def _cross_checks(cfg: dict[str, Any], chips: Mapping[str, Any], source: str) -> None:
    chip = cfg["imu"]["chip"]
    if chip not in chips:
        raise ConfigError(source, "imu.chip", f"unknown chip {chip!r}; known: "
                          f"{', '.join(sorted(chips))}")
    div = rate_divisors(cfg, source)
    if div["imu"] != 1:
        raise ConfigError(source, "rates.imu_hz", "the IMU group runs every frame: set it equal "
                          "to executive.frame_rate_hz")
    _check_rate(cfg["guard"]["invariants_hz"], cfg["executive"]["frame_rate_hz"],
                "guard.invariants_hz", source)
    _check_health(cfg["health"], source)
    _check_can(cfg["can"], source)
    try:
        telemetry_link.parse_url(cfg["downlink"]["url"])
    except telemetry_link.LinkError as exc:
        raise ConfigError(source, "downlink.url", str(exc)) from None
    period = 1.0 / cfg["gps"]["rate_hz"]
    if not cfg["gps"]["stale_after_s"] > period:
        raise ConfigError(source, "gps.stale_after_s", f"{cfg['gps']['stale_after_s']:g} s must "
                          f"exceed the receiver fix period 1/gps.rate_hz = {period:g} s")
    imu_rate = cfg["mekf"]["filter"]["imu_rate_hz"]
    if not math.isclose(imu_rate, cfg["rates"]["imu_hz"], rel_tol=1e-9):
        raise ConfigError(source, "mekf.filter.imu_rate_hz", f"{imu_rate:g} Hz differs from "
                          f"rates.imu_hz = {cfg['rates']['imu_hz']:g} Hz")


def load_mapping(raw: Mapping[str, Any], imu_chip_schemas: Mapping[str, Mapping[str, Any]],
                 gps_receiver_schema: Mapping[str, Any], source: str = "<config>"
                 ) -> dict[str, Any]:
    """Validate a raw vehicle table (already parsed TOML); see :func:`load`."""
    raw = dict(raw)
    mekf_raw = raw.get("mekf", {})
    if not isinstance(mekf_raw, Mapping):
        raise ConfigError(source, "mekf", "expected a table")
    raw["mekf"] = merge(_mekf_default_raw(), mekf_raw)
    cfg = validate(raw, schema(imu_chip_schemas, gps_receiver_schema), source)
    _cross_checks(cfg, imu_chip_schemas, source)
    return cfg


def load(path: str | Path, imu_chip_schemas: Mapping[str, Mapping[str, Any]],
         gps_receiver_schema: Mapping[str, Any]) -> dict[str, Any]:
    """Read and validate a vehicle TOML file; every error names the file and the key."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(str(p), "<file>", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), "<file>", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "<syntax>", f"not valid TOML: {exc}") from None
    except ValueError as exc:  # tomllib's int() refuses integers over 4300 digits
        raise ConfigError(str(p), "<syntax>", f"not readable TOML: {exc}") from None
    return load_mapping(raw, imu_chip_schemas, gps_receiver_schema, str(p))
