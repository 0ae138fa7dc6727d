"""Vector measurement model: a unit vector in the body frame against its inertial reference."""

from __future__ import annotations

import math

import numpy as np


from flight.math import quat
from flight.nav.mekf.layout import Meas, Reject
from flight.nav.mekf.checks import _float, _floats3


class VectorModel:
    """The vector methods of :class:`flight.nav.mekf.Mekf` (mixin; its state is set up by
    ``Mekf.__init__``)."""

    # ---- direct vector measurement

    def update_vector(self, t_s: float, u_body, u_ref_eci, sigma_rad: float,
                      ref_error_eci=None) -> bool:
        """Fuse a body-frame direction against an inertial reference (e.g. magnetometer).

        Model: ``u_body = A(q_true) u_ref + n``, ``n`` isotropic with
        ``sigma_rad`` per tangent axis. The measurement is projected on two unit
        vectors ``e1, e2`` orthogonal to the prediction ``h = A u_ref``, so the
        2-row innovation is ``E u_body`` and ``H = E [h x]`` on dalpha
        (``A_true u = A u + [(A u) x] dalpha``). Inputs are normalised here.

        With ``attitude_source = "vectors"`` and a ``b_q`` block (then a consider state,
        :mod:`flight.nav.mekf_config`), ``b_q`` is the direction sensors' common body-fixed
        misalignment: the measured direction is ``A(q(b_q)) A_true u``, so ``H_b_q = H_dalpha``,
        the same rotation the TRIAD quaternion carries (:meth:`update_quaternion`, ``H_b_q = I``
        at ``b_q = 0``).

        With the consider blocks of :data:`flight.nav.mekf_config.CONSIDER_BLOCK_NAMES` (the
        direction is the magnetometer's): ``H_phi_mag = H_dalpha`` (the magnetometer's own
        misalignment, as b_q above), ``H_phi_css = 0``, and, given ``ref_error_eci`` (3x3,
        the reference direction's change per nT of field-model error in NED,
        ``C_ned->eci / |B_model|``, :meth:`flight.nav.attitude_measurement.AttitudeMeasurement.field_error_map_gcrf`),
        ``H_db_field = E A(q) ref_error_eci``: the true field is the model plus
        ``db_field``, so the measured direction is ``A (u_ref + du_ref)`` and the component of
        ``du_ref`` along ``u_ref`` drops out of ``E A`` (``E A u_ref = E h = 0``); without it
        the column is zero.
        """
        if type(t_s) is not float:
            t_s = _float(t_s)
        sigma_rad = _float(sigma_rad)
        b0, b1, b2 = _floats3(u_body)
        r0, r1, r2 = _floats3(u_ref_eci)
        nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        ok = math.isfinite(nb + nr + sigma_rad) and sigma_rad > 0.0
        if not self._precheck(Meas.VECTOR, t_s, ok):
            return False
        if nb < 1e-12 or nr < 1e-12:
            self._reject(Meas.VECTOR, Reject.GEOMETRY)
            return False
        if self._acc_pending:
            self._flush()
        u0, u1, u2 = self._be.vector_model(self, b0, b1, b2, r0, r1, r2, nb, nr, sigma_rad)
        if self._h1_vec_bq is not None:  # the sensors' common misalignment b_q (consider)
            np.copyto(*self._h1_vec_bq)
        if self._dir_blocks:
            self._vector_consider_columns(ref_error_eci)
        if not self._vector_in_front(u0, u1, u2):
            return False
        return self._fuse(Meas.VECTOR, 2, t_s)

    def _vector_consider_columns(self, ref_error_eci) -> None:
        """The consider columns of the 2-row Jacobian (``vector_model`` zeroed the row)."""
        if self._h1_mag is not None:
            np.copyto(*self._h1_mag)
        if self._h1_field is not None and ref_error_eci is not None:
            self._decay_field_model()
            quat.to_dcm(self.q, out=self._a33)
            np.matmul(self._a33, ref_error_eci, out=self._am33)
            np.matmul(self._proj, self._am33, out=self._h2x3)
            np.copyto(self._h1_field, self._h2x3)

    def _decay_field_model(self) -> None:
        """Bring the field-model block's cross-covariances from ``_field_t`` to the filter
        time: ``P_xf <- exp(-dt/tau) P_xf``, ``P_ff`` kept at its stationary value.

        Exact, not an approximation of the per-step Gauss-Markov propagation
        ``f_k+1 = a f_k + w`` (Gelb 1974, table 3.4-1): nothing in the dynamics depends on
        ``f`` (it enters the measurements only), so the transition of the other states and
        every update act on ``P_xf`` linearly and commute with the scalar factor, which
        can therefore be applied at once before the first update that reads it; and
        ``P_ff = a^2 P_ff + (1 - a^2) sigma^2`` stays ``sigma^2`` (a consider block: no
        update changes it).
        """
        if self._p_field_rows is None:
            return
        dt = self.t_s - self._field_t
        self._field_t = self.t_s
        if not dt > 0.0:
            return
        if self._acc_pending:
            self._flush()
        a = math.exp(-dt / self.field_tau_s)
        self._p_field_rows *= a  # contiguous rows; the columns by symmetry (a strided
        np.copyto(self._p_field_cols, self._p_field_rows_t)  # in-place product buffers)
        np.copyto(self._p_field_block, self._field_block0)

    def _vector_in_front(self, u0: float, u1: float, u2: float) -> bool:
        """False (rejected GATE) when the measured unit vector is 90 deg or more from its
        prediction ``h``. The tangent-plane innovation ``E u`` is ``sin`` of the angle
        and cannot tell ``u`` from its mirror through the plane normal to ``h``: an
        antiparallel vector would give a zero innovation and be fused as a perfect
        match. ``h = e1 x e2`` (the basis rows of ``_proj``: ``e2 = h x e1``)."""
        (a0, a1, a2), (c0, c1, c2) = self._proj.tolist()
        h0, h1, h2 = a1 * c2 - a2 * c1, a2 * c0 - a0 * c2, a0 * c1 - a1 * c0
        if h0 * u0 + h1 * u1 + h2 * u2 > 0.0:
            return True
        self._reject(Meas.VECTOR, Reject.GATE)
        return False
