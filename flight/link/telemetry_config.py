"""The ``[telemetry]`` config table: schema, downlinked message set, loader.

:data:`MESSAGES` maps each config key of ``[telemetry.rates_hz]`` to its MAVLink message
class and the TLM_* rate parameter the parameter protocol serves;
:data:`SCHEMA` is the table's one validation (:mod:`flight.config`: a bad key is named
with its file). The vehicle config (:mod:`flight.app.vehicle_config`) embeds
``SCHEMA["telemetry"]``. Field by field: ``docs/icd.md``.
"""

from __future__ import annotations

from pathlib import Path

from flight.config import Field, in_range, load, validate
from flight.link.mavlink import halfsat as mav

__all__ = ["MESSAGES", "MAX_RATE_HZ", "SCHEMA", "validate_config", "load_config"]

# config key -> (message class, rate parameter name)
MESSAGES: dict[str, tuple[type, str]] = {
    "heartbeat": (mav.MAVLink_heartbeat_message, "TLM_HB_HZ"),
    "sys_status": (mav.MAVLink_sys_status_message, "TLM_SYS_HZ"),
    "attitude": (mav.MAVLink_attitude_message, "TLM_ATTE_HZ"),
    "attitude_quaternion": (mav.MAVLink_attitude_quaternion_message, "TLM_ATTQ_HZ"),
    "attitude_quaternion_cov": (mav.MAVLink_attitude_quaternion_cov_message, "TLM_ATT_HZ"),
    "highres_imu": (mav.MAVLink_highres_imu_message, "TLM_IMU_HZ"),
    "gps_raw_int": (mav.MAVLink_gps_raw_int_message, "TLM_GPS_HZ"),
    "estimator_status": (mav.MAVLink_estimator_status_message, "TLM_EST_HZ"),
    "timesync": (mav.MAVLink_timesync_message, "TLM_TSYNC_HZ"),
    "halfsat_nav_state": (mav.MAVLink_halfsat_nav_state_message, "TLM_NAV_HZ"),
    "halfsat_imu_errors": (mav.MAVLink_halfsat_imu_errors_message, "TLM_IMUERR_HZ"),
    "halfsat_aiding_errors": (mav.MAVLink_halfsat_aiding_errors_message, "TLM_AIDERR_HZ"),
    "halfsat_exec_stats": (mav.MAVLink_halfsat_exec_stats_message, "TLM_EXEC_HZ"),
}
MAX_RATE_HZ = 50.0

SCHEMA = {
    "telemetry": {
        "sysid": Field(int, 1, check=in_range(1, 254), doc="MAVLink system id of the spacecraft"),
        "compid": Field(int, 1, check=in_range(1, 254), doc="component id of the live stream"),
        "backlog_compid": Field(int, 192, check=in_range(1, 254),
                                doc="component id of backlog replays (separate seq space)"),
        "link_id": Field(int, 0, check=in_range(0, 255), doc="signing link id of the downlink"),
        "sign_downlink": Field(bool, True, doc="sign downlinked packets with the mission key"),
        "link_bit_s": Field(float, 9600.0, check=in_range(300.0, 1e8), unit="bit/s"),
        "bits_per_byte": Field(float, 10.0, check=in_range(8.0, 12.0),
                               doc="line bits per byte (8N1 UART: 10)"),
        "margin": Field(float, 0.5, check=in_range(0.0, 0.95),
                        doc="fraction of the link the live set must leave free"),
        "service_bytes_s": Field(float, 300.0, check=in_range(10.0, 1e7), unit="B/s",
                                 doc="budget for backlog replay and parameter lists"),
        "events_per_s": Field(float, 0.5, check=in_range(0.0, 10.0), unit="1/s",
                              doc="STATUSTEXT packets per second at most, long run (rate limit "
                                  "and bandwidth estimate)"),
        "event_burst": Field(int, 8, check=in_range(1, 64),
                             doc="STATUSTEXT packets that may go at once after a quiet spell"),
        "service_queue": Field(int, 512, check=in_range(16, 65536),
                               doc="answers (ACK, PARAM_VALUE, ...) waiting for the service "
                                   "budget at most; beyond, dropped and counted"),
        "uplink_budget_bytes": Field(int, 16384, check=in_range(512, 1 << 20), unit="B",
                                     doc="uplink bytes examined per telemetry tick at most"),
        "uplink_budget_ms": Field(float, 2.0, check=in_range(0.1, 50.0), unit="ms",
                                  doc="time on the executive clock spent on the uplink per tick at most"),
        "link_retry_s": Field(float, 5.0, check=in_range(0.1, 3600.0), unit="s",
                              doc="a missing or failed radio port is opened again this often"),
        "uplink_partial_timeout_s": Field(float, 0.5, check=in_range(0.01, 10.0), unit="s",
                                          doc="serial: a partial frame is dropped after this"),
        "rates_hz": {k: Field(float, d, check=in_range(0.0, MAX_RATE_HZ), unit="Hz")
                     for k, d in (("heartbeat", 1.0), ("sys_status", 0.2),
                                  ("attitude", 1.0), ("attitude_quaternion", 0.2),
                                  ("attitude_quaternion_cov", 0.2), ("highres_imu", 0.2),
                                  ("gps_raw_int", 0.2), ("estimator_status", 0.2),
                                  ("timesync", 0.1), ("halfsat_nav_state", 1.0),
                                  ("halfsat_imu_errors", 0.2), ("halfsat_aiding_errors", 0.2),
                                  ("halfsat_exec_stats", 0.2))},
        "store": {
            "segment_bytes": Field(int, 1 << 20, check=in_range(1024, 1 << 30), unit="B"),
            "max_segments": Field(int, 64, check=in_range(2, 100000)),
        },
    }
}


def validate_config(data: dict, source: str = "<telemetry>") -> dict:
    """Validate a raw table holding a ``[telemetry]`` table; return the filled ``telemetry`` dict."""
    return validate(data, SCHEMA, source)["telemetry"]


def load_config(path: str | Path) -> dict:
    """Load and validate a TOML file with a ``[telemetry]`` table."""
    return load(path, SCHEMA)["telemetry"]
