"""The direction sensors' consider blocks (issue 20): each sensor's misalignment and the
field-model error as a Gauss-Markov consider state.

* The TRIAD attitude's sensitivity (:attr:`AttitudeMeasurement.sensitivity`, the linearised
  two-vector Wahba solution) against finite differences of :class:`TriadSolver` itself.
* The filter's Jacobian columns (vector update, quaternion update) against finite
  differences of the filter's own innovation with the perturbed measurement built from
  rotations by numpy (``A(q(phi)) ~ I - [phi x]`` independent of flight.math).
* The Gauss-Markov decay of the field-model block against a brute-force augmented
  covariance propagation (a linear covariance reference) and each block moving the attitude
  NEES the expected way in a Monte Carlo of direction measurements.
* Config: refused layouts name the key; the scalar (MicroPython) filter refuses the blocks.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from flight.config import ConfigError
from flight.math import quat
from flight.nav.attitude_measurement import AttitudeMeasurement
from flight.nav.mekf import Meas, Mekf
from flight.nav.triad import TriadSolver

R0 = np.array([6778137.0, 0.0, 0.0])
V0 = np.array([0.0, 4760.0, 6000.0])


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _frame_rotation(phi):
    """A(q(phi)) exactly (Rodrigues, frame rotation: I - sin|phi| [u x] + (1 - cos) [u x]^2)."""
    a = float(np.linalg.norm(phi))
    if a == 0.0:
        return np.eye(3)
    k = _skew(np.asarray(phi) / a)
    return np.eye(3) - math.sin(a) * k + (1.0 - math.cos(a)) * k @ k


def _theta(a_meas, a_true):
    """theta of A(q_meas) = A(exp(theta)) A(q_true), small: A_meas A_true^T ~ I - [theta x]."""
    d = a_meas @ a_true.T
    w = 0.5 * (d - d.T)
    return -np.array([w[2, 1], w[0, 2], w[1, 0]])


def _random_dcm(rng):
    q = rng.standard_normal(4)
    return quat.to_dcm(q / np.linalg.norm(q))


def _geometry(rng):
    a_nb = _random_dcm(rng)  # NED -> body
    b_ned = np.array([2.1e4, 0.3e4, 3.9e4]) * (1.0 + 0.2 * rng.standard_normal(3))
    s_ned = rng.standard_normal(3)
    s_ned /= np.linalg.norm(s_ned)
    return a_nb, b_ned, s_ned


def _triad(solver, b_body, s_body, b_ref, s_ref, sig_m, sig_s):
    q, p = np.zeros(4), np.zeros((3, 3))
    assert solver.solve(s_body, b_body, s_ref, b_ref, sig_s, sig_m, q, p) == 0
    return q, p


@pytest.mark.parametrize("seed", range(6))
def test_triad_sensitivity_against_finite_differences_of_the_solver(seed):
    rng = np.random.default_rng(seed)
    a_nb, b_ned, s_ned = _geometry(rng)
    sig_m, sig_s = 0.004 * (1 + rng.random()), 0.02 * (1 + rng.random())
    solver = TriadSolver(math.radians(5.0), math.inf, True)
    b_body, s_body = a_nb @ b_ned, a_nb @ s_ned
    q0, p0 = _triad(solver, b_body, s_body, b_ned, s_ned, sig_m, sig_s)
    a0 = quat.to_dcm(q0)
    am = AttitudeMeasurement(None, "gravity")
    am._v_body[:] = s_body
    am.sigma_second_rad = sig_s
    bm = float(np.linalg.norm(b_ned))
    am._sensitivity(b_body, float(np.linalg.norm(b_body)), sig_m, bm, q0, p0)
    sens = am.sensitivity.copy()
    eps = 1e-6
    fd = np.zeros((3, 9))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        # magnetometer misalignment: the measured field direction A(q(phi)) b
        qm, _ = _triad(solver, _frame_rotation(d) @ b_body, s_body, b_ned, s_ned, sig_m, sig_s)
        fd[:, j] = _theta(quat.to_dcm(qm), a0) / eps
        qs, _ = _triad(solver, b_body, _frame_rotation(d) @ s_body, b_ned, s_ned, sig_m, sig_s)
        fd[:, 3 + j] = _theta(quat.to_dcm(qs), a0) / eps
        # field-model error dB (nT, NED): the true field is the model plus dB, so the body
        # measures A (B + dB) while the reference stays the model B
        db = np.zeros(3)
        db[j] = 1e-3 * bm  # 1e-3 of |B|: linear regime, well above rounding
        qf, _ = _triad(solver, a_nb @ (b_ned + db), s_body, b_ned, s_ned, sig_m, sig_s)
        fd[:, 6 + j] = _theta(quat.to_dcm(qf), a0) / db[j]
    scale = np.abs(fd).max(axis=0)
    assert np.all(np.abs(sens - fd) <= 2e-3 * scale + 1e-12), (sens, fd)
    # a common rotation of both sensors rotates the attitude by itself
    np.testing.assert_allclose(sens[:, 0:3] + sens[:, 3:6], np.eye(3), atol=1e-12)
    assert np.abs(sens[:, 6:9]).max() > 0.1 / bm


def _orbit_filter(blocks=("phi_mag", "phi_css", "db_field"), sig_m=0.01, sig_s=0.02,
                  field=(137.0, 89.0, 141.0), tau=300.0, kernels="auto"):
    blk = ["b_g"] + list(blocks)
    return Mekf({"filter": {"blocks": blk, "consider": list(blocks),
                            "attitude_source": "vectors", "field_model_tau_s": tau,
                            "imu_rate_hz": 10.0, "kernels": kernels,
                            "attitude_covariance_reset": "identity"},
                 "initial_sigma": {"attitude_rad": 0.02, "mag_misalignment_rad": sig_m,
                                   "sun_misalignment_rad": sig_s,
                                   "field_model_ned_nt": list(field), "b_g_rad_s": 1e-4},
                 "gate": {"vector_sigma": 100.0, "quaternion_sigma": 100.0},
                 "epoch": {"utc": "2025-06-01T00:00:00Z"}})


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_vector_update_consider_columns_against_finite_differences(kernels):
    rng = np.random.default_rng(7)
    f0 = _orbit_filter(kernels=kernels)
    q = rng.standard_normal(4)
    f0.initialize(0.0, R0, V0, q / np.linalg.norm(q))
    a = quat.to_dcm(f0.q_body_eci)  # GCRF -> body
    c_ned_eci = _random_dcm(rng).T
    b_ned = np.array([2.0e4, -0.4e4, 3.6e4])
    bm = float(np.linalg.norm(b_ned))
    ref_err = c_ned_eci / bm
    u_ref = c_ned_eci @ b_ned / bm

    def innovation(phi, db):
        f = copy.deepcopy(f0)
        u_true = c_ned_eci @ (b_ned + db)
        u_body = _frame_rotation(phi) @ (a @ u_true)
        f.update_vector(0.0, u_body, u_ref, 0.01, ref_err)
        h, _, y = f.linearization()
        return h.copy(), y.copy()

    h, y0 = innovation(np.zeros(3), np.zeros(3))
    im, ic, ifd = (f0.index[b] for b in ("phi_mag", "phi_css", "db_field"))
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-6
        _, y = innovation(d, np.zeros(3))
        np.testing.assert_allclose((y - y0) / 1e-6, h[:, im][:, j], atol=1e-5)
        d = np.zeros(3)
        d[j] = 1e-3 * bm
        _, y = innovation(np.zeros(3), d)
        np.testing.assert_allclose((y - y0) / d[j], h[:, ifd][:, j], rtol=2e-3, atol=1e-12)
    assert not h[:, ic].any()  # the magnetometer's update does not see the sun sensor
    assert np.abs(h[:, ifd]).max() > 0.5 / bm
    # without the reference map the field column is zero (not left from the last update)
    f = copy.deepcopy(f0)
    f.update_vector(0.0, a @ u_ref, u_ref, 0.01)
    assert not f.linearization()[0][:, ifd].any()


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_quaternion_update_takes_the_sensitivity_columns_and_clears_them(kernels):
    rng = np.random.default_rng(8)
    f0 = _orbit_filter(kernels=kernels)
    f0.initialize(0.0, R0, V0, np.array([0.0, 0.0, 0.0, 1.0]))
    sens = rng.standard_normal((3, 9))
    f = copy.deepcopy(f0)
    assert f.update_quaternion(0.0, f.q_body_eci, "inertial", 1e-4 * np.eye(3), sens=sens)
    h = f.linearization()[0]
    for j, b in enumerate(("phi_mag", "phi_css", "db_field")):
        np.testing.assert_array_equal(h[:, f.index[b]], sens[:, 3 * j:3 * j + 3])
    np.testing.assert_array_equal(h[:, f.index["att"]], np.eye(3))
    assert f.update_quaternion(0.0, f.q_body_eci, "inertial", 1e-4 * np.eye(3))
    h = f.linearization()[0]
    assert not any(h[:, f.index[b]].any() for b in ("phi_mag", "phi_css", "db_field"))
    bad = sens.copy()
    bad[1, 4] = math.nan
    assert not f.update_quaternion(0.0, f.q_body_eci, "inertial", 1e-4 * np.eye(3), sens=bad)
    # consider states: never estimated
    for b in ("phi_mag", "phi_css", "db_field"):
        assert not f._xs[f.index[b]].any()


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_direction_consider_cycle_allocates_nothing(kernels):
    """Propagate, GPS, a TRIAD update with its sensitivity and a vector update with the
    field-model map (the Gauss-Markov decay in both), as tests/test_mekf_whole.py's cycle."""
    from tests.alloc import measure
    from tests.mekf_truth import Truth, run

    m = Mekf({"filter": {"kernels": kernels, "attitude_source": "vectors",
                         "blocks": ["b_p", "b_v", "b_a", "s_a", "gamma_a", "b_g", "s_g",
                                    "gamma_g", "phi_mag", "phi_css", "db_field"],
                         "consider": ["phi_mag", "phi_css", "db_field"]},
              "initial_sigma": {"mag_misalignment_rad": 0.01, "sun_misalignment_rad": 0.02,
                                "field_model_ned_nt": [137.0, 89.0, 141.0]}})
    truth = Truth(m, np.random.default_rng(5), noise=False)
    run(m, truth, duration_s=1.0, imu_hz=100.0)
    w, f = truth.imu(0.01)
    zp, zv = truth.gps(truth.t)
    qm = truth.quaternion(truth.t)
    rng = np.random.default_rng(4)
    sens = 0.1 * rng.standard_normal((3, 9))
    ref_err = _random_dcm(rng) / 4.0e4
    u_ref = np.array([0.6, 0.0, 0.8])
    u_body = quat.to_dcm(qm) @ u_ref
    cov = 1e-4 * np.eye(3)
    clock = [truth.t]

    def cycle():
        clock[0] += 0.01
        t = clock[0]
        m.propagate(t, w, f)
        m.update_gps_position(t, zp, 1e6)
        m.update_gps_velocity(t, zv, 1e3)
        m.update_quaternion(t, qm, "inertial", cov, sens=sens)
        clock[0] += 0.01
        t = clock[0]
        m.propagate(t, w, f)
        m.update_vector(t, u_body, u_ref, 0.05, ref_err)

    net, peak = measure(cycle, 500)
    assert net <= 64, net
    # transient: the bounds of test_mekf_whole's one-call cycle and test_mekf's full cycle
    assert peak < (4000 if kernels == "compiled" else 12000), peak
    assert m.stats[Meas.QUATERNION].accepted > 500 and m.stats[Meas.VECTOR].accepted > 500


_ORBIT_LAYOUT = ["b_p", "b_v", "b_a", "s_a", "gamma_a", "b_g", "s_g", "gamma_g",
                 "phi_mag", "phi_css", "db_field"]


def _consider_args(seed):
    """Sensitivities for tests/test_mekf_core._fly_both: misalignment columns of order 1,
    field columns of order 1 / |B|."""
    rng = np.random.default_rng(seed)
    sens = 0.3 * rng.standard_normal((3, 9))
    sens[:, 6:] *= 1e-4
    return sens, _random_dcm(rng) / 4.0e4


@pytest.mark.parametrize("mode", ["per_sample", "accumulated"])
def test_both_backends_and_the_one_call_path_fly_the_consider_blocks_alike(mode):
    """numpy and compiled backends agree (test_mekf_core's tolerances); the compiled
    one-call path and its step-by-step kernels bit for bit."""
    pytest.importorskip("flight.nav._mekf_core")
    cfg = {"filter": {"blocks": _ORBIT_LAYOUT, "consider": ["phi_mag", "phi_css", "db_field"],
                      "attitude_source": "vectors", "covariance_mode": mode,
                      "field_model_tau_s": 5.0, "lever_arm_body_m": [0.05, -0.02, 0.1]},
           "initial_sigma": {"mag_misalignment_rad": 0.01, "sun_misalignment_rad": 0.02,
                             "field_model_ned_nt": [137.0, 89.0, 141.0]}}

    def make(**f):
        return Mekf({**cfg, "filter": {**cfg["filter"], **f}})

    from tests.test_mekf_core import _fly_both

    a, b = _fly_both((make(kernels="compiled"), make(kernels="numpy")), seed=4, steps=1200,
                     consider=_consider_args(1))
    pa, pb = np.array(a.covariance), np.array(b.covariance)
    assert np.abs(pa - pb).max() <= 1e-9 * np.abs(pa).max()
    assert np.allclose(a.q_body_eci, b.q_body_eci, rtol=0, atol=1e-11)
    assert np.allclose(a.position_eci_m, b.position_eci_m, rtol=0, atol=1e-6)
    assert a.counters == b.counters and a.counters["reinit_requests"] == 1
    for kind in Meas:
        assert a.stats[kind].accepted == b.stats[kind].accepted > 0
    f = a.index["db_field"]
    assert np.abs(pa[6:9, f]).max() > 0.0  # the field block is correlated with the attitude
    fast, slow = make(kernels="compiled"), make(kernels="compiled")
    slow._fast = slow._fast_step = slow._whole = False
    a, b = _fly_both((fast, slow), seed=5, steps=1200, restore_both=True,
                     consider=_consider_args(2))
    assert np.array_equal(np.array(a.covariance), np.array(b.covariance))
    assert np.array_equal(a.q_body_eci, b.q_body_eci)


def test_field_model_decay_equals_the_augmented_gauss_markov_propagation():
    """Linear covariance reference: the filter's P after vector updates separated by gaps,
    against a brute-force propagation of the augmented [attitude, db_field] covariance, with
    the Gauss-Markov transition exp(-dt/tau) and noise (1 - a^2) sigma^2 at every IMU step and
    the same Kalman updates (H from the filter's own linearization, which the finite-difference
    test checks). A static body with no gyro noise: the attitude block is a constant."""
    tau, dt = 20.0, 0.1
    f = Mekf({"filter": {"blocks": ["db_field"], "consider": ["db_field"],
                         "attitude_source": "vectors", "field_model_tau_s": tau,
                         "imu_rate_hz": 10.0, "attitude_covariance_reset": "identity",
                         "gravity_degree": 0},
              "initial_sigma": {"attitude_rad": 0.05, "field_model_ned_nt": [300.0, 200.0, 400.0],
                                "position_m": 1.0, "velocity_m_s": 0.01},
              "process_noise": {"gyro_rad_s_per_sqrt_hz": 0.0, "accel_m_s2_per_sqrt_hz": 0.0},
              "gate": {"vector_sigma": 100.0},
              "epoch": {"utc": "2025-06-01T00:00:00Z"}})
    f.initialize(0.0, R0, V0, np.array([0.0, 0.0, 0.0, 1.0]))
    ia, ifd = f.index["att"], f.index["db_field"]
    sel = np.r_[np.arange(ia.start, ia.stop), np.arange(ifd.start, ifd.stop)]
    p = f.covariance[np.ix_(sel, sel)].copy()
    sig2 = np.array([300.0, 200.0, 400.0]) ** 2
    rng = np.random.default_rng(2)
    c = _random_dcm(rng).T
    b_ned = np.array([2.0e4, 0.5e4, 3.5e4])
    bm = float(np.linalg.norm(b_ned))
    t = 0.0
    for gap_steps in (5, 37, 120, 3):
        for _ in range(gap_steps):
            t += dt
            f.propagate(t, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            a = math.exp(-dt / tau)
            phi = np.diag(np.r_[np.ones(3), np.full(3, a)])
            p = phi @ p @ phi.T + np.diag(np.r_[np.zeros(3), (1 - a * a) * sig2])
        u_ref = c @ b_ned / bm
        u_ref2 = rng.standard_normal(3)
        u_ref = u_ref if gap_steps != 37 else u_ref2 / np.linalg.norm(u_ref2)
        assert f.update_vector(t, quat.to_dcm(f.q_body_eci) @ u_ref, u_ref, 0.003, c / bm)
        h_full, r, _ = f.linearization()
        h = h_full[:, sel]
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        k[3:] = 0.0  # Schmidt: consider rows of the gain zero
        ikh = np.eye(6) - k @ h
        p = ikh @ p @ ikh.T + k @ r @ k.T
        got = f.covariance[np.ix_(sel, sel)]
        np.testing.assert_allclose(got, p, rtol=1e-6, atol=1e-12 * sig2.max())
    assert np.abs(p[:3, 3:]).max() > 1e-4  # the cross-covariances the decay acts on exist (rad nT)


def test_consider_layouts_are_refused_naming_the_key():
    base = {"filter": {"blocks": ["phi_mag"], "consider": ["phi_mag"],
                       "attitude_source": "vectors"}, "epoch": {"utc": "2025-06-01T00:00:00Z"}}
    Mekf(base)
    for change, key in (({"consider": []}, "filter.consider"),
                        ({"attitude_source": "biased_quaternion"}, "filter.blocks"),
                        ({"blocks": ["b_q", "phi_mag"], "consider": ["b_q", "phi_mag"]},
                         "filter.blocks")):
        cfg = copy.deepcopy(base)
        cfg["filter"].update(change)
        with pytest.raises(ConfigError) as ei:
            Mekf(cfg)
        assert key in str(ei.value)
    cfg = copy.deepcopy(base)
    cfg["initial_sigma"] = {"field_model_ned_nt": [1.0, -2.0, 3.0]}
    with pytest.raises(ConfigError) as ei:
        Mekf(cfg)
    assert "initial_sigma.field_model_ned_nt" in str(ei.value)


def test_scalar_filter_refuses_the_direction_consider_blocks():
    from flight.core import mekf as smekf

    cfg = _orbit_filter().config
    with pytest.raises(ValueError) as ei:
        smekf.ScalarMekf(cfg)
    assert "filter.blocks" in str(ei.value)


# ------------------------------------------------------------- Monte Carlo consistency

def _mc_filter(blocks, sig_m, sig_s, sig_f, tau, sig_q=0.0):
    cons = list(blocks)
    return Mekf({"filter": {"blocks": cons, "consider": cons, "attitude_source": "vectors",
                            "field_model_tau_s": tau, "imu_rate_hz": 2.0, "gravity_degree": 0,
                            "attitude_covariance_reset": "identity"},
                 "initial_sigma": {"attitude_rad": 0.05, "mag_misalignment_rad": sig_m,
                                   "sun_misalignment_rad": sig_s, "b_q_rad": sig_q,
                                   "field_model_ned_nt": [sig_f] * 3, "position_m": 1.0,
                                   "velocity_m_s": 0.01},
                 "process_noise": {"gyro_rad_s_per_sqrt_hz": 1e-6, "accel_m_s2_per_sqrt_hz": 0.0},
                 "gate": {"vector_sigma": 100.0, "quaternion_sigma": 100.0},
                 "epoch": {"utc": "2025-06-01T00:00:00Z"}})


def _monte_carlo(kind, make_filter, runs=80, seconds=90, sig_m=0.01, sig_s=0.03, sig_f=0.0,
                 tau=30.0, white_field_nt=0.0, seed=11):
    """Normalised squared attitude error per body axis, averaged over the runs at the end:
    a static body sees the field along body z and the Sun 70 deg from it; each run draws the
    two misalignments and a Gauss-Markov field-model error (GCRF = NED here), measures at
    1 Hz (``kind``: "triad", the TRIAD quaternion with its sensitivity, or "vector", the
    magnetometer direction alone) with white noise, and the filter's attitude error is
    compared with its own covariance. A consistent filter gives chi2(runs)/runs per axis."""
    from hil.world.error_sources import gauss_markov

    rng = np.random.default_rng(seed)
    b_mag = 4.0e4
    b_eci = np.array([0.0, 0.0, b_mag])  # q_true = identity: body = GCRF
    s_eci = np.array([math.sin(math.radians(70.0)), 0.0, math.cos(math.radians(70.0))])
    sig_white_nt, sig_sun = 100.0, 0.003
    sm = math.hypot(sig_white_nt, white_field_nt) / b_mag
    solver = TriadSolver(math.radians(5.0), math.inf, True)
    am = AttitudeMeasurement(None, "gravity")
    q_true = np.array([0.0, 0.0, 0.0, 1.0])
    ref_err = np.eye(3) / b_mag
    z = np.zeros((runs, 3))
    for r in range(runs):
        f = make_filter()
        e0 = rng.standard_normal(3) * 0.05
        f.initialize(0.0, R0, V0, quat.multiply(quat.from_rotvec(-e0), q_true))
        a_m = _frame_rotation(rng.standard_normal(3) * sig_m)
        a_s = _frame_rotation(rng.standard_normal(3) * sig_s)
        field = (gauss_markov(rng, seconds, 3, 1.0, sig_f, tau) if sig_f > 0.0
                 else np.zeros((seconds, 3)))
        t = 0.0
        for k in range(seconds):
            for _ in range(2):
                t += 0.5
                f.propagate(t, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            b_body = a_m @ (b_eci + field[k]) + rng.standard_normal(3) * sig_white_nt
            if kind == "vector":
                f.update_vector(t, b_body, b_eci, sm, ref_err)
                continue
            s_body = a_s @ _frame_rotation(rng.standard_normal(3) * sig_sun) @ s_eci
            qm, p = _triad(solver, b_body, s_body, b_eci, s_eci, sm, sig_sun)
            am._v_body[:] = s_body
            am.sigma_second_rad = sig_sun
            am._sensitivity(b_body, float(np.linalg.norm(b_body)), sm, b_mag, qm, p)
            f.update_quaternion(t, qm, "inertial", p, sens=am.sensitivity)
        e = quat.to_rotvec(quat.multiply(q_true, quat.conjugate(f.q_body_eci)))
        z[r] = e * e / np.diag(f.covariance[6:9, 6:9])
    return z.mean(axis=0)


def _chi2_interval(runs, p=0.999):
    from scipy.stats import chi2

    return tuple(float(x) for x in chi2.ppf([(1 - p) / 2, (1 + p) / 2], runs) / runs)


def test_per_sensor_misalignment_blocks_make_the_triad_attitude_consistent_per_axis():
    """Monte Carlo: with each sensor's misalignment in its own block, the TRIAD-updated
    attitude is consistent on every axis; one common block of the attitude-average sigma
    (the former b_q) is overconfident about the field axis (the sun sensor's misalignment
    fixes it) and conservative across it; no block at all is overconfident everywhere."""
    sm, ss = 0.01, 0.03
    lo, hi = _chi2_interval(80)
    own = _monte_carlo("triad", lambda: _mc_filter(("phi_mag", "phi_css"), sm, ss, 0.0, 30.0))
    assert np.all((own > lo) & (own < hi)), own
    sq = math.sqrt((2 * sm * sm + ss * ss) / 3.0)
    common = _monte_carlo("triad", lambda: _mc_filter(("b_q",), sm, ss, 0.0, 30.0, sig_q=sq))
    assert common[2] > hi and max(common[0], common[1]) < 1.0, common
    none = _monte_carlo("triad", lambda: _mc_filter(("phi_mag",), 0.0, ss, 0.0, 30.0))
    assert np.all(none > hi), none


def test_gauss_markov_field_block_makes_the_eclipse_update_consistent():
    """Monte Carlo: a correlated field-model error (tau 30 s) seen by 90 magnetometer-only
    updates. Treated as white noise of its own sigma (the former eclipse model) the two axes
    across the field become overconfident (90 updates average it as if independent); carried
    in db_field they are consistent, and the claimed sigma is larger."""
    sig_f, tau = 1000.0, 30.0
    lo, hi = _chi2_interval(80)
    gm = _monte_carlo("vector", lambda: _mc_filter(("phi_mag", "db_field"), 0.01, 0.0, sig_f, tau),
                      sig_f=sig_f, tau=tau)
    assert np.all((gm[:2] > lo) & (gm[:2] < hi)), gm
    white = _monte_carlo("vector", lambda: _mc_filter(("phi_mag",), 0.01, 0.0, 0.0, tau),
                         sig_f=sig_f, tau=tau, white_field_nt=sig_f)
    assert np.all(white[:2] > hi), white

