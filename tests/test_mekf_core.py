"""flight.nav._mekf_core: the compiled MEKF kernels against textbook formulas and the numpy backend.

Each kernel is checked against an independent numpy formulation written
here from its definition (full matrices, the textbook Joseph form, numpy's
LAPACK Cholesky), then the whole filter is run on both backends through the
same measurement sequence (GPS with lever arm and latency, horizontal
velocity, quaternion with and without a TRIAD covariance, vector updates,
a coasted gap, a re-initialisation) and must agree to rounding.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from flight.nav import mekf as mekf_module
from flight.math import quat
from flight.nav.mekf import Mekf
from flight.nav.mekf_config import BLOCK_NAMES
from tests.mekf_truth import Truth, run

core = pytest.importorskip("flight.nav._mekf_core")

N = 42


def _spd(rng, n=N, scale=1.0):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T / n + 0.1 * np.eye(n))


# ----------------------------------------------------------------- kernels


@pytest.mark.parametrize("seed", range(5))
def test_transition_is_phi_p_phi_t_plus_q(seed):
    rng = np.random.default_rng(seed)
    p = _spd(rng)
    phi_top = rng.normal(size=(9, N))
    phi_top[:, 9:18] = 0.0  # the measurement-bias columns are skipped: must not matter
    qd = _spd(rng, 9, 1e-3)
    phi = np.eye(N)
    phi[:9] = phi_top
    qfull = np.zeros((N, N))
    qfull[:9, :9] = qd
    want = phi @ p @ phi.T + qfull
    core.transition(p, phi_top, qd, np.zeros((9, N)))
    assert np.allclose(p, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    assert np.array_equal(p, p.T)


@pytest.mark.parametrize("seed", range(4))
def test_accumulate_composes_transitions(seed):
    """Two accumulated steps then one transition == two transitions."""
    rng = np.random.default_rng(seed)
    p0 = _spd(rng)
    steps = [(rng.normal(size=(9, N)) * 0.3, _spd(rng, 9, 1e-3)) for _ in range(3)]
    p_seq = p0.copy()
    for phi_top, qd in steps:
        core.transition(p_seq, phi_top, qd, np.zeros((9, N)))
    acc = np.zeros((9, N))
    acc[:, :9] = np.eye(9)
    q_acc = np.zeros((9, 9))
    for phi_top, qd in steps:
        core.accumulate(phi_top, acc, q_acc, qd)
    p_acc = p0.copy()
    core.transition(p_acc, acc, q_acc, np.zeros((9, N)))
    assert np.allclose(p_acc, p_seq, rtol=1e-11, atol=1e-11 * np.abs(p_seq).max())


@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("seed", range(3))
def test_fuse_is_the_joseph_form(m, seed):
    rng = np.random.default_rng(10 * m + seed)
    p = _spd(rng)
    h = np.zeros((m, N))
    h[:, rng.choice(N, 8, replace=False)] = rng.normal(size=(m, 8))  # sparse, like ours
    r = _spd(rng, m, 0.5)
    y = rng.normal(size=m)
    s_want = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s_want)
    ikh = np.eye(N) - k @ h
    p_want = ikh @ p @ ikh.T + k @ r @ k.T
    nis_want = y @ np.linalg.solve(s_want, y)
    ct, s, s_inv, kt = np.zeros((m, N)), np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, N))
    dx, innov, sigma = np.zeros(N), np.zeros(3), np.zeros(3)
    p0 = p.copy()
    nis = core.fuse(p, h, r, y, 1e300, True, ct, s, s_inv, kt, dx, innov, sigma)
    assert nis == pytest.approx(nis_want, rel=1e-10)
    assert np.allclose(s, s_want, rtol=1e-12)
    assert np.allclose(s_inv, np.linalg.inv(s_want), rtol=1e-9)
    assert np.allclose(kt.T, k, rtol=1e-9, atol=1e-12)
    assert np.allclose(dx, k @ y, rtol=1e-9, atol=1e-12)
    assert np.allclose(p, p_want, rtol=1e-9, atol=1e-12 * np.abs(p_want).max())
    assert np.array_equal(p, p.T)
    assert np.allclose(innov[:m], y) and not innov[m:].any()
    assert np.allclose(sigma[:m], np.sqrt(np.diag(s_want))) and not sigma[m:].any()
    # above the threshold, or with apply False, nothing is written to P
    for thr, apply in ((0.5 * nis_want, True), (1e300, False)):
        p2 = p0.copy()
        assert core.fuse(p2, h, r, y, thr, apply, ct, s, s_inv, kt, dx, innov, sigma) == \
            pytest.approx(nis_want, rel=1e-10)
        assert np.array_equal(p2, p0)


def test_fuse_refuses_a_non_positive_definite_innovation_covariance():
    p = np.eye(N)
    h = np.zeros((3, N))
    h[0, 0] = 1.0
    r = -np.eye(3)  # S = H P H^T + R is indefinite
    bufs = (np.zeros((3, N)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, N)), np.zeros(N),
            np.zeros(3), np.zeros(3))
    p0 = p.copy()
    assert math.isnan(core.fuse(p, h, r, np.ones(3), 1e300, True, *bufs))
    assert np.array_equal(p, p0)
    r = np.eye(3) * np.nan
    assert math.isnan(core.fuse(p, h, r, np.ones(3), 1e300, True, *bufs))


@pytest.mark.parametrize("seed", range(4))
def test_cholesky_matches_lapack_and_detects_indefinite(seed):
    rng = np.random.default_rng(seed)
    p = _spd(rng)
    lf = np.full((N, N), 7.0)
    assert core.cholesky_ok(p, lf, np.zeros(N))
    assert np.allclose(lf, np.linalg.cholesky(p), rtol=1e-11, atol=1e-13)
    # indefinite: one eigenvalue flipped
    w, v = np.linalg.eigh(p)
    w[rng.integers(N)] = -1e-3
    assert not core.cholesky_ok((v * w) @ v.T, lf, np.zeros(N))
    bad = p.copy()
    bad[5, 5] = np.nan
    assert not core.cholesky_ok(bad, lf, np.zeros(N))
    # states known exactly (zero prior and zero variance) are left out
    z = p.copy()
    z[[3, 17], :] = 0.0
    z[:, [3, 17]] = 0.0
    skip = np.zeros(N)
    assert not core.cholesky_ok(z, lf, skip)
    skip[[3, 17]] = 1.0
    assert core.cholesky_ok(z, lf, skip)
    keep = np.setdiff1d(np.arange(N), [3, 17])
    want = np.linalg.cholesky(z[np.ix_(keep, keep)])
    assert np.allclose(lf[np.ix_(keep, keep)], want, rtol=1e-11, atol=1e-13)


def test_attitude_reset_is_g_p_g_transpose():
    rng = np.random.default_rng(3)
    p = _spd(rng)
    h = rng.normal(size=3) * 0.05
    g = np.eye(N)
    g[6:9, 6:9] = np.eye(3) - quat.skew(h)
    want = g @ p @ g.T
    core.attitude_reset(p, 6, *h)
    assert np.allclose(p, want, rtol=1e-13, atol=1e-15)


def test_symmetrize():
    a = np.random.default_rng(0).normal(size=(N, N))
    want = 0.5 * (a + a.T)
    core.symmetrize(a)
    assert np.array_equal(a, want)


def test_quaternion_model_against_quaternion_algebra():
    """y = log(q_meas (x) (exp(b) (x) q)^-1) and R = J R J^T from flight.math.quat / numpy."""
    rng = np.random.default_rng(8)
    q = quat.normalize(rng.normal(size=4))
    b = rng.normal(size=3) * 0.05
    qm = quat.multiply(quat.from_rotvec(rng.normal(size=3) * 0.02),
                       quat.multiply(quat.from_rotvec(b), q))
    h, y, r = np.zeros((3, N)), np.zeros(3), np.zeros((3, 3))
    core.quaternion_model(q, b, qm, h, 6, 9, y, r, 4e-4)
    pred = quat.multiply(quat.from_rotvec(b), q)
    want_y = quat.to_rotvec(quat.multiply(qm, quat.conjugate(pred)))
    assert np.allclose(y, want_y, atol=1e-14)
    assert np.allclose(h[:, 6:9], quat.to_dcm(quat.from_rotvec(b)), atol=1e-15)
    j = h[:, 9:12]
    assert np.allclose(r, 4e-4 * j @ j.T, rtol=1e-13)
    # no b_q block: h = q, H_att = I, R untouched when r_var <= 0
    r2 = np.diag([1e-4, 2e-4, 3e-4])
    core.quaternion_model(q, b, qm, h, 6, -1, y, r2, -1.0)
    assert np.allclose(y, quat.to_rotvec(quat.multiply(qm, quat.conjugate(q))), atol=1e-14)
    assert np.array_equal(h[:, 6:9], np.eye(3))
    assert np.array_equal(r2, np.diag([1e-4, 2e-4, 3e-4]))


@pytest.mark.parametrize("call", [
    lambda: core.transition(np.eye(5), np.zeros((9, 5)), np.zeros((9, 9)), np.zeros((9, 5))),
    lambda: core.transition(np.eye(N), np.zeros((8, N)), np.zeros((9, 9)), np.zeros((9, N))),
    lambda: core.transition(np.eye(N, dtype=np.float32), np.zeros((9, N)), np.zeros((9, 9)),
                            np.zeros((9, N))),
    lambda: core.symmetrize(np.eye(N)[:, :40]),
    lambda: core.symmetrize(np.eye(N).T[::2]),
    lambda: core.symmetrize([[1.0]]),
    lambda: core.cholesky_ok(np.eye(N), np.eye(N), np.zeros(N - 1)),
    lambda: core.attitude_reset(np.eye(N), 40, 0.0, 0.0, 0.0),
    lambda: core.fuse(np.eye(N), np.zeros((4, N)), np.eye(4), np.zeros(4), 1.0, True,
                      *([np.zeros(1)] * 7)),
    lambda: core.symmetrize(np.eye(3)[None]),
])
def test_misuse_raises_a_clear_error_not_a_crash(call):
    with pytest.raises((TypeError, ValueError)):
        call()


def test_read_only_output_is_refused():
    p = np.eye(N)
    p.flags.writeable = False
    with pytest.raises(TypeError, match="writeable"):
        core.symmetrize(p)


# ----------------------------------------------------------------- the filter on both backends


def _pair(**filt):
    cfg = {"filter": {"blocks": list(BLOCK_NAMES), **filt}}
    return (Mekf({**cfg, "filter": {**cfg["filter"], "kernels": "compiled"}}),
            Mekf({**cfg, "filter": {**cfg["filter"], "kernels": "numpy"}}))


def _fly_both(pair, seed, steps=1500, restore_both=False, consider=None):
    """The same measurement sequence through both filters; every update kind, a gap, a restart.

    ``restore_both``: restart ``a`` from its own state too, so that both rebuild the
    step-length and gravity-gradient parts of Phi at the same point (bit-identical runs).
    ``consider``: ``(sens, ref_err)`` for the direction consider blocks (tests/
    test_direction_consider.py): the inertial quaternion updates take ``sens`` (every third
    one none) and the vector updates ``ref_err`` (likewise).
    """
    a, b = pair
    rng = np.random.default_rng(seed)
    truth = Truth(a, rng)
    run(a, truth, duration_s=0.2, imu_hz=100.0)
    if restore_both:
        a.restore_state(a.state())
    b.restore_state(a.state())
    b.eo = copy.deepcopy(a.eo)  # the same precession-nutation epoch: bit-identical frames
    b._earth_t, b._earth_slow = math.nan, -1
    b._update_earth(b.t_s)
    b.counters.update(a.counters)
    for kind in mekf_module.Meas:
        sa, sb = a.innovation(kind), b.innovation(kind)
        sb.accepted, sb.rejected = sa.accepted, sa.rejected
    u_ref = np.array([0.3, -0.5, 0.81])
    u_ref /= np.linalg.norm(u_ref)
    cov = np.diag([4e-4, 6e-4, 5e-4])
    t = a.t_s
    for k in range(1, steps + 1):
        dt = 0.05 if k == 700 else 0.01  # a coasted gap
        t += dt
        w, f = truth.imu(dt)
        t_fix = t - dt  # the fix of the previous sample time: one sample of receiver latency
        zp, zv = truth.gps(t_fix)
        truth.advance(t)
        qm = truth.quaternion(t)
        u_b = quat.rotate(truth.q(t), u_ref) + rng.normal(0, 0.01, 3)
        if k == 1000:
            for m in (a, b):
                m.request_reinit()
        for m in (a, b):
            m.propagate(t, w, f)
            if k % 10 == 0:
                m.update_gps_position(t_fix, zp)
                m.update_gps_velocity(t_fix, zv, horizontal_only=(k % 20 == 0))
            if k % 5 == 0 and consider is not None:
                m.update_quaternion(t, qm, "inertial", cov,
                                    sens=consider[0] if k % 15 else None)
            elif k % 5 == 0:
                m.update_quaternion(t, qm, "inertial", cov if k % 15 == 0 else None)
            if k % 7 == 0:
                m.update_vector(t, u_b, u_ref, 0.02,
                                None if consider is None or k % 21 == 0 else consider[1])
            if k % 50 == 0:
                m.update_quaternion(t, quat.normalize([0.1, 0.0, 0.2, 0.97]), "ned")  # gated out
    return a, b


_IN_ORBIT = {"specific_force_linearisation": "free_fall", "rate_linearisation_tau_s": 1.0,
             "rate_quiet_s": 2.0, "attitude_covariance_reset": "identity"}


@pytest.mark.parametrize("mode, extra", [("per_sample", {}), ("accumulated", {}),
                                         ("per_sample", _IN_ORBIT)],
                         ids=["per_sample", "accumulated", "in_orbit_linearisation"])
def test_both_backends_fly_the_same_filter(mode, extra):
    a, b = _fly_both(_pair(covariance_mode=mode, lever_arm_body_m=[0.05, -0.02, 0.1], **extra),
                     seed=4)
    assert a.kernels == "compiled" and b.kernels == "numpy"
    pa, pb = np.array(a.covariance), np.array(b.covariance)
    assert np.abs(pa - pb).max() <= 1e-9 * np.abs(pa).max()
    assert np.allclose(a.position_eci_m, b.position_eci_m, rtol=0, atol=1e-6)
    assert np.allclose(a.velocity_eci_m_s, b.velocity_eci_m_s, rtol=0, atol=1e-9)
    assert np.allclose(a.q_body_eci, b.q_body_eci, rtol=0, atol=1e-11)
    for name in BLOCK_NAMES:  # rounding differences, amplified over 1500 steps: tiny vs sigma
        diff = np.abs(a.sensor_error(name) - b.sensor_error(name))
        assert np.all(diff <= 1e-6 * a.sigma(name)), name
    assert a.counters == b.counters and a.counters["reinit_requests"] == 1
    assert a.counters["gate_reinits"] == 0
    assert a.counters["coasted"] == 1
    for kind in mekf_module.Meas:
        sa, sb = a.innovation(kind), b.innovation(kind)
        assert (sa.accepted, sa.rejected) == (sb.accepted, sb.rejected)
        assert sa.accepted > 0
    assert int(a.status) == int(b.status)


@pytest.mark.parametrize("mode, extra", [("per_sample", {}), ("accumulated", {}),
                                         ("per_sample", _IN_ORBIT)],
                         ids=["per_sample", "accumulated", "in_orbit_linearisation"])
def test_one_call_paths_are_the_step_by_step_kernels(mode, extra):
    """Workspace.update / step (one call per update and per IMU step) do the arithmetic of
    the model, fuse, correct, strapdown, build_phi and transition kernels in the same
    order: the filter flies bit-identically with them switched off."""
    cfg = {"filter": {"blocks": list(BLOCK_NAMES), "kernels": "compiled",
                      "covariance_mode": mode, "lever_arm_body_m": [0.05, -0.02, 0.1], **extra}}
    fast, slow = Mekf(cfg), Mekf(cfg)
    assert fast._fast and fast._fast_step
    slow._fast = slow._fast_step = slow._whole = False  # the step-by-step kernels
    a, b = _fly_both((fast, slow), seed=4, restore_both=True)
    assert np.array_equal(np.array(a.covariance), np.array(b.covariance))
    assert np.array_equal(a.state()["r"], b.state()["r"])
    assert np.array_equal(a.q_body_eci, b.q_body_eci)
    for name in BLOCK_NAMES:
        assert np.array_equal(a.sensor_error(name), b.sensor_error(name)), name
    assert a.counters == b.counters
    for kind in mekf_module.Meas:
        sa, sb = a.innovation(kind), b.innovation(kind)
        assert (sa.accepted, sa.rejected, sa.nis) == (sb.accepted, sb.rejected, sb.nis)
        assert np.array_equal(sa.innovation, sb.innovation)
    assert int(a.status) == int(b.status)


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
@pytest.mark.parametrize("mode", ["per_sample", "accumulated"])
def test_first_gain_of_a_step_needs_a_positive_definite_covariance(kernels, mode):
    """A covariance that is not positive definite at the first gain of a filter step is
    refused before anything is fused: the update is rejected as INVALID and the filter
    declares divergence (both backends, both covariance modes)."""
    m = Mekf({"filter": {"kernels": kernels, "covariance_mode": mode}})
    truth = Truth(m, np.random.default_rng(2))
    run(m, truth, duration_s=0.5, imu_hz=100.0)
    t = m.t_s + 0.01
    w, f = truth.imu(0.01)
    truth.advance(t)
    m.propagate(t, w, f)
    zp, _ = truth.gps(t)
    m.P[5, 7] = m.P[7, 5] = 1e6  # |correlation| >> 1
    x_before = m.state()["r"]
    assert not m.update_gps_position(t, zp)
    assert m.innovation(mekf_module.Meas.POSITION).last_reject == mekf_module.Reject.INVALID
    assert m.status & mekf_module.MekfStatus.DIVERGED
    assert m.counters["divergences"] == 1
    assert np.array_equal(m.state()["r"], x_before)


def test_workspace_refuses_misfitting_arrays():
    m = Mekf({"filter": {"kernels": "compiled"}})
    with pytest.raises(ValueError, match="arrays"):
        core.Workspace((m.P,), 6, 9, 12, 15, 7.29e-5)
    with pytest.raises((TypeError, ValueError)):
        core.Workspace(tuple(np.zeros((3, 3)) for _ in range(45)), 6, 9, 12, 15, 7.29e-5)
    with pytest.raises(ValueError, match="kind"):
        m._ws.update(3, 0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, None)


def test_reduced_layout_runs_the_same_on_both_backends():
    pair = (Mekf({"filter": {"blocks": ["b_q", "b_g", "s_a"], "kernels": "compiled"}}),
            Mekf({"filter": {"blocks": ["b_q", "b_g", "s_a"], "kernels": "numpy"}}))
    a, b = _fly_both(pair, seed=6, steps=600)
    assert a.n == 18
    pa, pb = np.array(a.covariance), np.array(b.covariance)
    assert np.abs(pa - pb).max() <= 1e-9 * np.abs(pa).max()
    assert np.allclose(a.q_body_eci, b.q_body_eci, rtol=0, atol=1e-11)


def test_compiled_requested_but_not_built_is_a_named_config_error(monkeypatch):
    monkeypatch.setattr(mekf_module.layout, "_core_module", None)
    with pytest.raises(ValueError, match="filter.kernels"):
        Mekf({"filter": {"kernels": "compiled"}})
    assert Mekf({"filter": {"kernels": "auto"}}).kernels == "numpy"


def test_unknown_backend_names_the_key():
    with pytest.raises(Exception, match="kernels"):
        Mekf({"filter": {"kernels": "fortran"}})


@pytest.mark.parametrize("degree", range(7))
def test_strapdown_gravity_is_flight_gravity(degree):
    """The compiled strapdown's gravity at r- equals flight.env.gravity (checked there against
    an independent Legendre potential), for every degree; NaN below the Earth's surface."""
    from flight.env import gravity

    rng = np.random.default_rng(degree)
    grav = mekf_module.layout._GRAVITY_CONSTANTS
    for _ in range(20):
        r = rng.normal(size=3)
        r *= rng.uniform(6.5e6, 4.2e7) / np.linalg.norm(r)
        pole = np.append(rng.normal(0, 0.01, 2), 1.0)
        pole /= np.linalg.norm(pole)
        xs = np.concatenate([r, np.zeros(3)])
        g = np.zeros(3)
        core.strapdown(xs, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(7), np.zeros(3), g,
                       np.zeros((3, 3)), np.zeros((9, 9)), np.zeros(3), 0.01, False, pole, grav,
                       degree)
        if degree >= 2:
            want = gravity.gravity_inertial(r, pole, degree)
        else:  # no zonal terms: the point mass
            want = -gravity.GM_EARTH_M3_S2 * r / np.linalg.norm(r) ** 3
        assert np.allclose(g, want, rtol=1e-13, atol=0)
        # translation with f = 0: v = g h, r advanced by g h^2 / 2
        assert np.allclose(xs[3:6], want * 0.01, rtol=1e-13)
    xs = np.array([1e6, 0.0, 0.0, 0.0, 0.0, 0.0])
    core.strapdown(xs, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(7), np.zeros(3), g,
                   np.zeros((3, 3)), np.zeros((9, 9)), np.zeros(3), 0.01, False,
                   np.array([0.0, 0.0, 1.0]), grav, degree)
    assert np.all(np.isnan(g))


def test_averaged_rate_is_the_linearisation_point_of_the_gyro_columns():
    """rate_linearisation_tau_s: the gyro scale-factor / misalignment columns of Phi are
    -h K^-1 [diag w_bar, J(w_bar)] mapped through A(dq) with w_bar the rate estimate, here
    its fast average w_bar += a_k (w - w_bar), a_k = max(1/k, dt/(tau+dt)) (the mean of
    the first two samples), restarted at the sample after a time jump; the nominal
    attitude still integrates the sample (both backends)."""
    tau, dt = 2.0, 0.01
    for kernels in ("compiled", "numpy"):
        a = Mekf({"filter": {"rate_linearisation_tau_s": tau, "kernels": kernels}})
        b = Mekf({"filter": {"kernels": kernels}})  # the sample
        for m in (a, b):
            m.initialize(0.0, [7e6, 0.0, 0.0], [0.0, 7.5e3, 0.0], [0.0, 0.0, 0.0, 1.0])
        w1, w2 = np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.1, -0.1])
        for m in (a, b):
            m.propagate(dt, w1, np.zeros(3))  # first sample: the average starts at it
        assert np.allclose(a._omega_lin, w1, atol=1e-15)
        for m in (a, b):
            m.propagate(2 * dt, w2, np.zeros(3))
        want = 0.5 * (w1 + w2)  # a_2 = max(1/2, dt/(tau+dt)) = 1/2
        assert np.allclose(a._omega_lin, want, rtol=1e-13)
        assert np.array_equal(a.q_body_eci, b.q_body_eci)  # same nominal
        # Phi's gyro sensitivity at w_bar vs at the sample: the s_g columns scale with the rate
        sg = a.index["s_g"]
        att = a.index["att"]
        ratio = a.phi_top[att, sg].diagonal() / b.phi_top[att, sg].diagonal()
        assert np.allclose(ratio, want / w2, rtol=1e-9)
        assert np.allclose(a.phi_top[:, a.index["b_g"]], b.phi_top[:, b.index["b_g"]])
        # a time jump restarts the average at the next sample
        a.propagate(10.0, w1, np.zeros(3))
        a.propagate(10.0 + dt, w2, np.zeros(3))
        assert np.allclose(a._omega_lin, w2, atol=1e-15)
