"""flight.nav.disturbance: rest, gravity, magnetic and consistency detectors.

References are physics and statistics, not the module: a gravity vector seen
from a body turning at a known rate (scipy rotations), chi-square draws for
the NIS monitor (numpy's generator), field norms and dips computed here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flight.nav import disturbance
from tests.alloc import measure

RATE = 100.0
G = disturbance.G_NOMINAL_M_S2


def test_rest_is_detected_after_the_minimum_time_and_lost_at_motion():
    rng = np.random.default_rng(0)
    det = disturbance.RestDetector(RATE, min_duration_s=1.0)
    rest = [det.update(0.002 * rng.standard_normal(3), [0.0, 0.0, G] + 0.02 * rng.standard_normal(3))
            for _ in range(300)]
    assert not any(rest[:95]) and all(rest[200:])  # 1 s of stillness first, low-pass settled
    moving = [det.update([0.0, 0.0, 0.5], [0.0, 0.0, G]) for _ in range(50)]
    assert not moving[-1]  # 0.5 rad/s turn: not at rest within 0.5 s


def test_gravity_gate_follows_a_turn_without_lag_and_refuses_vibration():
    """During a 3 rad/s turn the low-passed specific force stays on the true gravity direction
    (scipy-propagated) to 1 deg; a 6 m/s^2, 30 Hz vibration makes it unusable."""
    gate = disturbance.GravityGate(RATE)
    rot = Rotation.identity()
    w = np.array([1.0, 2.0, -2.0])  # |w| = 3 rad/s
    up = np.array([0.0, 0.0, G])  # specific force at rest in the level frame
    for _ in range(100):
        gate.update(rot.inv().apply(up), w)
        rot = rot * Rotation.from_rotvec(w / RATE)
    f_true = rot.inv().apply(up)
    # the last update saw the attitude before the last step: compare with it
    f_prev = (rot * Rotation.from_rotvec(-w / RATE)).inv().apply(up)
    ang = math.degrees(math.acos(np.dot(gate.f_lp, f_prev) / np.linalg.norm(gate.f_lp) / G))
    assert ang < 1.0, ang
    assert gate.usable and np.linalg.norm(f_true) == pytest.approx(G)
    t = np.arange(200) / RATE
    shaken = disturbance.GravityGate(RATE)
    for k in range(200):
        ok = shaken.update([6.0 * math.sin(2 * math.pi * 30 * t[k]), 0.0, G], [0.0, 0.0, 0.0])
    assert not ok
    assert shaken.sigma_m_s2() > 1.0  # if it were used, the reference would be weak


def test_gravity_gate_refuses_a_sustained_acceleration_and_weakens_a_small_one():
    gate = disturbance.GravityGate(RATE)
    for _ in range(100):
        ok = gate.update([5.0, 0.0, G], [0.0, 0.0, 0.0])  # 5 m/s^2 push: |f| = 11.0 m/s^2
    assert not ok
    small = disturbance.GravityGate(RATE)
    for _ in range(100):
        small.update([3.0, 0.0, G], [0.0, 0.0, 0.0])  # |f| - g = 0.45 m/s^2: within 0.6
    # it passes (a known limit: 17 deg of tilt), but its error budget carries the 1 g misfit
    assert small.sigma_m_s2() >= math.hypot(3.0, G) - G


def _turn_about_an_offset_axis(gate, w, r_body, seconds=2.0):
    """A body turning at constant ``w`` (rad/s, body) about an axis through a point at
    ``-r_body`` from the sensor: specific force = -g (up, as at rest) rotated into the body
    plus the centripetal ``w x (w x r)`` (Titterton & Weston 2004, sec. 3.5). Returns the
    gate's last usable flag and the angle (rad) between its ``f_lp`` and the true gravity
    direction at the last update."""
    rot = Rotation.identity()
    up = np.array([0.0, 0.0, G])
    cp = np.cross(w, np.cross(w, r_body))
    ok = False
    for _ in range(int(seconds * RATE)):
        g_body = rot.inv().apply(up)
        ok = gate.update(g_body + cp, w)
        rot = rot * Rotation.from_rotvec(w / RATE)
    ang = math.acos(np.dot(gate.f_lp, g_body) / np.linalg.norm(gate.f_lp) / G)
    return ok, ang


def test_gravity_gate_sigma_covers_the_centripetal_force_of_an_offset_turn():
    """Issue 21, the robot recordings: a sensor 0.44 m from the axis of a 105 deg/s turn
    (a tool at 0.8 m/s) sees a steady 1.5 m/s^2 centripetal force. It is steady in the body
    and keeps |f| near 1 g, so the gate passes it, and the low-pass points ~8 deg off
    gravity. Without a lever-arm bound its sigma (floor, misfit, deviation) claims ~0.1
    m/s^2, an 8 deg error at over 10 sigma, which the filter then absorbed (a gyro scale
    factor of 18 % on V_800/Sequencia3/MPU9150). With ``lever_arm_max_m`` >= the true
    distance the per-axis sigma covers the angle: err <= 3 sigma / g."""
    w = np.radians([0.0, 0.0, 105.0])
    r = np.array([0.44, 0.0, 0.0])
    plain = disturbance.GravityGate(RATE)
    ok, ang = _turn_about_an_offset_axis(plain, w, r)
    assert ok and math.degrees(ang) > 5.0  # the failure: usable, and far off
    assert ang * G > 3.0 * plain.sigma_m_s2()  # ... with a sigma that does not cover it
    bounded = disturbance.GravityGate(RATE, lever_arm_max_m=0.5)
    ok, ang = _turn_about_an_offset_axis(bounded, w, r)
    assert ang * G <= 3.0 * bounded.sigma_m_s2(), (math.degrees(ang), bounded.sigma_m_s2())
    assert bounded.sigma_m_s2() >= np.linalg.norm(w) ** 2 * 0.5
    # at rest the bound costs nothing
    still = disturbance.GravityGate(RATE, lever_arm_max_m=0.5)
    _turn_about_an_offset_axis(still, np.zeros(3), r)
    assert still.sigma_m_s2() == pytest.approx(disturbance.GravityGate(RATE).sigma0)
    with pytest.raises(ValueError, match="lever_arm_max_m"):
        disturbance.GravityGate(RATE, lever_arm_max_m=-1.0)


def test_mag_disturbance_flags_norm_and_dip_from_their_definitions():
    ref = np.array([20000.0, 1500.0, 44000.0])
    dip_ref = math.atan2(ref[2], math.hypot(ref[0], ref[1]))
    det = disturbance.MagDisturbance(ref, norm_tolerance=0.08, dip_tolerance_deg=4.0)
    down = np.array([0.0, 0.0, 1.0])  # body level: body = NED
    assert det.check(ref, down) == 0
    assert det.check(1.1 * ref, down) == disturbance.NORM
    # same norm, field turned by 6 deg about the east axis: the dip changes by 6 deg
    turned = Rotation.from_rotvec([0.0, math.radians(6.0), 0.0]).apply(ref)
    assert det.check(turned, down) == disturbance.DIP
    assert abs(det.dip_error_rad) == pytest.approx(math.radians(6.0), abs=math.radians(0.1))
    assert math.asin(turned[2] / np.linalg.norm(turned)) - dip_ref == pytest.approx(
        det.dip_error_rad)
    assert det.check([0.0, 0.0, 0.0], down) == disturbance.NORM
    assert det.check([math.nan, 0.0, 1.0], down) == disturbance.NORM


def test_consistency_monitor_passes_chi_square_nis_and_flags_an_overconfident_filter():
    rng = np.random.default_rng(3)
    mon = disturbance.ConsistencyMonitor(window=20, limit=3.0)
    flags = [mon.add(float(x), 2) for x in rng.chisquare(2, 5000)]
    assert not any(flags)  # a consistent filter: mean NIS/dof 1, bound 3 over 40 dof
    flags = [mon.add(float(x), 2) for x in 16.0 * rng.chisquare(2, 40)]  # sigma 4x too small
    assert flags[-1]
    mon.reset()
    assert not mon.inconsistent and mon.n == 0


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="tau_s"):
        disturbance.RestDetector(RATE, tau_s=0.0)
    with pytest.raises(ValueError, match="b_ref"):
        disturbance.MagDisturbance([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="window"):
        disturbance.ConsistencyMonitor(window=0)


def test_detectors_allocate_nothing_per_cycle():
    rest = disturbance.RestDetector(RATE)
    gate = disturbance.GravityGate(RATE)
    mag = disturbance.MagDisturbance([20000.0, 1500.0, 44000.0])
    mon = disturbance.ConsistencyMonitor()
    w = np.array([0.01, -0.02, 0.3])
    f = np.array([0.1, -0.2, G])
    m = np.array([20000.0, 1500.0, 44000.0])
    down = np.array([0.0, 0.0, 1.0])

    def cycle():
        rest.update(w, f)
        gate.update(f, w)
        gate.sigma_m_s2()
        mag.check(m, down)
        mon.add(1.5, 2)

    net, peak = measure(cycle, 2000)
    assert net <= 64 and peak <= 1024, (net, peak)  # float temporaries only (tests/alloc.py)


def test_gravity_gate_with_a_lever_arm_bound_is_unusable_without_a_finite_rate():
    """With a lever-arm bound the gate's sigma needs the rate (|omega|^2 r_max). A
    non-finite gyro sample after a still period left the still period's bound (zero) in
    place, so the sample was passed with the floor's sigma whatever the turn (review,
    issue 18). Now it is unusable and its sigma unbounded until a finite rate returns;
    without a lever-arm bound nothing changes (the rate only rotates the low-pass)."""
    r = np.array([0.44, 0.0, 0.0])
    gate = disturbance.GravityGate(RATE, lever_arm_max_m=0.5)
    ok, _ = _turn_about_an_offset_axis(gate, np.zeros(3), r)  # at rest: bound 0
    assert ok
    for bad in (math.nan, math.inf):
        assert not gate.update([0.0, 0.0, G], [bad, 0.0, 0.0])
        assert not gate.usable and gate.sigma_m_s2() == math.inf
    ok, _ = _turn_about_an_offset_axis(gate, np.zeros(3), r, seconds=0.5)
    assert ok and gate.sigma_m_s2() == pytest.approx(gate.sigma0, rel=1e-3)
    plain = disturbance.GravityGate(RATE)
    _turn_about_an_offset_axis(plain, np.zeros(3), r)
    assert plain.update([0.0, 0.0, G], [math.nan, 0.0, 0.0])
