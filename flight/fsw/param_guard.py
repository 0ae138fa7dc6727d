"""Upset guard for the MEKF: parameter CRC, state invariants and a state seal.

A single-event upset flips a bit of RAM. What it hits decides how it can be
found:

* **Loaded parameters** (initial variances, process and measurement noise,
  gate thresholds, lever arm, time constants of :class:`flight.nav.mekf.Mekf`) are
  constant after construction, so a CRC-32 over them (:meth:`ParamGuard.check`)
  detects every single-bit (indeed every burst up to 32 bits) change;
  :meth:`ParamGuard.repair` copies them back from a reference filter built
  from the same configuration at initialisation (itself CRC-checked). A legitimate
  change (a MAVLink parameter) goes through :meth:`ParamGuard.apply_parameter`, which
  changes the filter and the reference together and takes both CRCs again.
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

Use by the application, each frame (``flight/app/app.py`` ``task_guard_check`` /
``task_guard_seal``; the fault campaign ``python -m hil faults --campaign seu`` drives it too)::

    bad = guard.verify() | guard.invariants() | guard.check()     # frame start
    if bad & Upset.PARAM_CRC: guard.repair()
    if bad & ~Upset.PARAM_CRC: request a filter re-initialisation (or restore the checkpoint)
    for each filter operation of the frame (propagate, GPS updates, attitude update):
        bad = guard.verify()        # entry: as the last operation's exit sealed it?
        ... the operation ...
        guard.seal()                # exit (also after every legitimate write: restart
                                    # requests, initialisation, restore)

A flip between two operations, in the rest of the frame or between frames thus breaks
the seal and is seen at the next operation or frame start; only a flip inside an
operation (after its entry check, before its exit seal) is sealed, and is left to the
invariants. The App does this (``_filter_enter`` / ``_filter_leave``).

The state seal, ~14 kB three times per 100 Hz frame, and the parameter CRC are CRC-32C
(Castagnoli, RFC 3720) wherever the extension is built (on the CPU's CRC instruction
where there is one, else the extension's slicing-by-8 table: the Pi's ARM cores): one :func:`flight.fsw._guard_core.crc32c_many` call over memoryviews of
the filter's arrays held since construction (the filter writes them in place), three
interleaved streams on the covariance (issue 25), and the scalars packed by
:func:`flight.fsw._guard_core.pack_scalars`; else (``ParamGuard(mk, compiled=False)``, the
reference) zlib's CRC-32 (ISO-HDLC polynomial, check value 0xCBF43926 for "123456789")
over the same bytes packed by ``struct``. Both detect every burst of up to 32 flipped
bits, and a seal is only ever compared with one computed by the same function in the
same process; tests/test_guard_core.py compares the two paths' decisions on random flips. The
covariance symmetry check is one compiled pass (:func:`flight.fsw._guard_core.covariance_symmetry`,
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

from flight.fsw.scalar_seal import ScalarSeal
from flight.nav import mekf_config
from flight.nav.mekf import Mekf

try:
    from flight.fsw import _guard_core as _core
except ImportError:  # extension not built: zlib and numpy (slower, same detections)
    _core = None

_seal_crc = _core.crc32c if _core is not None else zlib.crc32
"""CRC of the state seal: the extension's CRC-32C wherever it is built (on the CPU's
instruction where there is one, x86 SSE4.2; else its slicing-by-8 table, as on the Pi's
ARM cores: the compiled guard path must not depend on the instruction, or the flight
computer would run the allocating fallback), else zlib's CRC-32 (docstring)."""

__all__ = ["ParamGuard", "ScalarSeal", "restore_plausibility", "Upset", "PARAM_SCALARS", "FILTER_SCALARS",
           "FILTER_ARRAYS", "ASYMMETRY_TOL", "PLAUSIBLE_SIGMAS", "RATE_MAX_RAD_S"]

PARAM_SCALARS = ("dt_nominal_s", "max_gap_s", "max_latency_s", "q_accel", "q_gyro", "r_pos_var",
                 "r_vel_var", "r_quat_var", "q_gyro_bias", "q_accel_bias")
"""Float parameters of :class:`flight.nav.mekf.Mekf` under the CRC (with ``P0_diag``,
``lever_arm_body_m`` and the gate thresholds of every measurement kind)."""

FILTER_SCALARS = ("t_s", "_st", "_have_prev", "_rate_k", "_rate_n", "_rate_change_t",
                  "_rate_quiet", "_inv_check_t", "_pd_check_t", "_ggrad_t", "_sane_t", "_earth_t",
                  "_nrw_t", "_phi_h", "_acc_pending", "_imu_dirty", "_fast", "_last_m",
                  "_earth_slow", "_jd_tt0", "_jd_ut10", "_field_t")
"""Scalars of :class:`flight.nav.mekf.Mekf` that steer it between frames, under the scalar
seal (:class:`ScalarSeal`): the filter time (every gate and the IMU time check compare
with it), its epoch (the TT and UT1 Julian dates of t_s = 0: the Earth orientation), the
status word (re-initialisation, divergence), the rate-estimate state and the times of its
periodic checks. A flip of one is restored from the sealed copy."""

FILTER_ARRAYS = ("_rate_fast", "_rate_slow", "_att_corr", "_omega_prev", "_acc_eci", "_u7",
                 "_reinit_r", "_reinit_v", "_reinit_have", "_reinit_t")
"""Working arrays of the filter that carry over between frames, under the state seal: the
rate-estimate means, the previous gyro sample, the last corrected IMU sample ``_u7`` (its
rate ``_u7[3:6]`` is the GPS velocity's lever-arm term), and a restart in progress (the
held measurements, which of them are in, their times)."""

EPOCH_RANGE_TAI_J2000_S = (6.3e8, 3.156e9)
"""Plausible filter epochs (TAI seconds since J2000): about 2019-12-18 .. 2100-01-01."""
T_MAX_S = 6.3e8
"""Longest plausible filter time since its epoch (20 years)."""
P_MAX_PRIOR_RATIO = 1e6
"""A restored variance above this times its prior (1000 prior sigmas) is implausible (a
coast of hours grows the position variance by ~1e3)."""

G_MAX_M_S2 = 12.0
"""Largest gravitational acceleration at a plausible radius (mu / r^2 = 11.1 m/s^2 at the
6.0e6 m of R_RANGE_M), with margin: with the accelerometer's range it bounds a propagate's
motion (:meth:`ParamGuard.motion_plausible`)."""

RATE_MAX_RAD_S = 100.0
"""A rate-estimate mean beyond this (no MEMS gyro measures it: 5700 deg/s) is an upset."""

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
_PARAM_PATHS = tuple((n,) for n in PARAM_SCALARS)  # for _guard_core.pack_scalars
_PARAM_KINDS = b"d" * len(PARAM_SCALARS)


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
    SCALAR_SEAL = 1 << 7  # a sealed scalar changed between frames (restored from the seal)
    IMPLAUSIBLE_TIME = 1 << 8  # filter time or clock offset inconsistent with the executive clock
    IMPLAUSIBLE_SCALAR = 1 << 9  # the rate-estimate state out of its range
    IMPLAUSIBLE_MOTION = 1 << 10  # a propagate moved r or v more than any acceleration can


def _param_arrays(mk: Mekf) -> list[np.ndarray]:
    return [mk.P0_diag, mk.lever_arm_body_m] + [s.threshold for s in mk.stats]


def restore_plausibility(payload, mk: Mekf) -> tuple[str, str] | None:
    """Plausibility of a checkpoint payload for filter ``mk``'s configuration (boot).

    ``payload``: ``epoch_tai_j2000_s``, ``t_s``, ``r``, ``v``, ``q``, the sensor-error
    blocks and ``P`` (flight/app/app.py's layout). None when plausible, else ``(what,
    detail)``, ``what`` one of "epoch", "time", "state", "attitude", "covariance",
    "sensor_error". The same bounds as the running checks: epoch in
    ``EPOCH_RANGE_TAI_J2000_S``; ``0 <= t_s <= T_MAX_S``; ``|r|`` in ``R_RANGE_M``,
    ``|v| <= V_MAX_M_S``; ``| |q| - 1 | <= 1e-6``; P symmetric to ``ASYMMETRY_TOL``,
    positive definite (Cholesky), each variance at most ``P_MAX_PRIOR_RATIO`` times its
    prior; each sensor-error estimate within ``PLAUSIBLE_SIGMAS`` prior sigmas.
    Never raises for a payload of the right shapes (every value is finite: the
    checkpoint's own check)."""
    ep = float(payload["epoch_tai_j2000_s"])
    lo, hi = EPOCH_RANGE_TAI_J2000_S
    if not lo <= ep <= hi:
        return "epoch", f"epoch_tai_j2000_s = {ep:.6g} outside [{lo:.4g}, {hi:.4g}]"
    t = float(payload["t_s"])
    if not 0.0 <= t <= T_MAX_S or ep + t > hi:
        return "time", f"t_s = {t:.6g} s outside [0, {T_MAX_S:.3g}] (epoch {ep:.6g})"
    r, v, q = payload["r"], payload["v"], payload["q"]
    rn, vn, qn = (float(np.linalg.norm(r)), float(np.linalg.norm(v)),
                  float(np.linalg.norm(q)))
    if not R_RANGE_M[0] <= rn <= R_RANGE_M[1]:
        return "state", f"|r| = {rn:.6g} m outside [{R_RANGE_M[0]:.3g}, {R_RANGE_M[1]:.3g}]"
    if vn > V_MAX_M_S:
        return "state", f"|v| = {vn:.6g} m/s above {V_MAX_M_S:.3g}"
    if abs(qn - 1.0) > 1e-6:
        return "attitude", f"|q| = {qn:.9g}, not 1"
    p = np.asarray(payload["P"], dtype=float)
    d = np.diag(p)
    if p.shape != (mk.n, mk.n):
        return "covariance", f"P has shape {p.shape}, the filter {mk.n} x {mk.n}"
    if not np.all(d > 0.0):
        return "covariance", f"P has a variance <= 0 (at {int(np.argmin(d))})"
    sd = np.sqrt(d)
    asym = np.abs(p - p.T) - ASYMMETRY_TOL * np.outer(sd, sd)
    if np.any(asym > 0.0):
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        return "covariance", f"P not symmetric at ({i}, {j})"
    prior = np.where(mk.P0_diag > 0.0, mk.P0_diag, np.inf)
    if np.any(d > P_MAX_PRIOR_RATIO * prior):
        i = int(np.argmax(d / prior))
        return "covariance", f"P[{i},{i}] = {d[i]:.6g}, above {P_MAX_PRIOR_RATIO:g} x prior"
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return "covariance", "P not positive definite (Cholesky failed)"
    for b, sl in mk.index.items():
        if b in ("r", "v", "att") or b not in payload:
            continue
        x = np.abs(np.asarray(payload[b], dtype=float))
        lim = PLAUSIBLE_SIGMAS * np.sqrt(mk.P0_diag[sl])
        lim = np.where(lim > 0.0, lim, np.inf)
        if np.any(x > lim):
            k = int(np.argmax(x / lim))
            return "sensor_error", (f"{b}[{k}] = {float(payload[b][k]):.6g}, beyond "
                                    f"{PLAUSIBLE_SIGMAS:g} prior sigmas")
    return None


class ParamGuard:
    """CRC of ``mk``'s loaded parameters and seal of its state (module docstring)."""

    def __init__(self, mk: Mekf, *, compiled: bool = True) -> None:
        self.mk = mk
        self._scal = bytearray(_SCALARS.size)
        # the compiled path (one call per CRC over every buffer, the scalars packed in C)
        # wherever the extension is built (with or without the CRC-32C instruction); else zlib
        # and struct, the reference (the same detections: tests/test_guard_core.py)
        self._compiled = bool(compiled and _core is not None and _seal_crc is _core.crc32c)
        # the buffers under the state seal, in the order of the chained CRC: the filter
        # binds them once at its construction (its writes are in place); held as
        # memoryviews, whose buffer export costs ~10x less than an ndarray's per call
        self._state_bufs = tuple(memoryview(a) for a in (mk._xs, mk.q, mk.P) + tuple(
            getattr(mk, a) for a in FILTER_ARRAYS if hasattr(mk, a)))
        self._param_bufs_mk = self._param_bufs(mk)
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
        self._rate_max = RATE_MAX_RAD_S
        self._rate_n_max = 2.0 * max(mk.rate_memory_s / mk.dt_nominal_s, 1.0) + 1.0
        self._xabs = np.zeros(n)
        self._xs_rv = mk._xs[0:6]  # view: r, v
        self._rv0 = np.zeros(6)
        self._t0 = 0.0
        self._q_mv, self._rv_mv, self._rv0_mv = (memoryview(mk.q), memoryview(self._xs_rv),
                                                 memoryview(self._rv0))
        # largest inertial acceleration: the accelerometer's plausible range plus gravity
        self._a_max = float(np.sqrt(mk._max_f2)) + G_MAX_M_S2
        self._xgt = np.zeros(n, dtype=bool)
        self._seal = 0
        self._sealed = False
        self._arrays = tuple(getattr(mk, a) for a in FILTER_ARRAYS if hasattr(mk, a))
        self.scalars = ScalarSeal(mk, [a for a in FILTER_SCALARS if hasattr(mk, a)],
                                  compiled=self._compiled)
        self.scalar_unrepaired = False  # the last SCALAR_SEAL could not be undone
        self.detections = {f.name: 0 for f in Upset if f != Upset.OK}
        self.repairs = 0

    def _param_bufs(self, mk: Mekf) -> tuple:
        """The parameter CRC's buffers: the packed scalars, then the order of
        _param_arrays; bound at construction like the state's."""
        return tuple(memoryview(b) for b in (self._scal, mk.P0_diag, mk.lever_arm_body_m)
                     + tuple(s.threshold for s in mk.stats))

    def _param_crc(self, mk: Mekf) -> int:
        # every frame: the scalars packed in one call, the arrays read where they are
        # (no per-call list; the order of PARAM_SCALARS and _param_arrays)
        s = self._scal
        if self._compiled:  # the same bytes packed in C, one CRC-32C call over everything
            _core.pack_scalars(mk, _PARAM_PATHS, _PARAM_KINDS, s)
            return _core.crc32c_many(self._param_bufs_mk if mk is self.mk
                                     else self._param_bufs(mk))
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

    def apply_parameter(self, key: str, value: float, source: str = "PARAM_SET") -> None:
        """A legitimate change of the tunable ``key`` (:data:`flight.nav.mekf_config.TUNABLES`,
        dotted) to ``value``, in its config unit: validated as the config is
        (:func:`flight.nav.mekf_config.with_value`, ConfigError naming ``source`` and the
        key), then applied to the filter AND to the reference (:meth:`Mekf.retune`: the
        compiled propagate and updates read the new values from the next call), and the
        CRC of both taken again, so the next :meth:`check` sees no upset and a later flip
        is repaired to the NEW value. Refused (ValueError, nothing changed) while a
        parameter upset is pending: taking the CRC then would make a flipped value golden
        (the frame start repairs it first). Call it inside the filter-operation discipline
        (the App: ``_filter_enter`` / ``_filter_leave``). Ground-command path: allocates."""
        mk, ref = self.mk, self._ref
        if self._param_crc(mk) != self.crc or self._param_crc(ref) != self._ref_crc:
            raise ValueError("a parameter upset is pending repair; try again")
        cfg = mekf_config.with_value(mk.config, key, value, source)
        ref.retune(cfg)  # both filters hold equal configs: neither retune can refuse alone
        mk.retune(cfg)
        self.crc = self._param_crc(mk)
        self._ref_crc = self._param_crc(ref)
        if self._ref_crc != self.crc:  # (as at construction: a defect, not an upset)
            raise ValueError("apply_parameter: filter and reference parameters differ")

    def _state_crc(self) -> int:
        mk = self.mk
        p = mk.covariance  # (flushes a pending accumulated transition first)
        if self._compiled:  # one call over the bound buffers
            return _core.crc32c_many(self._state_bufs)
        crc = _seal_crc
        c = crc(p, crc(mk.q, crc(mk._xs)))
        for a in self._arrays:
            c = crc(a, c)
        return c

    def seal(self) -> None:
        """Record the CRC of the state, covariance and working arrays, and the sealed copy
        of the filter's steering scalars (end of the frame's filter work)."""
        self._seal = self._state_crc()
        self.scalars.seal()
        self._sealed = True

    def verify(self) -> int:
        """``Upset.STATE_SEAL`` if state, covariance or a working array changed since
        :meth:`seal`; ``Upset.SCALAR_SEAL`` if a steering scalar did (restored from the
        sealed copy when that is intact; ``scalar_unrepaired`` says when it was not)."""
        if not self._sealed:
            return 0
        if self._compiled:  # _state_crc inlined (the cyclic path: one Python frame less)
            self.mk.covariance  # noqa: B018 (flushes a pending accumulated transition)
            crc = _core.crc32c_many(self._state_bufs)
        else:
            crc = self._state_crc()
        bad = int(Upset.STATE_SEAL) if crc != self._seal else 0
        sv = self.scalars.verify()
        if sv:
            bad |= Upset.SCALAR_SEAL
            self.scalar_unrepaired = sv == 3
        return self._count(bad)

    def unit_quaternion(self) -> int:
        """``Upset.NON_UNIT_Q`` when | |q|^2 - 1 | > 1e-6 (every filter operation leaves q
        normalised): at each operation's entry, so a quaternion element flipped inside
        the previous operation (after its work, before its exit seal, where the seal
        cannot see it) is caught before the next operation renormalises it into a wrong
        attitude. Four multiplications, no allocation."""
        if self._compiled:  # the same sum and test in one call
            if _core.unit_norm(self._q_mv, 1e-6):
                return 0
            return self._count(int(Upset.NON_UNIT_Q))
        q = self.mk.q
        q0, q1, q2, q3 = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        if abs(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3 - 1.0) <= 1e-6:
            return 0
        return self._count(int(Upset.NON_UNIT_Q))

    def motion_begin(self) -> None:
        """Before a propagate: the position, velocity and time it starts from (copied into
        preallocated scratch)."""
        self._rv0_mv[:] = self._rv_mv  # (np.copyto, without its ~3k instructions)
        self._t0 = self.mk.t_s

    def motion_plausible(self) -> int:
        """After a propagate (call only when it propagated): ``Upset.IMPLAUSIBLE_MOTION``
        unless ``|v1 - v0| <= 2 a dt`` and ``|r1 - r0 - v0 dt| <= a dt^2`` (+ 1e-6), with
        ``a`` the accelerometer's plausible range plus G_MAX_M_S2 and ``dt`` the filter time
        the propagate advanced: in an inertial frame ``dv = integral of (gravity + A^T f)``
        and ``dr - v0 dt = integral of dv``, so any integrator stays inside twice the
        kinematic bound. A position, velocity element flipped inside the propagate (after
        its work, before its exit seal, where the seal cannot see it) moves them by far
        more (a mantissa bit 34 of r is 16 m, a velocity sign flip 15 km/s; the bounds at
        10 ms are ~2e-2 m and ~4 m/s). Floats only, no lasting allocation."""
        mk = self.mk
        dt = mk.t_s - self._t0
        if not dt > 0.0:
            return 0
        if self._compiled:  # the same bounds, each rounding as below, in one call
            if _core.motion_ok(self._rv0_mv, self._rv_mv, dt, self._a_max):
                return 0
            return self._count(int(Upset.IMPLAUSIBLE_MOTION))
        r0, r1, r2, v0, v1, v2 = self._rv0.tolist()
        x0, x1, x2, u0, u1, u2 = self._xs_rv.tolist()
        a = self._a_max
        lv = 2.0 * a * dt + 1e-6
        lr = a * dt * dt + 1e-6
        d0, d1, d2 = u0 - v0, u1 - v1, u2 - v2
        e0, e1, e2 = x0 - r0 - v0 * dt, x1 - r1 - v1 * dt, x2 - r2 - v2 * dt
        if d0 * d0 + d1 * d1 + d2 * d2 <= lv * lv and e0 * e0 + e1 * e1 + e2 * e2 <= lr * lr:
            return 0
        return self._count(int(Upset.IMPLAUSIBLE_MOTION))

    def restart_rate_estimate(self) -> None:
        """Restart the rate estimate at the next IMU sample (its start branch resets the
        sample counts, the change time, the quiet flag and both means)."""
        self.mk._rate_k = 0.0
        self.mk._rate_quiet = 0.0

    def time_plausible(self, t_copy_s: float, t_expect_s: float, behind_s: float,
                       ahead_s: float) -> int:
        """``Upset.IMPLAUSIBLE_TIME`` unless the filter time equals the caller's own copy
        ``t_copy_s`` of it (the time of the last sample it propagated) and lies within
        ``[t_expect_s - behind_s, t_expect_s + ahead_s]`` (the executive clock: now + the
        sensor-to-filter offset); ``Upset.IMPLAUSIBLE_SCALAR`` when a rate-estimate count
        or time is out of range (negative or non-finite sample counts, a count above twice
        its memory, a change time after the filter time, a quiet flag other than 0/1; the
        means are judged by :meth:`rate_plausible`). Every frame: float comparisons only,
        no allocation."""
        mk = self.mk
        t = mk.t_s
        bad = 0
        if t != t_copy_s or not (t_expect_s - behind_s <= t <= t_expect_s + ahead_s):
            bad = int(Upset.IMPLAUSIBLE_TIME)
        q = mk._rate_quiet
        if not (0.0 <= mk._rate_k < 1e15 and 0.0 <= mk._rate_n <= self._rate_n_max
                and (q == 0.0 or q == 1.0) and mk._rate_change_t <= t + 1.0):
            bad |= Upset.IMPLAUSIBLE_SCALAR
        return self._count(bad) if bad else 0

    def rate_plausible(self) -> int:
        """``Upset.IMPLAUSIBLE_SCALAR`` when a rate-estimate mean lies beyond
        RATE_MAX_RAD_S (no MEMS gyro measures it); with the invariants (no lasting
        allocation)."""
        mk = self.mk
        f0, f1, f2 = mk._rate_fast
        s0, s1, s2 = mk._rate_slow
        m = self._rate_max
        if not (-m <= f0 <= m and -m <= f1 <= m and -m <= f2 <= m
                and -m <= s0 <= m and -m <= s1 <= m and -m <= s2 <= m):
            return self._count(int(Upset.IMPLAUSIBLE_SCALAR))
        return 0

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
        nonfinite = not (float(sd.sum()) < float("inf"))
        if not nonfinite and not (ds == ds and ds != float("inf")):
            # a non-finite |P - P^T|, or a sum of finite asymmetries that overflowed: the
            # latter is an asymmetry (the compiled check's label, element by element)
            nonfinite = not np.isfinite(d, out=self._gt).all()
        if nonfinite:
            bad |= Upset.NON_FINITE
        elif np.greater(d, lim, out=self._gt).any():
            bad |= Upset.ASYMMETRIC
        elif not mk._cholesky_ok():
            bad |= Upset.NOT_PD
        return self._count(int(bad))
