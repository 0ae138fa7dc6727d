"""Reduced-order MEKF on flat ``array('d')`` buffers (numpy-free; CPython and MicroPython).

The same filter as :class:`flight.nav.mekf.Mekf` (docs/mekf.md) restricted to the
error-state blocks that a microcontroller can afford, written with ``math``
and preallocated flat arrays only, so that one source file runs on CPython
and on MicroPython (docs/micropython.md). Error state, in the order of
:data:`flight.nav.mekf_config.BLOCK_NAMES`::

    dr(3) dv(3) dalpha(3) | b_q(3) b_p(3) b_v(3) b_a(3) b_g(3)     (a configured subset)

``q_true = [dalpha/2; 1] (x) q`` (JPL, scalar last, error on the left, body
frame; :mod:`flight.math.quat`). The blocks are the config's ``[filter]
blocks``; the board flies issue 22's recommended reduced filter,
``flight/data/mekf_reduced_paper.toml`` (21 states: r, v, attitude, ``b_q``,
``b_p``, ``b_v``, ``b_g``; ``b_a``, ``s_g`` and ``gamma_g`` absorbed as added
white noise, ``omitted = "process_noise"``), through its generated copy
:mod:`flight.core.mekf_reduced_paper`. Consider blocks (Schmidt-Kalman:
zero gain, covariance kept) are supported as in ``Mekf``. The scale-factor and
misalignment blocks (``s_a``, ``gamma_a``, ``s_g``, ``gamma_g``) cannot be
estimated here: they are held at zero, so the IMU correction is ``K = I``.

The models are those of :class:`flight.nav.mekf.Mekf`, term by term:

* strapdown per IMU sample: trapezoidal rotation increment, attitude
  ``q+ = normalize(exp(theta) (x) q-)``, specific force at mid-step,
  zonal gravity (``gravity_degree``) at ``r-``, constant acceleration over the
  step; a gap beyond 1.5 nominal steps bridged in nominal substeps;
* error dynamics (Trawny and Roumeliotis 2005 eq. 156; docs/mekf.md):
  ``Phi_top`` (9 x n) with the gravity gradient refreshed at 1 Hz, the
  attitude block ``A(dq)``, the second-order gyro terms, Van Loan process
  noise; ``specific_force_linearisation`` ("measured" | "free_fall") and
  ``rate_linearisation_tau_s`` (the same rate estimator) choose the
  linearisation point exactly as there;
* GPS position and velocity (ECEF, with the measurement-time carry-back
  ``r - v lag + a lag^2/2``), the derived quaternion (paper eq. 2 with the
  ``b_q`` bias Jacobian and ``R = J R J^T``);
* chi-square gates from :mod:`flight.core.chi2`, the Joseph form at O(n^2 m)
  (``P += [S K^T - C^T; -K^T]^T [K^T; C^T]``), the attitude reset (paper
  eq. 1) with ``attitude_covariance_reset`` "jacobian" or "identity";
* P symmetrised and proven positive definite by a Cholesky factorisation
  before the first gain of every step that has a measurement, symmetrised at
  10 Hz and proven once per second while propagating.

What it leaves to the application: the Earth orientation (the caller passes
the ECEF-to-GCRF rotation ``rot`` with each GPS measurement and at
:meth:`initialize`; its third column is the pole for gravity), the GPS lever
arm (zero), the horizontal-only velocity, the NED-frame quaternion and the
vector update, the accumulated covariance mode, and the re-initialisation:
on divergence the status gets :data:`DIVERGED` (on a time jump
:data:`TIME_JUMP`) and :data:`NOT_INITIALIZED`, everything is refused, and the
application calls :meth:`initialize` again from its next GPS fix and attitude,
as ``deploy/micropython/main.py`` does (the bias estimates restart from zero;
``Mekf`` keeps the plausible ones). docs/micropython.md lists each difference.

Allocation: every buffer is built in ``__init__``; the cyclic methods write
into them and build no lists, dicts or tuples of their own beyond the small
float tuples returned by :mod:`flight.core.kernels`. Under MicroPython each
float result is itself a 16-byte heap object, so the cycle leaves transient
garbage (measured by ``gc.mem_free()`` in tests/micropython/suite.py and
bench/micropython.py) but retains nothing.

Size: one class on preallocated flat buffers, kept in one module on purpose: on a
MicroPython board every module costs a module object, its globals dict and import time
from flash, and the filter is imported as a unit.
"""

import math
from array import array

from flight.core.chi2 import gate_threshold
from flight.core import kernels as kern
from flight.core.gravity import accel_into, gradient_flat_into

SUPPORTED_BLOCKS = ("b_q", "b_p", "b_v", "b_a", "b_g")
"""Optional blocks this filter can estimate, in state order."""


OMEGA_EARTH_RAD_S = 7.292115e-5
"""WGS-84 nominal mean angular velocity of the Earth (NIMA TR8350.2, 3rd ed.)."""

# status bits: the same values as flight.nav.mekf.MekfStatus
NOT_INITIALIZED = 1 << 0
IMU_INVALID = 1 << 1
TIME_BACKWARDS = 1 << 2
TIME_JUMP = 1 << 3
COASTED = 1 << 4
POS_REJECTED = 1 << 5
VEL_REJECTED = 1 << 6
QUAT_REJECTED = 1 << 7
DIVERGED = 1 << 10
_STEP_FLAGS = IMU_INVALID | TIME_BACKWARDS | COASTED | TIME_JUMP
_MEAS_BIT = (POS_REJECTED, VEL_REJECTED, QUAT_REJECTED)

# measurement kinds (flight.nav.mekf.Meas) and rejection reasons (flight.nav.mekf.Reject)
POSITION, VELOCITY, QUATERNION = 0, 1, 2
ACCEPTED, GATE, INVALID, STALE, FUTURE, NOT_INIT = 0, 1, 2, 3, 4, 5

_GRADIENT_INTERVAL_S = 1.0  # gravity gradient enters Phi as G h ~ 1e-8: refresh at 1 Hz
_PD_CHECK_INTERVAL_S = 1.0  # Cholesky proof while propagating
_INVARIANT_INTERVAL_S = 0.1  # finiteness, unit q, symmetrisation

# slots of ScalarMekf._sc: rate estimator sample counts (fast, slow), time of the last rate
# change, of the last gravity gradient, the step length of Phi and Q, times of the last
# invariant check, Cholesky proof and pre-gain check
_RATE_K, _RATE_N, _RATE_CHANGE_T, _GGRAD_T, _PHI_H, _INV_CHECK_T, _PD_CHECK_T, _SANE_T = range(8)


def _sigma(section, key):
    return float(section[key])


_KEYS = {
    # every key of flight/nav/mekf_config.py's SCHEMA this filter reads, or knows it may
    # leave to others: the epoch (the caller's Earth rotation), the CPython backend
    # choice (kernels), the vector gate and the priors of the unsupported blocks (no
    # such update or state here); the conditional ones are checked below
    "epoch": ("utc", "dut1_s"),
    "filter": ("blocks", "imu_rate_hz", "covariance_mode", "gravity_degree",
               "lever_arm_body_m", "max_gap_s", "max_latency_s", "max_rate_rad_s",
               "max_specific_force_m_s2", "specific_force_linearisation",
               "rate_linearisation_tau_s", "rate_quiet_s", "rate_memory_s",
               "rate_change_sigma", "attitude_covariance_reset", "consider", "omitted",
               "omitted_accel_noise_m_s2_per_sqrt_hz", "omitted_gyro_noise_rad_s_per_sqrt_hz",
               "attitude_source", "eclipse_attitude", "field_model_tau_s", "kernels",
               "max_consecutive_rejections"),
    "gate": ("gps_position_sigma", "gps_velocity_sigma", "quaternion_sigma", "vector_sigma"),
    "initial_sigma": ("position_m", "velocity_m_s", "attitude_rad", "b_q_rad", "b_p_m",
                      "b_v_m_s", "b_a_m_s2", "s_a", "accel_misalignment_rad",
                      "accel_nonorthogonality_rad", "b_g_rad_s", "s_g",
                      "gyro_misalignment_rad", "gyro_nonorthogonality_rad",
                      "mag_misalignment_rad", "sun_misalignment_rad", "field_model_ned_nt"),
    "measurement_sigma": ("gps_position_m", "gps_velocity_m_s", "quaternion_rad"),
    "process_noise": ("accel_m_s2_per_sqrt_hz", "gyro_rad_s_per_sqrt_hz",
                      "gyro_bias_rad_s2_per_sqrt_hz", "accel_bias_m_s3_per_sqrt_hz"),
}
"""Config keys known to :class:`ScalarMekf`; any other key is refused, naming it."""


def _refuse(key, why):
    raise ValueError("ScalarMekf: " + key + ": " + why)


def _refuse_unsupported(config):
    """ValueError naming the first key whose setting this filter cannot honour.

    Unknown sections and keys (a typo on a board's literal config would otherwise be
    silently unused), blocks other than :data:`SUPPORTED_BLOCKS`, consider blocks not
    estimated, the accumulated covariance mode, a lever arm, the two bias random
    walks, an attitude measurement other than the derived quaternion in eclipse, and
    added noise that ``omitted`` would leave unused.
    """
    for section in config:
        known = _KEYS.get(section)
        if known is None:
            _refuse(section, "unknown config section")
        for key in config[section]:
            if key not in known:
                _refuse(section + "." + key, "unknown config key")
    fc = config["filter"]
    pn = config["process_noise"]
    if "blocks" not in fc:
        _refuse("filter.blocks", "required (the estimated blocks beyond r, v, attitude)")
    blocks = fc["blocks"]
    for b in blocks:
        if b not in SUPPORTED_BLOCKS:
            _refuse("filter.blocks", "block " + repr(b) + " is not in this filter (choose "
                    "from " + ", ".join(SUPPORTED_BLOCKS) + ")")
    for b in fc.get("consider", ()):
        if b not in blocks:
            _refuse("filter.consider", "consider block " + repr(b) + " is not in filter.blocks")
    if fc.get("covariance_mode", "per_sample") != "per_sample":
        _refuse("filter.covariance_mode", "only 'per_sample' is implemented")
    lever = fc.get("lever_arm_body_m", (0.0, 0.0, 0.0))
    if lever[0] != 0.0 or lever[1] != 0.0 or lever[2] != 0.0:
        _refuse("filter.lever_arm_body_m", "the GPS lever arm is not in this filter: must be zero")
    if fc.get("eclipse_attitude", "none") != "none":
        _refuse("filter.eclipse_attitude", "the magnetometer vector update is not in this "
                "filter: must be 'none'")
    if fc.get("attitude_source", "biased_quaternion") == "vectors" and "b_q" in blocks:
        _refuse("filter.blocks", "b_q with filter.attitude_source = 'vectors' (the "
                "direction sensors' misalignment as a consider state, issue 20) is not in "
                "this filter: vector-built attitudes take no b_q here")
    omitted = fc.get("omitted", "ignore")
    if omitted not in ("ignore", "process_noise"):
        _refuse("filter.omitted", "must be 'ignore' or 'process_noise', not " + repr(omitted))
    if omitted == "ignore":
        for key in ("omitted_accel_noise_m_s2_per_sqrt_hz", "omitted_gyro_noise_rad_s_per_sqrt_hz"):
            if float(fc.get(key, 0.0)) != 0.0:
                _refuse("filter." + key, "added noise needs filter.omitted = 'process_noise'")
    for key, what in (("gyro_bias_rad_s2_per_sqrt_hz", "gyro"),
                      ("accel_bias_m_s3_per_sqrt_hz", "accelerometer")):
        if float(pn.get(key, 0.0)) != 0.0:
            _refuse("process_noise." + key, "the " + what + " bias random walk is not in "
                    "this filter (flight/nav/mekf/ has it): must be 0")


class ScalarMekf:
    """The reduced-order MEKF; see the module docstring.

    ``config``: a mapping shaped like the validated ``flight.nav.mekf_config``
    dict (sections ``filter``, ``gate``, ``initial_sigma``,
    ``measurement_sigma``, ``process_noise``, optionally ``epoch``), e.g.
    ``Mekf(path).config`` under CPython, or on a board the generated
    :data:`flight.core.mekf_reduced_paper.CONFIG` (issue 22's recommended
    filter, the same values as ``flight/data/mekf_reduced_paper.toml``).
    ``config["filter"]["blocks"]`` chooses the estimated blocks (a subset of
    :data:`SUPPORTED_BLOCKS`), ``consider`` the ones carried with zero gain
    (Schmidt-Kalman), ``omitted = "process_noise"`` adds
    ``omitted_accel_noise_m_s2_per_sqrt_hz`` and
    ``omitted_gyro_noise_rad_s_per_sqrt_hz`` to the white noise in quadrature,
    as :class:`flight.nav.mekf.Mekf` does. Raises ValueError naming the key for
    an unknown key or a setting this filter cannot honour (:func:`_refuse_unsupported`).
    """

    def __init__(self, config):
        _refuse_unsupported(config)
        fc = config["filter"]
        pn = config["process_noise"]
        blocks = fc["blocks"]
        self.blocks = tuple(b for b in SUPPORTED_BLOCKS if b in blocks)
        self.consider = tuple(b for b in self.blocks if b in fc.get("consider", ()))
        self.index = {"r": 0, "v": 3, "att": 6}
        k = 9
        for b in self.blocks:
            self.index[b] = k
            k += 3
        self.n = n = k
        self.i_bq = self.index.get("b_q", -1)
        self.i_bp = self.index.get("b_p", -1)
        self.i_bv = self.index.get("b_v", -1)
        self.i_ba = self.index.get("b_a", -1)
        self.i_bg = self.index.get("b_g", -1)
        # consider states (Schmidt-Kalman): 0.0 marks a gain row held at zero
        self._gain_keep = array("d", [1.0] * n)
        for b in self.consider:
            for i in range(3):
                self._gain_keep[self.index[b] + i] = 0.0
        self._has_consider = len(self.consider) > 0

        self.dt_nominal_s = 1.0 / float(fc["imu_rate_hz"])
        self.max_gap_s = float(fc.get("max_gap_s", 1.0))
        self.max_latency_s = float(fc.get("max_latency_s", 0.5))
        self._max_w2 = float(fc.get("max_rate_rad_s", 70.0)) ** 2
        self._max_f2 = float(fc.get("max_specific_force_m_s2", 320.0)) ** 2
        self.gravity_degree = int(fc.get("gravity_degree", 2))
        self.free_fall = fc.get("specific_force_linearisation", "measured") == "free_fall"
        self.rate_tau_s = float(fc.get("rate_linearisation_tau_s", 0.0))
        self.rate_quiet_s = float(fc.get("rate_quiet_s", 10.0))
        self.rate_memory_s = float(fc.get("rate_memory_s", 600.0))
        self.q_accel = _sigma(pn, "accel_m_s2_per_sqrt_hz") ** 2
        self.q_gyro = _sigma(pn, "gyro_rad_s_per_sqrt_hz") ** 2
        if fc.get("omitted", "ignore") == "process_noise":  # omitted blocks absorbed
            self.q_accel += float(fc.get("omitted_accel_noise_m_s2_per_sqrt_hz", 0.0)) ** 2
            self.q_gyro += float(fc.get("omitted_gyro_noise_rad_s_per_sqrt_hz", 0.0)) ** 2
        self.max_consecutive_rejections = int(fc.get("max_consecutive_rejections", 25))
        self._pos_gate_run = 0  # GPS positions gated out in a row
        self.gate_reinits = 0
        self._rate_change = (float(fc.get("rate_change_sigma", 4.0))
                             * _sigma(pn, "gyro_rad_s_per_sqrt_hz"))
        self.reset_jacobian = fc.get("attitude_covariance_reset", "jacobian") == "jacobian"
        ms = config["measurement_sigma"]
        self.r_pos_var = _sigma(ms, "gps_position_m") ** 2
        self.r_vel_var = _sigma(ms, "gps_velocity_m_s") ** 2
        self.r_quat_var = _sigma(ms, "quaternion_rad") ** 2
        g = config["gate"]
        self.threshold = array("d", (gate_threshold(float(g["gps_position_sigma"]), 3),
                                     gate_threshold(float(g["gps_velocity_sigma"]), 3),
                                     gate_threshold(float(g["quaternion_sigma"]), 3)))
        s = config["initial_sigma"]
        per_block = {"r": s["position_m"], "v": s["velocity_m_s"], "att": s["attitude_rad"],
                     "b_q": s["b_q_rad"], "b_p": s["b_p_m"], "b_v": s["b_v_m_s"],
                     "b_a": s["b_a_m_s2"], "b_g": s["b_g_rad_s"]}
        self.p0_diag = array("d", [0.0] * n)
        for name, i0 in self.index.items():
            v = float(per_block[name]) ** 2
            for i in range(3):
                self.p0_diag[i0 + i] = v

        # ---- state
        self.t_s = 0.0
        self.x = array("d", [0.0] * n)  # nominal state in the error-state layout (att: scratch)
        self.q = array("d", (0.0, 0.0, 0.0, 1.0))
        self.P = array("d", [0.0] * (n * n))  # row-major
        self.status = NOT_INITIALIZED
        # ---- propagation work
        self._u = array("d", [0.0] * 6)  # corrected sample [f, omega] (body)
        self._u_prev = array("d", [0.0] * 3)  # previous corrected rate
        self._have_prev = False
        self._lin = array("d", [0.0] * 6)  # linearisation point [f, omega]
        self._rate_fast = array("d", [0.0] * 3)
        self._rate_slow = array("d", [0.0] * 3)
        # the filter's scalar state in one buffer (rate estimator counts, time of the last
        # rate change, of the gravity gradient, of the checks, the step length of Phi):
        # MicroPython boxes a float attribute, and one shared with t_s or another attribute
        # in some cycles and not in others would make the heap in use depend on the phase
        # of the cycle (16 B either way; tests/micropython/alloc_check.py wants 0)
        self._sc = array("d", (0.0, 0.0, -math.inf, -math.inf, math.nan, -math.inf, -math.inf,
                               math.nan))
        self._rate_quiet = False
        self._att_corr = array("d", [0.0] * 3)  # attitude corrections since the last sample
        self._at = array("d", [0.0] * 9)  # A(q-)^T row-major
        self._adq = array("d", [0.0] * 9)  # attitude block of Phi
        self._g = array("d", [0.0] * 3)
        self._acc = array("d", [0.0] * 3)  # inertial acceleration of the last step
        self._ggrad = array("d", [0.0] * 9)
        self._phi = array("d", [0.0] * (9 * n))  # Phi_top, row-major 9 x n
        self._t9n = array("d", [0.0] * (9 * n))
        self._t99 = array("d", [0.0] * 81)
        self._qd = array("d", [0.0] * 4)  # Q_rr, Q_rv, Q_vv, Q_aa
        # ---- update work
        self.rot = array("d", (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))  # ECEF -> GCRF
        self.pole = array("d", (0.0, 0.0, 1.0))
        self._h = array("d", [0.0] * (3 * n))
        self._ct = array("d", [0.0] * (3 * n))  # C^T = H P
        self._kt = array("d", [0.0] * (3 * n))  # K^T
        self._vt = array("d", [0.0] * (3 * n))  # S K^T - C^T
        self._s = array("d", [0.0] * 9)
        self._rm = array("d", [0.0] * 9)
        self._y = array("d", [0.0] * 3)
        self._dx = array("d", [0.0] * n)
        self._chol = array("d", [0.0] * (n * n))
        # ---- statistics (per kind: accepted, rejected, last reason, last NIS)
        self.accepted = array("l", (0, 0, 0))
        self.rejected = array("l", (0, 0, 0))
        self.last_reject = array("l", (0, 0, 0))
        self.nis = array("d", (0.0, 0.0, 0.0))
        self.divergences = 0

    # ------------------------------------------------------------------ init

    def initialize(self, t_s, r_eci_m, v_eci_m_s, q_body_eci, rot):
        """Start at ``t_s`` from a state and the configured P0.

        ``rot``: the ECEF-to-GCRF rotation at ``t_s`` (9 floats, row-major);
        its third column is the Earth's pole in GCRF (gravity).
        """
        qx, qy, qz, qw = q_body_eci[0], q_body_eci[1], q_body_eci[2], q_body_eci[3]
        nq = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not (nq > 0.0 and math.isfinite(nq) and math.isfinite(t_s)):
            raise ValueError("initialize: t_s and q_body_eci must be finite, q non-zero")
        for i in range(3):
            if not (math.isfinite(r_eci_m[i]) and math.isfinite(v_eci_m_s[i])):
                raise ValueError("initialize: r_eci_m and v_eci_m_s must be finite 3-vectors")
        self.t_s = float(t_s)
        x = self.x
        for i in range(self.n):
            x[i] = 0.0
        for i in range(3):
            x[i] = float(r_eci_m[i])
            x[3 + i] = float(v_eci_m_s[i])
        q = self.q
        q[0], q[1], q[2], q[3] = qx / nq, qy / nq, qz / nq, qw / nq
        p = self.P
        n = self.n
        for i in range(n * n):
            p[i] = 0.0
        for i in range(n):
            p[i * n + i] = self.p0_diag[i]
        self._set_earth(rot)
        self._have_prev = False
        self._sc[_GGRAD_T] = -math.inf
        self._sc[_INV_CHECK_T] = self._sc[_PD_CHECK_T] = -math.inf
        self._sc[_SANE_T] = math.nan
        self._sc[_RATE_K] = 0.0
        self._pos_gate_run = 0
        for i in range(3):
            self._att_corr[i] = 0.0
        self.status = 0

    def _set_earth(self, rot):
        r = self.rot
        for i in range(9):
            r[i] = rot[i]
        self.pole[0], self.pole[1], self.pole[2] = r[2], r[5], r[8]

    # ------------------------------------------------------------------ propagation

    def propagate(self, t_s, w0, w1, w2, f0, f1, f2):
        """Integrate one IMU sample taken at ``t_s`` (gyro rad/s, accel m/s^2, body).

        Returns the status word. Never raises on bad input: a non-finite or
        out-of-range sample or time going backwards is skipped and flagged, a
        gap beyond 1.5 nominal steps is bridged in nominal substeps
        (COASTED), a gap beyond ``max_gap_s`` sets TIME_JUMP and
        NOT_INITIALIZED (re-initialise).
        """
        st = self.status & ~_STEP_FLAGS
        if st & NOT_INITIALIZED:
            self.status = st
            return st
        if not (math.isfinite(t_s) and math.isfinite(w0 + w1 + w2)
                and math.isfinite(f0 + f1 + f2)):
            self.status = st | IMU_INVALID
            return self.status
        if w0 * w0 + w1 * w1 + w2 * w2 > self._max_w2 or f0 * f0 + f1 * f1 + f2 * f2 > self._max_f2:
            self.status = st | IMU_INVALID
            return self.status
        dt = t_s - self.t_s
        if dt <= 0.0:
            self.status = st | TIME_BACKWARDS
            return self.status
        if dt > self.max_gap_s:  # the state is stale: wait for initialize()
            self.t_s = t_s
            self._have_prev = False
            self.status = st | TIME_JUMP | NOT_INITIALIZED
            return self.status
        self.status = st
        u = self._u
        x = self.x
        if self.i_ba >= 0:
            i = self.i_ba
            f0, f1, f2 = f0 - x[i], f1 - x[i + 1], f2 - x[i + 2]
        if self.i_bg >= 0:
            i = self.i_bg
            w0, w1, w2 = w0 - x[i], w1 - x[i + 1], w2 - x[i + 2]
        u[0], u[1], u[2], u[3], u[4], u[5] = f0, f1, f2, w0, w1, w2
        self._update_linearisation_point(dt)
        nsub = 1
        if dt > 1.5 * self.dt_nominal_s:
            nsub = int(math.ceil(dt / self.dt_nominal_s))
            self.status |= COASTED
            self._have_prev = False
        h = dt / nsub
        for _ in range(nsub):
            self._step(h)
        self.t_s = t_s
        p = self._u_prev
        p[0], p[1], p[2] = u[3], u[4], u[5]
        self._have_prev = True
        if self.t_s - self._sc[_INV_CHECK_T] >= _INVARIANT_INTERVAL_S:
            self._sc[_INV_CHECK_T] = self.t_s
            self._check_invariants()
        return self.status

    def _update_linearisation_point(self, dt):
        """``_lin`` from the corrected sample (:meth:`flight.nav.mekf.Mekf._update_linearisation_point`).

        ``f``: zero in free fall, else the sample's. ``omega``: with
        ``rate_linearisation_tau_s > 0`` the estimate of the true rate (a fast
        average of time constant tau, and once steady for ``rate_quiet_s`` a
        slow mean over up to ``rate_memory_s`` of the estimated attitude's
        rate, restarted by a change beyond ``rate_change_sigma``); else the
        sample's.
        """
        u, ul = self._u, self._lin
        w0, w1, w2 = u[3], u[4], u[5]
        if self.rate_tau_s > 0.0:
            f, sl = self._rate_fast, self._rate_slow
            t = self.t_s + dt
            if self._have_prev and self._sc[_RATE_K] > 0.0:
                k = self._sc[_RATE_K] = self._sc[_RATE_K] + 1.0
                a = max(1.0 / k, dt / (self.rate_tau_s + dt))
                n_f = min(k, (2.0 - a) / a)
                f0, f1, f2 = f[0] + a * (w0 - f[0]), f[1] + a * (w1 - f[1]), f[2] + a * (w2 - f[2])
                s0, s1, s2 = sl[0], sl[1], sl[2]
                lim = self._rate_change / math.sqrt(n_f * dt)
                if abs(f0 - s0) > lim or abs(f1 - s1) > lim or abs(f2 - s2) > lim:
                    s0, s1, s2 = f0, f1, f2
                    self._sc[_RATE_N] = n_f
                    self._sc[_RATE_CHANGE_T] = t
                    self._rate_quiet = False
                elif not self._rate_quiet and t - self._sc[_RATE_CHANGE_T] >= self.rate_quiet_s:
                    s0, s1, s2 = f0, f1, f2
                    self._sc[_RATE_N] = n_f
                    self._rate_quiet = True
                else:
                    n = self._sc[_RATE_N] = min(self._sc[_RATE_N] + 1.0, self.rate_memory_s / dt)
                    b = 1.0 / n
                    c = self._att_corr
                    e = 1.0 / dt
                    s0 += b * (w0 + c[0] * e - s0)
                    s1 += b * (w1 + c[1] * e - s1)
                    s2 += b * (w2 + c[2] * e - s2)
            else:
                f0, f1, f2 = s0, s1, s2 = w0, w1, w2
                self._sc[_RATE_K] = self._sc[_RATE_N] = 1.0
                self._sc[_RATE_CHANGE_T] = t
                self._rate_quiet = False
            f[0], f[1], f[2] = f0, f1, f2
            sl[0], sl[1], sl[2] = s0, s1, s2
            c = self._att_corr
            c[0] = c[1] = c[2] = 0.0
            if self._rate_quiet:
                ul[3], ul[4], ul[5] = s0, s1, s2
            else:
                ul[3], ul[4], ul[5] = f0, f1, f2
        else:
            ul[3], ul[4], ul[5] = w0, w1, w2
        if self.free_fall:
            ul[0] = ul[1] = ul[2] = 0.0
        else:
            ul[0], ul[1], ul[2] = u[0], u[1], u[2]

    def _step(self, h):
        """One strapdown step of ``h`` seconds and its covariance (:meth:`flight.nav.mekf.Mekf._step`)."""
        u = self._u
        o0, o1, o2 = u[3], u[4], u[5]
        if self._have_prev:  # trapezoidal rate over the interval
            p = self._u_prev
            th0, th1, th2 = 0.5 * (o0 + p[0]) * h, 0.5 * (o1 + p[1]) * h, 0.5 * (o2 + p[2]) * h
        else:
            th0, th1, th2 = o0 * h, o1 * h, o2 * h
        q = self.q
        qx, qy, qz, qw = q[0], q[1], q[2], q[3]
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = kern.dcm(qx, qy, qz, qw)  # A(q-)
        at = self._at
        at[0], at[1], at[2] = a00, a10, a20
        at[3], at[4], at[5] = a01, a11, a21
        at[6], at[7], at[8] = a02, a12, a22
        # specific force in the inertial frame at mid-step: A(q_mid)^T f ~ A^T (f + theta/2 x f)
        fi0, fi1, fi2 = kern.specific_force_mid_step(a00, a01, a02, a10, a11, a12, a20, a21, a22,
                                                     u[0], u[1], u[2], th0, th1, th2)
        # attitude: q+ = normalize(q(theta) (x) q-)
        dx, dy, dz, dw = kern.rotvec_quat(th0, th1, th2)
        q[0], q[1], q[2], q[3] = kern.quat_mul_unit(dx, dy, dz, dw, qx, qy, qz, qw)
        d = self._adq
        d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8] = kern.dcm(dx, dy, dz, dw)
        # translation with zonal gravity at r-
        x = self.x
        g = self._g
        r0, r1, r2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
        pole = self.pole
        accel_into(r0, r1, r2, pole[0], pole[1], pole[2], self.gravity_degree, g)
        a0, a1, a2 = fi0 + g[0], fi1 + g[1], fi2 + g[2]
        hh = 0.5 * h * h
        x[0], x[1], x[2] = r0 + v0 * h + a0 * hh, r1 + v1 * h + a1 * hh, r2 + v2 * h + a2 * hh
        x[3], x[4], x[5] = v0 + a0 * h, v1 + a1 * h, v2 + a2 * h
        acc = self._acc
        acc[0], acc[1], acc[2] = a0, a1, a2
        self._build_phi(h)
        self._transition()

    def _set_step_length(self, h):
        self._sc[_PHI_H] = h
        qa, qg = self.q_accel, self.q_gyro
        qd = self._qd
        qd[0], qd[1], qd[2], qd[3] = qa * h ** 3 / 3.0, qa * h * h / 2.0, qa * h, qg * h
        self._sc[_GGRAD_T] = -math.inf

    def _build_phi(self, h):
        """``Phi_top`` (9 x n) for a step of ``h`` (:meth:`flight.nav.mekf.Mekf._build_phi` with K = I).

        Columns: dr ``[I; 0; 0]``, dv ``[h I; I; 0]`` (plus ``h G`` in the v rows of
        dr), attitude ``[-h^2/2 M; -h M; A(dq)]``, ``b_a`` ``[-h^2/2 A^T; -h A^T; 0]``,
        ``b_g`` ``[h^3/6 M; h^2/2 M; -h I]``, with ``M = A^T [f x]`` at the
        linearisation point.
        """
        if abs(h - self.dt_nominal_s) <= 1e-9 * self.dt_nominal_s:
            h = self.dt_nominal_s
        if h != self._sc[_PHI_H]:
            self._set_step_length(h)
        n = self.n
        phi = self._phi
        x = self.x
        if self.t_s - self._sc[_GGRAD_T] >= _GRADIENT_INTERVAL_S:
            pole = self.pole
            gradient_flat_into(x[0], x[1], x[2], pole[0], pole[1], pole[2], self.gravity_degree,
                               self._ggrad)
            self._sc[_GGRAD_T] = self.t_s
        gg = self._ggrad
        for i in range(3):
            ri = i * n
            vi = (3 + i) * n
            for j in range(3):
                phi[ri + j] = 1.0 if i == j else 0.0
                phi[ri + 3 + j] = h if i == j else 0.0
                phi[vi + j] = gg[3 * i + j] * h
                phi[vi + 3 + j] = 1.0 if i == j else 0.0
                ai = (6 + i) * n
                phi[ai + j] = 0.0
                phi[ai + 3 + j] = 0.0
        lin = self._lin
        d = self._adq
        if self.rate_tau_s > 0.0:  # A(dq) at the estimated rate, not the sample's
            tx, ty, tz, tw = kern.rotvec_quat(lin[3] * h, lin[4] * h, lin[5] * h)
            d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8] = kern.dcm(tx, ty, tz, tw)
        f0, f1, f2 = lin[0], lin[1], lin[2]
        at = self._at
        # M = A^T [f x]: row i of A^T times the columns of [f x]
        c2 = -0.5 * h * h
        c1 = -h
        g2 = h * h * h / 6.0
        g1 = 0.5 * h * h
        ia = self.i_ba
        ig = self.i_bg
        for i in range(3):
            b0, b1, b2 = at[3 * i], at[3 * i + 1], at[3 * i + 2]
            m0 = b1 * f2 - b2 * f1  # (A^T [f x])_i0
            m1 = b2 * f0 - b0 * f2
            m2 = b0 * f1 - b1 * f0
            ri = i * n
            vi = (3 + i) * n
            ai = (6 + i) * n
            phi[ri + 6], phi[ri + 7], phi[ri + 8] = c2 * m0, c2 * m1, c2 * m2
            phi[vi + 6], phi[vi + 7], phi[vi + 8] = c1 * m0, c1 * m1, c1 * m2
            phi[ai + 6], phi[ai + 7], phi[ai + 8] = d[3 * i], d[3 * i + 1], d[3 * i + 2]
            if ia >= 0:
                phi[ri + ia], phi[ri + ia + 1], phi[ri + ia + 2] = c2 * b0, c2 * b1, c2 * b2
                phi[vi + ia], phi[vi + ia + 1], phi[vi + ia + 2] = c1 * b0, c1 * b1, c1 * b2
            if ig >= 0:
                phi[ri + ig], phi[ri + ig + 1], phi[ri + ig + 2] = g2 * m0, g2 * m1, g2 * m2
                phi[vi + ig], phi[vi + ig + 1], phi[vi + ig + 2] = g1 * m0, g1 * m1, g1 * m2
                phi[ai + ig] = -h if i == 0 else 0.0
                phi[ai + ig + 1] = -h if i == 1 else 0.0
                phi[ai + ig + 2] = -h if i == 2 else 0.0

    def _transition(self):
        """``P <- Phi P Phi^T + Q`` for ``Phi = [[Phi_top], [0, I]]`` (9 x n and n x n work).

        ``T = Phi_top P`` (9 x n), ``P_dd = T Phi_top^T + Q``, ``P_dc = T[:, 9:]``,
        ``P_cd = P_dc^T``; ``P_cc`` is unchanged.
        """
        n = self.n
        p = self.P
        phi = self._phi
        t = self._t9n
        # Phi_top is 40-70 % zeros (free fall: more); skipping them changes no sum (the
        # same terms in the same order) and saves their time and, on MicroPython, the
        # two boxed floats of each product
        for i in range(9):
            io = i * n
            for j in range(io, io + n):
                t[j] = 0.0
            for m in range(n):
                a = phi[io + m]
                if a != 0.0:
                    k = m * n
                    for j in range(io, io + n):
                        t[j] += a * p[k]
                        k += 1
        t99 = self._t99
        for i in range(9):
            io = i * n
            for j in range(9):
                jo = j * n
                acc = 0.0
                for m in range(n):
                    b = phi[jo + m]
                    if b != 0.0:
                        acc += t[io + m] * b
                t99[i * 9 + j] = acc
        qd = self._qd
        for i in range(3):
            t99[i * 9 + i] += qd[0]
            t99[i * 9 + 3 + i] += qd[1]
            t99[(3 + i) * 9 + i] += qd[1]
            t99[(3 + i) * 9 + 3 + i] += qd[2]
            t99[(6 + i) * 9 + 6 + i] += qd[3]
        for i in range(9):
            io = i * n
            for j in range(9):
                p[io + j] = t99[i * 9 + j]
            for j in range(9, n):
                v = t[io + j]
                p[io + j] = v
                p[j * n + i] = v

    # ------------------------------------------------------------------ integrity

    def _symmetrize(self):
        n = self.n
        p = self.P
        for i in range(n):
            for j in range(i + 1, n):
                a = i * n + j
                b = j * n + i
                v = 0.5 * (p[a] + p[b])
                p[a] = v
                p[b] = v

    def cholesky_ok(self):
        """True when P is positive definite: a Cholesky factorisation into a
        preallocated factor with every pivot positive and finite (a NaN anywhere
        reaches a later pivot and fails it)."""
        n = self.n
        p = self.P
        c = self._chol
        for j in range(n):
            jo = j * n
            s = p[jo + j]
            for k in range(jo, jo + j):
                s -= c[k] * c[k]
            if not (s > 0.0 and s < math.inf):
                return False
            ljj = math.sqrt(s)
            c[jo + j] = ljj
            inv = 1.0 / ljj
            for i in range(j + 1, n):
                io = i * n
                s = p[io + j]
                for k in range(j):
                    s -= c[io + k] * c[jo + k]
                c[io + j] = s * inv
        return True

    def _check_invariants(self):
        q = self.q
        nq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
        s = 0.0
        x = self.x
        for i in range(self.n):
            s += x[i]
        n = self.n
        d = 0.0
        dmin = math.inf
        p = self.P
        for i in range(n):
            v = p[i * n + i]
            d += v
            if v < dmin:
                dmin = v
        if not (math.isfinite(nq) and abs(nq - 1.0) < 1e-6 and math.isfinite(s)
                and math.isfinite(d) and dmin > 0.0):
            self._diverge()
            return
        self._symmetrize()
        if self.t_s - self._sc[_PD_CHECK_T] < _PD_CHECK_INTERVAL_S:
            return
        self._sc[_PD_CHECK_T] = self.t_s
        if not self.cholesky_ok():
            self._diverge()

    def _diverge(self):
        """Divergence: flagged, and everything refused until :meth:`initialize`."""
        self.divergences += 1
        self.status |= DIVERGED | NOT_INITIALIZED

    # ------------------------------------------------------------------ updates

    def _precheck(self, kind, t_s, finite):
        reason = ACCEPTED
        if self.status & (NOT_INITIALIZED | DIVERGED):
            reason = NOT_INIT
        elif not (finite and math.isfinite(t_s)):
            reason = INVALID
        elif t_s < self.t_s - self.max_latency_s:
            reason = STALE
        elif t_s > self.t_s + 1.5 * self.dt_nominal_s:
            reason = FUTURE
        if reason == ACCEPTED:
            return True
        self._reject(kind, reason)
        return False

    def _reject(self, kind, reason):
        self.rejected[kind] += 1
        self.last_reject[kind] = reason
        self.status |= _MEAS_BIT[kind]
        if reason == GATE and kind == POSITION:
            # a state every GPS position contradicts for long is wrong, not the receiver
            # (Mekf._reject): after max_consecutive_rejections, re-initialise from the data
            self._pos_gate_run += 1
            if self._pos_gate_run >= self.max_consecutive_rejections:
                self._pos_gate_run = 0
                self.gate_reinits += 1
                self.status |= NOT_INITIALIZED

    def _rv_lag(self, t_s):
        """The measurement's lag ``t - t_s`` (s, >= 0)."""
        lag = self.t_s - t_s
        return lag if lag > 0.0 else 0.0

    def _clear_h(self):
        h = self._h
        for i in range(3 * self.n):
            h[i] = 0.0

    def update_gps_position(self, t_s, x0, x1, x2, rot, var=None):
        """Fuse a GPS position (ECEF, m) taken at ``t_s``; True when accepted.

        ``rot``: ECEF-to-GCRF rotation at ``t_s`` (9 floats, row-major).
        Model ``z = R^T r(t_s) + b_p``, ``r(t_s) = r - v lag + a lag^2/2``.
        """
        var = self.r_pos_var if var is None else var
        if not self._precheck(POSITION, t_s, math.isfinite(x0 + x1 + x2 + var) and var > 0.0):
            return False
        self._set_earth(rot)
        lag = self._rv_lag(t_s)
        x = self.x
        a = self._acc
        hl = 0.5 * lag * lag
        p0 = x[0] - x[3] * lag + a[0] * hl
        p1 = x[1] - x[4] * lag + a[1] * hl
        p2 = x[2] - x[5] * lag + a[2] * hl
        r = self.rot
        e0 = r[0] * p0 + r[3] * p1 + r[6] * p2  # R^T r
        e1 = r[1] * p0 + r[4] * p1 + r[7] * p2
        e2 = r[2] * p0 + r[5] * p1 + r[8] * p2
        n = self.n
        self._clear_h()
        h = self._h
        ib = self.i_bp
        if ib >= 0:
            e0, e1, e2 = e0 + x[ib], e1 + x[ib + 1], e2 + x[ib + 2]
        y = self._y
        y[0], y[1], y[2] = x0 - e0, x1 - e1, x2 - e2
        for i in range(3):
            for j in range(3):
                h[i * n + j] = r[3 * j + i]
                h[i * n + 3 + j] = -lag * r[3 * j + i]
            if ib >= 0:
                h[i * n + ib + i] = 1.0
        self._diag_r(var)
        return self._fuse(POSITION, t_s)

    def update_gps_velocity(self, t_s, z0, z1, z2, rot, var=None):
        """Fuse a GPS velocity (ECEF, m/s) taken at ``t_s``; True when accepted.

        Model ``z = R^T (v(t_s) - omega_E x r(t_s)) + b_v``, ``v(t_s) = v - a lag``;
        ``H = [-R^T [omega_E x], R^T, ...]`` (the lag's terms in H neglected, as
        in :meth:`flight.nav.mekf.Mekf.update_gps_velocity`).
        """
        var = self.r_vel_var if var is None else var
        if not self._precheck(VELOCITY, t_s, math.isfinite(z0 + z1 + z2 + var) and var > 0.0):
            return False
        self._set_earth(rot)
        lag = self._rv_lag(t_s)
        x = self.x
        a = self._acc
        hl = 0.5 * lag * lag
        r0 = x[0] - x[3] * lag + a[0] * hl
        r1 = x[1] - x[4] * lag + a[1] * hl
        r2 = x[2] - x[5] * lag + a[2] * hl
        v0, v1, v2 = x[3] - a[0] * lag, x[4] - a[1] * lag, x[5] - a[2] * lag
        w = OMEGA_EARTH_RAD_S
        pole = self.pole
        w0, w1, w2 = w * pole[0], w * pole[1], w * pole[2]
        q0, q1, q2 = v0 - (w1 * r2 - w2 * r1), v1 - (w2 * r0 - w0 * r2), v2 - (w0 * r1 - w1 * r0)
        r = self.rot
        e0 = r[0] * q0 + r[3] * q1 + r[6] * q2
        e1 = r[1] * q0 + r[4] * q1 + r[7] * q2
        e2 = r[2] * q0 + r[5] * q1 + r[8] * q2
        ib = self.i_bv
        if ib >= 0:
            e0, e1, e2 = e0 + x[ib], e1 + x[ib + 1], e2 + x[ib + 2]
        y = self._y
        y[0], y[1], y[2] = z0 - e0, z1 - e1, z2 - e2
        n = self.n
        self._clear_h()
        h = self._h
        # -R^T [omega_E x] = -omega_E [z x] R^T (the pole is the ITRF z axis)
        for j in range(3):
            h[j] = w * r[3 * j + 1]
            h[n + j] = -w * r[3 * j]
        for i in range(3):
            for j in range(3):
                h[i * n + 3 + j] = r[3 * j + i]
            if ib >= 0:
                h[i * n + ib + i] = 1.0
        self._diag_r(var)
        return self._fuse(VELOCITY, t_s)

    def update_quaternion(self, t_s, mx, my, mz, mw, var=None):
        """Fuse a derived attitude quaternion ``q_body_eci`` (paper eq. 2); True when accepted.

        Prediction ``h = exp(b_q) (x) q``, innovation ``y = log(q_meas (x) h^-1)``,
        ``H_dalpha = A(exp(b_q))``, ``H_b_q = J(b_q)``, ``R = J (var I) J^T``.
        """
        nq = mx * mx + my * my + mz * mz + mw * mw
        finite = math.isfinite(nq) and abs(nq - 1.0) < 1e-3
        var = self.r_quat_var if var is None else var
        if not self._precheck(QUATERNION, t_s, finite and math.isfinite(var) and var > 0.0):
            return False
        e = 1.0 / math.sqrt(nq)
        mx, my, mz, mw = mx * e, my * e, mz * e, mw * e
        q = self.q
        hx, hy, hz, hw = q[0], q[1], q[2], q[3]
        n = self.n
        self._clear_h()
        h = self._h
        self._diag_r(var)
        ib = self.i_bq
        if ib >= 0:
            x = self.x
            b0, b1, b2 = x[ib], x[ib + 1], x[ib + 2]
            ex, ey, ez, ew = kern.rotvec_quat(b0, b1, b2)
            hx, hy, hz, hw = kern.quat_mul_unit(ex, ey, ez, ew, hx, hy, hz, hw)
            a_b = kern.dcm(ex, ey, ez, ew)
            j_b = kern.bias_jacobian(b0, b1, b2)
            for i in range(3):
                for j in range(3):
                    h[i * n + 6 + j] = a_b[3 * i + j]
                    h[i * n + ib + j] = j_b[3 * i + j]
            # R <- J (var I) J^T = var J J^T
            rm = self._rm
            for i in range(3):
                for j in range(3):
                    rm[3 * i + j] = var * (j_b[3 * i] * j_b[3 * j] + j_b[3 * i + 1] * j_b[3 * j + 1]
                                           + j_b[3 * i + 2] * j_b[3 * j + 2])
        else:
            for i in range(3):
                h[i * n + 6 + i] = 1.0
        y = self._y
        y[0], y[1], y[2] = kern.quat_log(*kern.quat_mul_unit(mx, my, mz, mw, -hx, -hy, -hz, hw))
        return self._fuse(QUATERNION, t_s)

    def _diag_r(self, var):
        rm = self._rm
        for i in range(9):
            rm[i] = var if i % 4 == 0 else 0.0

    def _fuse(self, kind, t_s):
        """Gate and fuse ``_y`` with ``_h`` and ``_rm`` (3 rows): Joseph form, attitude reset."""
        n = self.n
        p = self.P
        if self._sc[_SANE_T] != self.t_s:  # once per filter step: P must be sane before a gain
            self._sc[_SANE_T] = self.t_s
            self._symmetrize()
            if not self.cholesky_ok():
                self._diverge()
                self._reject(kind, INVALID)
                return False
        h, ct, kt, vt, s = self._h, self._ct, self._kt, self._vt, self._s
        for a in range(3):  # C^T = H P (rows of H are sparse: skip zeros)
            ao = a * n
            for j in range(n):
                ct[ao + j] = 0.0
            for k in range(n):
                hk = h[ao + k]
                if hk != 0.0:
                    ko = k * n
                    for j in range(n):
                        ct[ao + j] += hk * p[ko + j]
        rm = self._rm
        for a in range(3):  # S = C^T H^T + R
            ao = a * n
            for b in range(3):
                bo = b * n
                acc = 0.0
                for k in range(n):
                    acc += ct[ao + k] * h[bo + k]
                s[3 * a + b] = acc + rm[3 * a + b]
        inv = kern.inverse_spd3(s[0], 0.5 * (s[1] + s[3]), 0.5 * (s[2] + s[6]), s[4],
                                0.5 * (s[5] + s[7]), s[8])
        if inv is None:
            self._reject(kind, INVALID)
            return False
        y = self._y
        y0, y1, y2 = y[0], y[1], y[2]
        nis = (y0 * (inv[0] * y0 + inv[1] * y1 + inv[2] * y2)
               + y1 * (inv[3] * y0 + inv[4] * y1 + inv[5] * y2)
               + y2 * (inv[6] * y0 + inv[7] * y1 + inv[8] * y2))
        if nis != nis:
            if not math.isfinite(y0 + y1 + y2):
                self._diverge()
            self._reject(kind, INVALID)
            return False
        self.nis[kind] = nis
        if not (nis <= self.threshold[kind]):
            self._reject(kind, GATE)
            return False
        dx = self._dx
        keep = self._gain_keep
        consider = self._has_consider
        for j in range(n):  # K^T = S^-1 C^T, dx = K y
            c0, c1, c2 = ct[j], ct[n + j], ct[2 * n + j]
            k0 = inv[0] * c0 + inv[1] * c1 + inv[2] * c2
            k1 = inv[3] * c0 + inv[4] * c1 + inv[5] * c2
            k2 = inv[6] * c0 + inv[7] * c1 + inv[8] * c2
            if consider and keep[j] == 0.0:  # Schmidt-Kalman: no gain at a consider state
                k0 = k1 = k2 = 0.0
            kt[j], kt[n + j], kt[2 * n + j] = k0, k1, k2
            dx[j] = y0 * k0 + y1 * k1 + y2 * k2
            # V^T = S K^T - C^T
            vt[j] = s[0] * k0 + s[1] * k1 + s[2] * k2 - c0
            vt[n + j] = s[3] * k0 + s[4] * k1 + s[5] * k2 - c1
            vt[2 * n + j] = s[6] * k0 + s[7] * k1 + s[8] * k2 - c2
        # P += V U^T = (S K^T - C^T)^T K^T - K C^T
        for i in range(n):
            v0, v1, v2 = vt[i], vt[n + i], vt[2 * n + i]
            m0, m1, m2 = kt[i], kt[n + i], kt[2 * n + i]
            io = i * n
            for j in range(n):
                p[io + j] += (v0 * kt[j] + v1 * kt[n + j] + v2 * kt[2 * n + j]
                              - m0 * ct[j] - m1 * ct[n + j] - m2 * ct[2 * n + j])
        self._correct()
        if kind == POSITION:
            self._pos_gate_run = 0
        self.accepted[kind] += 1
        self.last_reject[kind] = ACCEPTED
        self.status &= ~_MEAS_BIT[kind]
        return True

    def _correct(self):
        """Add ``dx`` to the nominal state; attitude reset (paper eq. 1) and its covariance step."""
        dx = self._dx
        x = self.x
        n = self.n
        if self.rate_tau_s > 0.0:  # the estimated attitude turned: part of its rate
            c = self._att_corr
            c[0] += dx[6]
            c[1] += dx[7]
            c[2] += dx[8]
        for i in range(n):
            x[i] += dx[i]
        h0, h1, h2 = 0.5 * x[6], 0.5 * x[7], 0.5 * x[8]
        x[6] = x[7] = x[8] = 0.0
        q = self.q
        e = 1.0 / math.sqrt(1.0 + h0 * h0 + h1 * h1 + h2 * h2)
        q[0], q[1], q[2], q[3] = kern.quat_mul_unit(h0 * e, h1 * e, h2 * e, e,
                                                    q[0], q[1], q[2], q[3])
        if not self.reset_jacobian:
            return
        # G = I - [dalpha/2 x] on the attitude rows, then the attitude columns
        p = self.P
        for j in range(n):
            a0, a1, a2 = p[6 * n + j], p[7 * n + j], p[8 * n + j]
            p[6 * n + j] = a0 + h2 * a1 - h1 * a2
            p[7 * n + j] = -h2 * a0 + a1 + h0 * a2
            p[8 * n + j] = h1 * a0 - h0 * a1 + a2
        for i in range(n):
            io = i * n
            a0, a1, a2 = p[io + 6], p[io + 7], p[io + 8]
            p[io + 6] = a0 + h2 * a1 - h1 * a2
            p[io + 7] = -h2 * a0 + a1 + h0 * a2
            p[io + 8] = h1 * a0 - h0 * a1 + a2

    # ------------------------------------------------------------------ accessors

    def sigma(self, i):
        """Standard deviation of error state ``i``."""
        v = self.P[i * self.n + i]
        return math.sqrt(v) if v > 0.0 else 0.0
