"""A board that replays a recorded sensor stream (tests, benchmark, bench-top demo).

The stream is the flat-record file of tests/micropython/paper_stream.py (the
paper scenario's 100 Hz IMU, 5 Hz GPS and 5 Hz derived quaternion). Board time
is the executive's clock since :func:`open_stream` (``speed`` times real
time). ``read_imu()`` returns the mean of the 100 Hz samples up to board time,
as an IMU FIFO read at the frame rate does, stamped with the last sample's
time; ``read_gps()`` and ``read_attitude()`` the newest measurement not yet
returned. CONFIG is the board's filter (issue 22's recommended reduced filter,
:data:`flight.core.mekf_reduced_paper.CONFIG`) with ``imu_rate_hz = FRAME_HZ``.
"""

import struct

from flight.core.mekf_reduced_paper import CONFIG as _REDUCED

RECORD_DOUBLES = 14
RECORD_BYTES = 8 * RECORD_DOUBLES
_FMT = "<" + "d" * RECORD_DOUBLES

FRAME_HZ = 10
JD_TT0 = 2460827.5 + 69.184 / 86400.0  # 2025-06-01T00:00:00 UTC in TT (TAI - UTC = 37 s)
JD_UT10 = 2460827.5  # dUT1 = 0 (hil/scenarios/paper.toml)
# the recommended reduced filter (flight/data/mekf_reduced_paper.toml, generated copy),
# its IMU rate the frame rate: read_imu() returns the mean of the samples of a frame
CONFIG = {k: dict(v) for k, v in _REDUCED.items()}
CONFIG["filter"]["imu_rate_hz"] = float(FRAME_HZ)

_s = {}


def open_stream(path, clock, speed=1.0):
    """Start replaying ``path`` against ``clock`` (board time 0 = now)."""
    _s["fh"] = open(path, "rb")
    _s["buf"] = bytearray(RECORD_BYTES)
    _s["next"] = None
    _s["clock"] = clock
    _s["t0"] = clock.now()
    _s["speed"] = speed
    _s["gps"] = [None, None]
    _s["att"] = None
    _s["imu"] = [0.0] * 7  # sum of samples, then the last time
    _s["imu_n"] = 0
    _s["reports"] = []
    _s["truth"] = []


def board_time():
    c = _s["clock"]
    return c.diff(c.now(), _s["t0"]) * 1e-6 * _s["speed"]


def _pump():
    """Consume every record up to board time."""
    t_board = board_time()
    fh, buf = _s["fh"], _s["buf"]
    while True:
        r = _s["next"]
        if r is None:
            if fh.readinto(buf) != RECORD_BYTES:
                return
            r = _s["next"] = struct.unpack(_FMT, buf)
        if r[1] > t_board:
            return
        _s["next"] = None
        kind = int(r[0])
        if kind == 0:
            acc = _s["imu"]
            for i in range(6):
                acc[i] += r[2 + i]
            acc[6] = r[1]
            _s["imu_n"] += 1
        elif kind == 1:
            _s["gps"][0] = r
        elif kind == 2:
            _s["gps"][1] = r
        elif kind == 3:
            _s["att"] = (r[1], r[2:6])
        elif kind == 9:
            _s["truth"].append(r)


def read_imu():
    _pump()
    n = _s["imu_n"]
    if n == 0:
        return None
    acc = _s["imu"]
    out = (acc[6], acc[0] / n, acc[1] / n, acc[2] / n, acc[3] / n, acc[4] / n, acc[5] / n)
    for i in range(6):
        acc[i] = 0.0
    _s["imu_n"] = 0
    return out


def read_gps():
    _pump()
    p, v = _s["gps"]
    if p is None or v is None or p[1] != v[1]:
        return None
    _s["gps"] = [None, None]
    return p[1], p[2:5], v[2:5]


def read_attitude():
    _pump()
    a = _s["att"]
    _s["att"] = None
    return a


def report(nav, exe):
    f = nav.f
    _s["reports"].append((f.t_s, f.status, exe.slips, exe.skips, list(f.accepted)))
