"""The :class:`Mekf` class: construction, initialisation, state I/O and accessors.

Its methods live by concern in the sibling modules (mixins, one per concern):
:mod:`.propagation`, :mod:`.fusion`, :mod:`.gps`, :mod:`.quaternion`,
:mod:`.vector`, :mod:`.reset`, :mod:`.health`; the class composes them.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flight.math import frames, quat
from flight.nav import mekf_kernels as kern
from flight.core.chi2 import gate_threshold
from flight.nav.mekf_config import (BLOCK_NAMES, CONSIDER_BLOCK_NAMES, TUNABLES, config_from_mapping,
                                    default_config, load_config)
from flight.math.timesys import Epoch
from flight.nav.mekf.propagation import Propagation
from flight.nav.mekf.fusion import Fusion
from flight.nav.mekf.gps import GpsModels
from flight.nav.mekf.quaternion import QuaternionModel
from flight.nav.mekf.vector import VectorModel
from flight.nav.mekf.reset import AttitudeReset
from flight.nav.mekf.health import Health
from flight.nav.mekf import layout as _layout
from flight.nav.mekf.layout import (
    BLOCK_SIZES, InnovationStats, Meas, MekfStatus, OMEGA_EARTH_RAD_S, _GRAVITY_CONSTANTS,
    _IMPLAUSIBLE_SIGMAS, _NOT_INIT, _WF_APPLY, _WF_ATTCORR, _WF_JACOBIAN, _WF_LEVER, _WS_ACC,
    _WS_COV, _WS_RATE, _status_word,
)
from flight.nav.mekf.checks import _EYE_T
from flight.nav.mekf import backend_compiled, backend_numpy
from flight.nav.mekf.layout import Reject

# methods whose work Workspace.propagate / gps / quaternion do themselves: a subclass that
# overrides one keeps the Python path
_WHOLE_SKIPS = ("_update3", "_step", "_refresh_imu_correction", "_update_linearisation_point",
                "_count_accepted", "_gated", "_precheck", "_update_earth", "_fill_neg_rt_wx")


class Mekf(Propagation, Fusion, GpsModels, QuaternionModel, VectorModel, AttitudeReset, Health):
    """42-state MEKF; see the module docstring for the state and the design.

    ``config``: None (the shipped default, paper Table 1), a path to a TOML
    file, or a mapping merged over the default; validated by
    :mod:`flight.nav.mekf_config`.
    """

    # ------------------------------------------------------------------ setup

    def __init__(self, config: Mapping[str, Any] | str | Path | None = None) -> None:
        if config is None:
            cfg = default_config()
        elif isinstance(config, str | Path):
            cfg = load_config(config)
        else:
            cfg = config_from_mapping(dict(config))
        self.config = cfg
        fcfg = cfg["filter"]
        self.epoch = Epoch.from_iso(cfg["epoch"]["utc"])
        self._jd_tt0 = self.epoch.jd_tt()
        self._jd_ut10 = self.epoch.jd_ut1(cfg["epoch"]["dut1_s"])
        self.dt_nominal_s = 1.0 / fcfg["imu_rate_hz"]
        self.max_gap_s = fcfg["max_gap_s"]
        self.max_latency_s = fcfg["max_latency_s"]
        self._max_w2 = fcfg["max_rate_rad_s"] ** 2  # squared magnitude bounds of a sample
        self._max_f2 = fcfg["max_specific_force_m_s2"] ** 2
        self.max_consecutive_rejections = fcfg["max_consecutive_rejections"]
        self.gravity_degree = fcfg["gravity_degree"]
        self.accumulate = fcfg["covariance_mode"] == "accumulated"
        # error dynamics linearised at the modelled true specific force (zero) in free fall
        self.free_fall = fcfg["specific_force_linearisation"] == "free_fall"
        # the body rate at which Phi's attitude block and gyro s/gamma columns are
        # evaluated (0: the sample; else the estimator of _update_linearisation_point)
        self.rate_tau_s = fcfg["rate_linearisation_tau_s"]
        self.rate_quiet_s = fcfg["rate_quiet_s"]
        self.rate_memory_s = fcfg["rate_memory_s"]
        # covariance reset Jacobian of the attitude reset: G = I - [da/2 x], or I
        self.reset_jacobian = fcfg["attitude_covariance_reset"] == "jacobian"
        # hot-path backend: the compiled kernels or their numpy reference (same arithmetic)
        if fcfg["kernels"] == "compiled" and _layout._core_module is None:
            raise ValueError("filter.kernels = 'compiled' but flight.nav._mekf_core is not built "
                             "(reinstall with a C compiler: pip install -e .)")
        self._core = None if fcfg["kernels"] == "numpy" else _layout._core_module
        # the backend, chosen once: every hot-path operation goes through its module
        self._be = backend_numpy if self._core is None else backend_compiled
        self.kernels = self._be.NAME

        # ---- layout
        self.blocks = (("r", "v", "att") + tuple(b for b in BLOCK_NAMES if b in fcfg["blocks"])
                       + tuple(b for b in CONSIDER_BLOCK_NAMES if b in fcfg["blocks"]))
        self.index: dict[str, slice] = {}
        k = 0
        for b in self.blocks:
            self.index[b] = slice(k, k + BLOCK_SIZES[b])
            k += BLOCK_SIZES[b]
        self.n = n = k
        self.active = {b: (b in self.index) for b in BLOCK_SIZES}
        # consider states (Schmidt-Kalman): estimated blocks given zero gain, so their
        # estimate stays zero while their covariance and cross-covariances are kept
        # (the Joseph form of _fuse holds for any gain); 0.0 in _gain_keep marks them
        self.consider = tuple(b for b in self.blocks if b in fcfg["consider"])
        self._gain_keep = np.ones(n)
        for b in self.consider:
            self._gain_keep[self.index[b]] = 0.0
        self._gain_keep.flags.writeable = False
        self._has_consider = bool(self.consider)

        # ---- nominal state: r, v and the estimated blocks are views of one vector
        # laid out like the error state, so a correction is one vector addition
        # (its attitude slot is scratch; the attitude is the quaternion q).
        self.t_s = 0.0
        self._xs = np.zeros(n)
        self.r = self._xs[0:3]
        self.v = self._xs[3:6]
        self.q = quat.identity()
        for b in BLOCK_NAMES:
            setattr(self, b, self._xs[self.index[b]] if b in self.index
                    else np.zeros(BLOCK_SIZES[b]))
        self._nominal = {"b_q": self.b_q, "b_p": self.b_p, "b_v": self.b_v, "b_a": self.b_a,
                         "s_a": self.s_a, "gamma_a": self.gamma_a, "b_g": self.b_g,
                         "s_g": self.s_g, "gamma_g": self.gamma_g}
        self.lever_arm_body_m = np.array(fcfg["lever_arm_body_m"], dtype=float)
        self._has_lever_arm = bool(np.any(self.lever_arm_body_m != 0.0))
        # the GPS velocity's lever-arm term reads these as floats (GpsModels
        # ._remove_lever_arm_velocity): views of the live buffers, no per-update list
        self._lever_mv = memoryview(self.lever_arm_body_m)
        self._rot_mv: memoryview | None = None  # of eo.ecef_to_gcrf, for the eo it was made of
        self._rot_eo = None
        self._i_bp = self.index["b_p"].start if "b_p" in self.index else -1
        self._i_bv = self.index["b_v"].start if "b_v" in self.index else -1

        # ---- covariance
        self.P = np.zeros((n, n))
        self.P0_diag = self._initial_variances(cfg["initial_sigma"])
        self._p_flat = self.P.reshape(-1)  # a view: P is contiguous and never rebound
        self._bg_diag = (tuple(i * (n + 1) for i in range(self.index["b_g"].start,
                                                          self.index["b_g"].stop))
                         if "b_g" in self.index else ())
        self._ba_diag = (tuple(i * (n + 1) for i in range(self.index["b_a"].start,
                                                          self.index["b_a"].stop))
                         if "b_a" in self.index else ())
        # the direction sensors' consider blocks (vectors mode, mekf_config.CONSIDER_BLOCK_NAMES):
        # each sensor's misalignment in its own measurement's Jacobian, the field-model
        # error a Gauss-Markov process whose cross-covariances decay by exp(-dt/tau)
        # (_decay_field_model); its own block stays at the stationary variance
        self._dir_blocks = tuple(b for b in CONSIDER_BLOCK_NAMES if b in self.index)
        self.field_tau_s = fcfg["field_model_tau_s"]
        self._field_t = 0.0  # filter time the db_field cross-covariances are decayed to
        if "db_field" in self.index:
            f = self.index["db_field"]
            self._p_field_rows = self.P[f, :]
            self._p_field_cols = self.P[:, f]
            self._p_field_rows_t = self._p_field_rows.T
            self._p_field_block = self.P[f, f]
            self._field_block0 = np.diag(self.P0_diag[f])
        else:
            self._p_field_rows = None
        self._h2x3 = np.zeros((2, 3))
        self._a33 = np.zeros((3, 3))
        self._am33 = np.zeros((3, 3))

        # ---- noise and gates (the tunables: _load_tunables, retune)
        self.stats = tuple(InnovationStats() for _ in Meas)
        self._load_tunables(cfg)

        # ---- status and counters
        self._st = _NOT_INIT
        self.counters = {"imu_samples": 0, "imu_invalid": 0, "imu_out_of_range": 0,
                         "time_backwards": 0,
                         "time_jumps": 0, "coasted": 0, "covariance_repairs": 0,
                         "divergences": 0, "reinitializations": 0, "gate_reinits": 0,
                         "reinit_requests": 0, "reinit_sensor_resets": 0}
        # arrays, not lists: they carry a restart in progress between frames, so they are
        # under the state seal (flight.fsw.param_guard.FILTER_ARRAYS)
        self._reinit_have = np.zeros(3, dtype=np.bool_)  # position, velocity, attitude taken
        self._reinit_t = np.full(3, math.nan)  # their measurement times (s, filter time)
        self._reinit_r = np.zeros(3)  # position and velocity taken (GCRF) at those times
        self._reinit_v = np.zeros(3)
        self._acc_eci = np.zeros(3)  # inertial acceleration of the last step (m/s^2)

        # ---- work arrays (propagation); see _build_phi for the factorisation
        self._u7 = np.zeros(7)  # [f_hat (m/s^2), omega_hat (rad/s), 1], body
        self._u7[6] = 1.0
        self._u7_mv = memoryview(self._u7)  # element reads as floats (the lever-arm term)
        self._q_mv = memoryview(self.q)
        self._f_hat = self._u7[0:3]
        self._omega_hat = self._u7[3:6]
        # the point [f, omega, 1] at which Phi is evaluated: _u7 itself, or _u7_lin with
        # f at its modelled true value in free fall (zero) and/or omega the estimated
        # true rate (see _update_linearisation_point)
        self._u7_lin = np.zeros(7)
        self._u7_lin[6] = 1.0
        self._omega_lin = self._u7_lin[3:6]
        # rate estimator: fast average and its sample count (0: restart at the next
        # sample), slow mean and its count, time of the last change (s), quiet (0/1)
        self._rate_fast = np.zeros(3)
        self._rate_slow = np.zeros(3)
        self._rate_k = 0.0
        self._rate_n = 0.0
        self._rate_change_t = -math.inf
        self._rate_quiet = 0.0
        self._att_corr = np.zeros(3)  # attitude corrections since the last sample (rad)
        self._u_phi = self._u7_lin if (self.free_fall or self.rate_tau_s > 0.0) else self._u7
        self._omega_prev = np.zeros(3)
        self._have_prev = False
        self._a_bi = np.zeros((3, 3))  # A(q): inertial -> body (updates, lever arm)
        self._a_t = np.zeros((3, 3))  # A(q-)^T of the current step
        self._adq = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # A(dq) of the step
        self._k_a_inv = np.eye(3)
        self._k_g_inv = np.eye(3)
        self._k_a_inv_flat = self._k_a_inv.reshape(9)
        self._k_g_inv_flat = self._k_g_inv.reshape(9)
        self._kinv_t = (_EYE_T, _EYE_T)  # the same as float tuples (scalar correction)
        self._imu_dirty = False
        self._imu_sk = any(self.active[b] for b in ("s_a", "gamma_a", "s_g", "gamma_g"))
        self._g_eci = np.zeros(3)
        self._ggrad = np.zeros((3, 3))
        self._ggrad_t = -math.inf
        self._pd_check_t = -math.inf
        self._inv_check_t = -math.inf
        self._pole = np.array([0.0, 0.0, 1.0])
        self._pole_t = (0.0, 0.0, 1.0)
        self._fx = np.zeros((3, 3))
        self._m33 = np.zeros((3, 3))
        self._jr33 = np.zeros((3, 3))
        self._vec3 = np.zeros(3)
        # transition factor: Phi_top[:, att and IMU columns] = D X, D (9x9), X (9x36);
        # one template product T [f, w, 1] gives R (54) and X (324) (see _build_phi)
        self._tpl = np.zeros((378, 7))
        self._tpl[:54] = kern.transition_template(self.dt_nominal_s)
        tpl_x = self._tpl[54:].reshape(9, 36, 7)
        tpl_x[0:3, 0:3, 6] = np.eye(3)
        self._sens_tpl = kern.sensitivity_templates()
        self._sens_tpl_k = (self._sens_tpl[0], self._sens_tpl[1])
        self._tpl_sens = (tpl_x[3:6, 12:24, :].reshape(3, 84), tpl_x[6:9, 24:36, :].reshape(3, 84))
        assert all(np.shares_memory(v, self._tpl) for v in self._tpl_sens)
        self._tpl_out = np.zeros(378)
        self._rr = self._tpl_out[:54].reshape(2, 3, 9)
        self._xfac = self._tpl_out[54:].reshape(9, 36)
        self._dfac = np.zeros((9, 9))
        self._dfac_rv = self._dfac[0:6].reshape(2, 3, 9)
        self._dense_runs = self._dense_column_runs()
        self._phi_dense = np.zeros((9, 36))

        self.phi_top = np.zeros((9, n))
        self._phi_out = (self.phi_top[:, 6:] if self._dense_runs is None else self._phi_dense)
        # the same copy as a column map for the compiled step: the dense column of each
        # state column, or -1 (the identity blocks, and b_q / b_p / b_v, which have none)
        self._colmap = np.full(n, -1.0)
        for state_cols, dense_cols in (self._dense_runs or ((slice(6, 42), slice(0, 36)),)):
            self._colmap[state_cols] = np.arange(dense_cols.start, dense_cols.stop)
        # accumulated mode: Phi_acc is the top of an n x n [[Phi_acc], [0, I]], so that
        # Phi_acc <- Phi_top [[Phi_acc], [0, I]] is one product (a strided in-place
        # add of the constant columns would use an 8 kB ufunc buffer)
        self._phi_acc_full = np.eye(n)
        self._phi_acc = self._phi_acc_full[:9]
        self._phi_new = np.zeros((9, n))
        self._q_acc = np.zeros((9, 9))
        self._phi_dd = np.zeros((9, 9))
        self._q_tmp99 = np.zeros((9, 9))
        self._qd = np.zeros((9, 9))
        self._t9n = np.zeros((9, n))
        self._t99 = np.zeros((9, 9))
        self._t9n_c = self._t9n[:, 9:]
        self._t9n_c_t = self._t9n[:, 9:].T
        self._acc_pending = False
        self._phi_h = math.nan
        for i in range(3):  # constant identity blocks of Phi_top
            self.phi_top[i, i] = 1.0
            self.phi_top[3 + i, 3 + i] = 1.0

        # ---- work arrays (updates), one set per row count 1..3
        # Gains are computed transposed (K^T = S^-1 H P, rows contiguous): U^T =
        # [K^T; C^T] and V^T = [S K^T - C^T; -K^T] make the expanded Joseph form
        # one (n x 2m)(2m x n) product, P += V U^T. _kgain / _c are n x m views.
        self._h = [np.zeros((m, n)) for m in (1, 2, 3)]
        # 3-row Jacobians keep one buffer per kind (constant bias blocks written
        # once); _h[2] is pointed at the buffer of the measurement being fused
        self._h_kind = tuple(np.zeros((3, n)) for _ in range(3))
        for kind, blk in ((Meas.POSITION, "b_p"), (Meas.VELOCITY, "b_v"), (Meas.QUATERNION, "b_q")):
            if blk in self.index:
                self._h_kind[kind][:, self.index[blk]] = np.eye(3)
        self._h[2] = self._h_kind[Meas.POSITION]
        self._neg_rt_wx = np.zeros((3, 3))  # -R^T [omega_E x], with the Earth orientation
        self._neg_rt_wx_flat = self._neg_rt_wx.reshape(9)
        self._ut = [np.zeros((2 * m, n)) for m in (1, 2, 3)]
        self._vt = [np.zeros((2 * m, n)) for m in (1, 2, 3)]
        self._kt = [u[:m] for m, u in zip((1, 2, 3), self._ut, strict=True)]
        self._ct = [u[m:] for m, u in zip((1, 2, 3), self._ut, strict=True)]
        self._kgain = [k.T for k in self._kt]
        self._c = [c.T for c in self._ct]
        self._vt_top = [v[:m] for m, v in zip((1, 2, 3), self._vt, strict=True)]
        self._vt_bot = [v[m:] for m, v in zip((1, 2, 3), self._vt, strict=True)]
        self._vt_t = [v.T for v in self._vt]
        self._s = [np.zeros((m, m)) for m in (1, 2, 3)]
        self._s_inv = [np.zeros((m, m)) for m in (1, 2, 3)]
        self._y = [np.zeros(m) for m in (1, 2, 3)]
        self._dx = np.zeros(n)
        self._dx_att = self._dx[6:9]
        self._last_m = 3
        self._nn = np.zeros((n, n))
        self._nn2 = np.zeros((n, n))
        self._n3 = np.zeros((n, 3))
        self._3n = np.zeros((3, n))
        self._diag_view = np.einsum("ii->i", self.P)  # writeable view of diag(P)
        self._chol = np.zeros((n, n))
        self._chol_in = np.zeros((n, n))
        self._zero_prior = tuple(j for j in range(n) if self.P0_diag[j] == 0.0)
        self._zero_prior_mask = (self.P0_diag == 0.0).astype(float)  # for the compiled Cholesky
        # bound of a plausible estimate per error state (the invariant check): sensor
        # errors and measurement biases within _IMPLAUSIBLE_SIGMAS prior sigmas; r, v and
        # the attitude slot unbounded
        self._plausible_lim = _IMPLAUSIBLE_SIGMAS * np.sqrt(self.P0_diag)
        self._plausible_lim[0:9] = math.inf
        self._plausible_lim[self._plausible_lim == 0.0] = math.inf
        self._plausible_buf = np.zeros(self.n)
        self._plausible_hit = np.zeros(self.n, dtype=bool)
        self._sane_t = math.nan
        self._colv = np.zeros(n)
        self._p_dd = self.P[:9, :9]
        self._p_dc = self.P[:9, 9:]
        self._p_cd = self.P[9:, :9]
        self._p_att_rows = self.P[6:9, :]
        self._p_att_cols = self.P[:, 6:9]
        self._g33 = np.eye(3)
        self._g33_t = self._g33.T
        self._r_ecef = np.zeros(3)
        self._v_ecef = np.zeros(3)
        self._pred = np.zeros(3)
        self._u = np.zeros(3)
        self._ned = np.zeros((3, 3))
        self._a_ned_eci = np.zeros((3, 3))
        self._q_ned_eci = np.zeros(4)
        self._q_meas_i = np.zeros(4)
        self._proj = np.zeros((2, 3))
        self._r_meas = [np.zeros((m, m)) for m in (1, 2, 3)]
        self._omega_e = np.zeros(3)
        self._omega_e_x = np.zeros((3, 3))
        self.eo = frames.EarthOrientation()
        self._earth_t = math.nan
        self._nrw_t = math.nan  # _earth_t of _neg_rt_wx
        self._fast = False  # set below, with the compiled workspace
        self._earth_slow = -1  # EarthOrientation.n_slow_updates at the last pole refresh

        # ---- read-only views for the accessors
        def ro(a):
            v = a.view()
            v.flags.writeable = False
            return v

        self._ro = {name: ro(a) for name, a in
                    (("r", self.r), ("v", self.v), ("q", self.q), ("P", self.P))}
        self._ro.update({name: ro(a) for name, a in self._nominal.items()})

        # ---- compiled workspace: the buffers of the arrays above, held once (the arrays
        # are filled in place and never rebound), so that an update is one call with
        # scalar arguments (Mekf._update3). Subclasses that override _fuse or
        # _apply_correction (hil.analysis.budget.RecordingMekf) keep the step-by-step path.
        self._ws = None
        if self._core is not None:
            idx = self.index
            self._ws = self._core.Workspace(
                (self.P, self._chol, self._zero_prior_mask, self._phi_acc, self._q_acc,
                 self._t9n, self._xs, self.q, self._dx, self._att_corr, self._acc_eci,
                 self.lever_arm_body_m, self._omega_e, self._neg_rt_wx, self._y[2],
                 self._r_meas[2], self._ct[2], self._s[2], self._s_inv[2], self._kt[2],
                 *self._h_kind, *(self.stats[k].innovation for k in range(3)),
                 *(self.stats[k].sigma for k in range(3)),
                 self.s_a, self.gamma_a, self.s_g, self.gamma_g, self._k_a_inv, self._k_g_inv,
                 self._sens_tpl_k[0], self._sens_tpl_k[1], self._tpl_sens[0], self._tpl_sens[1],
                 self._u7, self._omega_prev, self._g_eci, self._a_t, self._dfac, self._pole,
                 _GRAVITY_CONSTANTS, self._tpl, self._u_phi, self._tpl_out, self._phi_out,
                 self._omega_lin, self.phi_top, self._qd, self.b_a, self.b_g, self._gain_keep,
                 self._colmap),
                idx["att"].start, idx["b_q"].start if "b_q" in idx else -1, self._i_bp,
                self._i_bv, OMEGA_EARTH_RAD_S)
        self._fast = (self._ws is not None and type(self)._fuse is Mekf._fuse
                      and type(self)._apply_correction is Mekf._apply_correction)
        # one call per IMU step (Mekf._step), reduced layouts too (the active columns
        # through _colmap), unless a subclass intercepts the transition
        # (hil.analysis.budget.RecordingMekf records it)
        self._fast_step = (self._ws is not None
                           and type(self)._build_phi is Mekf._build_phi
                           and type(self)._propagate_covariance is Mekf._propagate_covariance
                           and type(self)._apply_transition is Mekf._apply_transition)
        # the public methods of the compiled backend in one call each (Workspace.propagate,
        # .gps, .quaternion: the nominal call; they return None, having changed nothing,
        # for every other call, which the Python below then handles), unless a subclass
        # intercepts a step the call would skip
        self._rate_point = self._u_phi is self._u7_lin  # Workspace.propagate: Python path
        # (the gyro and accelerometer bias random walks are added inside Workspace.propagate,
        # and the GPS velocity's lever-arm term removed inside Workspace.gps)
        self._whole = (self._fast and self._fast_step
                       and all(getattr(type(self), f) is getattr(Mekf, f)
                               for f in _WHOLE_SKIPS + ("_add_bias_walk",
                                                        "_remove_lever_arm_velocity")))
        if self._whole:
            self._ws.bind(tuple(self.stats[k].threshold for k in range(3)), self.stats,
                          _layout._STATUS_CACHE, _status_word, Reject.GATE, Reject.INVALID,
                          Reject.NONE, (self._u7_lin, self._rate_fast, self._rate_slow),
                          self._plausible_lim,
                          self.index["b_g"].start if "b_g" in self.index else -1,
                          self.index["b_a"].start if "b_a" in self.index else -1)
        # attitudes from directions with a b_q block (a consider state, mekf_config): b_q is
        # the sensors' common misalignment and rotates the direction measurements too
        # (update_vector): views of the 2-row Jacobian's b_q and attitude columns
        self._h1_vec_bq = ((self._h[1][:, self.index["b_q"]], self._h[1][:, self.index["att"]])
                           if "b_q" in self.index and fcfg["attitude_source"] == "vectors"
                           else None)
        # the consider blocks' columns (update_quaternion's sens, update_vector): views held
        # once; sens is copied into _sens_buf (shape-checked there)
        self._sens_buf = np.zeros((3, 9))
        hq, h1 = self._h_kind[Meas.QUATERNION], self._h[1]
        self._hq_consider = tuple((hq[:, self.index[b]], self._sens_buf[:, 3 * j:3 * j + 3])
                                  for j, b in enumerate(CONSIDER_BLOCK_NAMES) if b in self.index)
        self._h1_mag = ((h1[:, self.index["phi_mag"]], h1[:, self.index["att"]])
                        if "phi_mag" in self.index else None)
        self._h1_field = h1[:, self.index["db_field"]] if "db_field" in self.index else None
        self._step_flags = (_WS_COV | (_WS_ACC if self.accumulate else 0)
                            | (_WS_RATE if self.rate_tau_s > 0.0 else 0))
        self._ws_flags = (_WF_APPLY | (_WF_JACOBIAN if self.reset_jacobian else 0)
                          | (_WF_ATTCORR if self.rate_tau_s > 0.0 else 0)
                          | (_WF_LEVER if self._has_lever_arm else 0))

    def _load_tunables(self, cfg: Mapping[str, Any]) -> None:
        """The values of :data:`flight.nav.mekf_config.TUNABLES` from ``cfg``: the white and
        bias-walk noise densities squared, the measurement variances, the gate thresholds
        (written in place: the compiled workspace holds their buffers) and the rate-change
        bound of the rate estimate (from the gyro white noise)."""
        fcfg, pn = cfg["filter"], cfg["process_noise"]
        self.q_accel = pn["accel_m_s2_per_sqrt_hz"] ** 2  # (m/s^2)^2 / Hz
        self.q_gyro = pn["gyro_rad_s_per_sqrt_hz"] ** 2  # (rad/s)^2 / Hz
        if fcfg["omitted"] == "process_noise":  # omitted blocks absorbed by added white noise
            self.q_accel += fcfg["omitted_accel_noise_m_s2_per_sqrt_hz"] ** 2
            self.q_gyro += fcfg["omitted_gyro_noise_rad_s_per_sqrt_hz"] ** 2
        # gyro bias random walk, (rad/s^2)^2 / Hz: b_g' = w_b (_add_bias_walk; the compiled
        # propagate reads the attribute at every call too)
        self.q_gyro_bias = pn["gyro_bias_rad_s2_per_sqrt_hz"] ** 2
        # accelerometer bias random walk, (m/s^3)^2 / Hz: b_a' = w_a (_add_bias_walk)
        self.q_accel_bias = pn["accel_bias_m_s3_per_sqrt_hz"] ** 2
        # a rate change: the fast average leaves the slow mean by rate_change_sigma of
        # its sigmas, sigma_sample / sqrt(n_f) = q_g / sqrt(n_f dt) (rad/s)
        self._rate_change = fcfg["rate_change_sigma"] * pn["gyro_rad_s_per_sqrt_hz"]
        ms = cfg["measurement_sigma"]
        self.r_pos_var = ms["gps_position_m"] ** 2
        self.r_vel_var = ms["gps_velocity_m_s"] ** 2
        self.r_quat_var = ms["quaternion_rad"] ** 2
        gates = cfg["gate"]
        for kind, key in ((Meas.POSITION, "gps_position_sigma"),
                          (Meas.VELOCITY, "gps_velocity_sigma"),
                          (Meas.QUATERNION, "quaternion_sigma"), (Meas.VECTOR, "vector_sigma")):
            for dof in (1, 2, 3):
                self.stats[kind].threshold[dof] = gate_threshold(gates[key], dof)

    def retune(self, config: Mapping[str, Any]) -> None:
        """Take the tunables of ``config`` (validated, e.g. by
        :func:`flight.nav.mekf_config.with_value`), which must equal this filter's config
        in every other key (ValueError otherwise, nothing changed): noise densities,
        measurement sigmas and gates apply from the next propagate or update, on both
        backends (the discrete Q of the current step length is rebuilt now). State and
        covariance are untouched. Not for the cyclic path (a ground command: it allocates).
        A filter under :class:`flight.fsw.param_guard.ParamGuard` is retuned through
        :meth:`ParamGuard.apply_parameter`, which keeps its CRC and reference in step."""
        def strip(c):
            out = copy.deepcopy(dict(c))
            for key in TUNABLES:
                table, name = key.split(".")
                out[table] = dict(out[table])
                out[table].pop(name, None)
            return out

        if strip(config) != strip(self.config):
            raise ValueError("retune: the new config differs in a key that is not a tunable "
                             f"({', '.join(TUNABLES)})")
        self.config = copy.deepcopy(dict(config))
        self._load_tunables(self.config)
        if math.isfinite(self._phi_h):  # Q of the current step (else built at the first step)
            self._process_noise(self._phi_h)

    def _initial_variances(self, s: Mapping[str, float]) -> np.ndarray:
        per_block = {
            "r": [s["position_m"]] * 3, "v": [s["velocity_m_s"]] * 3,
            "att": [s["attitude_rad"]] * 3, "b_q": [s["b_q_rad"]] * 3,
            "b_p": [s["b_p_m"]] * 3, "b_v": [s["b_v_m_s"]] * 3, "b_a": [s["b_a_m_s2"]] * 3,
            "s_a": [s["s_a"]] * 3,
            "gamma_a": [s["accel_misalignment_rad"]] * 3 + [s["accel_nonorthogonality_rad"]] * 3,
            "b_g": [s["b_g_rad_s"]] * 3, "s_g": [s["s_g"]] * 3,
            "gamma_g": [s["gyro_misalignment_rad"]] * 3 + [s["gyro_nonorthogonality_rad"]] * 3,
            "phi_mag": [s["mag_misalignment_rad"]] * 3, "phi_css": [s["sun_misalignment_rad"]] * 3,
            "db_field": list(s["field_model_ned_nt"]),
        }
        d = np.zeros(self.n)
        for b in self.blocks:
            d[self.index[b]] = np.square(per_block[b])
        # A zero prior variance is a perfectly known constant; keep it exactly zero.
        return d

    # ------------------------------------------------------------------ time

    def jd_tt(self, t_s: float) -> float:
        """TT Julian date of filter time ``t_s`` (s since the config epoch)."""
        return self._jd_tt0 + t_s / 86400.0

    # ------------------------------------------------------------------ init

    def initialize(self, t_s: float, r_eci_m, v_eci_m_s, q_body_eci) -> None:
        """Start the filter at ``t_s`` with the given state and the configured P0."""
        r = np.asarray(r_eci_m, dtype=float)
        v = np.asarray(v_eci_m_s, dtype=float)
        q = quat.normalize(q_body_eci)
        if r.shape != (3,) or v.shape != (3,) or not (np.all(np.isfinite(r))
                                                      and np.all(np.isfinite(v))):
            raise ValueError("initialize: r_eci_m and v_eci_m_s must be finite 3-vectors")
        if not math.isfinite(t_s):
            raise ValueError("initialize: t_s must be finite")
        self.t_s = float(t_s)
        self.r[:] = r
        self.v[:] = v
        self.q[:] = q
        self._reset_covariance()
        self._refresh_imu_correction()
        self._have_prev = False
        self._update_earth(self.t_s)
        self._ggrad_t = -math.inf
        # the health checks run from the new time on (a start at an earlier time than the
        # last check would otherwise hold them off until the clock passed it again)
        self._inv_check_t = self._pd_check_t = -math.inf
        self._sane_t = math.nan
        self._st = 0

    def _reset_covariance(self) -> None:
        self.P.fill(0.0)
        self._diag_view[:] = self.P0_diag
        self._phi_acc.fill(0.0)
        self._phi_acc[:, :9] = np.eye(9)
        self._q_acc.fill(0.0)
        self._acc_pending = False
        self._field_t = self.t_s

    # ------------------------------------------------------------------ state transfer

    _STATE_ARRAYS = ("r", "v", "q", "P", "b_q", "b_p", "b_v", "b_a", "s_a", "gamma_a", "b_g",
                     "s_g", "gamma_g", "_omega_prev", "_phi_acc", "_q_acc", "_ggrad", "_u7_lin",
                     "_rate_fast", "_rate_slow", "_att_corr")
    _STATE_SCALARS = ("_ggrad_t", "_pd_check_t", "_inv_check_t", "_rate_k", "_rate_n",
                    "_rate_change_t", "_rate_quiet")
    # added after checkpoints existed: absent from an old state, the rate estimator
    # restarts at the next sample
    _STATE_LATER = frozenset(("_u7_lin", "_rate_fast", "_rate_slow", "_att_corr", "_rate_k",
                              "_rate_n", "_rate_change_t", "_rate_quiet"))

    def state(self) -> dict[str, Any]:
        """Everything needed to continue this filter exactly: named copies (for checkpoints).

        Arrays are copied; scalars are plain floats/ints. Feed the result to
        :meth:`restore_state` of a filter built with the same configuration.
        """
        self._flush()
        self._decay_field_model()
        out: dict[str, Any] = {k: np.array(getattr(self, k)) for k in self._STATE_ARRAYS}
        out.update({k: float(getattr(self, k)) for k in self._STATE_SCALARS})
        out.update(t_s=float(self.t_s), status=int(self.status),
                   have_prev=bool(self._have_prev), n=int(self.n),
                   reinit_have=[bool(h) for h in self._reinit_have])
        return out

    def restore_state(self, st: Mapping[str, Any]) -> None:
        """Load a :meth:`state` dict; raises ValueError if it does not fit this layout."""
        if int(st["n"]) != self.n:
            raise ValueError(f"restore_state: state has {st['n']} error states, filter has {self.n}")
        restart = False
        for k in self._STATE_ARRAYS:
            if k in self._STATE_LATER and k not in st:
                restart = True
                continue
            src = np.asarray(st[k], dtype=float)
            dst = getattr(self, k)
            if src.shape != dst.shape:
                raise ValueError(f"restore_state: '{k}' has shape {src.shape}, expected {dst.shape}")
            dst[...] = src
        self.t_s = float(st["t_s"])
        self._field_t = self.t_s  # state() decayed the field-model cross-covariances to t_s
        self._st = int(MekfStatus(int(st["status"])))
        self._have_prev = bool(st["have_prev"])
        # a restart in progress collects its three measurements again: the values taken
        # before the checkpoint are not part of it (``reinit_have`` is kept in the dict
        # for the checkpoint format)
        self._reinit_have.fill(False)
        self._acc_pending = False
        self._refresh_imu_correction()
        self._earth_t = math.nan
        self._earth_slow = -1
        self._update_earth(self.t_s)  # slow precession-nutation part: recomputed now
        for k in self._STATE_SCALARS:
            if k in self._STATE_LATER and k not in st:
                restart = True
                continue
            setattr(self, k, float(st[k]))
        if restart:
            self._rate_k = 0.0  # the rate estimator restarts at the next sample
        self._phi_h = math.nan
        self._sane_t = math.nan
        if self._st & _NOT_INIT:
            return
        self._build_gravity_block()

    def __deepcopy__(self, memo) -> Mekf:
        # A field-by-field deepcopy would break the internal views (diag(P), the
        # read-only accessors, the sensitivity buffers): rebuild, then load the state.
        twin = Mekf(self.config)
        twin.restore_state(self.state())
        twin.eo = copy.deepcopy(self.eo, memo)  # same slow-part epoch: bit-identical
        twin._earth_t = math.nan
        twin._earth_slow = -1
        twin._update_earth(twin.t_s)
        for kind in Meas:
            a, b = self.stats[kind], twin.stats[kind]
            b.accepted, b.rejected, b.last_reject = a.accepted, a.rejected, a.last_reject
            b.reject_counts[:] = a.reject_counts
        twin.counters.update(self.counters)
        return twin

    # ------------------------------------------------------------------ accessors

    @property
    def status(self) -> MekfStatus:
        """The status word (:class:`MekfStatus` bits)."""
        return _status_word(self._st)

    @status.setter
    def status(self, value: int) -> None:
        self._st = int(value)

    @property
    def position_eci_m(self) -> np.ndarray:
        """IMU position, GCRF (m); read-only view."""
        return self._ro["r"]

    @property
    def velocity_eci_m_s(self) -> np.ndarray:
        """IMU velocity, GCRF (m/s); read-only view."""
        return self._ro["v"]

    @property
    def q_body_eci(self) -> np.ndarray:
        """Attitude ``q_body_eci`` (JPL, scalar last); read-only view."""
        return self._ro["q"]

    @property
    def covariance(self) -> np.ndarray:
        """Error-state covariance (n x n), read-only view (flushed first, and the field-model
        block's cross-covariances decayed to the filter time)."""
        self._flush()
        self._decay_field_model()
        return self._ro["P"]

    def sensor_error(self, name: str) -> np.ndarray:
        """Estimated error block (``"b_g"``, ``"s_a"``, ``"gamma_g"``, ...); read-only view."""
        return self._ro[name]

    def sigma(self, block: str, out: np.ndarray | None = None) -> np.ndarray:
        """1-sigma of a block (``"r"``, ``"v"``, ``"att"`` or a sensor block)."""
        self._flush()
        d = self._diag_view[self.index[block]]
        if out is None:
            return np.sqrt(np.maximum(d, 0.0))
        np.maximum(d, 0.0, out=out)
        return np.sqrt(out, out=out)

    def linearization(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(H, R, y)`` of the most recent measurement that reached the gate (views).

        For analysis (linear covariance analysis, error budgets) and tests:
        ``H`` is m x n in the error-state layout :attr:`index`, ``R`` the
        measurement covariance and ``y`` the innovation.
        """
        i = self._last_m - 1
        return self._h[i], self._r_meas[i], self._y[i]

    def gain(self) -> np.ndarray:
        """Kalman gain (n x m) of the most recent accepted update (view)."""
        return self._kgain[self._last_m - 1]

    def innovation(self, kind: Meas) -> InnovationStats:
        """Innovation statistics of the last update of ``kind``."""
        return self.stats[kind]
