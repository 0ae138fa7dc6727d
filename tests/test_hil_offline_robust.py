"""Bench mode under the failure classes of issue 21, reproduced deterministically.

Truth and sensors are built with scipy (independent of flight.math.quat), as in
tests/test_hil_offline.py: MEMS-grade gyro noise (5 mrad/s per sample at
100 Hz, 0.5 mrad/s/sqrt(Hz)), constant bias, Earth rate, accelerometer and
magnetometer noise, and a gyro clipped at its range.

* fast rotation: turns of 500-800 deg/s with a +-500 deg/s gyro (the
  MPU-9150 / MPU-6500 range in the robot recordings): the attitude is lost
  during the clipped turn whatever the filter; the bench mode must detect it
  and re-initialise from TRIAD, ending within 2 deg of the truth once at rest.
  Before the recovery logic the filter stayed 150 deg off to the end (checked
  by running this test against the previous hil/loop/offline.py).
* a dipole moving with the sensor: a small NdFeB magnet (0.1 A m^2, e.g. an
  8 mm x 3 mm disc: m = B_r V / mu0) stuck on the box 5 cm from the
  magnetometer from 6 s on, field from the point-dipole formula (80 uT, more
  than the Earth's); the old bench mode (before the detectors of
  flight/nav/disturbance.py) passes this too: its norm and dip tests, gate and
  holdoff already refused the field (docs/real_data.md);
* a stationary dipole passed by;
* vibration (30 Hz, 6 m/s^2) and translation (1.5 m/s peak, as a robot
  carries the box): the zero-velocity pseudo-measurement is tight only at
  rest and gravity is fused only when near 1 g and steady.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hil.loop import offline
from tests.test_hil_offline import LAT_RAD, OMEGA_E, RATE_HZ, error_deg, normal_gravity

REF = np.array([20000.0, 1500.0, 44000.0])
MU0_4PI = 1.0e-7
"""mu0 / (4 pi) (T m / A), SI."""


def dipole_nt(m_am2, r_m):
    """Field (nT) of a point dipole of moment ``m_am2`` (A m^2) at offset ``r_m`` (m) from it:
    ``mu0/(4 pi) (3 (m.r) r - m r^2) / r^5`` (Jackson, *Classical Electrodynamics*, eq. 5.56)."""
    m, r = np.asarray(m_am2, float), np.asarray(r_m, float)
    rn = float(np.linalg.norm(r))
    return 1.0e9 * MU0_4PI * (3.0 * (m @ r) * r - m * rn * rn) / rn ** 5


def test_dipole_formula_gives_the_textbook_axial_and_equatorial_fields():
    """On the axis B = mu0 m / (2 pi r^3) along m; in the equatorial plane half that, against m."""
    m = np.array([0.0, 0.0, 0.1])
    assert np.allclose(dipole_nt(m, [0.0, 0.0, 0.05]), [0.0, 0.0, 2e-7 * 0.1 / 0.05 ** 3 * 1e9])
    assert np.allclose(dipole_nt(m, [0.05, 0.0, 0.0]), [0.0, 0.0, -1e-7 * 0.1 / 0.05 ** 3 * 1e9])
SLOW = [(4.0, (0, 0, 0)), (4.0, (0.3, 0, 0)), (3.0, (0, 0, 0)), (4.0, (0, 0, 0.4)),
        (3.0, (0, 0, 0)), (4.0, (0, -0.3, 0.2)), (8.0, (0, 0, 0))]


def build(segments, seed, *, clip_rad_s=35.0, lin_acc=None, mag_body_add=None, mag_ned_add=None):
    """(gyro, accel, mag, truth): truth body -> NED (scipy, active), sensors at 100 Hz."""
    rng = np.random.default_rng(seed)
    rates = np.concatenate([np.tile(np.array(w, float), (int(d * RATE_HZ), 1))
                            for d, w in segments])
    n = len(rates)
    t = np.arange(n) / RATE_HZ
    rots = [Rotation.from_euler("ZYX", [25.0, 8.0, -5.0], degrees=True)]
    for k in range(1, n):
        rots.append(rots[-1] * Rotation.from_rotvec(rates[k] / RATE_HZ))
    truth = Rotation.concatenate(rots)
    w_ie = OMEGA_E * np.array([math.cos(LAT_RAD), 0.0, -math.sin(LAT_RAD)])
    gyro = rates + truth.inv().apply(w_ie) + np.array([0.01, -0.015, 0.02])
    gyro = np.clip(gyro + 0.005 * rng.standard_normal((n, 3)), -clip_rad_s, clip_rad_s)
    f_ned = np.tile([0.0, 0.0, -normal_gravity(LAT_RAD)], (n, 1))
    if lin_acc is not None:
        f_ned = f_ned + lin_acc(t)
    accel = truth.inv().apply(f_ned) + 0.03 * rng.standard_normal((n, 3))
    b_ned = np.tile(REF, (n, 1)) + (0.0 if mag_ned_add is None else mag_ned_add(t))
    mag = truth.inv().apply(b_ned) + (0.0 if mag_body_add is None else mag_body_add(t))
    return gyro, accel, mag + 150.0 * rng.standard_normal((n, 3)), truth


def test_fast_clipped_rotation_is_detected_and_recovered_from_triad():
    fast = [(4.0, (0, 0, 0)), (1.5, (0, 0, math.radians(800))), (2.0, (0, 0, 0)),
            (1.0, (math.radians(700), math.radians(300), 0)), (2.0, (0, 0, 0)),
            (1.0, (0, math.radians(-600), math.radians(500))), (6.0, (0, 0, 0))]
    gyro, accel, mag, truth = build(fast, 1, clip_rad_s=math.radians(500.0))
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    err = error_deg(res.q_ned_body, truth)
    assert np.max(err[:400]) < 2.0  # before the first turn
    assert np.max(err[400:550]) > 30.0  # the clipped turn loses the attitude (the test's premise)
    last_turn_end = int(11.5 * RATE_HZ)
    assert np.max(err[last_turn_end + 300:]) < 2.0  # within 3 s of rest: back on the truth
    assert res.reinits and res.counters["REINIT"] == len(res.reinits)
    assert res.reinits[-1][0] > last_turn_end / RATE_HZ


def test_dipole_moving_with_the_sensor_is_rejected_and_heading_coasts():
    # 0.1 A m^2 along body x, 5 cm along body y: -80 uT along x, from 6 s (inside the x turn)
    on = dipole_nt([0.1, 0.0, 0.0], [0.0, 0.05, 0.0])
    gyro, accel, mag, truth = build(SLOW, 2, mag_body_add=lambda t: (t >= 6.0)[:, None] * on)
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    err = error_deg(res.q_ned_body, truth)
    assert np.max(err) < 2.0
    after = res.status[int(6.5 * RATE_HZ):]
    assert not np.any(after & (offline.BenchStatus.TRIAD_FUSED
                               | offline.BenchStatus.MAG_VECTOR_FUSED))
    assert not res.reinits  # a disturbed field is never taken as the new heading


def test_stationary_dipole_passed_by_is_not_followed():
    def passby(t):  # 1/r^3 along a straight pass, closest 15 cm at 12 s
        s = (0.15 / np.sqrt(0.15 ** 2 + (0.4 * (t - 12.0)) ** 2)) ** 3
        return s[:, None] * np.array([25000.0, 15000.0, -10000.0])
    gyro, accel, mag, truth = build(SLOW, 3, mag_ned_add=passby)
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    assert np.max(error_deg(res.q_ned_body, truth)) < 2.0
    near = res.status[int(11.5 * RATE_HZ):int(12.5 * RATE_HZ)]
    assert np.any(near & (offline.BenchStatus.MAG_NORM | offline.BenchStatus.MAG_DIP))


def test_vibration_and_translation_keep_the_tilt():
    w = 2 * math.pi * 0.5

    def push(t):
        vib = 6.0 * np.column_stack([np.sin(2 * np.pi * 30 * t), np.sin(2 * np.pi * 27 * t + 1),
                                     np.sin(2 * np.pi * 33 * t + 2)])
        trans = (0.5 * w * w * np.sin(w * t))[:, None] * np.array([1.0, 0.6, 0.0])
        return (vib + trans) * ((t > 5.0) & (t < 25.0))[:, None]
    gyro, accel, mag, truth = build(SLOW, 6, lin_acc=push)
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    assert np.max(error_deg(res.q_ned_body, truth)) < 2.0
    shaken = res.status[int(6 * RATE_HZ):int(24 * RATE_HZ)]
    assert np.all(shaken & offline.BenchStatus.ACCEL_DISTURBED)
    assert not np.any(shaken & offline.BenchStatus.AT_REST)


def test_attitude_covariance_stays_consistent_while_the_field_is_rejected():
    """NEES of the attitude over 10 seeds while a body-fixed dipole keeps the magnetometer out:
    the ensemble mean at each 10 Hz epoch stays below the chi-square bound (not overconfident)
    and the heading sigma grows while the heading coasts on the gyro."""
    from scipy.stats import chi2

    on = np.array([15000.0, -20000.0, 10000.0])
    runs = []
    sig_first, sig_last = [], []
    for seed in range(10):
        gyro, accel, mag, truth = build(SLOW, 100 + seed,
                                        mag_body_add=lambda t: (t >= 6.0)[:, None] * on)
        res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
        p = res.att_cov_rad2
        ks = np.flatnonzero(np.isfinite(p[:, 0, 0]) & (np.arange(len(p)) >= int(6.5 * RATE_HZ)))
        # body-frame error: A(dq) = A_true A_est^T = I - [da x] (q_true = dq (x) q_est)
        a_true = truth[ks].inv().as_matrix()
        a_est = Rotation.from_quat(res.q_ned_body[ks]).inv().as_matrix()
        adq = a_true @ np.transpose(a_est, (0, 2, 1))
        da = 0.5 * np.stack([adq[:, 1, 2] - adq[:, 2, 1], adq[:, 2, 0] - adq[:, 0, 2],
                             adq[:, 0, 1] - adq[:, 1, 0]], axis=1)
        runs.append(np.einsum("ki,kij,kj->k", da, np.linalg.inv(p[ks]), da))
        # heading sigma: the NED-down component of the body-frame covariance
        down = Rotation.from_quat(res.q_ned_body[ks]).inv().apply([0.0, 0.0, 1.0])
        var_h = np.einsum("ki,kij,kj->k", down, p[ks], down)
        sig_first.append(math.sqrt(var_h[0]))
        sig_last.append(math.sqrt(var_h[-1]))
    nees = np.array(runs).mean(axis=0)  # ensemble mean per epoch, 3 x 10 dof
    assert np.max(nees) < chi2.ppf(0.999, 30) / 10, np.max(nees)
    assert 0.5 < float(nees.mean()) < 4.0, nees.mean()
    assert np.mean(sig_last) > 1.1 * np.mean(sig_first)


def test_gyro_reading_12_percent_low_stays_consistent_with_the_scale_factor_state():
    """The LSM9DS0 of the robot recordings reads 12 % low (docs/real_data.md). Turns of
    150-250 deg/s then grow the attitude error by 12 % of the angle turned; with the gyro
    scale factors carried (2 % prior, the default) the covariance grows with the turn and the
    field and gravity keep correcting (< 10 deg in the turns, < 1 deg at rest after them, no
    restart). With the block left out (``s_g_sigma = 0``, the bench mode before) the filter is
    overconfident, its gate refuses the corrections and it is over 30 deg off in the turns."""
    fast = [(4.0, (0, 0, 0)), (2.0, (0, 0, 3.5)), (1.0, (0, 0, 0)), (1.5, (2.5, 1.0, 0)),
            (1.0, (0, 0, 0)), (2.0, (0, -2.0, 2.5)), (1.0, (0, 0, 0)), (2.0, (0, 0, -3.5)),
            (4.0, (0, 0, 0))]
    gyro, accel, mag, truth = build(fast, 1)
    gyro = 0.88 * gyro
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    err = error_deg(res.q_ned_body, truth)
    assert np.max(err) < 10.0, np.max(err)
    assert np.max(err[-100:]) < 1.0
    assert not res.reinits
    old = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF,
                      options={"filter": {"s_g_sigma": 0.0}})
    assert np.max(error_deg(old.q_ned_body, truth)) > 30.0
    assert old.counters["vector_gate_rejects"] > 20 * max(1, res.counters["vector_gate_rejects"])


@pytest.mark.xfail(strict=True, reason="issue 21 open: a magnet on the box from before the start "
                   "(the issue's 135 deg trial) is taken into the initial heading and never seen "
                   "as a disturbance: ~150 deg off for the whole run, with a small sigma")
def test_magnet_on_the_box_from_the_start_is_not_believed():
    """The issue's "magnet attached to the sensor box at 5 cm: heading 135 deg off for the
    whole trial": the magnet is already there in the rest period the bench mode starts from,
    so the starting TRIAD and the reference (from the rest, or given) carry it. Promised:
    either the heading is right (a disturbed start detected, e.g. against the given reference
    or the field model at the site, and the heading taken later from a clean field), or the
    filter says it does not know it: the attitude error inside 3 sigma of its own covariance
    at every aiding epoch."""
    on = dipole_nt([0.1, 0.0, 0.0], [0.0, 0.05, 0.0])
    gyro, accel, mag, truth = build(SLOW, 2, mag_body_add=lambda t: np.ones_like(t)[:, None] * on)
    res = offline.run(gyro, accel, mag, RATE_HZ, mag_ref_ned_nt=REF)
    err = error_deg(res.q_ned_body, truth)
    sig_deg = np.degrees(np.sqrt(np.trace(res.att_cov_rad2, axis1=1, axis2=2)))
    epochs = np.isfinite(sig_deg) & np.isfinite(err)
    assert np.max(err[epochs]) < 10.0 or np.all(err[epochs] <= 3.0 * sig_deg[epochs])
