"""Quaternion measurement model: a derived attitude (inertial or ECEF frame), with its bias."""

from __future__ import annotations

import math

import numpy as np

from flight.math import frames, quat
from flight.nav.mekf.layout import Meas, Reject, _NOT_INIT, _REINIT
from flight.nav.mekf.checks import _float, _floats3, _floats4, _spd3


class QuaternionModel:
    """The quaternion methods of :class:`flight.nav.mekf.Mekf` (mixin; its state is set up by
    ``Mekf.__init__``)."""

    # ---- derived quaternion

    def _quaternion_consider_columns(self, sens) -> None:
        """The consider columns of the quaternion Jacobian (model: :meth:`update_quaternion`)."""
        if sens is None:
            for h, _ in self._hq_consider:
                h.fill(0.0)
            return
        np.copyto(self._sens_buf, sens)  # a (3, 9) array, or ValueError
        for h, src in self._hq_consider:
            np.copyto(h, src)
        self._decay_field_model()

    def update_quaternion(self, t_s: float, q_meas, frame: str = "inertial",
                          cov_rad2=None, r_ecef_m=None, sens=None) -> bool:
        """Fuse a derived attitude quaternion (paper eq. 2).

        ``q_meas`` is the body attitude relative to ``frame``: ``"inertial"``
        (GCRF) or ``"ned"`` (North-East-Down at ``r_ecef_m``, default the
        filter's own position). Model (paper eq. 2): ``q_meas = exp(b_q + eta) (x)
        q_true``. The prediction is ``h = exp(b_q) (x) q`` and the innovation is
        the rotation vector between measurement and prediction,
        ``y = log(q_meas (x) h^-1)``, so the filter is linearised at its
        estimate, never at the noisy measurement (a Jacobian evaluated at the
        measured residual correlates H with the noise and made the Monte Carlo
        attitude overconfident after a large initial error):

        * ``H_dalpha = A(exp(b_q))``: ``exp(b) exp(da) exp(-b) = exp(A(exp(b)) da)``;
        * ``H_b_q = J(b_q) = I - c1 [b x] + c2 [b x]^2``
          (:func:`flight.nav.mekf_kernels.bias_jacobian`);
        * the noise enters like ``b_q``, so ``R = J R_meas J^T``.

        Without a ``b_q`` block this reduces to ``y = log(q_meas (x) q^-1)``,
        ``H_dalpha = I``. ``cov_rad2``: 3x3 measurement covariance (e.g. from
        TRIAD), default ``quaternion_rad^2 I`` from config.

        ``sens`` (3x9, with the consider blocks of
        :data:`flight.nav.mekf_config.CONSIDER_BLOCK_NAMES`): the measured attitude's
        sensitivity to ``phi_mag``, ``phi_css`` and ``db_field``, columns 0-2, 3-6, 6-9
        (:attr:`flight.nav.attitude_measurement.AttitudeMeasurement.sensitivity`, the
        linearised two-vector Wahba solution), copied into H; None: zero columns (an
        attitude that does not come from those sensors).
        """
        if self._dir_blocks:
            self._quaternion_consider_columns(sens)
        elif self._whole:  # the nominal update in one compiled call (else None)
            a = self._ws.quaternion(self, t_s, q_meas, frame, cov_rad2)
            if a is not None:
                return a
        if type(t_s) is not float:
            t_s = _float(t_s)
        q0, q1, q2, q3 = _floats4(q_meas)  # floats: numpy scalars are slow here
        nq = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
        finite = math.isfinite(nq) and abs(nq - 1.0) < 1e-3
        if cov_rad2 is not None:
            if type(cov_rad2) is np.ndarray:  # floats once: 18 numpy element reads cost ~4 us
                cov_rad2 = cov_rad2.tolist()
            finite = finite and _spd3(cov_rad2)
        if sens is not None and self._dir_blocks:
            finite = finite and math.isfinite(float(sens.sum()))
        if (finite and frame == "inertial" and self._fast  # _precheck passes: in one call
                and not self._st & (_NOT_INIT | _REINIT) and math.isfinite(t_s)
                and self.t_s - self.max_latency_s <= t_s <= self.t_s + 1.5 * self.dt_nominal_s):
            e = 1.0 / math.sqrt(nq)  # |q| within 1e-3 of 1 (checked above)
            var = self.r_quat_var
            if cov_rad2 is not None:
                rm = self._r_meas[2]
                for a in range(3):
                    for b in range(3):
                        rm[a, b] = 0.5 * (cov_rad2[a][b] + cov_rad2[b][a])
                var = -1.0
            return self._update3(2, t_s, var, q0 * e, q1 * e, q2 * e, q3 * e, None)
        if frame not in ("inertial", "ned"):
            finite = False
        if not self._precheck(Meas.QUATERNION, t_s, finite):
            return False
        if self._acc_pending:
            self._flush()
        qi = self._q_meas_i
        e = 1.0 / math.sqrt(nq)  # |q| within 1e-3 of 1 (checked above)
        qi[0], qi[1], qi[2], qi[3] = q0 * e, q1 * e, q2 * e, q3 * e
        if frame == "ned":
            self._update_earth(t_s)
            rot = self.eo.ecef_to_gcrf
            if r_ecef_m is None:
                np.matmul(rot.T, self.r, out=self._r_ecef)
            else:
                self._r_ecef[:] = _floats3(r_ecef_m)  # NaN if malformed: rejected below
            lat, lon, _ = frames.ecef_to_geodetic_scalar(self._r_ecef[0], self._r_ecef[1],
                                                         self._r_ecef[2])
            if not math.isfinite(lat + lon):
                self._reject(Meas.QUATERNION, Reject.INVALID)
                return False
            frames.ned_to_ecef_matrix(lat, lon, out=self._ned)
            # A(ned <- eci) = C_ned->ecef^T R^T
            np.matmul(self._ned.T, rot.T, out=self._a_ned_eci)
            quat.from_dcm(self._a_ned_eci, out=self._q_ned_eci)
            quat.multiply(qi, self._q_ned_eci, out=qi)
        if self._st & _REINIT and self._reinit_take(2, qi, t_s):
            return True
        ia = self.index["att"].start
        use_b = self.active["b_q"]
        rm = self._r_meas[2]
        h = self._h[2] = self._h_kind[Meas.QUATERNION]
        if cov_rad2 is not None:
            for a in range(3):
                for b in range(3):
                    rm[a, b] = 0.5 * (cov_rad2[a][b] + cov_rad2[b][a])
        self._be.quaternion_model(self, qi, h, ia, use_b, rm, cov_rad2)
        return self._fuse(Meas.QUATERNION, 3, t_s)
