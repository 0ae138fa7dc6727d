"""The numpy backend of :class:`flight.nav.mekf.Mekf`: the reference formulation of every
hot-path operation (``filter.kernels = "numpy"``, and what runs where
``flight.nav._mekf_core`` is not built).

One function per operation, each taking the filter (``flt``) and working on its
preallocated arrays with ``out=`` numpy calls and scalar float code (allocation-free).
:mod:`.backend_compiled` has the same functions on the compiled kernels; ``Mekf``
picks one of the two modules at construction (``Mekf._be``) and the concern modules
(:mod:`.propagation`, :mod:`.fusion`, the measurement models, :mod:`.reset`,
:mod:`.health`) call through it. Organised by call count (module docstring of
:mod:`flight.nav.mekf`): scalar float code for vectors and quaternions, the transition
from one template product, the Joseph form as one product.
"""

from __future__ import annotations

import math

import numpy as np

from flight.env import gravity
from flight.math import quat
from flight.nav import imu_model
from flight.nav import mekf_kernels as kern
from flight.nav.mekf.checks import _EYE3, _EYE_T, _diag_fill
from flight.nav.mekf.layout import Reject, _REINIT

NAME = "numpy"


def imu_refresh(flt) -> bool:
    """``K^-1`` of both sensors and the IMU template (:meth:`Propagation._refresh_imu_correction`); False when a ``K`` is singular."""
    ok = True
    inv_t = []
    for k, (s_arr, g_arr, k_inv) in enumerate(((flt.s_a, flt.gamma_a, flt._k_a_inv),
                                               (flt.s_g, flt.gamma_g, flt._k_g_inv))):
        inv = imu_model.inverse3_tuple(imu_model.error_tuple(s_arr.tolist(), g_arr.tolist()))
        if inv is None:
            ok, inv = False, _EYE_T
        (k_inv[0, 0], k_inv[0, 1], k_inv[0, 2], k_inv[1, 0], k_inv[1, 1], k_inv[1, 2],
         k_inv[2, 0], k_inv[2, 1], k_inv[2, 2]) = inv
        np.matmul(k_inv, flt._sens_tpl[k], out=flt._tpl_sens[k])
        inv_t.append(inv)
    flt._kinv_t = (inv_t[0], inv_t[1])
    return ok


def imu_sample(flt, w0, w1, w2, f0, f1, f2):
    """Corrected sample ``x_hat = K^-1 (y - b)`` into ``_u7``; returns ``(omega_hat, f_hat)`` as float triples."""
    ka, kg = flt._kinv_t
    ba0, ba1, ba2 = flt.b_a.tolist()
    bg0, bg1, bg2 = flt.b_g.tolist()
    d0, d1, d2 = w0 - bg0, w1 - bg1, w2 - bg2
    om = (kg[0] * d0 + kg[1] * d1 + kg[2] * d2, kg[3] * d0 + kg[4] * d1 + kg[5] * d2,
          kg[6] * d0 + kg[7] * d1 + kg[8] * d2)
    d0, d1, d2 = f0 - ba0, f1 - ba1, f2 - ba2
    fh = (ka[0] * d0 + ka[1] * d1 + ka[2] * d2, ka[3] * d0 + ka[4] * d1 + ka[5] * d2,
          ka[6] * d0 + ka[7] * d1 + ka[8] * d2)
    u = flt._u7
    u[0], u[1], u[2] = fh
    u[3], u[4], u[5] = om
    return om, fh


def step(flt, h) -> bool:
    """No one-call step on this backend."""
    return False


def strapdown(flt, h, om, fh):
    """Strapdown of one step (attitude, specific force at mid-step, zonal gravity at r-), and the attitude rows of the transition factor."""
    if om is None:
        om, fh = flt._omega_hat.tolist(), flt._f_hat.tolist()
    o0, o1, o2 = om
    if flt._have_prev:  # trapezoidal rate over the interval
        p0, p1, p2 = flt._omega_prev.tolist()
        th0, th1, th2 = 0.5 * (o0 + p0) * h, 0.5 * (o1 + p1) * h, 0.5 * (o2 + p2) * h
    else:
        th0, th1, th2 = o0 * h, o1 * h, o2 * h
    qx, qy, qz, qw = flt.q.tolist()
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = kern.dcm(qx, qy, qz, qw)  # A(q-)
    at = flt._a_t
    at[0, 0], at[0, 1], at[0, 2] = a00, a10, a20
    at[1, 0], at[1, 1], at[1, 2] = a01, a11, a21
    at[2, 0], at[2, 1], at[2, 2] = a02, a12, a22

    # specific force in the inertial frame at mid-step: A(q_mid)^T f ~ A^T (f + theta/2 x f)
    fi0, fi1, fi2 = kern.specific_force_mid_step(a00, a01, a02, a10, a11, a12, a20, a21, a22,
                                                 *fh, th0, th1, th2)

    # attitude: q+ = normalize(q(theta) (x) q-)   (JPL: A(q+) = A(dq) A(q-))
    dx, dy, dz, dw = kern.rotvec_quat(th0, th1, th2)
    q = flt.q
    q[0], q[1], q[2], q[3] = kern.quat_mul_unit(dx, dy, dz, dw, qx, qy, qz, qw)
    d = flt._dfac  # attitude rows of the transition factor: A(dq)
    d[6, 0], d[6, 1], d[6, 2], d[7, 0], d[7, 1], d[7, 2], d[8, 0], d[8, 1], d[8, 2] = (
        kern.dcm(dx, dy, dz, dw))

    # translation in GCRF with zonal gravity at r-
    g = flt._g_eci
    r0, r1, r2, v0, v1, v2 = flt._xs[0:6].tolist()
    gravity.gravity_inertial((r0, r1, r2), flt._pole_t, flt.gravity_degree, out=g)
    g0, g1, g2 = g.tolist()
    a0, a1, a2 = fi0 + g0, fi1 + g1, fi2 + g2
    hh = 0.5 * h * h
    x = flt._xs
    x[0], x[1], x[2] = r0 + v0 * h + a0 * hh, r1 + v1 * h + a1 * hh, r2 + v2 * h + a2 * hh
    x[3], x[4], x[5] = v0 + a0 * h, v1 + a1 * h, v2 + a2 * h
    acc = flt._acc_eci  # inertial acceleration (m/s^2), for measurement times
    acc[0], acc[1], acc[2] = a0, a1, a2



def attitude_block(flt, h):
    """``A(dq)`` of D at the estimated rate ``_omega_lin``."""
    w0, w1, w2 = flt._omega_lin.tolist()
    d = flt._dfac
    (d[6, 0], d[6, 1], d[6, 2], d[7, 0], d[7, 1], d[7, 2], d[8, 0], d[8, 1],
     d[8, 2]) = kern.dcm(*kern.rotvec_quat(w0 * h, w1 * h, w2 * h))


def build_phi(flt):
    """The three template products of :meth:`Propagation._build_phi`."""
    np.matmul(flt._tpl, flt._u_phi, out=flt._tpl_out)  # R and X
    np.matmul(flt._a_t, flt._rr, out=flt._dfac_rv)  # rows r, v of D
    np.matmul(flt._dfac, flt._xfac, out=flt._phi_out)


def accumulate(flt):
    """``Phi_acc <- Phi_k Phi_acc``, ``Q_acc <- Phi_dd Q_acc Phi_dd^T + Qd``."""
    # Phi_acc <- Phi_k Phi_acc ; Q_acc <- Phi_dd Q_acc Phi_dd^T + Qd
    phi_dd = flt._phi_dd
    np.copyto(phi_dd, flt.phi_top[:, :9])  # contiguous: matmul would copy a view
    np.matmul(flt.phi_top, flt._phi_acc_full, out=flt._phi_new)
    np.copyto(flt._phi_acc, flt._phi_new)
    np.matmul(phi_dd, flt._q_acc, out=flt._q_tmp99)
    np.matmul(flt._q_tmp99, phi_dd.T, out=flt._t99)
    np.add(flt._t99, flt._qd, out=flt._q_acc)


def transition(flt, phi_top, qd):
    """``P <- Phi P Phi^T + Q`` in five calls (the 9 x 9 block left with rounding-level asymmetry)."""
    t = flt._t9n
    np.matmul(phi_top, flt.P, out=t)  # (Phi P)_top
    np.matmul(t, phi_top.T, out=flt._t99)
    np.add(flt._t99, qd, out=flt._p_dd)
    np.copyto(flt._p_dc, flt._t9n_c)
    np.copyto(flt._p_cd, flt._t9n_c_t)


def symmetrize(flt):
    """``P <- (P + P^T) / 2`` in place."""
    np.copyto(flt._nn2, flt.P.T)
    np.add(flt.P, flt._nn2, out=flt.P)
    np.multiply(flt.P, 0.5, out=flt.P)


def flush(flt):
    """Apply the accumulated transition (through ``_apply_transition``), reset the accumulators."""
    flt._apply_transition(flt._phi_acc, flt._q_acc)
    flt._phi_acc.fill(0.0)
    for i in range(9):
        flt._phi_acc[i, i] = 1.0
    flt._q_acc.fill(0.0)


def cholesky_ok(flt) -> bool:
    """LAPACK Cholesky of P (zero-prior states left out); a column-by-column factorisation where numpy lacks the gufunc."""
    p = flt.P
    if flt._zero_prior:
        w = flt._chol_in
        np.copyto(w, p)
        for j in flt._zero_prior:
            if w[j, j] == 0.0:
                w[j, :] = 0.0
                w[:, j] = 0.0
                w[j, j] = 1.0
        p = w
    if kern.HAVE_LAPACK_CHOLESKY:
        return kern.cholesky_into(p, flt._chol)
    lf, n = flt._chol, flt.n  # pragma: no cover - numpy without the gufunc
    lf.fill(0.0)
    for j in range(n):
        row = lf[j, :j]
        djj = p[j, j] - float(np.dot(row, row))
        if not (djj > 0.0):
            return False
        ljj = math.sqrt(djj)
        lf[j, j] = ljj
        if j + 1 < n:
            col = flt._colv[: n - j - 1]
            np.matmul(lf[j + 1:, :j], row, out=col)
            np.subtract(p[j + 1:, j], col, out=col)
            np.multiply(col, 1.0 / ljj, out=lf[j + 1:, j])
    return True


def prepare(flt) -> bool:
    """Before the first gain of a step: symmetrise P and prove it positive definite."""
    flt._symmetrize_covariance()
    return flt._cholesky_ok()


def fuse(flt, kind, m, t_s, st, thr) -> bool:
    """Gate, gain and Joseph form of the m-row innovation (:meth:`Fusion._fuse`), then the correction of an accepted update."""
    i = m - 1
    h, s, s_inv, y = flt._h[i], flt._s[i], flt._s_inv[i], flt._y[i]
    kt, ct = flt._kt[i], flt._ct[i]
    p = flt.P
    np.matmul(h, p, out=ct)  # C^T = H P
    np.matmul(ct, h.T, out=s)  # H P H^T
    np.add(s, flt._r_meas[i], out=s)
    inv = kern.inverse_spd(s.tolist(), m)
    if inv is None:
        flt._reject(kind, Reject.INVALID)
        return False
    yl = y.tolist()
    nis = 0.0
    for a in range(m):
        acc = 0.0
        for b in range(m):
            acc += inv[a * m + b] * yl[b]
        nis += yl[a] * acc
    if nis != nis:  # y not finite (S was checked by inverse_spd)
        return flt._invalid_innovation(kind, y)
    flt._innovation_stats(st, m, y, s)
    if not flt._gated(kind, st, m, t_s, nis, thr):
        return False
    if flt._st & _REINIT:
        return False
    if m == 3:
        (s_inv[0, 0], s_inv[0, 1], s_inv[0, 2], s_inv[1, 0], s_inv[1, 1], s_inv[1, 2],
         s_inv[2, 0], s_inv[2, 1], s_inv[2, 2]) = inv
    elif m == 2:
        s_inv[0, 0], s_inv[0, 1], s_inv[1, 0], s_inv[1, 1] = inv
    else:
        s_inv[0, 0] = inv[0]
    np.matmul(s_inv, ct, out=kt)  # K^T = S^-1 C^T
    if flt._has_consider:  # Schmidt-Kalman: zero gain at the consider states
        np.multiply(kt, flt._gain_keep, out=kt)
    np.matmul(y, kt, out=flt._dx)  # dx = K y
    # P <- P - K C^T - C K^T + K S K^T = P + V U^T
    vtop = flt._vt_top[i]
    np.matmul(s, kt, out=vtop)
    np.subtract(vtop, ct, out=vtop)
    np.negative(kt, out=flt._vt_bot[i])
    np.matmul(flt._vt_t[i], flt._ut[i], out=flt._nn)
    np.add(p, flt._nn, out=p)
    return flt._accepted(kind, st)


def correct(flt):
    """Add the error estimate to the nominal state; the attitude reset (paper eq. 1) and its covariance reset Jacobian (:meth:`AttitudeReset._apply_correction`)."""
    dx = flt._dx
    x = flt._xs
    np.add(x, dx, out=x)  # r, v and every estimated block (att slot: scratch)
    h0, h1, h2 = x[6:9].tolist()
    x[6] = x[7] = x[8] = 0.0
    h0, h1, h2 = 0.5 * h0, 0.5 * h1, 0.5 * h2
    qx, qy, qz, qw = flt.q.tolist()
    e = 1.0 / math.sqrt(1.0 + h0 * h0 + h1 * h1 + h2 * h2)  # [dalpha/2; 1] normalised
    q = flt.q
    q[0], q[1], q[2], q[3] = kern.quat_mul_unit(h0 * e, h1 * e, h2 * e, e, qx, qy, qz, qw)
    if not flt.reset_jacobian:
        return
    # covariance reset Jacobian G = I - [da/2 x] on the attitude rows and columns
    g = flt._g33
    g[0, 1], g[0, 2], g[1, 2] = h2, -h1, h0
    g[1, 0], g[2, 0], g[2, 1] = -h2, h1, -h0
    np.matmul(g, flt._p_att_rows, out=flt._3n)
    np.copyto(flt._p_att_rows, flt._3n)
    np.matmul(flt._p_att_cols, flt._g33_t, out=flt._n3)
    np.copyto(flt._p_att_cols, flt._n3)


def gps_position_model(flt, t_s, sig, x0, x1, x2, h):
    """Prediction, innovation, H and R of a GPS position (:meth:`GpsModels.update_gps_position`)."""
    rot = flt.eo.ecef_to_gcrf
    p0, p1, p2, _, _, _, lag = flt._rv_at(t_s)
    if flt._has_lever_arm:
        quat.to_dcm(flt.q, out=flt._a_bi)
        np.matmul(flt._a_bi.T, flt.lever_arm_body_m, out=flt._vec3)
        l0, l1, l2 = flt._vec3.tolist()
        p0, p1, p2 = p0 + l0, p1 + l1, p2 + l2
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot.tolist()
    e0 = r00 * p0 + r10 * p1 + r20 * p2  # R^T pos
    e1 = r01 * p0 + r11 * p1 + r21 * p2
    e2 = r02 * p0 + r12 * p1 + r22 * p2
    if flt.active["b_p"]:
        b0, b1, b2 = flt.b_p.tolist()
        e0, e1, e2 = e0 + b0, e1 + b1, e2 + b2
    y = flt._y[2]
    y[0], y[1], y[2] = x0 - e0, x1 - e1, x2 - e2
    np.copyto(h[:, 0:3], rot.T)
    np.multiply(rot.T, -lag, out=h[:, 3:6])  # r(t_s) = r - v lag
    if flt._has_lever_arm:  # d/d dalpha of R^T A_true^T l = -R^T A^T [l x]
        quat.skew(flt.lever_arm_body_m, out=flt._fx)
        np.matmul(flt._a_bi.T, flt._fx, out=flt._m33)
        np.matmul(rot.T, flt._m33, out=flt._fx)
        np.negative(flt._fx, out=h[:, flt.index["att"]])
    if flt.active["b_p"]:
        h[:, flt.index["b_p"]] = _EYE3
    _diag_fill(flt._r_meas[2], sig)


def gps_velocity_model(flt, t_s, sig, z0, z1, z2, h3, y3, fill_r):
    """Prediction, innovation and H of a GPS velocity (3 rows; R too when ``fill_r``)."""
    rot = flt.eo.ecef_to_gcrf
    # v_rel = v - omega x r, then R^T v_rel (+ b_v), in floats
    w0, w1, w2 = flt._omega_e.tolist()
    r0, r1, r2, v0, v1, v2, _ = flt._rv_at(t_s)  # at the measurement time
    q0, q1, q2 = v0 - (w1 * r2 - w2 * r1), v1 - (w2 * r0 - w0 * r2), v2 - (w0 * r1 - w1 * r0)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot.tolist()
    e0 = r00 * q0 + r10 * q1 + r20 * q2
    e1 = r01 * q0 + r11 * q1 + r21 * q2
    e2 = r02 * q0 + r12 * q1 + r22 * q2
    if flt.active["b_v"]:
        b0, b1, b2 = flt.b_v.tolist()
        e0, e1, e2 = e0 + b0, e1 + b1, e2 + b2
    np.copyto(h3[:, 3:6], rot.T)
    np.copyto(h3[:, 0:3], flt._neg_rt_wx)
    y3[0], y3[1], y3[2] = z0 - e0, z1 - e1, z2 - e2
    if fill_r:
        _diag_fill(flt._r_meas[2], sig)


def quaternion_model(flt, qi, h, ia, use_b, rm, cov_rad2):
    """Prediction ``exp(b_q) (x) q``, innovation, H and ``J R J^T`` of a derived quaternion (:meth:`QuaternionModel.update_quaternion`)."""
    # prediction h = exp(b_q) (x) q ; innovation y = log(q_meas (x) h^-1), in floats
    mx, my, mz, mw = qi.tolist()
    hx, hy, hz, hw = flt.q.tolist()
    if use_b:
        b0, b1, b2 = flt.b_q.tolist()
        ex, ey, ez, ew = kern.rotvec_quat(b0, b1, b2)
        hx, hy, hz, hw = kern.quat_mul_unit(ex, ey, ez, ew, hx, hy, hz, hw)
        a_b = kern.dcm(ex, ey, ez, ew)
        j_b = kern.bias_jacobian(b0, b1, b2)
        ib = flt.index["b_q"].start
        for r in range(3):
            for c in range(3):
                h[r, ia + c] = a_b[3 * r + c]
                h[r, ib + c] = j_b[3 * r + c]
    else:
        for r in range(3):
            for c in range(3):
                h[r, ia + c] = 1.0 if r == c else 0.0
    y = flt._y[2]
    quat.to_rotvec(kern.quat_mul_unit(mx, my, mz, mw, -hx, -hy, -hz, hw), out=y)
    if cov_rad2 is None:
        _diag_fill(rm, flt.r_quat_var)
    if use_b:  # R <- J R J^T (the noise is composed like the bias)
        jr = flt._jr33
        for a in range(3):
            for b in range(3):
                jr[a, b] = j_b[3 * a + b]
        np.matmul(jr, rm, out=flt._m33)
        np.matmul(flt._m33, jr.T, out=rm)


def vector_model(flt, b0, b1, b2, r0, r1, r2, nb, nr, sigma_rad):
    """Prediction, tangent basis, innovation, H and R of a direction (:meth:`VectorModel.update_vector`); returns the unit measured vector."""
    u = flt._u
    u[0], u[1], u[2] = r0 / nr, r1 / nr, r2 / nr
    hp = flt._pred
    quat.rotate(flt.q, u, out=hp)
    # tangent basis: e1 = normalize(hp x axis), e2 = hp x e1, axis least aligned with hp
    ax = 0 if abs(hp[0]) <= abs(hp[1]) and abs(hp[0]) <= abs(hp[2]) else (
        1 if abs(hp[1]) <= abs(hp[2]) else 2)
    e = flt._proj
    c0 = 1.0 if ax == 0 else 0.0
    c1 = 1.0 if ax == 1 else 0.0
    c2 = 1.0 if ax == 2 else 0.0
    e0x, e0y, e0z = hp[1] * c2 - hp[2] * c1, hp[2] * c0 - hp[0] * c2, hp[0] * c1 - hp[1] * c0
    ne = math.sqrt(e0x * e0x + e0y * e0y + e0z * e0z)
    e[0, 0], e[0, 1], e[0, 2] = e0x / ne, e0y / ne, e0z / ne
    e[1, 0] = hp[1] * e[0, 2] - hp[2] * e[0, 1]
    e[1, 1] = hp[2] * e[0, 0] - hp[0] * e[0, 2]
    e[1, 2] = hp[0] * e[0, 1] - hp[1] * e[0, 0]
    y = flt._y[1]
    ub0, ub1, ub2 = b0 / nb, b1 / nb, b2 / nb
    y[0] = e[0, 0] * ub0 + e[0, 1] * ub1 + e[0, 2] * ub2
    y[1] = e[1, 0] * ub0 + e[1, 1] * ub1 + e[1, 2] * ub2
    h = flt._h[1]
    h.fill(0.0)
    quat.skew(hp, out=flt._fx)
    np.matmul(e, flt._fx, out=h[:, flt.index["att"]])
    _diag_fill(flt._r_meas[1], sigma_rad * sigma_rad)
    return ub0, ub1, ub2

