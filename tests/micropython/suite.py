"""The test-vector suite of the numpy-free core: the same file runs on CPython and MicroPython.

``main([path])`` reads ``tests/micropython/data/vectors.json`` (made on CPython
by ``tests/micropython/make_vectors.py`` from the numpy reference code:
:mod:`flight.math.quat`'s checked API, :mod:`flight.nav.triad`'s checked API,
:mod:`flight.env.sun`, :mod:`flight.env.wmm`, :mod:`flight.env.gravity`, :mod:`flight.math.frames`,
:class:`flight.nav.mekf.Mekf`, the reduced filter's TOML; :mod:`drivers.nmea` run on CPython), evaluates every case with the numpy-free code
(the flight variants of the shared modules and :mod:`flight.core`), and
compares within ``REL_TOL`` relative to each quantity's scale. Floats travel
as the hex of their IEEE-754 bytes, so nothing depends on either runtime's
float parsing. Prints one line per group and a closing ``N passed, N failed``;
raises AssertionError on any mismatch (the harness then fails the build).
"""

import json
import math
import struct
import sys

from flight.env import sun, wmm_scalar
from flight.math import frames, quat
from flight.nav import triad
from flight.core import gravity, kernels
from flight.core.compat import Mat, Vec, array
from flight.core.mekf import ScalarMekf

REL_TOL = 1e-9
"""Largest difference accepted, relative to the scale of the quantity compared."""

if sys.implementation.name == "micropython":
    import binascii

    def _unhex(s):
        return binascii.unhexlify(s)
else:
    def _unhex(s):
        return bytes.fromhex(s)


def root_dir():
    """The repository root seen from this file (``/src`` inside the WebAssembly port)."""
    f = __file__
    i = f.rfind("/tests/micropython/")
    return f[:i] if i >= 0 else "."


def dec(s):
    """Floats from the hex of their big-endian IEEE-754 bytes (16 hex digits each)."""
    b = _unhex(s)
    n = len(b) // 8
    return struct.unpack(">" + "d" * n, b)


def enc(values):
    """The inverse of :func:`dec`."""
    b = struct.pack(">" + "d" * len(values), *values)
    return "".join(f"{c:02x}" for c in b)


class Checker:
    """Counts comparisons; collects the mismatches of one group."""

    def __init__(self):
        self.passed = 0
        self.failed = 0
        self.worst = 0.0
        self.messages = []

    def close(self, name, got, want, scale=None):
        """``got`` and ``want`` (sequences) agree within REL_TOL of ``scale``
        (default: the largest magnitude of ``want``, at least 1e-300)."""
        if scale is None:
            scale = 0.0
            for w in want:
                scale = max(scale, abs(w))
        scale = max(scale, 1e-300)
        ok = len(got) == len(want)
        worst = 0.0
        if ok:
            for g, w in zip(got, want):  # noqa: B905 - lengths checked above; MicroPython has no strict=
                if not (math.isfinite(g) == math.isfinite(w)):
                    ok = False
                    break
                if math.isfinite(w):
                    e = abs(g - w) / scale
                    worst = max(worst, e)
                    if not e <= REL_TOL:
                        ok = False
        self.worst = max(self.worst, worst)
        if ok:
            self.passed += 1
        else:
            self.failed += 1
            if len(self.messages) < 5:
                self.messages.append(f"{name}: got {list(got)[:9]} want {list(want)[:9]} "
                                     f"(rel {worst:.3g})")

    def equal(self, name, got, want):
        if got == want:
            self.passed += 1
        else:
            self.failed += 1
            if len(self.messages) < 5:
                self.messages.append(f"{name}: got {got!r} want {want!r}")


def run_quat(cases, c):
    out4 = array("d", [0.0] * 4)
    out3 = array("d", [0.0] * 3)
    m = Mat(3, 3)
    for i, case in enumerate(cases):
        p = array("d", dec(case["p"]))
        q = array("d", dec(case["q"]))
        th = array("d", dec(case["theta"]))
        quat.multiply(p, q, out=out4)
        c.close(f"multiply {i}", out4, dec(case["pq"]))
        quat.to_dcm(q, out=m)
        c.close(f"to_dcm {i}", m.buf, dec(case["dcm"]))
        quat.from_dcm(m, out=out4)
        c.close(f"from_dcm {i}", out4, dec(case["from_dcm"]))
        quat.from_rotvec(th, out=out4)
        c.close(f"from_rotvec {i}", out4, dec(case["from_rotvec"]))
        quat.to_rotvec(q, out=out3)
        c.close(f"to_rotvec {i}", out3, dec(case["to_rotvec"]))
        quat.rotate(q, th, out=out3)
        c.close(f"rotate {i}", out3, dec(case["rotate"]))
        # the scalar kernels of the filter against the same references
        c.close(f"kernels.dcm {i}", kernels.dcm(*q), dec(case["dcm"]))
        c.close(f"kernels.rotvec_quat {i}", kernels.rotvec_quat(*th), dec(case["from_rotvec"]))
        c.close(f"kernels.quat_mul_unit {i}", kernels.quat_mul_unit(*(tuple(p) + tuple(q))),
                dec(case["pq"]))
        c.close(f"kernels.quat_log {i}", kernels.quat_log(*q), dec(case["to_rotvec"]))


def run_triad(cases, c):
    solver = triad.TriadSolver()
    q_out = array("d", [0.0] * 4)
    p_out = Mat(3, 3)
    for i, case in enumerate(cases):
        b1, b2, r1, r2 = (Vec(dec(case[k])) for k in ("b1", "b2", "r1", "r2"))
        s1, s2 = dec(case["sigmas"])
        st = solver.solve(b1, b2, r1, r2, s1, s2, q_out, p_out)
        c.equal(f"triad status {i}", int(st), 0)
        c.close(f"triad q {i}", q_out, dec(case["q"]))
        c.close(f"triad P {i}", p_out.buf, dec(case["P"]))


def run_sun(cases, c):
    out = array("d", [0.0] * 3)
    for i, case in enumerate(cases):
        jd, = dec(case["jd_tt"])
        st = sun.sun_position_gcrf(jd, out)
        c.equal(f"sun status {i}", int(st), 0)
        c.close(f"sun position {i}", out, dec(case["r_sun"]))
        r_sat = dec(case["r_sat"])
        c.close(f"illumination {i}", (sun.illumination(r_sat, out, True),
                                        sun.illumination(r_sat, out, False)),
                dec(case["illumination"]), 1.0)


def run_gravity(cases, c):
    g = array("d", [0.0] * 3)
    gg = array("d", [0.0] * 9)
    for i, case in enumerate(cases):
        r = dec(case["r"])
        p = dec(case["pole"])
        deg = case["degree"]
        gravity.accel_into(r[0], r[1], r[2], p[0], p[1], p[2], deg, g)
        c.close(f"gravity {i}", g, dec(case["g"]))
        gravity.gradient_flat_into(r[0], r[1], r[2], p[0], p[1], p[2], deg, gg)
        c.close(f"gravity gradient {i}", gg, dec(case["grad"]))


def run_wmm(cases, c):
    model = wmm_scalar.ScalarModel()
    for i, case in enumerate(cases):
        lat, lon, h, year = dec(case["in"])
        c.close(f"wmm {i}", model.field_geodetic(lat, lon, h, year), dec(case["xyz"]))


def run_frames(cases, c):
    m = Mat(3, 3)
    for i, case in enumerate(cases):
        jd_tt, jd_ut1 = dec(case["jd"])
        frames.ecef_to_gcrf_matrix(jd_tt, jd_ut1, out=m)
        c.close(f"ecef_to_gcrf {i}", m.buf, dec(case["m"]), 1.0)


def fly_mekf(case, config, on_checkpoint=None):
    """Fly a recorded sequence through the scalar filter; ``on_checkpoint(f, j)`` at each
    checkpoint. Events: ``[kind, t, values]`` with kind 0 IMU (w, f), 1 GPS position (z, rot),
    2 GPS velocity (z, rot), 3 quaternion (q), 9 checkpoint."""
    f = ScalarMekf(config)
    init = dec(case["init"])
    f.initialize(init[0], init[1:4], init[4:7], init[7:11], init[11:20])
    j = 0
    for kind, t_hex, v_hex in case["events"]:
        t, = dec(t_hex)
        v = dec(v_hex) if v_hex else ()
        if kind == 0:
            f.propagate(t, v[0], v[1], v[2], v[3], v[4], v[5])
        elif kind == 1:
            f.update_gps_position(t, v[0], v[1], v[2], v[3:12])
        elif kind == 2:
            f.update_gps_velocity(t, v[0], v[1], v[2], v[3:12])
        elif kind == 3:
            f.update_quaternion(t, v[0], v[1], v[2], v[3])
        elif kind == 9 and on_checkpoint is not None:
            on_checkpoint(f, j)
            j += 1
    return f


def run_mekf(cases, c):
    for case in cases:
        name = case["name"]
        want = case["checkpoints"]

        def check(f, j, name=name, want=want):
            w = want[j]
            n = f.n
            c.close(f"{name} x[{j}]", f.x[0:3], dec(w["r"]))
            c.close(f"{name} v[{j}]", f.x[3:6], dec(w["v"]))
            c.close(f"{name} q[{j}]", f.q, dec(w["q"]), 1.0)
            blocks = dec(w["blocks"])
            for b in range(len(blocks) // 3):  # each block on the scale of its prior sigma
                c.close(f"{name} block {b} [{j}]", f.x[9 + 3 * b:12 + 3 * b],
                        blocks[3 * b:3 * b + 3], math.sqrt(f.p0_diag[9 + 3 * b]))
            p = dec(w["P"])
            sd = [math.sqrt(p[i * n + i]) for i in range(n)]
            got = []
            ref = []
            for a in range(n):  # P as correlations: every element on the scale of its sigmas
                for b in range(n):
                    s = sd[a] * sd[b]
                    got.append(f.P[a * n + b] / s)
                    ref.append(p[a * n + b] / s)
            c.close(f"{name} P[{j}]", got, ref, 1.0)
            c.equal(f"{name} accepted[{j}]", list(f.accepted), w["accepted"])

        fly_mekf(case, case["config"], check)


def run_config(cases, c):
    """The board's copy of the reduced filter (flight/core/mekf_reduced_paper.py, parsed by
    this runtime) equals the TOML as CPython's Mekf loaded it: every key, floats to the bit."""
    from flight.core.mekf_reduced_paper import CONFIG

    seen = 0
    for section, key, kind, want in cases:
        got = CONFIG.get(section, {}).get(key)
        if kind == "f":
            w = dec(want)
            g = (got,) if isinstance(got, float) else tuple(got) if got is not None else ()
            c.equal(f"config {section}.{key}", enc(g) if len(g) == len(w) else g, want)
        else:
            c.equal(f"config {section}.{key}", got, want)
        seen += 1
    n = 0
    for section in CONFIG:
        n += len(CONFIG[section])
    c.equal("config key count", n, seen)  # and no key the TOML does not have


def run_nmea(cases, c):
    """drivers.nmea on this runtime: the same records and counters, exactly, as CPython's."""
    from nmea_stream import decode_bytes, records_json

    for i, case in enumerate(cases):
        data = _unhex(case["stream"])
        got = records_json(*decode_bytes(data, case["chunk"]))
        c.equal(f"nmea stream {i} (reads of {case['chunk']} B)", got, case["decoded"])


GROUPS = (("quat", run_quat), ("triad", run_triad), ("sun", run_sun),
          ("gravity", run_gravity), ("wmm", run_wmm), ("frames", run_frames),
          ("config", run_config), ("mekf", run_mekf), ("nmea", run_nmea))


def main(args=()):
    path = args[0] if args else root_dir() + "/tests/micropython/data/vectors.json"
    with open(path) as fh:
        vec = json.load(fh)
    passed = failed = 0
    messages = []
    for name, fn in GROUPS:
        c = Checker()
        fn(vec[name], c)
        passed += c.passed
        failed += c.failed
        messages.extend(c.messages)
        print(f"{sys.implementation.name} {name}: {c.passed} passed, {c.failed} failed, "
              f"worst relative difference {c.worst:.3g}")
    for m in messages:
        print("MISMATCH " + m)
    print(f"{passed} passed, {failed} failed")
    if failed:
        raise AssertionError(f"{failed} test-vector mismatches under {sys.implementation.name}")
    return {"passed": passed, "failed": failed}
