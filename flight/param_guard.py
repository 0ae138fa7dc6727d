"""Upset guard for the MEKF: parameter CRC, state invariants and a state seal.

A single-event upset flips a bit of RAM. What it hits decides how it can be
found:

* **Loaded parameters** (initial variances, process and measurement noise,
  gate thresholds, lever arm, time constants of :class:`flight.mekf.Mekf`) are
  constant after construction, so a CRC-32 over them (:meth:`ParamGuard.check`)
  detects every single-bit (indeed every burst up to 32 bits) change;
  :meth:`ParamGuard.repair` copies them back from a reference filter built
  from the same configuration at initialisation (itself CRC-checked).
* **State and covariance** change every step, so a CRC only protects them *at
  rest*: :meth:`ParamGuard.seal` after the frame's filter work, :meth:`ParamGuard.verify`
  before the next; a mismatch means the memory changed between frames.
  Invariants (:meth:`ParamGuard.invariants`) catch what breaks physics
  whenever it happens: non-finite values, a quaternion off the unit sphere,
  an asymmetric covariance (``|P_ij - P_ji| > 1e-9 sqrt(P_ii P_jj)``: the
  filter's updates leave rounding-level asymmetry of ~1e-16 relative between
  its periodic symmetrisations, which would otherwise average a flipped element
  in unseen), a covariance that is not positive definite (Cholesky), and an
  implausible state (``|r|`` outside 6.0e6..1e8 m, ``|v|`` above 2e4 m/s, a
  sensor-error estimate beyond ``PLAUSIBLE_SIGMAS`` prior sigmas): an
  exponent flip of a position or bias keeps every other invariant.

Use by the application, each frame (``flight/app.py`` ``task_guard_check`` /
``task_guard_seal``; the fault campaign ``python -m hil faults --campaign seu`` drives it too)::

    bad = guard.verify() | guard.invariants() | guard.check()
    if bad & Upset.PARAM_CRC: guard.repair()
    if bad & ~Upset.PARAM_CRC: request a filter re-initialisation (or restore the checkpoint)
    ... filter work of the frame ...
    guard.seal()

The parameter CRC is zlib's CRC-32 (ISO-HDLC polynomial, check value 0xCBF43926
for "123456789"). The state seal, ~14 kB twice per 100 Hz frame, is CRC-32C
(Castagnoli, RFC 3720) on the CPU's CRC instruction
(:func:`flight._guard_core.crc32c`, ~1.9 us instead of zlib's ~6.8 us on this
machine) where the extension is built and the CPU has it, else zlib's CRC-32:
both detect every burst of up to 32 flipped bits, and a seal is only ever
compared with one computed by the same function in the same process. The
covariance symmetry check is one compiled pass (:func:`flight._guard_core.covariance_symmetry`,
~1.5 us) with the numpy formulation it replaces as the fallback.
Cyclic calls allocate nothing but the small integers they return (preallocated
scratch; tested with ``tests/alloc.py``).
"""

from __future__ import annotations

import struct
import zlib
from enum import IntFlag
from operator import attrgetter

import numpy as np

from flight.mekf import Mekf

try:
    from flight import _guard_core as _core
except ImportError:  # extension not built: zlib and numpy (slower, same detections)
    _core = None

_seal_crc = _core.crc32c if _core is not None and _core.hardware() else zlib.crc32
"""CRC of the state seal: CRC-32C on the CPU instruction, else zlib's CRC-32 (docstring)."""

__all__ = ["ParamGuard", "Upset", "PARAM_SCALARS", "ASYMMETRY_TOL",
           "PLAUSIBLE_SIGMAS"]

PARAM_SCALARS = ("dt_nominal_s", "max_gap_s", "max_latency_s", "q_accel", "q_gyro", "r_pos_var",
                 "r_vel_var", "r_quat_var")
"""Float parameters of :class:`flight.mekf.Mekf` under the CRC (with ``P0_diag``,
``lever_arm_body_m`` and the gate thresholds of every measurement kind)."""

PLAUSIBLE_SIGMAS = 10.0
"""A sensor-error estimate beyond this many prior (P0) sigmas is taken as an upset."""
R_RANGE_M = (6.0e6, 1.0e8)
V_MAX_M_S = 2.0e4
ASYMMETRY_TOL = 1e-9
"""Relative asymmetry of P taken as an upset (rounding leaves ~1e-16)."""


_SCALARS = struct.Struct(f"={len(PARAM_SCALARS)}d")
"""The bytes the CRC covers for PARAM_SCALARS: native-order float64, those of a numpy
float64 array of them (the CRC values are unchanged from when they were copied into one)."""
_GET_SCALARS = attrgetter(*PARAM_SCALARS)


class Upset(IntFlag):
    """What :class:`ParamGuard` found (0: nothing)."""

    OK = 0
    PARAM_CRC = 1 << 0  # loaded parameters changed
    STATE_SEAL = 1 << 1  # state / covariance changed between seal() and verify()
    NON_FINITE = 1 << 2
    NON_UNIT_Q = 1 << 3  # | |q|^2 - 1 | > 1e-6
    ASYMMETRIC = 1 << 4  # |P_ij - P_ji| > ASYMMETRY_TOL sqrt(P_ii P_jj)
    NOT_PD = 1 << 5  # Cholesky of P failed
    IMPLAUSIBLE = 1 << 6  # |r|, |v| or a sensor-error estimate out of its physical range


def _param_arrays(mk: Mekf) -> list[np.ndarray]:
    return [mk.P0_diag, mk.lever_arm_body_m] + [s.threshold for s in mk.stats]


class ParamGuard:
    """CRC of ``mk``'s loaded parameters and seal of its state (module docstring)."""

    def __init__(self, mk: Mekf) -> None:
        self.mk = mk
        self._scal = bytearray(_SCALARS.size)
        self._ref = Mekf(mk.config)  # golden parameters, from the same configuration
        self.crc = self._param_crc(mk)
        self._ref_crc = self._param_crc(self._ref)
        if self._ref_crc != self.crc:
            raise ValueError("ParamGuard: filter parameters differ from its configuration's")
        n = mk.n
        self._d = np.zeros((n, n))
        self._lim = np.zeros((n, n))
        self._sd = np.zeros(n)
        self._sd_col = self._sd[:, None]
        self._sd_row = self._sd[None, :]
        self._p_diag = np.einsum("ii->i", mk.covariance)  # view of diag(P)
        self._gt = np.zeros((n, n), dtype=bool)
        lim = PLAUSIBLE_SIGMAS * np.sqrt(mk.P0_diag)
        lim[lim == 0.0] = np.inf
        lim[:9] = np.inf  # r, v by norm; the attitude slot is scratch
        self._xlim = lim
        self._xabs = np.zeros(n)
        self._xgt = np.zeros(n, dtype=bool)
        self._seal = 0
        self._sealed = False
        self.detections = {f.name: 0 for f in Upset if f != Upset.OK}
        self.repairs = 0

    def _param_crc(self, mk: Mekf) -> int:
        # every frame: the scalars packed in one call, the arrays read where they are
        # (no per-call list; the order of PARAM_SCALARS and _param_arrays)
        s = self._scal
        _SCALARS.pack_into(s, 0, *_GET_SCALARS(mk))
        c = zlib.crc32(s)
        c = zlib.crc32(mk.P0_diag.data, c)
        c = zlib.crc32(mk.lever_arm_body_m.data, c)
        for st in mk.stats:
            c = zlib.crc32(st.threshold.data, c)
        return c

    def _count(self, bad: int) -> int:
        if bad:
            for f in Upset:
                if f and bad & f:
                    self.detections[f.name] += 1
        return bad

    def check(self) -> int:
        """``Upset.PARAM_CRC`` if the loaded parameters changed since construction, else 0."""
        return self._count(int(Upset.PARAM_CRC) if self._param_crc(self.mk) != self.crc else 0)

    def repair(self) -> bool:
        """Copy the parameters back from the reference; False if the reference is upset too."""
        if self._param_crc(self._ref) != self._ref_crc:
            return False
        mk, ref = self.mk, self._ref
        for name in PARAM_SCALARS:
            setattr(mk, name, getattr(ref, name))
        for dst, src in zip(_param_arrays(mk), _param_arrays(ref), strict=True):
            np.copyto(dst, src)
        self.repairs += 1
        return self._param_crc(mk) == self.crc

    def _state_crc(self) -> int:
        mk = self.mk
        crc = _seal_crc
        return crc(mk.covariance, crc(mk.q, crc(mk._xs)))

    def seal(self) -> None:
        """Record the CRC of the state and covariance (end of the frame's filter work)."""
        self._seal = self._state_crc()
        self._sealed = True

    def verify(self) -> int:
        """``Upset.STATE_SEAL`` if state or covariance changed since :meth:`seal`."""
        if not self._sealed:
            return 0
        return self._count(int(Upset.STATE_SEAL) if self._state_crc() != self._seal else 0)

    def invariants(self) -> int:
        """Finite state and P, unit quaternion, P symmetric (to ASYMMETRY_TOL) and positive definite."""
        mk = self.mk
        bad = 0
        q = mk.q
        nq = float(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        p = mk.covariance
        xs_sum = float(mk._xs.sum())
        if not (nq == nq and xs_sum == xs_sum and abs(xs_sum) != float("inf")):
            bad |= Upset.NON_FINITE
        else:
            if abs(nq - 1.0) > 1e-6:
                bad |= Upset.NON_UNIT_Q
            r0, r1, r2, v0, v1, v2 = mk._xs[0:6].tolist()
            rn2 = r0 * r0 + r1 * r1 + r2 * r2
            lo, hi = R_RANGE_M
            np.abs(mk._xs, out=self._xabs)
            if (not lo * lo <= rn2 <= hi * hi or v0 * v0 + v1 * v1 + v2 * v2 > V_MAX_M_S ** 2
                    or np.greater(self._xabs, self._xlim, out=self._xgt).any()):
                bad |= Upset.IMPLAUSIBLE
        if _core is not None:  # the numpy formulation below in one pass
            sym = _core.covariance_symmetry(p, ASYMMETRY_TOL)
            if sym == 1:
                bad |= Upset.NON_FINITE
            elif sym == 2:
                bad |= Upset.ASYMMETRIC
            elif not mk._cholesky_ok():
                bad |= Upset.NOT_PD
            return self._count(int(bad))
        d, lim, sd = self._d, self._lim, self._sd
        # (a ufunc reading a transposed view, and ufunc.outer, allocate a whole
        # n x n buffer: copy the transpose first, form the outer product by matmul)
        np.copyto(d, p.T)
        np.subtract(p, d, out=d)
        np.abs(d, out=d)
        ds = float(d.sum())
        np.abs(self._p_diag, out=sd)
        np.sqrt(sd, out=sd)
        np.matmul(self._sd_col, self._sd_row, out=lim)
        np.multiply(lim, ASYMMETRY_TOL, out=lim)
        if not (ds == ds and ds != float("inf")) or not (float(sd.sum()) < float("inf")):
            bad |= Upset.NON_FINITE
        elif np.greater(d, lim, out=self._gt).any():
            bad |= Upset.ASYMMETRIC
        elif not mk._cholesky_ok():
            bad |= Upset.NOT_PD
        return self._count(int(bad))
