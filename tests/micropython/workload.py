"""A steady filter cycle for the benchmark and the allocation checks (both runtimes).

:class:`Workload` flies :class:`flight.core.mekf.ScalarMekf` (the board's filter,
:data:`flight.core.mekf_reduced_paper.CONFIG`, at ``imu_rate_hz``; see
:func:`config` for the variants) on a circular 400 km orbit with a slow body
rate. Its measurements are generated from the filter's own state plus fixed
small offsets, so that every update is accepted and does its full work (gain,
Joseph form, reset), as in flight. No method allocates anything but float
temporaries: the allocation checks (``alloc_check.py``, tests/test_micropython.py)
run it.
"""

import math
import time

from flight.core.mekf import OMEGA_EARTH_RAD_S, ScalarMekf
from flight.core.mekf_reduced_paper import CONFIG

VARIANTS = ("reduced", "consider")
"""``reduced``: the board's filter as generated; ``consider``: the same with ``b_p``
and ``b_v`` carried as consider states (the Schmidt-Kalman path of the update)."""


def config(variant="reduced", imu_rate_hz=100.0):
    """A copy of the board's filter configuration for ``variant`` at ``imu_rate_hz``."""
    cfg = {k: dict(v) for k, v in CONFIG.items()}
    cfg["filter"]["imu_rate_hz"] = imu_rate_hz
    if variant == "consider":
        cfg["filter"]["consider"] = ["b_p", "b_v"]
    elif variant != "reduced":
        raise ValueError("workload: unknown variant " + repr(variant))
    return cfg


R0_M = 6778137.0


def ticks_us():
    """Monotonic microseconds on either runtime."""
    if hasattr(time, "ticks_us"):
        return time.ticks_us()
    return time.perf_counter_ns() // 1000


def ticks_diff(a, b):
    """``a - b`` in microseconds (wrap-safe on MicroPython)."""
    if hasattr(time, "ticks_diff"):
        return time.ticks_diff(a, b)
    return a - b


class Workload:
    """The cycle: ``propagate()`` one IMU sample, ``update(kind)`` one measurement."""

    def __init__(self, variant="reduced", imu_rate_hz=100.0):
        self.variant = variant
        self.f = ScalarMekf(config(variant, imu_rate_hz))
        self.dt = 1.0 / imu_rate_hz
        self.k = 0
        self.rot = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        v = math.sqrt(3.986004418e14 / R0_M)
        self.f.initialize(0.0, (R0_M, 0.0, 0.0), (0.0, v, 0.0), (0.0, 0.0, 0.0, 1.0), self.rot)

    def propagate(self):
        self.k += 1
        return self.f.propagate(self.k * self.dt, 0.01, -0.02, 0.015, 1e-3, -2e-3, 5e-4)

    def update(self, kind):
        f = self.f
        x = f.x
        if kind == 0:
            return f.update_gps_position(f.t_s, x[0] + 1.0, x[1] - 2.0, x[2] + 0.5, self.rot)
        if kind == 1:
            w = OMEGA_EARTH_RAD_S
            return f.update_gps_velocity(f.t_s, x[3] + w * x[1] + 0.01, x[4] - w * x[0] - 0.02,
                                         x[5] + 0.005, self.rot)
        q = f.q
        e = 0.5 * 0.01  # a 0.01 rad rotation about x, on the left
        c = math.sqrt(1.0 - e * e)
        # [e, 0, 0, c] (x) q (Trawny eq. 8)
        return f.update_quaternion(f.t_s, c * q[0] + e * q[3], c * q[1] + e * q[2],
                                   c * q[2] - e * q[1], c * q[3] - e * q[0])

    def cycle(self):
        """One IMU sample and, every other sample, the three updates (GPS and attitude)."""
        self.propagate()
        if self.k % 2 == 0:
            self.update(0)
            self.update(1)
            self.update(2)
