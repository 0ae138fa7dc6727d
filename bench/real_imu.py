"""Benchmark: bench-mode attitude on real MEMS recordings against VQF and Madgwick.

Run as ``python bench/real_imu.py [--trials GLOB] [--out FILE]``. Prints ONE
JSON object: per trial, for ``halfsat`` (``hil.loop.offline.run``, the flight MEKF
in bench mode), ``vqf`` (pip ``vqf``, the real-time 9D filter, default
parameters) and ``madgwick`` (pip ``ahrs``, MARG, default gain 0.041), the
total / heading / inclination RMSE (deg) against the robot truth, the largest
total error after the first 10 s, plus the means over the trials, all in the
same run on the same resampled inputs.

Data: the ``IMU_dataset`` of Rasteiro et al. (ICCE-TW 2015; MIT licence): an
ABB industrial robot carries the sensor box, its tool quaternion is the
truth. Directory from ``$HALFSAT_IMU_ROBOT`` or else ``../shared/data/imu-robot``
beside the checkout; :func:`data_dir` returns None when it is absent (the
bench prints ``{"skipped": ...}``; the tests skip, except under ``CI=true``).
The data are read in place, never copied.

How the frames, units and alignments were established (upstream documents
none of them; checks are in :func:`_gyro_fit` and the notes below):

* **Time**: ``MATLABtime`` is seconds from the start (the differences are
  ~0.01 s, the durations match the sample counts at ~100 Hz); the arrival
  jitter is large (2-36 ms), so every sensor and the truth are linearly
  resampled onto one uniform 100 Hz grid (slerp for the truth) and all three
  estimators get the same arrays. Rows with a NaN and the leading all-zero row
  are dropped.
* **Gyro units**: LSM9DS0 in rad/s, MPU9150 and MPU6500 in deg/s: the
  rotation angle integrated from the gyro over 0.3 s windows matches the
  truth's angle over the same window with a scale of 1.0 +- 0.1 only with
  these units (fitted per trial, reported as ``gyro_scale``). The clip
  levels in the data (7.15 rad/s = 410 deg/s; 450 deg/s) are the saturation
  of the configured ranges, reported as ``gyro_saturated_fraction``.
* **Accelerometer**: in g (1.00 at rest on every file), specific force
  (+z reads +1 g when the box is flat): multiplied by 9.80665.
* **Magnetometer**: the estimators use its direction (VQF, Madgwick) and its
  norm relative to a rest reference (halfsat), so the unit only sets
  halfsat's ``mag.sigma_nt``: each trial is scaled so the first second's mean
  norm is 45 uT (the order of the local field; the robot distorts it
  anyway). Axes: the MPU-9150 datasheet (PS-MPU-9150A, sec. 9.1) gives the
  AK8975 axes as x_m = y_a, y_m = x_a, z_m = -z_a; the LSM9DS0 datasheet
  box's and the RM3100 board's axes are not documented. :func:`_mag_axes`
  picks, per trial, the signed axis permutation (of 48) under which the
  field measured at consecutive instants is best explained by the
  gyro-measured rotation (dm/dt = -w x m) after the hard-iron fit; the
  per-sensor constants :data:`MAG_AXES` are that choice (it agrees on all
  path 1, 3, 4 trials, ``mag_axes_agree``; on the slow eV50p and the linear
  path 2 trials the rotations are too small to decide): the MPU-9150 one is
  the datasheet's; the LSM9DS0 box and the RM3100 board have z reversed
  and x/y swapped respectively (improper: the boards are wired so).
* **Hard iron**: the raw magnetometer norms vary by up to 10x during a
  trial: :func:`hard_iron` removes a sphere-fit offset per trial before any
  estimator sees the data (the same data for all three).
* **Truth delay**: the robot reports at ~15 Hz and lags the sensor stream;
  a constant delay is fitted per trial from gyro vs truth rotation angles
  (estimator-independent), reported as ``truth_lag_s``.
* **Sensor-to-tool rotation** ``S``: fitted per trial by least squares
  (Kabsch / Wahba via SVD, Markley 1988) between the rotation vectors of the
  truth over 0.3 s windows (in the tool frame) and those integrated from
  the gyro (sensor frame): estimator-independent.
* **Base-to-reference rotation** ``L``: each estimator has its own reference
  frame (halfsat magnetic-north NED, VQF an ENU with its own heading,
  Madgwick its own), so ``L`` is fitted for each estimator on each trial as
  the chordal mean of ``C_est S^T C_truth^T`` over the samples (the same
  procedure for all three). Errors are then taken in the robot base frame
  (z vertical: the box is flat at the start and the truth is identity):
  total = rotation angle of ``E = L^T C_est S^T C_truth^T``; inclination =
  angle between ``E z`` and ``z``; heading = the twist of ``E`` about ``z``
  (swing-twist decomposition).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

G0 = 9.80665
RATE_HZ = 100.0
SKIP_S = 10.0
"""Errors are scored after this long (the acceptance's 'after the first 10 s' for the max)."""
MAG_SCALE_NT = 45000.0
GYRO_RAD_PER_UNIT = {"LSM9DS0": 1.0, "MPU9150": math.pi / 180.0,
                     "MPU6500RM3100": math.pi / 180.0}
SENSORS = tuple(GYRO_RAD_PER_UNIT)
MAG_AXES = {  # gyro/accel frame <- magnetometer frame (signed permutation), see the module doc
    "LSM9DS0": ((1, 0, 0), (0, 1, 0), (0, 0, -1)),
    "MPU9150": ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
    "MPU6500RM3100": ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
}
ENV = "HALFSAT_IMU_ROBOT"
HALFSAT_OPTIONS = {"rest": {"min_duration_s": 0.8, "window_s": 0.5, "accel_std_m_s2": 0.35},
                   "mag": {"sigma_nt": 3000.0}, "motion": {"lever_arm_max_m": 0.5}}
"""The trials start with 0.9-1.5 s at rest (bench mode's default wants 2 s) and the
MPU-6500 accelerometer's rest noise is ~0.25 m/s^2 per axis (default limit 0.08).
The magnetometer sigma is honest to the calibration these recordings allow: after the
sphere (hard-iron) fit the field norm still varies by 8.6 % (median ``mag_norm_spread``,
3.9 uT of 45 uT: uncorrected soft iron, an ellipsoid fit gives axis ratios 1.3-1.8 on the
path-1 trials, plus the robot); the default 300 nT is for a calibrated magnetometer and made
the filter refuse the field as inconsistent nearly always (2000-3000 nT give mean RMSEs
within 0.3 deg of each other). ``motion.lever_arm_max_m``: the sensors ride on the robot's
tool, away from the axes it turns about, so a turn adds a centripetal ``|omega|^2 r`` to the
specific force; 0.5 m bounds r on these recordings (the tool speed over the turn rate:
0.8 m/s at 105 deg/s is 0.44 m on V_800/Sequencia3; issue 21, docs/real_data.md)."""
GYRO_CLIP_RAD_S = {"LSM9DS0": 7.1, "MPU9150": math.radians(447.0),
                   "MPU6500RM3100": math.radians(447.0)}
"""Saturation seen in the data (largest |component| over all trials, less 1 %)."""


def data_dir() -> str | None:
    """The data directory (``$HALFSAT_IMU_ROBOT``, else ``../shared/data/imu-robot``), or None."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.environ.get(ENV) or os.path.join(here, "..", "shared", "data", "imu-robot")
    return path if os.path.isdir(os.path.join(path, "DataSets")) else None


def trials(root: str, pattern: str = "*") -> list[str]:
    """Trial ids ``<speed>/<sequence>/<sensor>`` under ``root``, sorted, matching ``pattern``."""
    out = []
    base = os.path.join(root, "DataSets")
    for speed in sorted(os.listdir(base)):
        for seq in sorted(os.listdir(os.path.join(base, speed))):
            for f in sorted(os.listdir(os.path.join(base, speed, seq))):
                name = f"{speed}/{seq}/{f[:-4]}"
                if f.endswith(".mat") and f[:-4] in SENSORS and fnmatch.fnmatch(name, pattern):
                    out.append(name)
    return out


def _rot():
    from scipy.spatial.transform import Rotation
    return Rotation


def load(root: str, trial: str) -> dict:
    """One trial on a uniform 100 Hz grid: gyro rad/s, accel m/s^2, mag (raw axes), truth.

    Returns ``t_s``, ``gyro_rad_s``, ``accel_m_s2``, ``mag_raw`` (N, 3) and
    ``truth`` (scipy Rotation, tool -> robot base, active), ``sensor``.
    """
    import scipy.io
    Rotation = _rot()
    sensor = trial.rsplit("/", 1)[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate "None" variables in the files
        d = scipy.io.loadmat(os.path.join(root, "DataSets", trial + ".mat"))
    g, a, m = (np.asarray(d[k], float).T for k in ("SENSgyro", "SENSacc", "SENSmag"))
    t = np.asarray(d["MATLABtime"], float).ravel()
    q = np.asarray(d["ABBquaternion"], float).T  # [w, x, y, z]: identity at the start
    ok = np.all(np.isfinite(np.hstack([g, a, m, q])), axis=1) & np.isfinite(t)
    ok &= np.linalg.norm(a, axis=1) > 0.1  # the leading all-zero row
    g, a, m, t, q = g[ok], a[ok], m[ok], t[ok], q[ok]
    keep = np.concatenate([[True], np.diff(t) > 0])
    g, a, m, t, q = g[keep], a[keep], m[keep], t[keep], q[keep]
    tu = np.arange(t[0], t[-1], 1.0 / RATE_HZ)

    def interp(x):
        return np.column_stack([np.interp(tu, t, x[:, i]) for i in range(3)])

    from scipy.spatial.transform import Slerp
    # the conjugate of the stored quaternion is the tool -> base rotation: only then is the
    # fitted sensor-to-tool mounting near identity with gyro scale 1 (see the module doc)
    truth = Slerp(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]).inv())(tu)
    return {"sensor": sensor, "t_s": tu - tu[0], "gyro_rad_s": interp(g) * GYRO_RAD_PER_UNIT[sensor],
            "accel_m_s2": interp(a) * G0, "mag_raw": interp(m), "truth": truth}


def _gyro_windows(gyro, w):
    """Rotation (scipy, sensor frame k -> k+w) integrated from the gyro over each window."""
    Rotation = _rot()
    steps = Rotation.from_rotvec(gyro / RATE_HZ)
    n = len(gyro)
    ks = np.arange(0, n - w, w // 2)
    out = []
    for k in ks:
        r = steps[k]
        for j in range(k + 1, k + w):
            r = r * steps[j]
        out.append(r)
    return ks, Rotation.concatenate(out)


def _gyro_fit(gyro, truth, w=30, max_lag=40):
    """(lag samples, S: sensor -> tool Rotation, scale, rms deg): truth delay and mounting.

    For each candidate lag the truth's relative rotation over each window
    (tool frame) is compared with the gyro's (sensor frame): angles give the
    scale, rotation vectors give ``S`` by SVD (Wahba's problem, Markley 1988).
    """
    Rotation = _rot()
    ks, rg = _gyro_windows(gyro, w)
    vg = rg.as_rotvec()
    best = None
    for lag in range(-max_lag, max_lag + 1):
        sel = (ks + lag + w < len(truth)) & (ks + lag >= 0)
        k = ks[sel]
        vt = (truth[k + lag].inv() * truth[k + lag + w]).as_rotvec()
        x = vg[sel]
        use = (np.linalg.norm(vt, axis=1) < 2.0) & (np.linalg.norm(x, axis=1) < 2.0)
        if np.count_nonzero(use) < 10:
            continue
        s, rms = Rotation.align_vectors(vt[use], x[use])
        if best is None or rms < best[3]:
            scale = float(np.sum(np.linalg.norm(vt[use], axis=1))
                          / np.sum(np.linalg.norm(x[use], axis=1)))
            best = (lag, s, scale, rms)
    lag, s, scale, rms = best
    return lag, s, scale, math.degrees(rms / math.sqrt(max(1, len(vg))))


def truth_doubtful(gyro, truth, s, lag_free_w=30, tol_deg=15.0):
    """(N,) True where the robot truth disagrees with the gyro (truth dropouts).

    The recordings start before the robot streams: the first ~1 s of truth
    is a held pose 90-180 deg from the real one, then a slerp across the gap.
    Over each ``lag_free_w``-sample window the truth's rotation (tool frame)
    is compared with the gyro's mapped by ``S``; windows differing by more
    than ``tol_deg`` mark their samples doubtful (estimator-independent; the
    same samples are left out for every estimator).
    """
    ks, rg = _gyro_windows(gyro, lag_free_w)
    n = min(len(gyro), len(truth))
    bad = np.zeros(n, dtype=bool)
    ok = ks + lag_free_w < n
    ks = ks[ok]
    vt = (truth[ks].inv() * truth[ks + lag_free_w]).as_rotvec()
    vg = s.apply(rg[np.flatnonzero(ok)].as_rotvec())
    miss = np.degrees(np.linalg.norm(vt - vg, axis=1)) > tol_deg
    for k in ks[miss]:
        bad[k:k + lag_free_w] = True
    return bad


def _mag_axes(gyro, mag, w=5):
    """Signed permutation P (3x3) of the magnetometer axes that best fits dm/dt = -w x m.

    Over ``w`` samples the field seen in the sensor frame rotates by the
    inverse of the gyro rotation; each of the 48 signed permutations is scored
    by the residual of that prediction (normalised vectors) and the best kept.
    """
    import itertools
    Rotation = _rot()
    n = len(gyro)
    steps = Rotation.from_rotvec(gyro / RATE_HZ)
    k = np.arange(0, n - w, 3)
    rel = steps[k]
    for j in range(1, w):
        rel = rel * steps[k + j]
    moving = np.linalg.norm(rel.as_rotvec(), axis=1) > math.radians(3.0)
    best = None
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            p = np.zeros((3, 3))
            p[range(3), perm] = signs
            m = mag @ p.T
            m = m / np.linalg.norm(m, axis=1, keepdims=True)
            pred = rel[moving].inv().apply(m[k[moving]])
            res = float(np.median(np.linalg.norm(pred - m[k[moving] + w], axis=1)))
            if best is None or res < best[1]:
                best = (p, res)
    return best[0]


def hard_iron(mag):
    """(offset, radius): least-squares sphere fit ``|m - b|^2 = r^2`` (linear in b, r^2 - |b|^2).

    The standard hard-iron calibration (e.g. Vasconcelos et al., IEEE TIM 2011,
    sphere case); fitted on the whole trial and applied identically for every
    estimator (the recordings are uncalibrated: raw norms vary by 10x).
    """
    a = np.column_stack([2.0 * mag, np.ones(len(mag))])
    sol = np.linalg.lstsq(a, np.sum(mag * mag, axis=1), rcond=None)[0]
    b = sol[:3]
    return b, math.sqrt(max(0.0, sol[3] + b @ b))


def _scores(q_est_active, truth, s):
    """Per-sample total / heading / inclination errors (deg) after fitting L (see module doc).

    ``q_est_active``: scipy Rotation body -> estimator reference (active), NaN-free
    part only (``valid`` mask handled by the caller).
    """
    Rotation = _rot()
    # C_est = L C_truth S  ->  L_k = C_est S^T C_truth^T
    lk = q_est_active * s.inv() * truth.inv()
    lmean = lk.mean()
    e = lmean.inv() * q_est_active * s.inv() * truth.inv()   # in the robot base frame
    total = np.degrees(e.magnitude())
    ez = e.apply([0.0, 0.0, 1.0])
    incl = np.degrees(np.arccos(np.clip(ez[:, 2], -1.0, 1.0)))
    qe = e.as_quat()  # [x, y, z, w]
    head = np.degrees(np.abs(2.0 * np.arctan2(qe[:, 2], qe[:, 3])))
    head = np.minimum(head, 360.0 - head)
    _ = Rotation
    return total, head, incl


def estimators():
    """name -> function(trial dict, mag_nt) -> (N, 4) scipy-ordered quaternions body->ref (active)."""
    from ahrs.filters import Madgwick
    from vqf import VQF

    from hil.loop import offline

    def halfsat(d, mag_nt):
        q = offline.run(d["gyro_rad_s"], d["accel_m_s2"], mag_nt, RATE_HZ,
                        options=HALFSAT_OPTIONS).q_ned_body
        return q  # halfsat [x, y, z, w], JPL: the same numbers are scipy body -> NED

    def vqf(d, mag_nt):
        out = VQF(1.0 / RATE_HZ).updateBatch(np.ascontiguousarray(d["gyro_rad_s"]),
                                             np.ascontiguousarray(d["accel_m_s2"]),
                                             np.ascontiguousarray(mag_nt))
        q = out["quat9D"]  # [w, x, y, z] Hamilton, body -> ENU-like reference
        return q[:, [1, 2, 3, 0]]

    def madgwick(d, mag_nt):
        f = Madgwick(gyr=d["gyro_rad_s"], acc=d["accel_m_s2"], mag=mag_nt / 1000.0,
                     frequency=RATE_HZ)
        return f.Q[:, [1, 2, 3, 0]]  # [w, x, y, z] Hamilton, body -> reference

    return {"halfsat": halfsat, "vqf": vqf, "madgwick": madgwick}


def evaluate(root: str, trial: str, names=None) -> dict:
    """All estimators on one trial: per-estimator errors and the alignment found."""
    Rotation = _rot()
    d = load(root, trial)
    lag, s, scale, fit_rms = _gyro_fit(d["gyro_rad_s"], d["truth"])
    # truth sample k + lag goes with sensor sample k
    i0 = max(0, -lag)
    n = min(len(d["t_s"]), len(d["truth"]) - lag) - i0
    truth = d["truth"][i0 + lag:i0 + lag + n]
    gyro, acc = d["gyro_rad_s"][i0:i0 + n], d["accel_m_s2"][i0:i0 + n]
    offset, radius = hard_iron(d["mag_raw"][i0:i0 + n])
    p_data = _mag_axes(gyro, d["mag_raw"][i0:i0 + n] - offset)
    p = np.array(MAG_AXES[d["sensor"]], dtype=float)
    mag = (d["mag_raw"][i0:i0 + n] - offset) @ p.T
    mag *= MAG_SCALE_NT / np.mean(np.linalg.norm(mag[:int(RATE_HZ)], axis=1))
    dd = {"gyro_rad_s": gyro, "accel_m_s2": acc, "t_s": d["t_s"][i0:i0 + n]}
    sat = float(np.mean(np.max(np.abs(gyro), axis=1) >= GYRO_CLIP_RAD_S[d["sensor"]]))
    out = {"trial": trial, "samples": int(n), "duration_s": round(n / RATE_HZ, 2),
           "truth_lag_s": lag / RATE_HZ, "gyro_scale": round(scale, 3),
           "mount_fit_rms_deg": round(fit_rms, 3),
           "mag_axes_from_data": p_data.astype(int).tolist(),
           "mag_axes_agree": bool(np.array_equal(p_data, p)), "mag_offset_raw": np.round(offset, 2).tolist(),
           "mag_norm_spread": round(float(np.std(np.linalg.norm(mag, axis=1))
                                          / np.mean(np.linalg.norm(mag, axis=1))), 3), "gyro_saturated_fraction": round(sat, 4),
           "max_rate_deg_s": round(math.degrees(float(np.max(np.linalg.norm(gyro, axis=1)))), 1)}
    doubtful = truth_doubtful(gyro, truth, s)
    out["truth_doubtful_fraction"] = round(float(np.mean(doubtful)), 4)
    skip = int(SKIP_S * RATE_HZ)
    for name, fn in (estimators() if names is None else
                     {k: v for k, v in estimators().items() if k in names}).items():
        t0 = time.process_time()
        try:
            q = np.asarray(fn(dd, mag), float)
        except ValueError as exc:  # e.g. halfsat: no rest period to start from
            out[name] = {"error": str(exc)}
            continue
        cpu = time.process_time() - t0
        valid = np.all(np.isfinite(q), axis=1) & ~doubtful
        total = np.full(n, np.nan)
        head = np.full(n, np.nan)
        incl = np.full(n, np.nan)
        t_, h_, i_ = _scores(Rotation.from_quat(q[valid]), truth[np.flatnonzero(valid)], s)
        total[valid], head[valid], incl[valid] = t_, h_, i_

        def rms(x):
            return round(float(np.sqrt(np.nanmean(x ** 2))), 3)

        out[name] = {"total_rmse_deg": rms(total), "heading_rmse_deg": rms(head),
                     "inclination_rmse_deg": rms(incl),
                     "max_total_after_10s_deg": round(float(np.nanmax(total[skip:])), 2)
                     if n > skip and np.any(valid[skip:]) else None,
                     "scored_fraction": round(float(np.mean(valid)), 4), "cpu_s": round(cpu, 3)}
    return out


def summary(rows: list[dict], names) -> dict:
    """Mean of each estimator's RMSEs over the trials every estimator ran on."""
    ok = [r for r in rows if all("total_rmse_deg" in r.get(n, {}) for n in names)]
    out = {"trials_scored": len(ok), "trials": len(rows)}
    for n in names:
        out[n] = {k: round(float(np.mean([r[n][k] for r in ok])), 3)
                  for k in ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg")}
        out[n]["worst_max_after_10s_deg"] = max(
            (r[n]["max_total_after_10s_deg"] or 0.0) for r in ok) if ok else None
        out[n]["cpu_us_per_sample"] = round(1e6 * sum(r[n]["cpu_s"] for r in ok)
                                            / max(1, sum(r["samples"] for r in ok)), 2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", default="*", help="glob on <speed>/<sequence>/<sensor>")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    root = data_dir()
    if root is None:
        print(json.dumps({"skipped": f"no data: set ${ENV} or put it at ../shared/data/imu-robot"}))
        return 0
    names = ("halfsat", "vqf", "madgwick")
    rows = [evaluate(root, tr) for tr in trials(root, args.trials)]
    doc = {"data": os.path.abspath(root), "rate_hz": RATE_HZ, "score_after_s_for_max": SKIP_S,
           "load": open("/proc/loadavg").read().split()[:3] if os.path.exists("/proc/loadavg")
           else None, "summary": summary(rows, names), "per_trial": rows}
    text = json.dumps(doc, indent=1)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
