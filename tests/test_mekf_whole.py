"""The compiled backend's one-call public methods against its Python methods, bit for bit.

``Workspace.propagate``, ``.gps`` and ``.quaternion`` (flight/nav/_mekf_core.c) do the
whole nominal call of ``Mekf.propagate`` / ``update_gps_position`` / ``update_gps_velocity``
/ ``update_quaternion`` in C and hand every other call back to the Python methods. Two
compiled filters fly one long sequence, one with the one-call methods and one without
(the Python methods around the same kernels): every measurement kind, bad input of every
kind, stale and future measurements, time backwards, out-of-range samples, a coasted gap,
a time jump, a covariance that is not positive definite at the first gain, gate
rejections up to the restart they cause, and a commanded restart. State, covariance,
status word, counters and the innovation statistics of every kind must be equal exactly,
and the one-call methods must have done the nominal calls themselves.
"""

from __future__ import annotations

import numpy as np
import pytest

from flight.math import quat
from flight.nav.mekf import Meas, Mekf
from flight.nav.mekf_config import BLOCK_NAMES
from tests.alloc import measure
from tests.mekf_truth import Truth, run

pytest.importorskip("flight.nav._mekf_core")


class _Counting:
    """Forwards to a Workspace, counting the one-call methods that did the call."""

    def __init__(self, ws):
        self._ws = ws
        self.done = {"propagate": 0, "gps": 0, "quaternion": 0}
        self.handed_back = {"propagate": 0, "gps": 0, "quaternion": 0}

    def __getattr__(self, name):
        f = getattr(self._ws, name)
        if name not in self.done:
            return f

        def counted(*args):
            r = f(*args)
            (self.handed_back if r is None else self.done)[name] += 1
            return r
        return counted


def _stats(m):
    out = []
    for k in Meas:
        s = m.innovation(k)
        out.append((s.accepted, s.rejected, int(s.last_reject), s.reject_counts.tolist(),
                    float(s.nis), float(s.test_ratio), s.dim, s.t_s, s.consecutive_gate,
                    s.innovation.tolist(), s.sigma.tolist()))
    return out


def _assert_same(a, b):
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys()
    for k in sa:
        if isinstance(sa[k], np.ndarray):
            assert np.array_equal(sa[k], sb[k], equal_nan=True), k
        else:
            assert sa[k] == sb[k] or (sa[k] != sa[k] and sb[k] != sb[k]), k
    assert np.array_equal(np.array(a.covariance), np.array(b.covariance))
    assert int(a.status) == int(b.status)
    assert a.counters == b.counters
    assert repr(_stats(a)) == repr(_stats(b))  # repr: NaN t_s of an unused kind compares


def _fly(a, b, seed, steps):
    """One sequence through both filters (returns the step statuses of ``a``)."""
    rng = np.random.default_rng(seed)
    truth = Truth(a, rng, noise=True)
    run(a, truth, duration_s=0.5, imu_hz=100.0)
    b.restore_state(a.state())
    for m in (a, b):  # both rebuild Phi's step length and gravity block at the same point
        m.restore_state(a.state())
    b.eo = a.eo.__class__(a.eo.refresh_s)
    a.eo = a.eo.__class__(a.eo.refresh_s)
    for m in (a, b):
        m._earth_t, m._earth_slow = float("nan"), -1
        m._update_earth(m.t_s)
    b.counters.update(a.counters)
    for kind in Meas:
        sa, sb = a.innovation(kind), b.innovation(kind)
        sb.accepted, sb.rejected = sa.accepted, sa.rejected
    u_ref = np.array([0.3, -0.5, 0.81])
    u_ref /= np.linalg.norm(u_ref)
    cov = np.diag([4e-4, 6e-4, 5e-4])
    t = a.t_s
    nan = float("nan")
    for k in range(1, steps + 1):
        dt = 0.05 if k == 300 else 0.01  # a coasted gap
        if k == 1500:
            dt = 2.0 * a.max_gap_s  # a time jump: restart from the next measurements
        t += dt
        w, f = truth.imu(dt)
        t_fix = t - dt
        zp, zv = truth.gps(t_fix)
        truth.advance(t)
        qm = truth.quaternion(t)
        u_b = quat.rotate(truth.q(t), u_ref) + rng.normal(0, 0.01, 3)
        if k == 1000:
            for m in (a, b):
                m.request_reinit()
        if k == 800:  # P indefinite at the next first gain (diagonal left positive)
            for m in (a, b):
                p = m.P
                c = 3.0 * np.sqrt(p[0, 0] * p[3, 3])
                p[0, 3] = p[3, 0] = c
        for m in (a, b):
            if k % 97 == 0:
                m.propagate(t, [nan, 0.0, 0.0], f)  # invalid sample: skipped
                m.propagate(t, w, [1e6, 0.0, 0.0])  # out of range
                m.propagate(t - 0.02, w, f)  # time backwards
            m.propagate(t, list(w) if k % 11 == 0 else w, f)
            if k % 10 == 0:
                pos_off = 5e3 if 1200 <= k < 1200 + 10 * (m.max_consecutive_rejections + 2) else 0.0
                m.update_gps_position(t_fix, zp + pos_off, 30.0 if k % 30 == 0 else None)
                m.update_gps_velocity(t_fix, zv, horizontal_only=(k % 20 == 0))
                m.update_gps_position(t - 10.0, zp)  # stale
                m.update_gps_velocity(t + 1.0, zv)  # future
                m.update_gps_position(t_fix, zp, -1.0)  # negative sigma: invalid
                m.update_gps_velocity(t_fix, [nan, 0.0, 0.0])
                m.update_gps_velocity(t_fix, zv * 1e3)  # gated out
            if k % 5 == 0:
                m.update_quaternion(t, qm, "inertial", cov if k % 15 == 0 else None)
                m.update_quaternion(t, tuple(qm.tolist()))
                m.update_quaternion(t, qm * 1.1)  # not unit: invalid
                m.update_quaternion(t, quat.normalize([0.3, 0.1, 0.2, 0.9]))  # gated out
            if k % 7 == 0:
                m.update_vector(t, u_b, u_ref, 0.02)
            if k % 50 == 0:
                m.update_quaternion(t, quat.normalize([0.1, 0.0, 0.2, 0.97]), "ned")
        if k % 250 == 0:
            _assert_same(a, b)


_IN_ORBIT = {"specific_force_linearisation": "free_fall", "rate_linearisation_tau_s": 1.0,
             "rate_quiet_s": 2.0, "attitude_covariance_reset": "identity"}


# the bias random walks of the orbit scenario (hil/scenarios/orbit.toml), 100x larger so that
# their share of the b_g and b_a variances is far above rounding over the sequence
_BIAS_WALKS = {"gyro_bias_rad_s2_per_sqrt_hz": 6.4e-4, "accel_bias_m_s3_per_sqrt_hz": 1.3e-2}


@pytest.mark.parametrize("extra, walks", [({"covariance_mode": "per_sample"}, None),
                                          ({"covariance_mode": "accumulated"}, None),
                                          ({"covariance_mode": "per_sample", **_IN_ORBIT}, None),
                                          ({"blocks": ["b_q", "b_p", "b_g"]}, None),
                                          ({"covariance_mode": "per_sample", **_IN_ORBIT},
                                           _BIAS_WALKS),
                                          ({"blocks": ["b_p", "b_v", "b_a", "b_g"]},
                                           _BIAS_WALKS)],
                         ids=["per_sample", "accumulated", "in_orbit", "reduced",
                              "in_orbit_bias_walks", "reduced_bias_walks"])
def test_one_call_methods_fly_the_python_methods_bit_identically(extra, walks):
    cfg = {"filter": {"blocks": list(BLOCK_NAMES), "kernels": "compiled",
                      "lever_arm_body_m": [0.05, -0.02, 0.1], **extra}}
    if walks:
        cfg["process_noise"] = dict(walks)
    a, b = Mekf(cfg), Mekf(cfg)
    assert a._whole and b._whole  # bias walks and the lever arm included (issue 20)
    b._whole = False
    a._ws = counting = _Counting(a._ws)
    _fly(a, b, seed=4, steps=2000)
    _assert_same(a, b)
    # the sequence reached every path: restarts, gate rejections, divergence, coasting
    c = a.counters
    assert c["reinitializations"] >= 2 and c["gate_reinits"] >= 1 and c["divergences"] >= 1
    assert c["coasted"] == 1 and c["time_jumps"] == 1 and c["imu_invalid"] > 0
    assert c["time_backwards"] > 0 and c["imu_out_of_range"] > 0
    for kind in (Meas.POSITION, Meas.VELOCITY, Meas.QUATERNION):
        counts = a.innovation(kind).reject_counts
        assert a.innovation(kind).accepted > 50
        assert counts[1] > 0 and counts[2] > 0  # GATE, INVALID
    # and the one-call methods did the nominal calls themselves
    assert counting.done["gps"] > 200 and counting.done["quaternion"] > 300
    assert counting.done["propagate"] > 1500
    assert counting.handed_back["propagate"] > 0 and counting.handed_back["gps"] > 0


@pytest.mark.parametrize("retuned", [False, True], ids=["as_built", "bias_walks_set"])
def test_one_call_methods_allocate_nothing(retuned):
    """The nominal cycle through the one-call methods retains nothing (tests/alloc.py);
    also with bias walks set at run time (a MAVLink parameter: the compiled propagate reads
    them from the filter at each call)."""
    m = Mekf({"filter": {"kernels": "compiled"}})
    if retuned:
        from flight.fsw.param_guard import ParamGuard

        g = ParamGuard(m)
        g.apply_parameter("process_noise.gyro_bias_rad_s2_per_sqrt_hz", 1.0e-3)
        g.apply_parameter("process_noise.accel_bias_m_s3_per_sqrt_hz", 1.0e-2)
    truth = Truth(m, np.random.default_rng(5), noise=False)
    run(m, truth, duration_s=1.0, imu_hz=100.0)
    w, f = truth.imu(0.01)
    zp, zv = truth.gps(truth.t)
    qm = truth.quaternion(truth.t)
    clock = [truth.t]

    def cycle():
        clock[0] += 0.01
        t = clock[0]
        m.propagate(t, w, f)
        m.update_gps_position(t, zp, 1e6)
        m.update_gps_velocity(t, zv, 1e3)
        m.update_quaternion(t, qm, "inertial")

    ws = m._ws
    m._ws = counting = _Counting(ws)
    for _ in range(200):
        cycle()
    # every call but the 1 Hz gravity-gradient refresh of Phi (2 of 200 samples)
    assert counting.done == {"propagate": 198, "gps": 400, "quaternion": 200}
    m._ws = ws  # (the counting wrapper allocates)
    net, peak = measure(cycle, 1000)
    assert net <= 128
    assert peak < 4000


def test_the_two_backends_have_one_interface():
    """backend_numpy and backend_compiled: the same functions with the same parameters,
    and Mekf picks one of them once, by ``filter.kernels``."""
    import inspect

    from flight.nav.mekf import backend_compiled, backend_numpy

    def api(mod):
        return {name: list(inspect.signature(f).parameters)
                for name, f in vars(mod).items()
                if inspect.isfunction(f) and f.__module__ == mod.__name__}

    a, b = api(backend_numpy), api(backend_compiled)
    assert a == b and len(a) >= 15
    assert Mekf({"filter": {"kernels": "numpy"}})._be is backend_numpy
    assert Mekf({"filter": {"kernels": "compiled"}})._be is backend_compiled


@pytest.mark.parametrize("upset", ["asymmetric", "negative_variance", "implausible_bias",
                                   "indefinite"])
def test_the_integrity_check_of_the_one_call_propagate(upset):
    """The 10 Hz integrity check inside Workspace.propagate: symmetrises P and proves it
    positive definite once a second like Health._check_invariants, and hands repairs and
    divergences to it (same counters and status), with no update in between."""
    cfg = {"filter": {"kernels": "compiled"}}
    a, b = Mekf(cfg), Mekf(cfg)
    truth = Truth(a, np.random.default_rng(3), noise=True)
    run(a, truth, duration_s=0.5, imu_hz=100.0)
    for m in (a, b):
        m.restore_state(a.state())
        m.eo = a.eo.__class__(a.eo.refresh_s)
        m._earth_t, m._earth_slow = float("nan"), -1
        m._update_earth(m.t_s)
        m._pd_check_t = -np.inf  # the next check includes the Cholesky proof
    b._whole = False
    b.counters.update(a.counters)
    for kind in Meas:
        sa, sb = a.innovation(kind), b.innovation(kind)
        sb.accepted, sb.rejected, sb.last_reject = sa.accepted, sa.rejected, sa.last_reject
        sb.reject_counts[:] = sa.reject_counts
        sb.nis, sb.test_ratio, sb.dim, sb.t_s = sa.nis, sa.test_ratio, sa.dim, sa.t_s
        sb.innovation[:], sb.sigma[:] = sa.innovation, sa.sigma
    for m in (a, b):
        if upset == "asymmetric":
            m.P[20, 30] += 1e-3 * abs(m.P[20, 30]) + 1e-12
        elif upset == "negative_variance":
            m.P[25, 25] = -1e-9
        elif upset == "implausible_bias":
            m.b_g[1] = 1e3
        else:
            c = 3.0 * np.sqrt(m.P[30, 30] * m.P[33, 33])
            m.P[30, 33] = m.P[33, 30] = c
    t = a.t_s
    for _ in range(15):  # past the next 10 Hz check, no update
        t += 0.01
        w, f = truth.imu(0.01)
        truth.advance(t)
        assert int(a.propagate(t, w, f)) == int(b.propagate(t, w, f))
    _assert_same(a, b)
    assert a._inv_check_t > t - 0.15
    if upset == "asymmetric":
        assert np.array_equal(a.P, a.P.T)
    else:
        key = "covariance_repairs" if upset == "negative_variance" else "divergences"
        assert a.counters[key] == 1
