"""Bench mode: the flight filter over recorded IMU/magnetometer arrays on the ground.

:func:`estimate` runs :class:`flight.nav.mekf.Mekf` (the flight filter, unmodified)
over ``(N, 3)`` gyro, accelerometer and magnetometer arrays sampled at a fixed
rate, as a bench or lab dataset gives them, and returns the attitude history
relative to the local North-East-Down frame in the project convention
(``[x, y, z, w]``, JPL, ``A(q)`` maps NED -> body; :mod:`flight.math.quat`).
:func:`run` returns the same history with per-sample statuses and counters.

On-ground bench mode (what replaces orbit and GPS)
--------------------------------------------------
* **Filter blocks**: r, v, attitude, ``b_a``, ``b_g``, ``s_g``. On a bench the
  GPS biases (``b_p``, ``b_v``) have no GPS to act on, the derived-quaternion
  bias ``b_q`` is not separable from a mounting offset without an external
  reference, and the accelerometer scale factors and the misalignments
  (``s_a``, ``gamma_*``) are not observable from the few rotations of a lab
  run; they are held at zero (calibrate them beforehand). The gyro bias is the
  term that matters and is observable from every rest period; the
  accelerometer bias keeps the zero-velocity constraint from being forced onto
  the tilt. The gyro scale factors ``s_g`` are carried with the datasheet's
  tolerance as prior (``filter.s_g_sigma``, 0.02: MPU-9150/MPU-6500 datasheets
  give +-3 % initial sensitivity tolerance) mainly so that the attitude
  covariance grows with the angle turned, as a scale error makes the attitude
  error grow: without it the filter is overconfident after fast turns, its
  innovation gate refuses the field and gravity that would correct it, and on
  the LSM9DS0 robot recordings (gyro 12 % low) it drifted past 30 deg
  (docs/real_data.md). ``0`` leaves the block out.
* **Position and velocity**: the device sits at a fixed site (ECEF,
  ``site_ecef_m``; default 45 deg N, 0 deg E, 0 m on WGS-84 - only the
  latitude matters, through gravity and the Earth rate). Instead of GPS the
  filter gets, at ``pseudo.rate_hz``, a fixed-position pseudo-measurement
  (``update_gps_position`` with the site, sigma ``pseudo.position_sigma_m``)
  and a zero-velocity one (``update_gps_velocity`` with zero ECEF velocity,
  sigma ``pseudo.velocity_sigma_m_s``). The filter navigates in GCRF as in
  orbit, so the Earth rate (15 deg/h) the gyros sense and the centripetal
  part of the specific force are modelled, not ignored. The zero-velocity
  update levels the filter (a tilt error makes the velocity drift; INS
  zero-velocity alignment, Groves, *Principles of GNSS, Inertial, and
  Multisensor Integrated Navigation Systems*, 2nd ed., 2013, sec. 15.3).
* **Attitude measurement**: TRIAD (:class:`flight.nav.attitude_measurement.AttitudeMeasurement`,
  the flight builder) with the magnetometer and **gravity** as the second
  vector: at rest the accelerometer measures the specific force ``f = -g``,
  pointing **up** (``[0, 0, -1]`` in NED); the builder's window tests (1 g,
  steady) decide when it is usable. It is fused with
  ``Mekf.update_quaternion(frame="ned")`` and the TRIAD covariance. While the
  device moves (gravity window not steady) the magnetometer alone is fused
  as a direction (``Mekf.update_vector``) so the heading stays observed.
* **Magnetic reference**: ``mag_ref_ned_nt`` when given (then the output is
  relative to the NED whose North that reference uses, normally true North).
  With ``None`` it is taken from the first rest period of the data
  (:func:`find_rest`): with ``d`` the mean specific-force direction (up) and
  ``m`` the mean field, the vertical component is ``Z = -m.d`` (down
  positive) and the horizontal ``H = |m + Z d|``, so the reference is
  ``[H, 0, Z]`` in a **magnetic-north** NED and the output is relative to
  that frame (declination unknown, as a lab dataset aligned to magnetic
  north needs). The filter starts at the first sample of that rest period
  with the rest TRIAD attitude; earlier samples are NaN (status
  ``NOT_INITIALIZED``).

Magnetic disturbances
---------------------
A magnet or steel nearby changes the measured field. Each magnetometer
sample at the pseudo rate is tested before use (:class:`BenchStatus` bits):

* ``MAG_NORM``: ``| |m| / |B_ref| - 1 | > mag.norm_tolerance``;
* ``MAG_DIP``: the dip angle of ``m`` against the filter's down direction
  differs from the reference dip by more than ``mag.dip_tolerance_deg``
  (also TRIAD's own separation test, ``INCONSISTENT``);
* ``MAG_GATE``: the filter's chi-square innovation gate rejected it.

A disturbed sample is **skipped** (not fused, the heading coasts on the
gyros), and the magnetometer stays unused for ``mag.holdoff_s`` after the
last disturbed sample, so the edges of a disturbance are not followed
either. Gravity alone (``update_vector`` against up) keeps the tilt meanwhile.
Every bit is counted in :attr:`BenchResult.counters` and logged at INFO.

Motion, acceleration and recovery (detectors in :mod:`flight.disturbance`)
------------------------------------------------------------------------
* **Rest** (``AT_REST``): low-passed gyro norm and specific-force deviation
  below ``motion.rest_*`` for ``motion.rest_min_s``. The zero-velocity and
  fixed-position pseudo-measurements are tight (``pseudo.velocity_sigma_m_s``,
  ``position_sigma_m``) only at rest; while moving they are loose
  (``pseudo.moving_*``: a hand or a robot carries the device at up to
  ~1.5 m/s about its site; a tight zero velocity then tilts the filter). The
  gyro bias is estimated by the filter from the rest periods (zero velocity,
  gravity and field all tight there).
* **Gravity** (``ACCEL_DISTURBED`` when not usable): the specific force,
  low-passed with the body rotation carried (no lag in a turn), is fused as
  up only when within ``motion.gravity_g_tolerance_m_s2`` of 1 g and steady
  (``motion.gravity_steady_m_s2``), with a sigma that grows with its
  deviation and its 1 g misfit.
* **Recovery** (``REINIT``, ``BenchResult.reinits``): when the filter's
  status word has DIVERGED / REINIT_PENDING, or the time-average NIS of the
  gravity updates over ``recovery.window`` exceeds ``recovery.nis_limit``
  (the tilt disagrees with a steady 1 g), and the device has been still for
  0.3 s, the filter is re-initialised from TRIAD (low-passed gravity, field)
  provided the field passes its own norm and dip tests against the
  accelerometer's down (``recovery.norm_tolerance``, ``dip_tolerance_deg``),
  at most every ``recovery.min_interval_s``. A rejected field does not feed
  the monitor: it may be the field's fault.

Known limits: a disturbance that keeps the field's magnitude and dip and only
turns it about the vertical is caught only by the innovation gate; after a
long coast the gate can reject a correct field and, since field rejections do
not trigger a restart, the heading is re-acquired only through a tilt-driven
restart; a sustained horizontal acceleration below ~3 m/s^2 passes the
gravity gate (weakened, not refused).

Options are validated by :mod:`flight.config` against :data:`SCHEMA`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Any

import numpy as np

from flight.math import frames, quat
from flight.nav.attitude_measurement import AttitudeMeasurement, MeasStatus
from flight.nav import disturbance
from flight.config import Field, in_range, positive, validate
from flight.nav.mekf import Meas, Mekf, MekfStatus, Reject
from flight.nav.triad import triad

__all__ = ["estimate", "run", "find_rest", "BenchResult", "BenchStatus", "GpsTrack", "SCHEMA",
           "DEFAULT_SITE_ECEF_M", "mag_reference_from_rest"]

log = logging.getLogger(__name__)

G_NOMINAL_M_S2 = 9.80665
"""Standard gravity (m/s^2), CGPM 1901."""

DEFAULT_SITE_ECEF_M = np.array(frames.geodetic_to_ecef_scalar(math.radians(45.0), 0.0, 0.0))
"""Default bench site: 45 deg N, 0 deg E, 0 m (WGS-84), ECEF (m)."""

SCHEMA: dict[str, Any] = {
    "epoch_utc": Field(str, "2025-06-01T00:00:00Z", doc="UTC of the first sample"),
    "rest": {
        "window_s": Field(float, 1.0, check=positive, unit="s",
                          doc="sliding window of the rest detector"),
        "min_duration_s": Field(float, 2.0, check=positive, unit="s",
                                doc="shortest rest period used for the reference"),
        "gyro_std_rad_s": Field(float, 0.01, check=positive, unit="rad/s",
                                doc="per-axis gyro standard deviation at rest, at most"),
        "accel_std_m_s2": Field(float, 0.08, check=positive, unit="m/s^2",
                                doc="per-axis accelerometer standard deviation at rest"),
        "g_tolerance_m_s2": Field(float, 0.3, check=positive, unit="m/s^2"),
    },
    "pseudo": {
        "rate_hz": Field(float, 10.0, check=positive, unit="Hz",
                         doc="rate of position, zero-velocity and magnetometer updates"),
        "position_sigma_m": Field(float, 0.5, check=positive, unit="m"),
        "velocity_sigma_m_s": Field(float, 0.05, check=positive, unit="m/s",
                                    doc="zero-velocity sigma at rest"),
        "moving_velocity_sigma_m_s": Field(float, 1.5, check=positive, unit="m/s",
                                           doc="zero-velocity sigma while moving (a hand or "
                                               "robot carries the device at up to this)"),
        "moving_position_sigma_m": Field(float, 2.0, check=positive, unit="m",
                                         doc="fixed-position sigma while moving"),
    },
    "motion": {
        "rest_gyro_rad_s": Field(float, 0.035, check=positive, unit="rad/s",
                                 doc="low-passed gyro norm below this: candidate rest"),
        "rest_accel_m_s2": Field(float, 0.5, check=positive, unit="m/s^2",
                                 doc="low-passed specific-force deviation below this"),
        "rest_min_s": Field(float, 0.5, check=positive, unit="s"),
        "gravity_tau_s": Field(float, 0.1, check=positive, unit="s",
                               doc="low-pass of the specific force used as gravity"),
        "gravity_g_tolerance_m_s2": Field(float, 0.6, check=positive, unit="m/s^2"),
        "gravity_steady_m_s2": Field(float, 0.8, check=positive, unit="m/s^2"),
        "lever_arm_max_m": Field(float, 0.0, check=in_range(0.0, 10.0), unit="m",
                                 doc="largest distance of the IMU from any axis the rig turns "
                                     "about: the gravity sigma adds |omega|^2 times it "
                                     "(flight.nav.disturbance.GravityGate)"),
    },
    "recovery": {
        "enabled": Field(bool, True, doc="re-initialise from TRIAD when inconsistent"),
        "window": Field(int, 20, check=in_range(2, 1000),
                        doc="gravity updates in the NIS consistency window"),
        "nis_limit": Field(float, 6.0, check=in_range(1.0, 1.0e6),
                           doc="mean NIS per degree of freedom that marks divergence"),
        "min_interval_s": Field(float, 2.0, check=in_range(0.0, 3600.0), unit="s"),
        "norm_tolerance": Field(float, 0.05, check=in_range(0.001, 1.0),
                                doc="field-norm test of the TRIAD re-initialisation"),
        "dip_tolerance_deg": Field(float, 3.0, check=in_range(0.1, 45.0), unit="deg",
                                   doc="dip test (against the accelerometer) of the same"),
    },
    "mag": {
        "sigma_nt": Field(float, 300.0, check=positive, unit="nT",
                          doc="per-axis magnetometer error after calibration"),
        "norm_tolerance": Field(float, 0.08, check=in_range(0.001, 1.0),
                                doc="relative field-magnitude error that marks a disturbance"),
        "dip_tolerance_deg": Field(float, 4.0, check=in_range(0.1, 45.0), unit="deg"),
        "holdoff_s": Field(float, 1.0, check=in_range(0.0, 60.0), unit="s",
                           doc="magnetometer unused this long after the last disturbance"),
        "gate_sigma": Field(float, 5.0, check=in_range(1.0, 8.0), unit="sigma",
                            doc="filter innovation gate of the TRIAD and vector updates"),
    },
    "gravity_sigma_m_s2": Field(float, 0.05, check=positive, unit="m/s^2",
                                doc="per-axis error of the rest accelerometer mean"),
    "filter": {
        "gyro_noise_rad_s_per_sqrt_hz": Field(float, 2.0e-3, check=positive),
        "accel_noise_m_s2_per_sqrt_hz": Field(float, 2.0e-2, check=positive),
        "b_g_sigma_rad_s": Field(float, 0.05, check=positive, unit="rad/s"),
        "b_a_sigma_m_s2": Field(float, 0.1, check=positive, unit="m/s^2"),
        "s_g_sigma": Field(float, 0.02, check=in_range(0.0, 0.5),
                           doc="prior sigma of the gyro scale-factor state s_g (0: not "
                               "estimated); MEMS datasheets give a +-3 % initial tolerance"),
    },
}
"""Bench-mode options (:func:`run` ``options=``); every key has a default."""


class BenchStatus(IntFlag):
    """Per-sample status bits of the bench run (0: nothing to report)."""

    OK = 0
    NOT_INITIALIZED = 1 << 0    # before the first rest period: output NaN
    TRIAD_FUSED = 1 << 1        # gravity + magnetometer TRIAD fused this sample
    MAG_VECTOR_FUSED = 1 << 2   # magnetometer direction fused (device moving)
    GRAVITY_FUSED = 1 << 3      # gravity direction only (magnetometer unused)
    MAG_NORM = 1 << 4           # field magnitude off the reference
    MAG_DIP = 1 << 5            # dip angle off the reference (or TRIAD INCONSISTENT)
    MAG_GATE = 1 << 6           # filter innovation gate rejected the magnetometer
    MAG_HOLDOFF = 1 << 7        # magnetometer unused: within holdoff of a disturbance
    MAG_INVALID = 1 << 8        # non-finite or zero magnetometer sample
    FILTER_FAULT = 1 << 9       # the filter status word has DIVERGED / REINIT bits
    REINIT = 1 << 10            # re-initialised from TRIAD (fault or inconsistent innovations)
    AT_REST = 1 << 11           # rest detected: tight zero-velocity pseudo-measurement
    ACCEL_DISTURBED = 1 << 12   # specific force off 1 g or unsteady: no gravity reference


_COUNTED = ("TRIAD_FUSED", "MAG_VECTOR_FUSED", "GRAVITY_FUSED", "MAG_NORM", "MAG_DIP",
            "MAG_GATE", "MAG_HOLDOFF", "MAG_INVALID", "FILTER_FAULT", "REINIT", "AT_REST",
            "ACCEL_DISTURBED")


@dataclass
class BenchResult:
    """Output of :func:`run`.

    ``q_ned_body``: (N, 4) attitude, ``A(q)`` maps NED -> body (NaN before the
    start). ``status``: (N,) :class:`BenchStatus` words. ``b_g_rad_s``: (N, 3)
    gyro bias estimate. ``mag_ref_ned_nt``: the reference used. ``rest``:
    (start, stop) sample indices of the first rest period. ``counters``:
    samples with each status bit, plus the filter's own counters.
    ``reinits``: (time s, reason) of each re-initialisation from TRIAD.
    ``att_cov_rad2``: (N, 3, 3) attitude-error covariance (rad^2, body
    frame: ``q_true = dq (x) q_est``) at the aiding epochs, NaN between them.
    """

    q_ned_body: np.ndarray
    status: np.ndarray
    b_g_rad_s: np.ndarray
    mag_ref_ned_nt: np.ndarray
    rest: tuple[int, int]
    counters: dict[str, int] = field(default_factory=dict)
    reinits: list[tuple[float, str]] = field(default_factory=list)
    att_cov_rad2: np.ndarray | None = None


def _check_arrays(gyro_rad_s, accel_m_s2, mag_nt, rate_hz):
    arrs = []
    for name, a in (("gyro_rad_s", gyro_rad_s), ("accel_m_s2", accel_m_s2), ("mag_nt", mag_nt)):
        a = np.asarray(a, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
        arrs.append(a)
    if not (arrs[0].shape[0] == arrs[1].shape[0] == arrs[2].shape[0]):
        raise ValueError("gyro_rad_s, accel_m_s2 and mag_nt must have the same length, got "
                         f"{arrs[0].shape[0]}, {arrs[1].shape[0]}, {arrs[2].shape[0]}")
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    return arrs


def find_rest(gyro_rad_s, accel_m_s2, rate_hz: float, options: dict | None = None
              ) -> tuple[int, int] | None:
    """First rest period ``(start, stop)`` (sample indices, stop exclusive), or None.

    A sample is at rest when the sliding window of ``rest.window_s`` centred
    on it has every per-axis gyro and accelerometer standard deviation below
    ``rest.gyro_std_rad_s`` / ``rest.accel_std_m_s2`` and a mean specific
    force within ``rest.g_tolerance_m_s2`` of 1 g. The first run of rest
    samples at least ``rest.min_duration_s`` long is returned.
    """
    cfg = validate(options or {}, SCHEMA, "<bench options>")["rest"]
    g = np.asarray(gyro_rad_s, dtype=float)
    a = np.asarray(accel_m_s2, dtype=float)
    n = g.shape[0]
    w = max(2, int(round(cfg["window_s"] * rate_hz)))
    if n < w:
        return None

    def moving(x):  # windowed mean and std of each column (valid windows only)
        c1 = np.cumsum(np.vstack([np.zeros((1, 3)), x]), axis=0)
        c2 = np.cumsum(np.vstack([np.zeros((1, 3)), x * x]), axis=0)
        m = (c1[w:] - c1[:-w]) / w
        v = (c2[w:] - c2[:-w]) / w - m * m
        return m, np.sqrt(np.maximum(v, 0.0))

    gm, gs = moving(g - np.nanmean(g, axis=0))  # centred: less cancellation in the sums
    am, as_ = moving(a)
    ok = (np.all(gs <= cfg["gyro_std_rad_s"], axis=1) & np.all(as_ <= cfg["accel_std_m_s2"], axis=1)
          & (np.abs(np.linalg.norm(am, axis=1) - G_NOMINAL_M_S2) <= cfg["g_tolerance_m_s2"]))
    ok &= np.all(np.isfinite(gs), axis=1) & np.all(np.isfinite(as_), axis=1)
    # window k covers samples [k, k + w); mark every sample of a rest window
    rest = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(ok):
        rest[k:k + w] = True
    need = max(w, int(round(cfg["min_duration_s"] * rate_hz)))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], rest.astype(np.int8), [0]])))
    for start, stop in zip(edges[0::2], edges[1::2], strict=True):
        if stop - start >= need:
            return int(start), int(stop)
    return None


def mag_reference_from_rest(accel_m_s2, mag_nt) -> np.ndarray:
    """Reference ``[H, 0, Z]`` (nT) in a magnetic-north NED from rest samples.

    ``accel_m_s2``, ``mag_nt``: (M, 3) samples of one rest period (body).
    The mean specific force points up, so down is ``d = -f/|f|``; ``Z = m.d``
    (positive down) and ``H = |m - Z d|`` (the horizontal part, which defines
    magnetic North).
    """
    f = np.mean(np.asarray(accel_m_s2, dtype=float), axis=0)
    m = np.mean(np.asarray(mag_nt, dtype=float), axis=0)
    d = -f / np.linalg.norm(f)
    z = float(m @ d)
    h = float(np.linalg.norm(m - z * d))
    if not (h > 0.0 and math.isfinite(h + z)):
        raise ValueError("rest period gives no horizontal field: cannot define magnetic North")
    return np.array([h, 0.0, z])


class _FixedField:
    """A magnetic 'model' returning one constant NED field (the reference), for the builder."""

    def __init__(self, b_ned_nt: np.ndarray):
        self.b_ned_nt = np.array(b_ned_nt, dtype=float)
        self._c = np.zeros((3, 3))

    def field_ecef(self, r_ecef_m, year, b_ecef_out, b_ned_out) -> int:
        lat, lon, _ = frames.ecef_to_geodetic_scalar(float(r_ecef_m[0]), float(r_ecef_m[1]),
                                                     float(r_ecef_m[2]))
        frames.ned_to_ecef_matrix(lat, lon, out=self._c)
        b_ned_out[:] = self.b_ned_nt
        np.matmul(self._c, self.b_ned_nt, out=b_ecef_out)
        return 0


def _filter_config(rate_hz: float, epoch_utc: str, cfg: dict) -> dict:
    f, p = cfg["filter"], cfg["pseudo"]
    blocks = ["b_a", "b_g"] + (["s_g"] if f["s_g_sigma"] > 0.0 else [])
    sig = {"s_g": f["s_g_sigma"]} if f["s_g_sigma"] > 0.0 else {}
    return {
        "epoch": {"utc": epoch_utc},
        "filter": {"blocks": blocks, "imu_rate_hz": float(rate_hz),
                   "max_latency_s": max(0.5, 2.0 / p["rate_hz"])},
        "gate": {"quaternion_sigma": cfg["mag"]["gate_sigma"],
                 "vector_sigma": cfg["mag"]["gate_sigma"]},
        "initial_sigma": {"position_m": p["position_sigma_m"],
                          "velocity_m_s": p["velocity_sigma_m_s"], "attitude_rad": 0.05,
                          "b_a_m_s2": f["b_a_sigma_m_s2"], "b_g_rad_s": f["b_g_sigma_rad_s"], **sig},
        "process_noise": {"gyro_rad_s_per_sqrt_hz": f["gyro_noise_rad_s_per_sqrt_hz"],
                          "accel_m_s2_per_sqrt_hz": f["accel_noise_m_s2_per_sqrt_hz"]},
    }


@dataclass(frozen=True)
class GpsTrack:
    """GPS fixes for :func:`run` instead of the bench pseudo-measurements.

    ``t_s`` (M,): fix times on the sample clock (s); ``r_ecef_m`` (M, 3);
    ``v_ecef_m_s`` (M, 3); ``horizontal_only``: the velocity has no vertical
    part (speed and course only); ``sigma_m``, ``sigma_m_s``: 1-sigma.
    """

    t_s: np.ndarray
    r_ecef_m: np.ndarray
    v_ecef_m_s: np.ndarray
    horizontal_only: bool = True
    sigma_m: float = 3.0
    sigma_m_s: float = 0.3


def run(gyro_rad_s, accel_m_s2, mag_nt, rate_hz: float, mag_ref_ned_nt=None, *,
        site_ecef_m=None, options: dict | None = None, t_s=None,
        gps: GpsTrack | None = None) -> BenchResult:
    """Bench-mode filter run with statuses; see the module docstring.

    ``gyro_rad_s`` (rad/s), ``accel_m_s2`` (specific force, m/s^2),
    ``mag_nt`` (nT): (N, 3) body-frame samples at ``rate_hz`` (Hz), sample
    ``k`` at ``k / rate_hz`` s. ``mag_ref_ned_nt``: (3,) reference field in
    NED (nT) or None (from the first rest period, magnetic North).
    ``site_ecef_m``: (3,) fixed ECEF position of the bench (m). ``options``:
    mapping validated against :data:`SCHEMA`. ``t_s``: (N,) increasing sample
    times (s) when the sampling is not uniform (foreign logs; ``rate_hz`` is
    then the nominal rate). ``gps``: fixes replacing the fixed-site and
    zero-velocity pseudo-measurements (a moving vehicle); the output is then
    relative to the NED at ``site_ecef_m`` (default the first fix). Raises
    ValueError for bad shapes, a bad site, or data without any rest period.
    """
    gyro, acc, mag = _check_arrays(gyro_rad_s, accel_m_s2, mag_nt, rate_hz)
    if t_s is None:
        times = np.arange(gyro.shape[0]) / float(rate_hz)
    else:
        times = np.asarray(t_s, dtype=float)
        if times.shape != (gyro.shape[0],) or not np.all(np.diff(times) > 0.0):
            raise ValueError("t_s must be (N,) strictly increasing sample times (s)")
    if gps is not None and site_ecef_m is None:
        site_ecef_m = np.asarray(gps.r_ecef_m, dtype=float)[0]
    cfg = validate(options or {}, SCHEMA, "<bench options>")
    rest = find_rest(gyro, acc, rate_hz, cfg)
    if rest is None:
        raise ValueError("no rest period found (see hil.loop.offline.SCHEMA['rest']): the bench mode "
                         "needs one to start the filter and to take the magnetic reference")
    r0, r1 = rest
    if mag_ref_ned_nt is None:
        b_ref = mag_reference_from_rest(acc[r0:r1], mag[r0:r1])
    else:
        b_ref = np.asarray(mag_ref_ned_nt, dtype=float)
        if b_ref.shape != (3,) or not np.all(np.isfinite(b_ref)) or not np.any(b_ref):
            raise ValueError(f"mag_ref_ned_nt must be a finite non-zero 3-vector (nT), "
                             f"got {mag_ref_ned_nt!r}")
    bench = _Bench(rate_hz, b_ref, site_ecef_m, cfg, times, gps)
    n = gyro.shape[0]
    out_q = np.full((n, 4), np.nan)
    out_bg = np.full((n, 3), np.nan)
    status = np.zeros(n, dtype=np.uint16)
    status[:r0] = BenchStatus.NOT_INITIALIZED
    bench.start(r0, acc[r0:r1].mean(axis=0), mag[r0:r1].mean(axis=0))
    out_p = np.full((n, 3, 3), np.nan)
    att = bench.mekf.index["att"]
    for k in range(r0, n):
        status[k] = bench.step(k, gyro[k], acc, mag[k], out_q[k])
        out_bg[k] = bench.mekf.b_g
        if (k - r0) % bench.decim == 0:  # after the epoch's updates: nothing left to flush
            out_p[k] = bench.mekf.covariance[att, att]
    counters = {name: int(np.count_nonzero(status & BenchStatus[name])) for name in _COUNTED}
    counters.update({f"filter_{k}": int(v) for k, v in bench.mekf.counters.items()})
    for kind in (Meas.POSITION, Meas.VELOCITY, Meas.QUATERNION, Meas.VECTOR):
        counters[f"{kind.name.lower()}_gate_rejects"] = int(
            bench.mekf.innovation(kind).reject_counts[Reject.GATE])
    log.info("bench run: %d samples from %d, magnetic reference %s nT, %s", n, r0,
             np.round(b_ref, 1).tolist(), counters)
    return BenchResult(out_q, status, out_bg, b_ref, rest, counters, list(bench.reinits), out_p)


_DISTURBED = int(BenchStatus.MAG_NORM | BenchStatus.MAG_DIP | BenchStatus.MAG_GATE)
_FAULT_BITS = int(MekfStatus.DIVERGED | MekfStatus.REINIT_PENDING)


class _Bench:
    """The per-sample bench loop around one :class:`Mekf` (state of :func:`run`)."""

    def __init__(self, rate_hz: float, b_ref: np.ndarray, site_ecef_m, cfg: dict,
                 times: np.ndarray, gps: GpsTrack | None):
        site = np.array(DEFAULT_SITE_ECEF_M if site_ecef_m is None else site_ecef_m,
                        dtype=float)
        if site.shape != (3,) or not np.all(np.isfinite(site)):
            raise ValueError(f"site_ecef_m must be a finite ECEF 3-vector (m), got {site_ecef_m!r}")
        lat, lon, h = frames.ecef_to_geodetic_scalar(*site.tolist())
        if not (-1.0e4 < h < 1.0e4):
            raise ValueError(f"site_ecef_m is {h:.0f} m from the ellipsoid: not a bench site")
        self.rate_hz = float(rate_hz)
        self.times = times
        self.gps = gps
        self._gps_next = 0
        self.site = site
        self.b_ref = b_ref
        self.b_ref_norm = float(np.linalg.norm(b_ref))
        self.mcfg, pcfg = cfg["mag"], cfg["pseudo"]
        self.sig_pos, self.sig_vel = pcfg["position_sigma_m"], pcfg["velocity_sigma_m_s"]
        self.decim = max(1, int(round(rate_hz / pcfg["rate_hz"])))
        self.sigma_mag_rad = self.mcfg["sigma_nt"] / self.b_ref_norm
        self.gravity_sigma = cfg["gravity_sigma_m_s2"]
        self.mekf = Mekf(_filter_config(rate_hz, cfg["epoch_utc"], cfg))
        self.eo = frames.EarthOrientation()
        self.jd_tt0 = self.mekf.epoch.jd_tt()
        self.jd_ut10 = self.mekf.epoch.jd_ut1(0.0)
        self.year = self.mekf.epoch.decimal_year()  # the field is constant: only a valid input
        self.c_ned_ecef = frames.ned_to_ecef_matrix(lat, lon)
        # same window tests as the flight builder's gravity source, ~0.2 s of samples
        gw = max(2, min(1000, int(round(0.2 * rate_hz))))
        self.gwin = gw
        self.g_tol = cfg["rest"]["g_tolerance_m_s2"]
        self.steady_tol = 0.15
        self.am = AttitudeMeasurement(
            _FixedField(b_ref), "gravity", earth=self.eo, mag_sigma_nt=self.mcfg["sigma_nt"],
            mag_model_sigma_nt=0.0, max_mismatch_deg=self.mcfg["dip_tolerance_deg"],
            gravity={"sigma_m_s2": self.gravity_sigma, "window_samples": gw,
                     "g_tolerance_m_s2": self.g_tol, "steady_tolerance_m_s2": self.steady_tol,
                     "window_max_s": 1.5 * gw / rate_hz, "max_age_s": 2.0 / rate_hz})
        mo = cfg["motion"]
        self.rest_det = disturbance.RestDetector(
            rate_hz, gyro_rad_s=mo["rest_gyro_rad_s"], accel_m_s2=mo["rest_accel_m_s2"],
            min_duration_s=mo["rest_min_s"])
        # the re-initialisation's own test: short and fast (a turn ends, TRIAD is valid at once)
        self.still = disturbance.RestDetector(
            rate_hz, gyro_rad_s=mo["rest_gyro_rad_s"], accel_m_s2=mo["rest_accel_m_s2"],
            tau_s=0.1, min_duration_s=0.3)
        self.grav = disturbance.GravityGate(
            rate_hz, tau_s=mo["gravity_tau_s"], g_tolerance_m_s2=mo["gravity_g_tolerance_m_s2"],
            steady_tolerance_m_s2=mo["gravity_steady_m_s2"], sigma_m_s2=self.gravity_sigma,
            lever_arm_max_m=mo["lever_arm_max_m"])
        self.magdist = disturbance.MagDisturbance(
            b_ref, norm_tolerance=self.mcfg["norm_tolerance"],
            dip_tolerance_deg=self.mcfg["dip_tolerance_deg"])
        rc = cfg["recovery"]
        self.recovery = rc["enabled"]
        self.reinit_interval = rc["min_interval_s"]
        self.monitor = disturbance.ConsistencyMonitor(rc["window"], rc["nis_limit"])
        self.recovery_mag = disturbance.MagDisturbance(
            b_ref, norm_tolerance=rc["norm_tolerance"], dip_tolerance_deg=rc["dip_tolerance_deg"])
        self.sig_pos_moving = pcfg["moving_position_sigma_m"]
        self.sig_vel_moving = pcfg["moving_velocity_sigma_m_s"]
        self.last_reinit_t = -math.inf
        self.reinits = []  # (time s, reason): events, appended only at a re-initialisation
        self.ref_ecef = self.c_ned_ecef @ b_ref
        self.up_ecef = self.c_ned_ecef @ np.array([0.0, 0.0, -1.0])
        self.last_disturbed_t = -math.inf
        self._q_meas = np.zeros(4)
        self._q_gcrf = np.zeros(4)
        self._p_meas = np.zeros((3, 3))
        self._b_eci = np.zeros(3)
        self._up_eci = np.zeros(3)
        self._down_body = np.zeros(3)
        self._a_ng = np.zeros((3, 3))
        self._q_frame = np.zeros(4)
        self._zero3 = np.zeros(3)
        self._acc_down = np.zeros(3)

    def _earth(self, t: float) -> float:
        jd_tt = self.jd_tt0 + t / 86400.0
        self.eo.update(jd_tt, self.jd_ut10 + t / 86400.0)
        return jd_tt

    def start(self, k0: int, f_rest: np.ndarray, m_rest: np.ndarray) -> None:
        """Initialise at sample ``k0``: rest TRIAD attitude, site position, Earth-fixed velocity."""
        t0 = float(self.times[k0])
        self._initialize(t0, f_rest, m_rest)
        self.k0 = k0
        if self.gps is not None:  # fixes before the start are not used
            self._gps_next = int(np.searchsorted(self.gps.t_s, t0))

    def _initialize(self, t: float, f_body, m_body) -> None:
        """(Re-)initialise the filter at ``t``: TRIAD (gravity up, field) attitude, site, rest."""
        self._earth(t)
        q_nb0 = triad(np.asarray(f_body, float), np.asarray(m_body, float),
                      np.array([0.0, 0.0, -1.0]), self.b_ref)
        a_ng = self.eo.ecef_to_gcrf @ self.c_ned_ecef  # NED -> GCRF
        r_gcrf, v_gcrf = np.zeros(3), np.zeros(3)
        self.eo.rv_to_gcrf(self.site, np.zeros(3), r_gcrf, v_gcrf)
        self.mekf.initialize(t, r_gcrf, v_gcrf, quat.multiply(q_nb0, quat.from_dcm(a_ng.T)))
        self.monitor.reset()

    def _recover(self, t: float, m, reason: str) -> bool:
        """Re-initialise from TRIAD when gravity is usable and the field norm plausible.

        The field must pass the norm and dip tests against the accelerometer's
        down (the filter's attitude is not trusted here), so a disturbed field
        is not taken as the new heading. An event (not the cyclic path):
        logged at WARNING, kept in ``reinits``.
        """
        g = self.grav
        if not g.usable:
            return False
        # the field must pass norm and dip against the accelerometer's down (not the filter's)
        np.multiply(g.f_lp, -1.0 / g.norm_lp, out=self._acc_down)
        if self.recovery_mag.check(m, self._acc_down):
            return False
        self._initialize(t, self.grav.f_lp, m)
        self.last_reinit_t = t
        self.last_disturbed_t = -math.inf
        self.reinits.append((t, reason))
        log.warning("bench: filter re-initialised from TRIAD at t=%.2f s (%s)", t, reason)
        return True

    def step(self, k: int, omega, acc_all: np.ndarray, m, q_out: np.ndarray) -> int:
        """One sample: propagate, pseudo-measurements and attitude every ``decim``; status."""
        t = float(self.times[k])
        f = acc_all[k]
        st = 0
        mekf = self.mekf
        if k > self.k0 and int(mekf.propagate(t, omega, f)) & _FAULT_BITS:
            st |= BenchStatus.FILTER_FAULT
        at_rest = self.rest_det.update(omega, f)
        still = self.still.update(omega, f)
        if at_rest:
            st |= BenchStatus.AT_REST
        if not self.grav.update(f, omega):
            st |= BenchStatus.ACCEL_DISTURBED
        self.am.push_accel(t, f)
        jd_tt = self._earth(t)
        gps = self.gps
        while gps is not None and self._gps_next < len(gps.t_s) and gps.t_s[self._gps_next] <= t:
            i = self._gps_next
            self._gps_next += 1
            if t - gps.t_s[i] <= self.mekf.max_latency_s:
                mekf.update_gps_position(float(gps.t_s[i]), gps.r_ecef_m[i], gps.sigma_m)
                mekf.update_gps_velocity(float(gps.t_s[i]), gps.v_ecef_m_s[i], gps.sigma_m_s,
                                         horizontal_only=gps.horizontal_only)
        if (k - self.k0) % self.decim == 0:
            if gps is None:  # tight only at rest: a carried device moves at up to ~1.5 m/s
                mekf.update_gps_position(t, self.site,
                                         self.sig_pos if at_rest else self.sig_pos_moving)
                mekf.update_gps_velocity(t, self._zero3,
                                         self.sig_vel if at_rest else self.sig_vel_moving)
            lo = max(self.k0, k - self.gwin + 1)
            st |= self._attitude(t, jd_tt, m, acc_all[lo:k + 1])
            if st & _DISTURBED:
                self.last_disturbed_t = t
            if (self.recovery and still  # TRIAD of a turning body: a wrong restart
                    and (st & BenchStatus.FILTER_FAULT or self.monitor.inconsistent)
                    and t - self.last_reinit_t >= self.reinit_interval
                    and self._recover(t, m, "filter fault" if st & BenchStatus.FILTER_FAULT
                                      else "inconsistent innovations")):
                st |= BenchStatus.REINIT
        # q_ned_body = q_body_gcrf (x) q(A: NED -> GCRF), A(q_nb) = A(q_bg) A_ng
        np.matmul(self.eo.ecef_to_gcrf, self.c_ned_ecef, out=self._a_ng)
        quat.from_dcm(self._a_ng, out=self._q_frame)
        quat.multiply(mekf.q, self._q_frame, out=q_out)
        if q_out[3] < 0.0:
            q_out *= -1.0
        return st

    def _watch(self, kind: Meas, t: float) -> None:
        """Feed the consistency monitor with this update's NIS (fused or gated).

        Gravity updates only: a steady 1 g specific force is an unambiguous
        tilt reference, whereas a rejected field may be the field's fault (a
        disturbance that keeps norm and dip, seen on the robot data) as much as
        the filter's, and re-initialising on it would follow the disturbance.
        """
        inn = self.mekf.innovation(kind)
        if inn.t_s == t:
            self.monitor.add(inn.nis, inn.dim)

    def _attitude(self, t: float, jd_tt: float, m, window: np.ndarray) -> int:
        """Test one magnetometer sample for disturbance, then fuse TRIAD, mag vector or gravity."""
        st = 0
        mekf = self.mekf
        mn = math.sqrt(float(m[0]) ** 2 + float(m[1]) ** 2 + float(m[2]) ** 2)
        self.eo.vec_to_gcrf(self.up_ecef, self._up_eci)
        mag_ok = math.isfinite(mn) and mn > 0.0
        if not mag_ok:
            st |= BenchStatus.MAG_INVALID
        else:
            # down in body from the filter attitude: A(q_body_gcrf) (-up_gcrf)
            np.negative(self._up_eci, out=self._b_eci)
            quat.rotate(mekf.q, self._b_eci, out=self._down_body)
            bits = self.magdist.check(m, self._down_body)
            if bits & disturbance.NORM:
                st |= BenchStatus.MAG_NORM
            if bits & disturbance.DIP:
                st |= BenchStatus.MAG_DIP
            if st:
                mag_ok = False
            elif t - self.last_disturbed_t < self.mcfg["holdoff_s"]:
                st |= BenchStatus.MAG_HOLDOFF
                mag_ok = False
        if mag_ok:
            ms = self.am.build(m, self.site, jd_tt, jd_tt, self.year, t, self._q_meas,
                               self._q_gcrf, self._p_meas)
            if ms == MeasStatus.OK:
                if mekf.update_quaternion(t, self._q_meas, frame="ned", cov_rad2=self._p_meas,
                                          r_ecef_m=self.site):
                    return st | BenchStatus.TRIAD_FUSED
                if mekf.innovation(Meas.QUATERNION).last_reject == Reject.GATE:
                    st |= BenchStatus.MAG_GATE
                return st
            if ms == MeasStatus.INCONSISTENT:
                return st | BenchStatus.MAG_DIP
            self.eo.vec_to_gcrf(self.ref_ecef, self._b_eci)
            if mekf.update_vector(t, m, self._b_eci, self.sigma_mag_rad):
                return st | BenchStatus.MAG_VECTOR_FUSED
            if mekf.innovation(Meas.VECTOR).last_reject == Reject.GATE:
                st |= BenchStatus.MAG_GATE
            return st
        # magnetometer unused: gravity direction alone when near 1 g and steady
        g = self.grav
        if g.usable:
            fused = mekf.update_vector(t, g.f_lp, self._up_eci, g.sigma_m_s2() / g.norm_lp)
            self._watch(Meas.VECTOR, t)
            if fused:
                st |= BenchStatus.GRAVITY_FUSED
        return st


def estimate(gyro_rad_s, accel_m_s2, mag_nt, rate_hz: float, mag_ref_ned_nt=None, **kwargs
             ) -> np.ndarray:
    """(N, 4) attitude history ``q`` (``A(q)``: NED -> body, ``[x, y, z, w]``, w >= 0).

    The flight filter in bench mode over (N, 3) gyro (rad/s), accelerometer
    (m/s^2) and magnetometer (nT) samples at ``rate_hz``; see the module
    docstring and :func:`run` (``site_ecef_m``, ``options``), which also
    returns statuses and counters (logged here at INFO).
    """
    return run(gyro_rad_s, accel_m_s2, mag_nt, rate_hz, mag_ref_ned_nt, **kwargs).q_ned_body
