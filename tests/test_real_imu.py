"""Bench mode on real MEMS recordings (bench/real_imu.py) against an industrial-robot truth.

The data (Rasteiro et al., ICCE-TW 2015, MIT licence) are read in place from
``$HALFSAT_IMU_ROBOT`` or ``../shared/data/imu-robot`` beside the checkout.
Absent: the tests skip, except under ``CI=true``, where they must run.

References here are independent of halfsat: the robot's tool quaternion,
the MPU-9150 datasheet's magnetometer axes, and the pip ``vqf`` / ``ahrs``
estimators run on the same arrays in the same process.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "bench_real_imu", os.path.join(os.path.dirname(__file__), "..", "bench", "real_imu.py"))
real_imu = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(real_imu)

ROOT = real_imu.data_dir()
if ROOT is None and os.environ.get("CI") == "true":
    raise RuntimeError("CI=true but the imu-robot data is not at ../shared/data/imu-robot "
                       f"(or ${real_imu.ENV})")
pytestmark = pytest.mark.skipif(ROOT is None, reason="imu-robot data absent")

# one trial of each path with rotations, for each sensor
ROTATING = [f"{speed}/Sequencia{p}/{s}" for speed, p in (("V_300", 1), ("V_500", 3), ("V1000", 4))
            for s in real_imu.SENSORS]


@pytest.fixture(scope="module")
def rows():
    return {t: real_imu.evaluate(ROOT, t, names=("vqf", "madgwick")) for t in ROTATING}


def test_gyro_units_and_mounting_fit_the_robot_truth(rows):
    """With the units chosen (rad/s LSM9DS0, deg/s MPU) the gyro's rotation angles match the
    robot's to 20 % and one constant mounting rotation explains them to a few degrees."""
    for t, r in rows.items():
        assert 0.9 < r["gyro_scale"] < 1.2, (t, r["gyro_scale"])
        assert r["mount_fit_rms_deg"] < 12.0, (t, r["mount_fit_rms_deg"])
        assert -0.2 < r["truth_lag_s"] < 0.2, (t, r["truth_lag_s"])


def test_magnetometer_axes_from_the_data_match_the_mpu9150_datasheet(rows):
    """The axis permutation chosen from dm/dt = -w x m alone is the datasheet's on the MPU-9150
    (AK8975: x_m = y_a, y_m = x_a, z_m = -z_a) and the constant used for every sensor."""
    for t, r in rows.items():
        assert r["mag_axes_agree"], (t, r["mag_axes_from_data"])
        if t.endswith("MPU9150"):
            assert r["mag_axes_from_data"] == [[0, 1, 0], [1, 0, 0], [0, 0, -1]]


def test_the_scoring_frames_are_right_for_two_foreign_estimators(rows):
    """VQF and Madgwick (no halfsat code) track the robot truth after the alignment: a wrong
    frame, sign or quaternion convention gives tens of degrees on every trial."""
    for name in ("vqf", "madgwick"):
        best = sorted(r[name]["total_rmse_deg"] for r in rows.values())
        assert best[len(best) // 2] < 15.0, (name, best)
        assert best[0] < 8.0, (name, best)


def _acceptance_rows():
    return [real_imu.evaluate(ROOT, t) for t in real_imu.trials(ROOT)]


@pytest.fixture(scope="module")
def all_rows():
    rows = _acceptance_rows()
    scored = [r for r in rows if all("total_rmse_deg" in r[n] for n in ("halfsat", "vqf"))]
    assert len(scored) >= 30
    return scored


def test_bench_mode_mean_rmse_is_within_1_2x_of_vqf(all_rows):
    """Issue 21 acceptance: mean total RMSE within 1.2x of VQF's over the same trials, same run."""
    hs = np.mean([r["halfsat"]["total_rmse_deg"] for r in all_rows])
    vq = np.mean([r["vqf"]["total_rmse_deg"] for r in all_rows])
    assert hs <= 1.2 * vq, (hs, vq)


def test_bench_mode_does_not_diverge(all_rows):
    """Issue 21 acceptance: total error <= 30 deg after the first 10 s on every trial, unless the
    truth is in doubt there (taken as: VQF and Madgwick both exceed 30 deg on that trial)."""
    diverged = [r["trial"] for r in all_rows
                if (r["halfsat"]["max_total_after_10s_deg"] or 0.0) > 30.0
                and min(r[n]["max_total_after_10s_deg"] or 0.0 for n in ("vqf", "madgwick")) <= 30.0]
    assert not diverged, diverged
