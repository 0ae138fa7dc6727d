"""Make tests/micropython/data/vectors.json from the numpy reference code (CPython only).

    PYTHONPATH=$PWD python tests/micropython/make_vectors.py [OUT]

Every expected value comes from the numpy implementation that CPython flies:
:mod:`flight.math.quat`'s checked API, :func:`flight.nav.triad.optimized_triad` and
:func:`flight.nav.triad.triad_covariance`, :func:`flight.env.sun.sun_position_gcrf_m`,
:class:`flight.env.wmm.MagneticModel`, :mod:`flight.env.gravity`'s checked API and
:class:`flight.nav.mekf.Mekf` loaded from the reduced filter's TOML
(``flight/data/mekf_reduced_paper.toml``, the board's filter) or configured with the
same settings as the scalar filter, and that TOML's validated keys (``config``); for the NMEA decoder (the same source on both
runtimes), CPython's decoding of a seeded stream of sentences and defects. ``tests/test_micropython.py`` regenerates the
vectors and requires the committed file to match, so it cannot drift from
the reference. Inputs are seeded; floats are written as IEEE-754 hex.
"""

import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
DEFAULT_OUT = HERE / "data" / "vectors.json"
sys.path.insert(0, str(HERE))

from suite import enc  # noqa: E402  (tests/micropython is not a package)

from flight.env import gravity, sun  # noqa: E402
from flight.math import frames, quat  # noqa: E402
from flight.nav import triad  # noqa: E402
from flight.nav.mekf import Mekf  # noqa: E402
from flight.env.wmm import MagneticModel  # noqa: E402

SEED = 23


def _unit(rng, n=3):
    v = rng.standard_normal(n)
    return v / np.linalg.norm(v)


def quat_cases(rng, count=24):
    cases = []
    for i in range(count):
        p, q = _unit(rng, 4), _unit(rng, 4)
        if i == 0:
            q = np.array([0.0, 0.0, 0.0, 1.0])
        scale = (1e-9, 1e-3, 0.5, 3.0)[i % 4]  # small-angle series and large angles
        theta = rng.standard_normal(3) * scale
        cases.append({
            "p": enc(p.tolist()), "q": enc(q.tolist()), "theta": enc(theta.tolist()),
            "pq": enc(quat.multiply(p, q).tolist()),
            "dcm": enc(quat.to_dcm(q).reshape(9).tolist()),
            "from_dcm": enc(quat.from_dcm(quat.to_dcm(q)).tolist()),
            "from_rotvec": enc(quat.from_rotvec(theta).tolist()),
            "to_rotvec": enc(quat.to_rotvec(q).tolist()),
            "rotate": enc(quat.rotate(q, theta).tolist()),
        })
    return cases


def triad_cases(rng, count=12):
    cases = []
    for _ in range(count):
        q = _unit(rng, 4)
        a = quat.to_dcm(q)
        r1, r2 = _unit(rng) * 4.5e4, _unit(rng) * 9.8
        s1, s2 = 0.01, 0.05
        b1 = a @ r1 + rng.standard_normal(3) * 100.0
        b2 = a @ r2 + rng.standard_normal(3) * 0.05
        cases.append({
            "b1": enc(b1.tolist()), "b2": enc(b2.tolist()), "r1": enc(r1.tolist()),
            "r2": enc(r2.tolist()), "sigmas": enc([s1, s2]),
            "q": enc(triad.optimized_triad(b1, b2, r1, r2, s1, s2).tolist()),
            "P": enc(triad.triad_covariance(b1, b2, s1, s2, optimized=True).reshape(9).tolist()),
        })
    return cases


def sun_cases(rng, count=12):
    cases = []
    for i in range(count):
        jd = 2451545.0 + rng.uniform(-15000.0, 15000.0)
        r_sun = sun.sun_position_gcrf_m(jd)
        u = -r_sun / np.linalg.norm(r_sun)  # the anti-sun direction: umbra, penumbra, sunlit
        side = np.cross(u, _unit(rng))
        side /= np.linalg.norm(side)
        r_sat = 6.778e6 * (math.cos(0.3 * i) * u + math.sin(0.3 * i) * side)
        cases.append({
            "jd_tt": enc([jd]), "r_sun": enc(r_sun.tolist()), "r_sat": enc(r_sat.tolist()),
            "illumination": enc([sun.illumination(r_sat, r_sun, True),
                                 sun.illumination(r_sat, r_sun, False)]),
        })
    return cases


def gravity_cases(rng, count=12):
    cases = []
    for i in range(count):
        r = _unit(rng) * rng.uniform(6.4e6, 4.2e7)
        pole = _unit(rng) if i % 2 else np.array([0.0, 0.0, 1.0])
        deg = 2 + i % 5
        cases.append({
            "r": enc(r.tolist()), "pole": enc(pole.tolist()), "degree": deg,
            "g": enc(gravity.gravity_inertial(r, pole, deg).tolist()),
            "grad": enc(gravity.gravity_gradient(r, pole, deg).reshape(9).tolist()),
        })
    return cases


def wmm_cases(rng, count=12):
    model = MagneticModel()
    cases = []
    for _ in range(count):
        lat, lon = rng.uniform(-89.0, 89.0), rng.uniform(-180.0, 180.0)
        h, year = rng.uniform(0.0, 600.0), rng.uniform(2025.0, 2029.9)
        e = model.elements(lat, lon, h, year)
        cases.append({"in": enc([lat, lon, h, year]),
                      "xyz": enc([e.X, e.Y, e.Z, e.Xdot, e.Ydot, e.Zdot])})
    return cases


def frames_cases(rng, count=12):
    cases = []
    for _ in range(count):
        jd_tt = 2451545.0 + rng.uniform(-9000.0, 12000.0)
        jd_ut1 = jd_tt - 69.184 / 86400.0 + rng.uniform(-0.9, 0.9) / 86400.0
        cases.append({"jd": enc([jd_tt, jd_ut1]),
                      "m": enc(frames.ecef_to_gcrf_matrix(jd_tt, jd_ut1).reshape(9).tolist())})
    return cases


def _xor(body):
    x = 0
    for c in body:
        x ^= c
    return x


def _nmea_sentence(rng, kind):
    """One sentence body of ``kind`` with seeded values in receiver formats."""
    lat = rng.uniform(0.0, 89.99)
    lon = rng.uniform(0.0, 179.99)
    ll = (f"{int(lat):02d}{(lat % 1) * 60:08.5f},{'NS'[rng.integers(2)]},"
          f"{int(lon):03d}{(lon % 1) * 60:08.5f},{'EW'[rng.integers(2)]}")
    tod = f"{rng.integers(24):02d}{rng.integers(60):02d}{rng.integers(60):02d}.{rng.integers(100):02d}"
    f = rng.uniform
    if kind == "GGA":
        return (f"GPGGA,{tod},{ll},{rng.integers(9)},{rng.integers(30):02d},{f(0, 9):.1f},"
                f"{f(-400, 9e4):.3f},M,{f(-100, 80):.1f},M,,")
    if kind == "RMC":
        return (f"GNRMC,{tod},{'AV'[rng.integers(2)]},{ll},{f(0, 500):.3f},{f(0, 360):.2f},"
                f"{rng.integers(1, 29):02d}{rng.integers(1, 13):02d}{rng.integers(100):02d},"
                f"{f(0, 30):.1f},{'EW'[rng.integers(2)]},{'ADEN'[rng.integers(4)]}")
    if kind == "GSA":
        prns = ",".join(f"{rng.integers(1, 33):02d}" if rng.random() < 0.6 else ""
                        for _ in range(12))
        return f"GNGSA,A,{rng.integers(1, 4)},{prns},{f(0, 9):.2f},{f(0, 9):.2f},{f(0, 9):.2f},1"
    if kind == "GSV":
        blocks = ",".join(f"{rng.integers(1, 200):02d},{rng.integers(90):02d},{rng.integers(360):03d},"
                          f"{rng.integers(60):02d}" for _ in range(rng.integers(1, 5)))
        return f"GLGSV,3,{rng.integers(1, 4)},{rng.integers(13):02d},{blocks}"
    if kind == "VTG":
        return f"GPVTG,{f(0, 360):.2f},T,,M,{f(0, 50):.3f},N,{f(0, 90):.3f},K,A"
    if kind == "ZDA":
        return f"GPZDA,{tod},{rng.integers(1, 29):02d},{rng.integers(1, 13):02d},{rng.integers(1980, 2100)},-{rng.integers(14):02d},00"
    if kind == "GNS":
        return f"GNGNS,{tod},{ll},AAN,{rng.integers(40):02d},{f(0, 9):.1f},{f(-400, 9e3):.1f},{f(-100, 80):.1f},,"
    if kind == "GST":
        return (f"GPGST,{tod},{f(0, 50):.1f},{f(0, 50):.1f},{f(0, 50):.1f},{f(-180, 180):.1f},"
                f"{f(0, 50):.1f},{f(0, 50):.1f},{f(0, 50):.1f}")
    if kind == "GLL":
        return f"GAGLL,{ll},{tod},{'AV'[rng.integers(2)]},A"
    return (f"PUBX,00,{tod},{ll},{f(-400, 9e4):.3f},G3,{f(0, 30):.1f},{f(0, 30):.1f},"
            f"{f(0, 100):.3f},{f(0, 360):.2f},{f(-20, 20):.3f},,{f(0, 9):.2f},{f(0, 9):.2f},"
            f"{f(0, 9):.2f},{rng.integers(30)},0,0")


_NMEA_DEFECTS = ("good", "good", "good", "lower", "bad", "nonhex", "none", "garbage", "crcr",
                 "truncated", "overlong", "talker", "field")


def nmea_stream(rng, count=400):
    """A seeded byte stream of every decoded sentence type, with the framing and field
    defects of the decoder's rules (bad/lower-case/missing checksums, garbage, CR CR LF and
    blanks, truncation, overlong lines, unknown talkers, out-of-range fields)."""
    kinds = ("GGA", "RMC", "GSA", "GSV", "VTG", "ZDA", "GNS", "GST", "GLL", "PUBX")
    out = b""
    for _ in range(count):
        body = _nmea_sentence(rng, kinds[rng.integers(len(kinds))]).encode()
        d = _NMEA_DEFECTS[rng.integers(len(_NMEA_DEFECTS))]
        if d == "talker":
            body = b"XX" + body[2:]
        elif d == "field":  # one field replaced by an implausible or non-numeric value
            parts = body.split(b",")
            i = int(rng.integers(1, len(parts)))
            parts[i] = (b"9", b"99999", b"nan", b"-1", b"1e5", b"x", b"6061.0", b"")[rng.integers(8)]
            body = b",".join(parts)
        elif d == "overlong":
            body += b"," + b"7" * 260
        x = _xor(body)
        tail = {"lower": b"*%02x" % x, "bad": b"*%02X" % (x ^ 0x21), "nonhex": b"*Z1",
                "none": b""}.get(d, b"*%02X" % x)
        line = b"$" + body + tail
        if d == "garbage":
            line = bytes(rng.integers(1, 128, 5).tolist()).replace(b"\n", b".") + line
        if d == "truncated":
            line = line[:int(rng.integers(1, len(line)))]
        out += line + (b"\r\r\n" if d == "crcr" else b" \r\n" if rng.random() < 0.05 else b"\r\n")
    return out


def nmea_cases(rng):
    """The stream decoded by drivers.nmea on CPython, fed in small reads (per-line checksum)
    and in 4 kB reads (the numpy prefix-XOR path on CPython, the per-line path on
    MicroPython): the canonical text of the records and counters (nmea_stream.py)."""
    from nmea_stream import decode_bytes, records_json

    data = nmea_stream(rng)
    return [{"stream": data.hex(), "chunk": chunk,
             "decoded": records_json(*decode_bytes(data, chunk))} for chunk in (7, 4096)]


REDUCED_TOML = ROOT / "flight" / "data" / "mekf_reduced_paper.toml"
"""Issue 22's recommended reduced filter: the configuration the board flies."""


def paper_mekf_config():
    return tomllib.loads((ROOT / "hil" / "scenarios" / "paper.toml").read_text())["mekf"]


def reduced_mekf_config():
    """The reduced filter's TOML as written (Mekf merges it over the default, as load_config)."""
    return tomllib.loads(REDUCED_TOML.read_text())


def mekf_case(name, base, overrides, duration_s, run_index, gap_at_s=None, lag_s=0.0,
              outlier_at_s=None):
    """Fly flight.nav.mekf.Mekf through the start of a paper-scenario run; record events and state.

    ``base``: the TOML file the filter loads (``overrides`` must then be empty) or a raw
    ``[mekf]`` mapping that ``overrides`` updates (its ``[filter]`` keys). ``gap_at_s``:
    drop 0.05 s of IMU samples there (a coasted gap); ``lag_s``: GPS measurements
    delivered this much after they were taken (the filter carries its state back to the
    measurement time); ``outlier_at_s``: a GPS position 1 km off (gated out).
    """
    import tempfile

    from paper_stream import RECORD_BYTES, export

    if isinstance(base, Path):
        assert not overrides
        ref = Mekf(base)
    else:
        raw = {k: dict(v) for k, v in base.items()}
        raw["filter"].update(overrides)
        ref = Mekf(raw)
    blocks = ref.blocks[3:]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.bin"
        export(path, duration_s, run_index)
        data = path.read_bytes()
    recs = [np.frombuffer(data[i:i + RECORD_BYTES], "<f8") for i in range(0, len(data), RECORD_BYTES)]
    events = []
    checkpoints = []

    def checkpoint():
        idx = [ref.index[b] for b in ref.blocks[3:]]
        bl = np.concatenate([ref._xs[s] for s in idx]) if idx else np.zeros(0)
        checkpoints.append({
            "r": enc(ref.r.tolist()), "v": enc(ref.v.tolist()), "q": enc(ref.q.tolist()),
            "blocks": enc(bl.tolist()), "P": enc(ref.P.reshape(-1).tolist()),
            "accepted": [ref.stats[k].accepted for k in range(3)]})
        events.append([9, enc([ref.t_s]), ""])

    def gps(kind, tm, v):
        ref._update_earth(tm)  # the rotation Mekf uses at tm (cached: the update reuses it)
        rot = ref.eo.ecef_to_gcrf.reshape(9).tolist()
        z = list(v[0:3])
        if kind == 1 and outlier_at_s is not None and abs(tm - outlier_at_s) < 1e-9:
            z[0] += 1000.0
        if kind == 1:
            ref.update_gps_position(tm, z)
        else:
            ref.update_gps_velocity(tm, z)
        events.append([kind, enc([tm]), enc(z + rot)])

    pending = []
    init = None
    n_imu = 0
    for r in recs:
        kind, t = int(r[0]), float(r[1])
        v = r[2:].tolist()
        if kind == 8:
            init = r
        elif kind == 7:
            ref.initialize(t, init[2:5], init[5:8], init[8:12])
            rot = ref.eo.ecef_to_gcrf.reshape(9).tolist()
            init_hex = enc([t] + init[2:12].tolist() + rot)
        elif kind == 0:
            if gap_at_s is not None and gap_at_s <= t < gap_at_s + 0.05:
                continue
            ref.propagate(t, v[0:3], v[3:6])
            events.append([0, enc([t]), enc(v[0:6])])
            n_imu += 1
            while pending and pending[0][1] + lag_s <= t + 1e-9:  # delivered late
                gps(*pending.pop(0))
            if n_imu % 100 == 0:
                checkpoint()
        elif kind in (1, 2):
            if lag_s > 0.0:
                pending.append((kind, t, v))
            else:
                gps(kind, t, v)
        elif kind == 3:
            ref.update_quaternion(t, v[0:4])
            events.append([3, enc([t]), enc(v[0:4])])
    checkpoint()
    cfg = {k: dict(ref.config[k]) for k in ("epoch", "filter", "gate", "initial_sigma",
                                            "measurement_sigma", "process_noise")}
    return {"name": name, "blocks": list(blocks), "config": cfg, "init": init_hex,
            "events": events, "checkpoints": checkpoints}


def config_cases():
    """Every key of the reduced filter's config as Mekf loads it from its TOML: floats as
    IEEE-754 hex (the board must parse flight/core/mekf_reduced_paper.py's literals to
    these same doubles), other values as JSON."""
    cfg = Mekf(REDUCED_TOML).config
    out = []
    for section in sorted(cfg):
        for key in sorted(cfg[section]):
            v = cfg[section][key]
            if isinstance(v, float):
                out.append([section, key, "f", enc([v])])
            elif isinstance(v, list) and v and all(isinstance(x, float) for x in v):
                out.append([section, key, "f", enc(v)])
            else:
                out.append([section, key, "j", v])
    return out


def make():
    rng = np.random.default_rng(SEED)
    return {
        "quat": quat_cases(rng), "triad": triad_cases(rng), "sun": sun_cases(rng),
        "gravity": gravity_cases(rng), "wmm": wmm_cases(rng), "frames": frames_cases(rng),
        "nmea": nmea_cases(np.random.default_rng(SEED + 1)),
        "config": config_cases(),
        "mekf": [
            # the board's filter: issue 22's recommendation as Mekf loads it from its TOML
            # (21 states; b_a, s_g, gamma_g absorbed as added noise; free fall, rate
            # estimate, identity reset)
            mekf_case("reduced-21", REDUCED_TOML, {}, 4.0, 0),
            # the shipped default's settings (measured, sample rate, reset Jacobian), 24 states,
            # with a coasted gap, 50 ms GPS latency and a gated-out position
            mekf_case("default-24", paper_mekf_config(),
                      {"blocks": ["b_q", "b_p", "b_v", "b_a", "b_g"],
                       "specific_force_linearisation": "measured", "rate_linearisation_tau_s": 0.0,
                       "attitude_covariance_reset": "jacobian"}, 4.0, 1, gap_at_s=1.5,
                      lag_s=0.05, outlier_at_s=3.0),
            # consider states (Schmidt-Kalman): the reduced filter with b_p and b_v carried
            # at zero gain, 2 s
            mekf_case("consider-21", reduced_mekf_config(), {"consider": ["b_p", "b_v"]}, 2.0, 2),
        ],
    }


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else DEFAULT_OUT
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(make(), separators=(",", ":"), sort_keys=True) + "\n")
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
