"""One closed-loop run: truth, emulated sensors, the flight MEKF, recorded errors.

The truth and every sensor sample are built vectorised before the loop
(:mod:`hil.world.truth`, :mod:`hil.world.sensors`); the loop only calls the filter:
``propagate`` at each IMU sample, then at the GPS epochs
``update_gps_position`` and ``update_gps_velocity``, and at the quaternion
epochs ``update_quaternion`` (GCRF; with the TRIAD covariance in pipeline
mode, skipped when the pipeline gave no measurement) or, in eclipse with
``mekf.filter.eclipse_attitude = "magnetometer"``, ``update_vector`` with the
magnetometer direction (:mod:`flight.nav.attitude_schedule`, the flight app's rule).

Recorded at ``scenario.output_hz`` (and at t = 0, after initialisation): the
estimation error ``e = [r_true - r_hat, v_true - v_hat, dalpha]`` with
``q_true = q(dalpha) (x) q_hat`` (the filter's own error definition,
flight/nav/mekf/) and the filter covariance of (r, v, attitude), 9 x 9.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field

import numpy as np

from flight.math import quat
from flight.nav.attitude_schedule import Action, AttitudeSchedule, Transition
from flight.nav.mekf import Meas, Mekf
from hil.world.scenario import steps
from hil.world.sensors import (Measurements, SensorErrors, draw_errors, ecef_rotations, emulate,
                         pipeline_environment, run_seed_sequence)
from hil.world.truth import Truth, build_truth

__all__ = ["RunResult", "Context", "context", "simulate", "error_state"]


@dataclass
class RunResult:
    """Errors and filter covariance of one run at the output epochs."""

    run_index: int
    t_s: np.ndarray  # (M,)
    error: np.ndarray  # (M, 9): dr (m), dv (m/s), dalpha (rad); r, v in GCRF, dalpha body
    cov: np.ndarray  # (M, 9, 9) filter covariance of the same
    errors: dict  # drawn random constants (SensorErrors.values)
    counts: dict = field(default_factory=dict)  # accepted / rejected updates, statuses


@dataclass
class Context:
    """Per-process, per-scenario precomputed pieces shared by every run."""

    scn: dict
    truth: Truth
    rot_gps: np.ndarray
    rot_quat: np.ndarray
    env: object = None


@functools.lru_cache(maxsize=4)
def _context_cached(key: str) -> Context:
    return _make_context(json.loads(key))


def _make_context(scn: dict) -> Context:
    truth = build_truth(scn)
    st = steps(scn)
    n = st["n_imu"]
    gk = np.arange(st["gps_every"], n + 1, st["gps_every"])
    qk = np.arange(st["quat_every"], n + 1, st["quat_every"])
    rot_gps = ecef_rotations(truth, gk)
    rot_quat = rot_gps if np.array_equal(gk, qk) else ecef_rotations(truth, qk)
    env = pipeline_environment(scn) if scn["scenario"]["quaternion_mode"] == "pipeline" else None
    return Context(scn, truth, rot_gps, rot_quat, env)


def context(scn: dict) -> Context:
    """The (cached in this process) truth and frame rotations of a scenario."""
    return _context_cached(json.dumps(scn, sort_keys=True))


def error_state(r_true, v_true, q_true, r_hat, v_hat, q_hat) -> np.ndarray:
    """``[r_true - r_hat, v_true - v_hat, dalpha]`` with ``q_true = q(dalpha) (x) q_hat``."""
    da = quat.to_rotvec(quat.multiply(q_true, quat.conjugate(q_hat)))
    return np.concatenate([np.asarray(r_true) - r_hat, np.asarray(v_true) - v_hat, da], axis=-1)


def simulate(scn: dict, run_index: int, seed: int | None = None, ctx: Context | None = None,
             mekf_cls=Mekf, errors: SensorErrors | None = None,
             meas: Measurements | None = None, filter_out: list | None = None) -> RunResult:
    """Run ``run_index`` of a scenario (seed: ``scn['scenario']['seed']`` unless given).

    ``errors`` / ``meas`` override the drawn constants / samples (analysis and
    tests, e.g. a noiseless run); ``mekf_cls`` a filter subclass (e.g. the
    budget's recording filter), appended to ``filter_out`` if given.
    """
    ctx = ctx if ctx is not None else context(scn)
    truth = ctx.truth
    seed = scn["scenario"]["seed"] if seed is None else seed
    ss = run_seed_sequence(seed, run_index)
    if errors is None:
        errors = draw_errors(scn, np.random.default_rng(ss.spawn(1)[0]))
        ss = run_seed_sequence(seed, run_index)  # emulate() spawns its children from scratch
    if meas is None:
        meas = emulate(scn, truth, ctx.rot_gps, ctx.rot_quat, errors, ss, ctx.env)
    st = steps(scn)
    f = mekf_cls(scn["mekf"])
    if filter_out is not None:
        filter_out.append(f)
    q0 = truth.q_body_eci[0]
    q_hat0 = quat.multiply(quat.from_rotvec(-errors["dalpha"]), q0)
    f.initialize(0.0, truth.r_eci_m[0] - errors["dr"], truth.v_eci_m_s[0] - errors["dv"], q_hat0)

    n, out_every = st["n_imu"], st["out_every"]
    m = n // out_every + 1
    out_k = np.arange(m) * out_every
    r_hat = np.empty((m, 3))
    v_hat = np.empty((m, 3))
    q_hat = np.empty((m, 4))
    cov = np.empty((m, 9, 9))
    gps_at = dict(zip(meas.gps_k.tolist(), range(len(meas.gps_k)), strict=True))
    quat_at = dict(zip(meas.quat_k.tolist(), range(len(meas.quat_k)), strict=True))
    # Python floats for the per-sample inputs: indexing a list is ~5x cheaper than
    # making a numpy row view per call, and the filter converts rows to floats anyway
    # (same doubles, so the results are bit-identical).
    t = truth.t_s.tolist()
    gyro, accel = meas.gyro_rad_s.tolist(), meas.accel_m_s2.tolist()
    zp, zv, zq = meas.r_ecef_m.tolist(), meas.v_ecef_m_s.tolist(), meas.q_meas.tolist()
    qcov, qst = meas.q_cov_rad2, meas.q_status.tolist()
    skipped = 0
    # which attitude update per epoch (flight.nav.attitude_schedule, filter.eclipse_attitude)
    sched = AttitudeSchedule.from_config(scn["mekf"])
    entries: list[float] = []
    exits: list[float] = []
    q_rejected: list[float] = []  # times of the refused quaternions
    mag = mref = msig = None  # paper mode: no magnetometer
    if meas.mag_body_nt is not None:
        mag, mref = meas.mag_body_nt.tolist(), meas.mag_ref_gcrf_nt.tolist()
        msig = meas.mag_sigma_rad.tolist()
    # the direction consider blocks' Jacobians (flight.nav.mekf_config.CONSIDER_BLOCK_NAMES)
    qsens = mref_err = None
    if f._dir_blocks and meas.q_sens is not None:
        qsens, mref_err = meas.q_sens, meas.mag_ref_error

    def record(j):
        r_hat[j] = f.position_eci_m
        v_hat[j] = f.velocity_eci_m_s
        q_hat[j] = f.q_body_eci
        cov[j] = f.covariance[:9, :9]

    record(0)
    j = 1
    for k in range(1, n + 1):
        tk = t[k]
        f.propagate(tk, gyro[k], accel[k])
        g = gps_at.get(k)
        if g is not None:
            f.update_gps_position(tk, zp[g])
            f.update_gps_velocity(tk, zv[g])
        i = quat_at.get(k)
        if i is not None:
            transition = sched.step(qst[i], tk)
            if transition == Transition.EXIT:
                exits.append(tk)
            elif transition == Transition.ENTRY:
                entries.append(tk)
            act = sched.action(qst[i])
            if act == Action.QUATERNION:
                if not f.update_quaternion(tk, zq[i], "inertial",
                                           None if qcov is None else qcov[i],
                                           sens=None if qsens is None else qsens[i]):
                    q_rejected.append(tk)
            elif act == Action.MAGNETOMETER and msig[i] > 0.0:
                if f.update_vector(tk, mag[i], mref[i], msig[i],
                                   None if mref_err is None else mref_err[i]):
                    sched.vector_updates += 1
                else:
                    sched.vector_rejected += 1
            else:
                skipped += 1
        if k % out_every == 0:
            record(j)
            j += 1
    err = error_state(truth.r_eci_m[out_k], truth.v_eci_m_s[out_k], truth.q_body_eci[out_k],
                      r_hat, v_hat, q_hat)
    counts = {kind.name.lower(): {"accepted": f.stats[kind].accepted,
                                  "rejected": f.stats[kind].rejected} for kind in Meas}
    counts["quaternion_unavailable"] = skipped
    counts["eclipse"] = {"entries_s": entries, "exits_s": exits,
                         "vector_updates": sched.vector_updates,
                         "vector_rejected": sched.vector_rejected}
    counts["quaternion_rejected_s"] = q_rejected
    counts["status"] = int(f.status)
    counts["filter"] = dict(f.counters)  # reinitializations, divergences, ... (Mekf.counters)
    counts["pipeline_status"] = np.bincount(meas.q_status, minlength=13).tolist()
    return RunResult(run_index, truth.t_s[out_k].copy(), err, cov, dict(errors.values), counts)
