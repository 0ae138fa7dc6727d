"""GPS measurement models: ECEF position (with lever arm) and velocity (3-d or horizontal)."""

from __future__ import annotations

import math

import numpy as np

from flight.math import frames
from flight.nav import mekf_kernels as kern
from flight.nav.mekf.layout import Meas, _NOT_INIT, _REINIT
from flight.nav.mekf.checks import _diag_fill, _float, _floats3, _variance


class GpsModels:
    """The gps methods of :class:`flight.nav.mekf.Mekf` (mixin; its state is set up by
    ``Mekf.__init__``)."""

    # ---- measurement times

    def _rv_at(self, t_s: float) -> tuple[float, float, float, float, float, float, float]:
        """Position and velocity (GCRF) at a measurement time ``t_s <= t`` and the lag.

        The filter fuses at its own time ``t``; a measurement taken ``lag = t -
        t_s`` earlier (at most ``max_latency_s``, checked by the gate) is
        predicted with the state carried back along the last acceleration,
        ``r - v lag + a lag^2 / 2`` and ``v - a lag``, so a receiver's latency
        (tens of ms: ~0.5 km and ~0.5 m/s in LEO) needs no handling by the
        caller. The Jacobian gains ``d r(t_s) / d v = -lag I``.
        """
        r0, r1, r2, v0, v1, v2 = self._xs[0:6].tolist()
        lag = self.t_s - t_s
        if lag > 0.0:
            a0, a1, a2 = self._acc_eci.tolist()
            hl = 0.5 * lag * lag
            r0, r1, r2 = r0 - v0 * lag + a0 * hl, r1 - v1 * lag + a1 * hl, r2 - v2 * lag + a2 * hl
            v0, v1, v2 = v0 - a0 * lag, v1 - a1 * lag, v2 - a2 * lag
        else:
            lag = 0.0
        return r0, r1, r2, v0, v1, v2, lag

    # ---- GPS position

    def update_gps_position(self, t_s: float, r_ecef_m, sigma_m: float | None = None) -> bool:
        """Fuse a GPS position (ECEF, m) of the antenna; returns True when accepted.

        Model: ``z = R^T (r(t_s) + A^T l) + b_p + n``, ``R`` = ECEF->GCRF rotation
        at ``t_s``, ``l`` the lever arm (body), ``b_p`` the GPS bias (ECEF);
        ``r(t_s)`` is the position at the measurement time (:meth:`_rv_at`).
        """
        if self._whole:  # the nominal update in one compiled call (else None)
            a = self._ws.gps(self, 0, t_s, r_ecef_m, sigma_m)
            if a is not None:
                return a
        if type(t_s) is not float:
            t_s = _float(t_s)
        x0, x1, x2 = _floats3(r_ecef_m)
        sig = self.r_pos_var if sigma_m is None else _variance(sigma_m)
        if (self._fast and not self._st & (_NOT_INIT | _REINIT)  # _precheck passes, in one call
                and math.isfinite(x0 + x1 + x2 + sig + t_s) and sig > 0
                and self.t_s - self.max_latency_s <= t_s <= self.t_s + 1.5 * self.dt_nominal_s):
            if t_s != self._earth_t:
                self._update_earth(t_s)
            return self._update3(0, t_s, sig, x0, x1, x2, 0.0, self.eo.ecef_to_gcrf)
        if not self._precheck(Meas.POSITION, t_s, math.isfinite(x0 + x1 + x2 + sig) and sig > 0):
            return False
        if self._acc_pending:
            self._flush()
        self._update_earth(t_s)
        if self._st & _REINIT and self._reinit_take(0, r_ecef_m, t_s):
            return True
        h = self._h[2] = self._h_kind[Meas.POSITION]
        self._be.gps_position_model(self, t_s, sig, x0, x1, x2, h)
        return self._fuse(Meas.POSITION, 3, t_s)

    # ---- GPS velocity

    def update_gps_velocity(self, t_s: float, v_ecef_m_s, sigma_m_s: float | None = None,
                            horizontal_only: bool = False) -> bool:
        """Fuse a GPS velocity (ECEF, m/s); ``horizontal_only`` uses its N and E parts.

        Model: ``z = R^T (v - omega_E x r) + b_v + n`` at the measurement time
        (velocity relative to the rotating Earth; :meth:`_rv_at`; the lag's
        ``omega_E`` cross term, ~1e-5 relative, is neglected). With a lever arm ``l``
        the antenna moves about the IMU at ``A^T (omega x l)``: it is removed from
        the measurement first (:meth:`_remove_lever_arm_velocity`). Horizontal-only
        (receivers that report speed and track but no climb) projects the
        measurement, the prediction and the Jacobian onto local North and East
        at the filter's geodetic position.
        """
        if self._whole and not horizontal_only:  # in one compiled call, lever arm included
            a = self._ws.gps(self, 1, t_s, v_ecef_m_s, sigma_m_s)  # (else None)
            if a is not None:
                return a
        if type(t_s) is not float:
            t_s = _float(t_s)
        z0, z1, z2 = _floats3(v_ecef_m_s)
        if self._has_lever_arm:  # the antenna's velocity about the IMU, omega x l
            z0, z1, z2 = self._remove_lever_arm_velocity(t_s, z0, z1, z2)
        sig = self.r_vel_var if sigma_m_s is None else _variance(sigma_m_s)
        if (self._fast and not (horizontal_only or self._st & (_NOT_INIT | _REINIT))
                and math.isfinite(z0 + z1 + z2 + sig + t_s) and sig > 0  # _precheck passes
                and self.t_s - self.max_latency_s <= t_s <= self.t_s + 1.5 * self.dt_nominal_s):
            if t_s != self._earth_t:
                self._update_earth(t_s)
            return self._update3(1, t_s, sig, z0, z1, z2, 0.0, self.eo.ecef_to_gcrf)
        if not self._precheck(Meas.VELOCITY, t_s, math.isfinite(z0 + z1 + z2 + sig) and sig > 0):
            return False
        if self._acc_pending:
            self._flush()
        self._update_earth(t_s)
        if self._st & _REINIT and self._reinit_take(1, v_ecef_m_s, t_s):
            return True
        h3 = self._h_kind[Meas.VELOCITY]
        y3 = self._y[2]
        if self._nrw_t != self._earth_t:
            self._fill_neg_rt_wx()
        self._be.gps_velocity_model(self, t_s, sig, z0, z1, z2, h3, y3, not horizontal_only)
        if not horizontal_only:
            self._h[2] = h3
            return self._fuse(Meas.VELOCITY, 3, t_s)
        return self._fuse_horizontal_velocity(h3, y3, sig, t_s)

    def _fuse_horizontal_velocity(self, h3: np.ndarray, y3: np.ndarray, sig: float,
                                  t_s: float) -> bool:
        """Project the 3-row ECEF velocity model on local North and East and fuse it."""
        rot = self.eo.ecef_to_gcrf
        np.matmul(rot.T, self.r, out=self._r_ecef)
        lat, lon, _ = frames.ecef_to_geodetic_scalar(self._r_ecef[0], self._r_ecef[1],
                                                     self._r_ecef[2])
        frames.ned_to_ecef_matrix(lat, lon, out=self._ned)
        e = self._proj
        e[0, :] = self._ned[:, 0]
        e[1, :] = self._ned[:, 1]
        np.matmul(e, h3, out=self._h[1])
        np.matmul(e, y3, out=self._y[1])
        _diag_fill(self._r_meas[1], sig)
        return self._fuse(Meas.VELOCITY, 2, t_s)

    def _remove_lever_arm_velocity(self, t_s: float, z0: float, z1: float, z2: float):
        """``z - R^T A^T (omega x l)``: the GPS velocity of the IMU, not of the antenna.

        The antenna at ``r + A^T l`` moves at ``v + A^T (omega x l)`` in GCRF
        (``omega`` the body rate, here the last corrected gyro sample; ``d/dt A^T =
        A^T [omega x]``; Groves 2013, eq. 14.122, for the lever-arm velocity); the
        ``omega_E x A^T l`` part of the Earth-relative velocity (5e-6 m/s at 5 cm)
        is neglected. A measurement compensation, not a Jacobian: the terms in
        ``dalpha`` and ``b_g`` are the product of ``|omega x l|`` (0.01 m/s at
        11.5 deg/s and 5 cm) with those errors, far below the GPS noise. Only for
        a measurement the filter would accept in time (else the gate refuses it).
        """
        if (self._st & (_NOT_INIT | _REINIT) or not math.isfinite(t_s)
                or not self.t_s - self.max_latency_s <= t_s <= self.t_s + 1.5 * self.dt_nominal_s):
            return z0, z1, z2
        if t_s != self._earth_t:
            self._update_earth(t_s)
        # floats read from views of the live buffers (made once; no per-update lists): the
        # corrected rate _omega_hat = _u7[3:6], the lever arm, q and the Earth rotation (a
        # view of the current eo's matrix, remade only when eo is replaced)
        u, lv, q = self._u7_mv, self._lever_mv, self._q_mv
        w0, w1, w2 = u[3], u[4], u[5]
        l0, l1, l2 = lv[0], lv[1], lv[2]
        c0, c1, c2 = w1 * l2 - w2 * l1, w2 * l0 - w0 * l2, w0 * l1 - w1 * l0  # omega x l, body
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = kern.dcm(q[0], q[1], q[2], q[3])
        g0 = a00 * c0 + a10 * c1 + a20 * c2  # A^T c: GCRF
        g1 = a01 * c0 + a11 * c1 + a21 * c2
        g2 = a02 * c0 + a12 * c1 + a22 * c2
        if self._rot_eo is not self.eo:
            self._rot_mv = memoryview(self.eo.ecef_to_gcrf)
            self._rot_eo = self.eo
        r = self._rot_mv
        return (z0 - (r[0, 0] * g0 + r[1, 0] * g1 + r[2, 0] * g2),
                z1 - (r[0, 1] * g0 + r[1, 1] * g1 + r[2, 1] * g2),
                z2 - (r[0, 2] * g0 + r[1, 2] * g1 + r[2, 2] * g2))
