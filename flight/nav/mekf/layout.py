"""State layout, status words, measurement kinds and the filter's constants.

:data:`BLOCK_SIZES` (error-state blocks, order :data:`flight.nav.mekf_config.BLOCK_NAMES`),
:class:`MekfStatus` (the status word), :class:`Meas` and :class:`Reject` (measurement
kinds and rejection reasons), :class:`InnovationStats`; the compiled backend
:mod:`flight.nav._mekf_core` is looked up here (:data:`HAVE_COMPILED_CORE`) and the flag
words it shares with ``_mekf_core.c`` are defined here.
"""

from __future__ import annotations

import math
from enum import IntEnum, IntFlag

import numpy as np

from flight.env import gravity


try:  # the compiled hot path (flight/nav/_mekf_core.c), built by `pip install` where a C compiler is
    from flight.nav import _mekf_core as _core_module
except ImportError:  # pragma: no cover - not built: the numpy backend runs instead
    _core_module = None

HAVE_COMPILED_CORE = _core_module is not None
"""True when :mod:`flight.nav._mekf_core` is built (``filter.kernels = "auto"`` then uses it)."""

__all__ = ["MekfStatus", "Meas", "Reject", "BLOCK_SIZES", "OMEGA_EARTH_RAD_S",
           "HAVE_COMPILED_CORE", "InnovationStats"]

OMEGA_EARTH_RAD_S = 7.292115e-5
"""WGS-84 nominal mean angular velocity of the Earth (NIMA TR8350.2, 3rd ed.)."""

BLOCK_SIZES = {"r": 3, "v": 3, "att": 3, "b_q": 3, "b_p": 3, "b_v": 3, "b_a": 3, "s_a": 3,
               "gamma_a": 6, "b_g": 3, "s_g": 3, "gamma_g": 6,
               "phi_mag": 3, "phi_css": 3, "db_field": 3}

_GRAVITY_CONSTANTS = np.array((gravity.GM_EARTH_M3_S2, gravity.A_EARTH_M,
                               gravity.GRAVITY_MIN_RADIUS_M) + gravity.J_N)
_GRAVITY_CONSTANTS.flags.writeable = False
"""flight.env.gravity's constants for the compiled strapdown: [GM, a, r_min, J_0..J_6]."""
_GRAVITY_GRADIENT_INTERVAL_S = 1.0  # gradient enters Phi as G*dt ~ 1e-8: refresh at 1 Hz
_PD_CHECK_INTERVAL_S = 1.0  # full positive-definiteness check (in-place Cholesky)
_REINIT_PLAUSIBLE_SIGMAS = 5.0  # sensor-error estimates beyond this are reset at a restart
_IMPLAUSIBLE_SIGMAS = 10.0  # an estimate beyond this many prior sigmas is a divergence
_INVARIANT_CHECK_INTERVAL_S = 0.1  # finiteness / unit-q / variance checks while propagating


class MekfStatus(IntFlag):
    """Bits of the filter status word (reaches telemetry unchanged)."""

    OK = 0
    NOT_INITIALIZED = 1 << 0
    IMU_INVALID = 1 << 1  # last IMU sample non-finite or out of range: skipped, time base kept
    TIME_BACKWARDS = 1 << 2  # last IMU sample older than the filter time: skipped
    TIME_JUMP = 1 << 3  # forward gap > max_gap_s: state re-initialisation requested
    COASTED = 1 << 4  # last sample bridged a gap larger than 1.5 nominal steps
    POS_REJECTED = 1 << 5  # last GPS position update rejected (reason: innovation())
    VEL_REJECTED = 1 << 6
    QUAT_REJECTED = 1 << 7
    VEC_REJECTED = 1 << 8
    COVARIANCE_REPAIRED = 1 << 9  # a non-positive variance was detected and repaired
    DIVERGED = 1 << 10  # invariant broken (P not PD / q or state non-finite)
    REINIT_PENDING = 1 << 11  # waiting for position, velocity and attitude to restart


class Meas(IntEnum):
    """Measurement kinds (index into the innovation statistics)."""

    POSITION = 0
    VELOCITY = 1
    QUATERNION = 2
    VECTOR = 3


class Reject(IntEnum):
    """Why the last measurement of a kind was rejected (NONE: accepted)."""

    NONE = 0
    GATE = 1
    INVALID = 2  # NaN / Inf / non-unit / zero input
    STALE = 3  # older than max_latency_s
    FUTURE = 4  # newer than the filter time by more than one IMU step
    NOT_INITIALIZED = 5
    GEOMETRY = 6  # e.g. a zero-length vector


# The status word is kept as a plain int on the hot path (an IntFlag operation
# costs about 1 us in CPython); the public ``status`` converts through a cache.
_NOT_INIT = int(MekfStatus.NOT_INITIALIZED)
_IMU_INVALID = int(MekfStatus.IMU_INVALID)
_TIME_BACKWARDS = int(MekfStatus.TIME_BACKWARDS)
_TIME_JUMP = int(MekfStatus.TIME_JUMP)
_COASTED = int(MekfStatus.COASTED)
_REPAIRED = int(MekfStatus.COVARIANCE_REPAIRED)
_DIVERGED = int(MekfStatus.DIVERGED)
_REINIT = int(MekfStatus.REINIT_PENDING)
_STEP_FLAGS = _IMU_INVALID | _TIME_BACKWARDS | _COASTED | _TIME_JUMP
_MEAS_BIT = (int(MekfStatus.POS_REJECTED), int(MekfStatus.VEL_REJECTED),
             int(MekfStatus.QUAT_REJECTED), int(MekfStatus.VEC_REJECTED))
_STATUS_CACHE: dict[int, MekfStatus] = {}

# flags of flight.nav._mekf_core.Workspace.update (the same values as in _mekf_core.c)
_WF_PREPARE = 1  # first gain of the filter step: flush, symmetrise, Cholesky proof
_WF_PENDING = 2  # an accumulated transition is pending
_WF_APPLY = 4  # apply an accepted update (not while re-initialising)
_WF_JACOBIAN = 8  # covariance reset Jacobian of the attitude reset
_WF_ATTCORR = 16  # add the attitude correction to the rate estimate's _att_corr
_WF_LEVER = 32  # GPS position: non-zero lever arm
_NEG_INF = -math.inf
# flags of flight.nav._mekf_core.Workspace.step
_WS_COV = 1  # not re-initialising: transition factor and covariance
_WS_ACC = 2  # accumulated covariance mode
_WS_RATE = 4  # attitude block of D at the estimated rate


def _status_word(v: int) -> MekfStatus:
    s = _STATUS_CACHE.get(v)
    if s is None:  # at most 2^13 distinct words: bounded
        s = _STATUS_CACHE[v] = MekfStatus(v)
    return s


class InnovationStats:
    """Per-measurement-kind innovation statistics (preallocated, read-only use).

    ``innovation`` holds the last innovation (ECEF m, ECEF m/s, body rad, or
    tangent-plane components), ``sigma`` the square roots of the diagonal of
    its covariance S, ``nis`` the normalised innovation squared, ``test_ratio``
    ``nis / gate_threshold`` (> 1 means rejected by the gate), ``dim`` the
    number of rows used.
    """

    __slots__ = ("innovation", "sigma", "nis", "test_ratio", "dim", "accepted", "rejected",
                 "last_reject", "reject_counts", "threshold", "t_s", "consecutive_gate")

    def __init__(self) -> None:
        self.innovation = np.zeros(3)
        self.sigma = np.zeros(3)
        self.nis = 0.0
        self.test_ratio = 0.0
        self.dim = 0
        self.accepted = 0
        self.rejected = 0
        self.last_reject = Reject.NONE
        self.reject_counts = np.zeros(len(Reject), dtype=np.int64)
        self.threshold = np.zeros(4)  # by dimension 0..3
        self.t_s = float("nan")
        self.consecutive_gate = 0


