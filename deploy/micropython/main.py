"""halfsat on a MicroPython board: the reduced MEKF in the cyclic executive.

MicroPython runs ``main.py`` at boot. This one builds the navigator and the
rate-group table and runs the executive (:mod:`flight.core.executive`, the
design of :mod:`flight.fsw.executive`: one table, absolute deadlines, slip and
skip counting, task isolation, collection in slack). The mission supplies a
``board`` module (sensor reads, a report sink); ``board_replay.py`` is the
one the tests and the benchmark use: it replays a recorded sensor stream.

The board module provides:

* ``read_imu()`` -> ``(t_s, w0, w1, w2, f0, f1, f2)`` or None: the IMU
  sample (or the mean of the FIFO since the last read) at filter time t_s;
* ``read_gps()`` -> ``(t_s, r_ecef_m (3), v_ecef_m_s (3))`` or None;
* ``read_attitude()`` -> ``(t_s, q_body_eci (4))`` or None (derived
  quaternion, e.g. TRIAD of magnetometer and sun sensor);
* ``report(nav, exe)``: the 1 Hz health report (telemetry, log, LED);
* ``CONFIG``: the filter configuration (the sections of
  flight/nav/mekf_config.py): issue 22's recommended reduced filter,
  :data:`flight.core.mekf_reduced_paper.CONFIG` (generated from
  flight/data/mekf_reduced_paper.toml), with ``imu_rate_hz`` the rate of
  ``read_imu()``; ``JD_TT0`` and ``JD_UT10`` (Julian dates of t_s = 0, TT and
  UT1), and ``FRAME_HZ`` (minor frame = IMU rate group).

Rate groups (minor frame ``FRAME_HZ``, 10 Hz by default)::

    imu       every frame          propagate
    gps       every 2nd, offset 1  GPS position + velocity
    attitude  every 2nd, offset 1  derived quaternion
    health    every 10th, offset 5 report
"""

from flight.math import frames
from flight.core.compat import Mat
from flight.core.executive import Executive, MonotonicClock
from flight.core.mekf import NOT_INITIALIZED, OMEGA_EARTH_RAD_S, ScalarMekf

class Navigator:
    """The filter and its Earth rotation, fed from the board's reads."""

    def __init__(self, board):
        self.board = board
        self.f = ScalarMekf(board.CONFIG)
        self.jd_tt0 = board.JD_TT0
        self.jd_ut10 = board.JD_UT10
        self.rot = Mat(3, 3)  # ECEF -> GCRF at the last GPS epoch
        self._q0 = None  # first attitude, until the first GPS fix starts the filter
        self.imu_samples = 0

    def earth_rotation(self, t_s):
        """``self.rot`` (ECEF -> GCRF) at filter time t_s: IAU 2006 precession, IAU 2000B
        nutation, Earth rotation angle (flight.math.frames; the full series each GPS epoch)."""
        d = t_s / 86400.0
        frames.ecef_to_gcrf_matrix(self.jd_tt0 + d, self.jd_ut10 + d, out=self.rot)
        return self.rot.buf

    def imu(self):
        s = self.board.read_imu()
        if s is not None and not self.f.status & NOT_INITIALIZED:
            self.f.propagate(s[0], s[1], s[2], s[3], s[4], s[5], s[6])
            self.imu_samples += 1

    def gps(self):
        fix = self.board.read_gps()
        if fix is None:
            return
        t, r, v = fix
        rot = self.earth_rotation(t)
        f = self.f
        if f.status & NOT_INITIALIZED:
            if self._q0 is not None:  # start from the fix (GCRF) and the attitude
                self._initialize(t, r, v, rot)
            return
        f.update_gps_position(t, r[0], r[1], r[2], rot)
        f.update_gps_velocity(t, v[0], v[1], v[2], rot)

    def _initialize(self, t, r, v, m):
        w = OMEGA_EARTH_RAD_S
        ve = (v[0] - w * r[1], v[1] + w * r[0], v[2])  # v_gcrf = M (v_ecef + w x r_ecef)
        r_i = [m[3 * i] * r[0] + m[3 * i + 1] * r[1] + m[3 * i + 2] * r[2] for i in range(3)]
        v_i = [m[3 * i] * ve[0] + m[3 * i + 1] * ve[1] + m[3 * i + 2] * ve[2] for i in range(3)]
        self.f.initialize(t, r_i, v_i, self._q0, m)

    def attitude(self):
        a = self.board.read_attitude()
        if a is None:
            return
        t, q = a
        if self.f.status & NOT_INITIALIZED:
            self._q0 = q
            return
        self.f.update_quaternion(t, q[0], q[1], q[2], q[3])

    def health(self):
        self.board.report(self, self.exe)


def build(board, clock=None):
    """The navigator and its executive (not started)."""
    nav = Navigator(board)
    table = (
        ("imu", 1, 0, (("propagate", nav.imu),)),
        ("gps", 2, 1, (("gps", nav.gps),)),
        ("attitude", 2, 1, (("attitude", nav.attitude),)),
        ("health", 10, 5, (("health", nav.health),)),
    )
    nav.exe = Executive(table, clock if clock is not None else MonotonicClock(), board.FRAME_HZ)
    return nav


def main(board, clock=None, frames_to_run=None):
    """Run the main loop (forever, or ``frames_to_run`` frames); returns the navigator."""
    nav = build(board, clock)
    exe = nav.exe
    exe.start()
    try:
        if frames_to_run is None:
            while True:
                exe.run(100)
        else:
            exe.run(frames_to_run)
    finally:
        exe.stop()
    return nav


if __name__ == "__main__":
    import board as _board

    main(_board)
