"""The paper scenario's emulated sensor stream as flat records, for both runtimes.

CPython side (:func:`export`, needs numpy and ``hil``): the sensor samples of
run ``run_index`` of ``hil/scenarios/paper.toml``, exactly as
:func:`hil.world.sim.simulate` feeds them to :class:`flight.nav.mekf.Mekf` (the same
truth, seeds, IMU, GPS and derived-quaternion samples, and the ECEF-to-GCRF
rotation of each GPS epoch, computed by ``hil.world.sensors.ecef_rotations``), and the
truth at the scenario's 5 Hz output epochs.

Both runtimes (:func:`fly`, numpy-free): read the records and fly
:class:`flight.core.mekf.ScalarMekf` through them, returning the error state
``[dr, dv, dalpha]`` (GCRF m, m/s; body rad; as :func:`hil.world.sim.error_state`)
and the 9 x 9 covariance diagonal at each output epoch.

File format: little-endian records of ``RECORD_DOUBLES`` float64:
``[kind, t_s, 12 values]``; kind 0 IMU ``(w, f)``, 1 GPS position ``(z, rot)``,
2 GPS velocity ``(z, rot)``, 3 quaternion ``(q)``, 8 initial state
``(r, v, q, rot[0:2])`` followed by a kind 7 record ``(rot[2:9])``, 9 output
epoch with the truth ``(r, v, q)`` (12 values: the last two zero).
"""

import math
import struct

from flight.core import kernels
from flight.core.mekf import ScalarMekf

RECORD_DOUBLES = 14
_FMT = "<" + "d" * RECORD_DOUBLES
RECORD_BYTES = 8 * RECORD_DOUBLES


def export(path, duration_s=60.0, run_index=0):
    """Write the stream of paper-scenario run ``run_index`` (first ``duration_s``) to ``path``.

    Returns ``(scenario, number of records)``. CPython only.
    """
    import numpy as np

    from hil.world.scenario import load_scenario, steps
    from hil.world.sensors import draw_errors, emulate, run_seed_sequence
    from hil.world.sim import context

    scn = load_scenario("paper")
    ctx = context(scn)
    truth = ctx.truth
    seed = scn["scenario"]["seed"]
    errors = draw_errors(scn, np.random.default_rng(run_seed_sequence(seed, run_index).spawn(1)[0]))
    meas = emulate(scn, truth, ctx.rot_gps, ctx.rot_quat, errors,
                   run_seed_sequence(seed, run_index), ctx.env)
    st = steps(scn)
    n = min(st["n_imu"], int(round(duration_s * scn["rates"]["imu_hz"])))
    from flight.math import quat

    q0 = truth.q_body_eci[0]
    q_hat0 = quat.multiply(quat.from_rotvec(-errors["dalpha"]), q0)
    r_hat0 = truth.r_eci_m[0] - errors["dr"]
    v_hat0 = truth.v_eci_m_s[0] - errors["dv"]
    from hil.world.sensors import ecef_rotations

    rot0 = ecef_rotations(truth, np.array([0]))[0].reshape(9)
    gps_at = {int(k): i for i, k in enumerate(meas.gps_k)}
    quat_at = {int(k): i for i, k in enumerate(meas.quat_k)}
    recs = []

    def rec(kind, t, vals):
        vals = [float(v) for v in vals]
        recs.append(struct.pack(_FMT, float(kind), float(t), *(vals + [0.0] * (12 - len(vals)))))

    rec(8, 0.0, list(r_hat0) + list(v_hat0) + list(q_hat0) + list(rot0[0:2]))
    rec(7, 0.0, list(rot0[2:9]))

    def truth_rec(k):
        rec(9, truth.t_s[k], list(truth.r_eci_m[k]) + list(truth.v_eci_m_s[k])
            + list(truth.q_body_eci[k]))

    truth_rec(0)
    for k in range(1, n + 1):
        tk = truth.t_s[k]
        rec(0, tk, list(meas.gyro_rad_s[k]) + list(meas.accel_m_s2[k]))
        g = gps_at.get(k)
        if g is not None:
            rot = ctx.rot_gps[g].reshape(9)
            rec(1, tk, list(meas.r_ecef_m[g]) + list(rot))
            rec(2, tk, list(meas.v_ecef_m_s[g]) + list(rot))
        i = quat_at.get(k)
        if i is not None and meas.q_status[i] == 0:
            rec(3, tk, list(meas.q_meas[i]))
        if k % st["out_every"] == 0:
            truth_rec(k)
    with open(path, "wb") as fh:
        for r in recs:
            fh.write(r)
    return scn, len(recs)


def error_state(r_true, v_true, q_true, f):
    """``[r_true - r, v_true - v, dalpha]`` with ``q_true = q(dalpha) (x) q`` (hil.world.sim.error_state)."""
    q = f.q
    x = f.x
    d = kernels.quat_log(*kernels.quat_mul_unit(q_true[0], q_true[1], q_true[2], q_true[3],
                                                -q[0], -q[1], -q[2], q[3]))
    return (r_true[0] - x[0], r_true[1] - x[1], r_true[2] - x[2],
            v_true[0] - x[3], v_true[1] - x[4], v_true[2] - x[5], d[0], d[1], d[2])


def fly(path, config, on_propagate=None):
    """Fly the scalar filter configured by ``config`` through the records in ``path``.

    Returns ``(filter, rows)``; each row is ``[t_s, 9 errors, 9 sigmas]`` at an
    output epoch. ``on_propagate(f)``, if given, runs after each IMU sample.
    """
    f = ScalarMekf(config)
    buf = bytearray(RECORD_BYTES)
    rows = []
    init = None
    with open(path, "rb") as fh:
        while fh.readinto(buf) == RECORD_BYTES:
            r = struct.unpack(_FMT, buf)
            kind = int(r[0])
            t = r[1]
            if kind == 0:
                f.propagate(t, r[2], r[3], r[4], r[5], r[6], r[7])
                if on_propagate is not None:
                    on_propagate(f)
            elif kind == 1:
                f.update_gps_position(t, r[2], r[3], r[4], r[5:14])
            elif kind == 2:
                f.update_gps_velocity(t, r[2], r[3], r[4], r[5:14])
            elif kind == 3:
                f.update_quaternion(t, r[2], r[3], r[4], r[5])
            elif kind == 8:
                init = r
            elif kind == 7:
                rot = init[12:14] + r[2:9]
                f.initialize(t, init[2:5], init[5:8], init[8:12], rot)
            elif kind == 9:
                e = error_state(r[2:5], r[5:8], r[8:12], f)
                rows.append((t,) + e + tuple(f.sigma(i) for i in range(9)))
    return f, rows


def summary(rows):
    """RMS of the position (m), velocity (m/s) and attitude (rad) error norms over the rows."""
    acc = [0.0, 0.0, 0.0]
    for row in rows:
        for b in range(3):
            e = row[1 + 3 * b:4 + 3 * b]
            acc[b] += e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    n = max(len(rows), 1)
    return [math.sqrt(a / n) for a in acc]
