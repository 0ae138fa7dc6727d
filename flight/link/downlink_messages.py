"""Each scheduled downlink message built from a :class:`NavSnapshot`.

:func:`build_message` maps a ``[telemetry.rates_hz]`` key to its MAVLink message
(field by field: ``docs/icd.md``); the wire-unit helpers scale SI values to MAVLink's
integers (deg x 1e7, mm, saturated uint16) and give 0 or UINT16_MAX, MAVLink's
"unknown", for non-finite input. It allocates the message object and small Python
values per call (the generated encoder needs them), no arrays.
"""

from __future__ import annotations

import math

import numpy as np

from flight.link.mavlink import halfsat as mav
from flight.link.mavlink_attitude import euler_cov_from_body_cov, euler_zyx, q_mavlink_from_jpl
from flight.link.telemetry_types import NavSnapshot

__all__ = ["build_message", "pos_accuracy_m", "snapshot_time_us"]

_U16_MAX = 65535


def _deg_e7(rad: float) -> int:
    return int(round(math.degrees(rad) * 1e7)) if math.isfinite(rad) else 0


def _mm(m: float) -> int:
    return int(round(max(-2.1e6, min(2.1e6, m)) * 1000.0)) if math.isfinite(m) else 0


def _u16(x: float) -> int:
    return _U16_MAX if not math.isfinite(x) or x >= _U16_MAX or x < 0 else int(x)


def _sigmas(p: np.ndarray) -> list[float]:
    return [math.sqrt(v) if v >= 0.0 else float("nan") for v in (p[0, 0], p[1, 1], p[2, 2])]


def _f(a: np.ndarray) -> list[float]:
    return [float(v) for v in a]


def snapshot_time_us(snap: NavSnapshot) -> int:
    """The snapshot's time in integer microseconds (0 when not finite or negative)."""
    return int(snap.t_s * 1e6) if math.isfinite(snap.t_s) and snap.t_s >= 0 else 0


def build_message(key: str, s: NavSnapshot, verifier, store, now_s: float):
    """The message of config key ``key`` from snapshot ``s``.

    ``verifier`` (:class:`flight.link.signing.UplinkVerifier`) gives the uplink counters of
    SYS_STATUS and HALFSAT_EXEC_STATS, ``store`` (:class:`flight.link.store_forward.RecordStore`)
    the record range of HALFSAT_EXEC_STATS, ``now_s`` (s, the telemetry clock) TIMESYNC's
    ``ts1``. An unknown key raises KeyError (the schema and
    :data:`flight.link.telemetry_config.MESSAGES` disagree).
    """
    t_us = snapshot_time_us(s)
    if key == "heartbeat":
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_SPACECRAFT_ORBITER, mav.MAV_AUTOPILOT_GENERIC,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(s.exec_mode) & 0xFFFFFFFF,
            mav.MAV_STATE_ACTIVE if s.filter_valid else mav.MAV_STATE_STANDBY, 3)
    if key == "sys_status":
        present = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_GPS)
        health = ((mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
                  if s.imu_ok else 0)
        health |= mav.MAV_SYS_STATUS_SENSOR_3D_MAG if s.mag_ok else 0
        health |= mav.MAV_SYS_STATUS_SENSOR_GPS if s.gps_ok else 0
        v = verifier
        rej = (v.rej_unsigned + v.rej_signature + v.rej_replay + v.rej_malformed
               + v.rej_reflected)
        load = int(max(0.0, min(1.0, s.cpu_load)) * 1000) if math.isfinite(s.cpu_load) else 0
        return mav.MAVLink_sys_status_message(
            present, present, health, load, _U16_MAX, -1, -1, 0, min(rej, _U16_MAX),
            min(v.rej_unsigned, _U16_MAX), min(v.rej_signature, _U16_MAX),
            min(v.rej_replay, _U16_MAX), min(v.rej_malformed, _U16_MAX))
    if key == "attitude":  # what QGroundControl's attitude display and HUD read
        qm = q_mavlink_from_jpl(s.q_body_ned)
        roll, pitch, yaw = euler_zyx(qm)
        w = s.omega_body_rad_s
        return mav.MAVLink_attitude_message(t_us // 1000 & 0xFFFFFFFF, roll, pitch, yaw,
                                            float(w[0]), float(w[1]), float(w[2]))
    if key == "attitude_quaternion":
        qm = q_mavlink_from_jpl(s.q_body_ned)
        w = s.omega_body_rad_s
        return mav.MAVLink_attitude_quaternion_message(
            t_us // 1000 & 0xFFFFFFFF, float(qm[0]), float(qm[1]), float(qm[2]),
            float(qm[3]), float(w[0]), float(w[1]), float(w[2]), [0.0, 0.0, 0.0, 0.0])
    if key == "attitude_quaternion_cov":
        qm = q_mavlink_from_jpl(s.q_body_ned)
        roll, pitch, _ = euler_zyx(qm)
        cov = euler_cov_from_body_cov(roll, pitch, s.p_att_rad2)
        return mav.MAVLink_attitude_quaternion_cov_message(
            t_us, _f(qm), float(s.omega_body_rad_s[0]), float(s.omega_body_rad_s[1]),
            float(s.omega_body_rad_s[2]), [float(x) for x in cov.flat])
    if key == "highres_imu":
        upd = 0x3F if s.imu_ok else 0
        upd |= 0x1C0 if s.mag_ok else 0
        upd |= 0x1000 if math.isfinite(s.imu_temp_c) else 0
        a, g, b = s.accel_m_s2, s.gyro_rad_s, s.mag_nt * 1e-5  # nT -> gauss
        return mav.MAVLink_highres_imu_message(
            t_us, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]),
            float(g[2]), float(b[0]), float(b[1]), float(b[2]), 0.0, 0.0, 0.0,
            float(s.imu_temp_c), upd, 0)
    if key == "gps_raw_int":
        vn, ve = float(s.gps_vel_ned_m_s[0]), float(s.gps_vel_ned_m_s[1])
        gs_cm = math.hypot(vn, ve) * 100.0
        cog = (int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
               if math.isfinite(gs_cm) and gs_cm > 0 else _U16_MAX)
        fix = int(s.gps_fix_type) if s.gps_ok else 1
        return mav.MAVLink_gps_raw_int_message(
            t_us, fix, _deg_e7(s.gps_lat_rad), _deg_e7(s.gps_lon_rad), _mm(s.gps_alt_m),
            _u16(s.gps_hdop * 100.0), _U16_MAX, _u16(gs_cm), cog, min(int(s.gps_sats), 255))
    if key == "estimator_status":
        flags = 0
        att_sig = _sigmas(s.p_att_rad2)
        v_sig = _sigmas(s.p_v_eci_m2_s2)
        if s.filter_valid and all(math.isfinite(x) for x in att_sig):
            flags |= mav.ESTIMATOR_ATTITUDE
        if s.filter_valid and all(math.isfinite(x) for x in v_sig):
            flags |= mav.ESTIMATOR_VELOCITY_HORIZ | mav.ESTIMATOR_VELOCITY_VERT
        h_acc, v_acc = pos_accuracy_m(s)
        if s.filter_valid and math.isfinite(h_acc):
            flags |= mav.ESTIMATOR_POS_HORIZ_ABS | mav.ESTIMATOR_POS_VERT_ABS
        if s.innov_ratio_pos > 1.0 or s.innov_ratio_vel > 1.0:
            flags |= mav.ESTIMATOR_GPS_GLITCH
        return mav.MAVLink_estimator_status_message(
            t_us, flags, float(s.innov_ratio_vel), float(s.innov_ratio_pos),
            float(s.innov_ratio_pos), float(max(s.innov_ratio_quat, s.innov_ratio_vector)),
            0.0, 0.0, h_acc, v_acc)
    if key == "timesync":
        return mav.MAVLink_timesync_message(0, int(now_s * 1e9))
    if key == "halfsat_nav_state":
        week, tow_ms = 0, 0
        if s.time_valid and math.isfinite(s.gps_tow_s):
            week, tow_ms = int(s.gps_week) & 0xFFFF, int(s.gps_tow_s * 1000.0) & 0xFFFFFFFF
        return mav.MAVLink_halfsat_nav_state_message(
            t_us, 0, week, tow_ms, _f(s.r_eci_m), _f(s.v_eci_m_s),
            _f(q_mavlink_from_jpl(s.q_body_eci)), _sigmas(s.p_r_eci_m2),
            _sigmas(s.p_v_eci_m2_s2), _sigmas(s.p_att_rad2),
            [float(s.innov_ratio_pos), float(s.innov_ratio_vel), float(s.innov_ratio_quat),
             float(s.innov_ratio_vector)],
            _deg_e7(s.lat_rad), _deg_e7(s.lon_rad), _mm(s.alt_m),
            int(s.status_word) & 0xFFFFFFFF)
    if key == "halfsat_imu_errors":
        return mav.MAVLink_halfsat_imu_errors_message(
            t_us, _f(s.b_g_rad_s), _f(s.s_g), _f(s.gamma_g), _f(s.b_a_m_s2), _f(s.s_a),
            _f(s.gamma_a), _f(s.sig_b_g_rad_s), _f(s.sig_s_g), _f(s.sig_gamma_g),
            _f(s.sig_b_a_m_s2), _f(s.sig_s_a), _f(s.sig_gamma_a))
    if key == "halfsat_aiding_errors":
        return mav.MAVLink_halfsat_aiding_errors_message(
            t_us, _f(s.b_q_rad), _f(s.b_p_m), _f(s.b_v_m_s), _f(s.sig_b_q_rad),
            _f(s.sig_b_p_m), _f(s.sig_b_v_m_s))
    if key == "halfsat_exec_stats":
        v = verifier
        return mav.MAVLink_halfsat_exec_stats_message(
            t_us, int(s.frames) & 0xFFFFFFFF, int(s.slips) & 0xFFFFFFFF,
            int(s.skips) & 0xFFFFFFFF, float(s.cpu_load), float(s.jitter_p50_us),
            float(s.jitter_p99_us), float(s.jitter_max_us), int(s.exec_mode) & 0xFF,
            min(v.accepted, _U16_MAX), min(v.rej_unsigned, _U16_MAX),
            min(v.rej_signature, _U16_MAX), min(v.rej_replay, _U16_MAX),
            min(v.rej_malformed, _U16_MAX), store.oldest & 0xFFFFFFFF,
            store.next & 0xFFFFFFFF)
    raise KeyError(key)  # schema and MESSAGES disagree: a software invariant


def pos_accuracy_m(s: NavSnapshot) -> tuple[float, float]:
    """Horizontal and vertical 1-sigma (m) from the GCRF covariance.

    Vertical: along the geocentric radial r/|r| (within 0.2 deg of the
    geodetic vertical), ``sqrt(u^T P u)``; horizontal: the remaining
    ``sqrt(trace P - u^T P u)``.
    """
    r, p = s.r_eci_m, s.p_r_eci_m2
    n = math.sqrt(float(r[0]) ** 2 + float(r[1]) ** 2 + float(r[2]) ** 2)
    if not math.isfinite(n) or n == 0.0:
        return float("nan"), float("nan")
    u = (float(r[0]) / n, float(r[1]) / n, float(r[2]) / n)
    vert = sum(u[i] * float(p[i, j]) * u[j] for i in range(3) for j in range(3))
    tr = float(p[0, 0] + p[1, 1] + p[2, 2])
    if not (math.isfinite(vert) and math.isfinite(tr)):
        return float("nan"), float("nan")
    return math.sqrt(max(0.0, tr - vert)), math.sqrt(max(0.0, vert))
