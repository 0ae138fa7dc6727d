"""The GPS velocity lever-arm term (issue 20 "Also"): the antenna moves at omega x l.

Reference, written here independently of the filter: the antenna's Earth-relative
velocity ``R^T (v + A^T (omega x l) - omega_E x (r + A^T l))`` with ``R`` from
``flight.math.frames.ecef_to_gcrf_matrix`` and ``A`` from ``flight.math.quat.to_dcm``.
"""

from __future__ import annotations

import numpy as np
import pytest

from flight.math import frames, quat
from flight.nav.mekf import Meas, Mekf
from flight.nav.mekf_config import config_from_mapping

OMEGA_E = 7.292115e-5  # rad/s, IERS


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_velocity_innovation_of_a_tumbling_antenna_is_noise_free(kernels):
    lever = [0.05, -0.02, 0.03]
    cfg = config_from_mapping({"filter": {"kernels": kernels, "lever_arm_body_m": lever}})
    f = Mekf(cfg)
    q0 = quat.normalize(np.array([0.1, -0.2, 0.3, 0.9]))
    f.initialize(0.0, [6.778e6, 1.0e5, 2.0e5], [10.0, 7668.0, 5.0], q0)
    w = np.radians([11.5, -11.5, 11.5])  # the paper's tumble
    for k in range(1, 11):
        f.propagate(k * 0.01, w, [0.0, 0.0, 0.0])
    t = f.t_s
    r, v, q = np.array(f.position_eci_m), np.array(f.velocity_eci_m_s), np.array(f.q_body_eci)
    m = frames.ecef_to_gcrf_matrix(f.jd_tt(t), f._jd_ut10 + t / 86400.0)
    a_t = quat.to_dcm(q).T
    lv = a_t @ np.cross(w, lever)
    pole = m[:, 2]
    z = m.T @ (v + lv - OMEGA_E * np.cross(pole, r + a_t @ np.asarray(lever)))
    assert np.linalg.norm(m.T @ lv) > 0.005  # the term matters: 1 cm/s
    assert f.update_gps_velocity(t, z, 0.01)
    innov = f.stats[Meas.VELOCITY].innovation
    # what remains is the neglected omega_E x A^T l (4e-6 m/s) and the b_v prior
    assert np.max(np.abs(innov)) < 2e-5, innov
    # without the compensation (a filter without the lever arm: the velocity model has no
    # other lever-arm term) the same measurement would leave omega x l in the innovation
    g = Mekf(config_from_mapping({"filter": {"kernels": kernels}}))
    g.initialize(0.0, [6.778e6, 1.0e5, 2.0e5], [10.0, 7668.0, 5.0], q0)
    for k in range(1, 11):
        g.propagate(k * 0.01, w, [0.0, 0.0, 0.0])
    assert g.update_gps_velocity(t, z, 0.01)
    assert np.max(np.abs(np.asarray(g.stats[Meas.VELOCITY].innovation) - m.T @ lv)) < 2e-5


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_lever_arm_cycle_allocates_nothing(kernels):
    """The steady cycle of every update kind (tests/test_mekf.py's) with a lever arm and the
    bias random walks: the lever-arm velocity term reads views of the live buffers (no
    per-update lists), and compiled, the one-call Workspace.gps removes it itself (the
    whole path, which the walks no longer turn off)."""
    from tests.test_mekf import HAVE_COMPILED_CORE, _filter, steady_cycle_allocation

    if kernels == "compiled" and not HAVE_COMPILED_CORE:
        pytest.skip("flight.nav._mekf_core not built")
    m = _filter(filter__kernels=kernels, filter__lever_arm_body_m=[0.05, -0.02, 0.03],
                process_noise__gyro_bias_rad_s2_per_sqrt_hz=6.4e-6,
                process_noise__accel_bias_m_s3_per_sqrt_hz=1.3e-4)
    assert m._whole == (kernels == "compiled")
    net, peak = steady_cycle_allocation(m)
    assert m.stats[Meas.VELOCITY].accepted > 1000
    assert net <= 128  # the bounds of test_mekf.test_steady_state_cycle_allocates_nothing
    assert peak < 12000
