"""The numpy-free flight core on CPython and under MicroPython (issue 23).

* The committed test vectors (tests/micropython/data/vectors.json) are what the
  numpy reference code produces today (regenerated here), and the numpy-free
  code reproduces them on CPython (tests/micropython/suite.py).
* The suite detects a mismatch (a perturbed vector fails it).
* The board's filter configuration (flight/core/mekf_reduced_paper.py, generated) is
  issue 22's recommended reduced filter exactly as Mekf loads it from
  flight/data/mekf_reduced_paper.toml.
* The scalar filter against :class:`flight.nav.mekf.Mekf` loaded from that TOML over the
  whole 60 s paper scenario (not only the vectors' first 4 s).
* Bad input gives a status; a config key the scalar filter cannot honour a ValueError
  naming the key.
* The steady cycle allocates nothing on CPython (tracemalloc).
* Under the MicroPython WebAssembly port (node + the pinned npm package): the
  same vectors, the heap check, and the paper stream flown by the reduced filter to
  within 1e-6 of CPython's ``Mekf`` with the reduced TOML. Skipped with the reason
  when node or the package is missing, except in CI (``CI`` set), where that is a
  failure.
"""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flight.core import mekf as smekf
from flight.core.mekf import ScalarMekf
from flight.core.mekf_reduced_paper import CONFIG as BOARD_CONFIG
from flight.nav.mekf import Mekf
from flight.nav.mekf_config import SCHEMA

ROOT = Path(__file__).resolve().parent.parent
MP_DIR = ROOT / "tests" / "micropython"
sys.path.insert(0, str(MP_DIR))
sys.path.insert(0, str(ROOT / "deploy" / "micropython"))  # main.py, board_replay.py

import make_config  # noqa: E402
import make_vectors  # noqa: E402
import nmea_stream  # noqa: E402
import paper_run  # noqa: E402
import paper_stream  # noqa: E402
import suite  # noqa: E402
from workload import Workload  # noqa: E402

PAPER_SECONDS = 60.0
REDUCED_TOML = ROOT / "flight" / "data" / "mekf_reduced_paper.toml"
GPSD_CORPUS = ROOT.parent / "shared" / "data" / "nmea-gpsd"


def _node_harness():
    """(node, reason): the node binary when the harness can run, else None and why."""
    node = shutil.which("node")
    if node is None:
        return None, "node is not installed (.ci/run installs nodejs and npm)"
    if not (MP_DIR / "node_modules" / "@micropython" / "micropython-webassembly-pyscript").is_dir():
        return None, "the MicroPython npm package is missing: run `npm ci` in tests/micropython"
    return node, ""


def _require_node():
    node, reason = _node_harness()
    if node is None:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the MicroPython suite: {reason}")
        pytest.skip(reason)
    return node


def _run_mp(node, *args, out=None, timeout=600):
    env = dict(os.environ)
    if out is not None:
        env["HALFSAT_MP_OUT"] = str(out)
    return subprocess.run([node, str(MP_DIR / "run.mjs"), *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def stream(tmp_path_factory):
    path = tmp_path_factory.mktemp("mp") / "paper.bin"
    paper_stream.export(path, PAPER_SECONDS, 0)
    return path


@pytest.fixture(scope="module")
def cpython_paper(stream):
    return json.loads(paper_run.main([str(stream)]))


def _mekf_error_rows(ref, rec):
    """``[t, 9 errors, 9 sigmas]`` of ``Mekf`` against a truth record (hil.world.sim.error_state)."""
    from hil.world.sim import error_state

    e = error_state(rec[2:5], rec[5:8], rec[8:12], ref.r, ref.v, ref.q)
    return [float(rec[1])] + e.tolist() + np.sqrt(np.diag(ref.P)[:9]).tolist()


@pytest.fixture(scope="module")
def mekf_reference(stream, tmp_path_factory):
    """The CPython reduced filter on the paper stream: ``Mekf`` loaded from
    flight/data/mekf_reduced_paper.toml, fed the records as hil.world.sim.simulate feeds
    it, its errors and sigmas at the 301 output epochs; and a copy of the stream whose
    ECEF-to-GCRF rotations are the ones this Mekf used (its EarthOrientation holds
    precession-nutation for 60 s, 1e-4 arcsec from the stream's, i.e. mm at the orbit
    radius), so that the scalar filter is given the same Earth."""
    ref = Mekf(REDUCED_TOML)
    data = bytearray(stream.read_bytes())
    n = paper_stream.RECORD_BYTES
    rows = []
    init = None
    for i in range(0, len(data), n):
        rec = np.frombuffer(bytes(data[i:i + n]), "<f8").copy()
        kind, t = int(rec[0]), float(rec[1])
        if kind == 8:
            init, init_at = rec, i
        elif kind == 7:
            ref.initialize(t, init[2:5], init[5:8], init[8:12])
            rot = ref.eo.ecef_to_gcrf.reshape(9)
            init[12:14] = rot[0:2]
            rec[2:9] = rot[2:9]
            data[init_at:init_at + n] = init.astype("<f8").tobytes()
        elif kind == 0:
            ref.propagate(t, rec[2:5], rec[5:8])
        elif kind in (1, 2):
            ref._update_earth(t)
            rec[5:14] = ref.eo.ecef_to_gcrf.reshape(9)
            assert (ref.update_gps_position if kind == 1 else ref.update_gps_velocity)(t, rec[2:5])
        elif kind == 3:
            assert ref.update_quaternion(t, rec[2:6])
        elif kind == 9:
            rows.append(_mekf_error_rows(ref, rec))
        data[i:i + n] = rec.astype("<f8").tobytes()
    path = tmp_path_factory.mktemp("mp_ref") / "paper_mekf_rot.bin"
    path.write_bytes(bytes(data))
    return {"rows": np.array(rows), "stream": path, "n": ref.n,
            "accepted": [ref.stats[k].accepted for k in range(3)]}


def _assert_rows_match_mekf(got, want, tol):
    """Errors and sigmas at every epoch within ``tol`` relative: each error component on
    the scale of its own series (the largest |error| of that component over the run:
    an error crossing zero has no relative difference of its own), each sigma against
    itself. Returns the worst (errors, sigmas)."""
    assert got.shape == want.shape == (301, 19)
    assert np.array_equal(got[:, 0], want[:, 0])
    scale = np.max(np.abs(want[:, 1:10]), axis=0)
    err = np.max(np.abs(got[:, 1:10] - want[:, 1:10]) / scale)
    sig = np.max(np.abs(got[:, 10:] - want[:, 10:]) / want[:, 10:])
    assert err < tol and sig < tol, (err, sig)
    return err, sig


# ----------------------------------------------------------------- vectors


def _leaves(obj, out):
    """Every leaf of a vectors tree in order: hex-encoded float lists decoded, others as is."""
    if isinstance(obj, dict):
        for k in sorted(obj):
            _leaves(obj[k], out)
    elif isinstance(obj, list):
        for v in obj:
            _leaves(v, out)
    elif isinstance(obj, str) and obj and len(obj) % 16 == 0 and all(
            c in "0123456789abcdef" for c in obj):
        out.append(suite.dec(obj))
    else:
        out.append(obj)
    return out


def test_committed_vectors_are_the_numpy_reference():
    """The vectors the MicroPython build is held to come from today's numpy code (if the
    reference changes on purpose: PYTHONPATH=$PWD python tests/micropython/make_vectors.py,
    and the scalar code must follow)."""
    committed = json.loads((MP_DIR / "data" / "vectors.json").read_text())
    fresh = json.loads(json.dumps(make_vectors.make()))
    a, b = _leaves(committed, []), _leaves(fresh, [])
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(y, tuple):  # a float vector: relative to its own scale
            scale = max((abs(v) for v in y if math.isfinite(v)), default=0.0)
            assert np.allclose(x, y, rtol=0.0, atol=1e-12 * scale + 1e-300, equal_nan=True), \
                "tests/micropython/data/vectors.json is stale: regenerate it (make_vectors.py)"
        else:
            assert x == y


def test_vectors_exercise_what_they_claim():
    """The filter cases really accept updates, coast a gap, gate an outlier out, hold the
    consider states at zero, and the reduced case is the board's config and depends on
    its absorbed noise (the same flight without it misses the vectors)."""
    vec = json.loads((MP_DIR / "data" / "vectors.json").read_text())
    reduced, default, consider = vec["mekf"]
    assert reduced["checkpoints"][-1]["accepted"] == [20, 20, 20]
    assert reduced["blocks"] == ["b_q", "b_p", "b_v", "b_g"]
    assert reduced["config"] == json.loads(json.dumps(
        {k: BOARD_CONFIG[k] for k in reduced["config"]}))
    acc = default["checkpoints"][-1]["accepted"]
    assert acc[0] == acc[1] - 1  # one position (the 1 km outlier) refused by the gate
    imu_t = [suite.dec(t)[0] for k, t, _ in default["events"] if k == 0]
    assert max(np.diff(imu_t)) > 0.05  # a coasted gap
    assert len(default["blocks"]) == 5
    # consider: b_p and b_v (3..8 of the blocks) stay exactly zero, their covariance moves
    assert consider["config"]["filter"]["consider"] == ["b_p", "b_v"]
    last = consider["checkpoints"][-1]
    assert last["accepted"] == [10, 10, 10]
    assert suite.dec(last["blocks"])[3:9] == (0.0,) * 6
    # Schmidt-Kalman with constant biases: a consider block's own covariance is its prior
    # (zero gain, no process noise), while its cross-covariance with r and v grows
    p = np.array(suite.dec(last["P"])).reshape(21, 21)
    assert np.allclose(np.diag(p)[12:15], 1.0 ** 2, rtol=1e-12, atol=0.0)  # b_p_m = 1.0
    assert np.allclose(np.diag(p)[15:18], 0.01 ** 2, rtol=1e-12, atol=0.0)  # b_v_m_s = 0.01
    assert np.max(np.abs(p[0:3, 12:15])) > 0.1  # position against b_p (m^2)
    # the absorbed noise matters: without it the last P misses the vectors by far more
    # than the suite's 1e-9
    cfg = {k: dict(v) for k, v in reduced["config"].items()}
    cfg["filter"]["omitted"] = "ignore"
    cfg["filter"]["omitted_accel_noise_m_s2_per_sqrt_hz"] = 0.0
    cfg["filter"]["omitted_gyro_noise_rad_s_per_sqrt_hz"] = 0.0
    f = suite.fly_mekf(reduced, cfg)
    want = np.array(suite.dec(reduced["checkpoints"][-1]["P"])).reshape(21, 21)
    got = np.array(f.P).reshape(21, 21)
    assert np.max(np.abs(np.diag(got) - np.diag(want)) / np.diag(want)) > 1e-3


def test_board_config_is_the_recommended_reduced_filter():
    """flight/core/mekf_reduced_paper.py (the literal the board imports) is a fresh render of
    flight/data/mekf_reduced_paper.toml, and equals, key for key, the config
    flight.nav.mekf.Mekf builds from that TOML: 21 states, the accelerometer bias and the
    gyro scale/misalignment absorbed as added noise, no consider state."""
    committed = (ROOT / "flight" / "core" / "mekf_reduced_paper.py").read_text()
    assert committed == make_config.render(), \
        "flight/core/mekf_reduced_paper.py is stale: run deploy/micropython/make_config.py"
    want = Mekf(REDUCED_TOML).config
    assert set(BOARD_CONFIG) == set(want)
    for section in want:
        assert BOARD_CONFIG[section] == want[section], section
    f = ScalarMekf(BOARD_CONFIG)
    ref = Mekf(REDUCED_TOML)
    assert f.n == ref.n == 21 and f.blocks == ref.blocks[3:]
    assert f.consider == ref.consider == ()
    assert BOARD_CONFIG["filter"]["omitted"] == "process_noise"
    assert (f.q_accel, f.q_gyro) == (ref.q_accel, ref.q_gyro)  # the absorbed noise, summed
    assert f.q_accel > BOARD_CONFIG["process_noise"]["accel_m_s2_per_sqrt_hz"] ** 2


def test_replay_board_epoch_is_the_configs():
    """board_replay's Julian dates of t_s = 0 (the board's Earth rotation) are the config's
    epoch as Mekf computes them (flight.math.timesys), and its CONFIG is the board's filter
    with only the IMU rate changed."""
    import board_replay

    from flight.math.timesys import Epoch

    ep = Epoch.from_iso(BOARD_CONFIG["epoch"]["utc"])
    ms_day = 1e-3 / 86400.0  # 1 ms in days (a Julian date resolves ~40 us in a double)
    assert board_replay.JD_TT0 == pytest.approx(ep.jd_tt(), abs=ms_day)
    assert board_replay.JD_UT10 == pytest.approx(
        ep.jd_ut1(BOARD_CONFIG["epoch"]["dut1_s"]), abs=ms_day)
    for section, values in BOARD_CONFIG.items():
        for key, value in values.items():
            if (section, key) != ("filter", "imu_rate_hz"):
                assert board_replay.CONFIG[section][key] == value, (section, key)


def test_suite_passes_on_cpython(capsys):
    res = suite.main()
    assert res["failed"] == 0 and res["passed"] >= 400
    assert "0 failed" in capsys.readouterr().out


def test_suite_detects_a_mismatch(tmp_path):
    """One expected value moved by 1e-8 relative fails the suite (the tolerance is 1e-9)."""
    vec = json.loads((MP_DIR / "data" / "vectors.json").read_text())
    case = vec["mekf"][0]["checkpoints"][2]
    r = list(suite.dec(case["r"]))
    r[1] *= 1.0 + 1e-8
    case["r"] = suite.enc(r)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(vec))
    with pytest.raises(AssertionError, match="1 test-vector mismatches"):
        suite.main([str(path)])


# ----------------------------------------------------------------- the filter


def test_scalar_filter_flies_the_paper_scenario_like_mekf(stream):
    """60 s of the paper scenario: the board's filter against flight.nav.mekf.Mekf loaded from
    flight/data/mekf_reduced_paper.toml (21 states, absorbed noise), in lockstep on the
    same records. The scalar filter is given the Earth rotation Mekf computes for itself
    (its EarthOrientation holds precession-nutation for 60 s; the stream's rotations are
    exact, 1e-4 arcsec apart)."""
    ref = Mekf(REDUCED_TOML)
    sf = ScalarMekf(BOARD_CONFIG)
    assert sf.n == ref.n == 21
    data = stream.read_bytes()
    n = paper_stream.RECORD_BYTES
    init = None
    worst_state = worst_cov = 0.0
    checked = 0
    for i in range(0, len(data), n):
        rec = np.frombuffer(data[i:i + n], "<f8")
        kind, t = int(rec[0]), float(rec[1])
        v = rec[2:].tolist()
        if kind == 8:
            init = rec
        elif kind == 7:
            ref.initialize(t, init[2:5], init[5:8], init[8:12])
            sf.initialize(t, init[2:5].tolist(), init[5:8].tolist(), init[8:12].tolist(),
                          ref.eo.ecef_to_gcrf.reshape(9).tolist())
        elif kind == 0:
            ref.propagate(t, v[0:3], v[3:6])
            sf.propagate(t, *v[0:6])
        elif kind in (1, 2):
            ref._update_earth(t)
            rot = ref.eo.ecef_to_gcrf.reshape(9).tolist()
            if kind == 1:
                assert ref.update_gps_position(t, v[0:3])
                assert sf.update_gps_position(t, *v[0:3], rot)
            else:
                assert ref.update_gps_velocity(t, v[0:3])
                assert sf.update_gps_velocity(t, *v[0:3], rot)
        elif kind == 3:
            assert ref.update_quaternion(t, v[0:4])
            assert sf.update_quaternion(t, *v[0:4])
        elif kind == 9:
            sd = np.sqrt(np.diag(ref.P))
            dx = np.array(sf.x) - ref._xs
            dx[6:9] = 2.0 * (np.array(sf.q[0:3]) - ref.q[0:3])  # small-angle attitude
            worst_state = max(worst_state, float(np.max(np.abs(dx) / sd)))
            p = np.array(sf.P).reshape(sf.n, sf.n)
            worst_cov = max(worst_cov, float(np.max(np.abs(p - ref.P) / np.outer(sd, sd))))
            checked += 1
    assert checked == 301
    assert worst_state < 1e-9  # every state on the scale of its sigma
    assert worst_cov < 1e-9  # P as correlations
    assert list(sf.accepted) == [ref.stats[k].accepted for k in range(3)] == [300] * 3


def test_cpython_paper_run_is_a_consistent_estimate(cpython_paper):
    """The board filter's paper run on CPython (21 states) is a real estimate: errors inside
    3 sigma (3 axes each of r, v and the attitude) at 99 % of the epochs or more."""
    assert cpython_paper["n"] == 21
    rows = np.array([suite.dec(r) for r in cpython_paper["rows"]])
    err, sig = rows[:, 1:10], rows[:, 10:19]
    assert np.mean(np.abs(err) < 3.0 * sig) > 0.99
    assert cpython_paper["accepted"] == [300, 300, 300]


def test_scalar_filter_rejects_bad_input_with_a_status():
    w = Workload()
    f = w.f
    assert f.propagate(f.t_s + 0.01, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0) & smekf.IMU_INVALID
    assert f.propagate(f.t_s + 0.01, 1e3, 0.0, 0.0, 0.0, 0.0, 0.0) & smekf.IMU_INVALID
    assert f.propagate(f.t_s - 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) & smekf.TIME_BACKWARDS
    st = f.propagate(f.t_s + 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert st & smekf.COASTED and not st & smekf.DIVERGED
    rot = w.rot
    assert not f.update_gps_position(f.t_s - 1.0, 0.0, 0.0, 0.0, rot)
    assert f.last_reject[smekf.POSITION] == smekf.STALE
    assert not f.update_gps_position(f.t_s + 1.0, 0.0, 0.0, 0.0, rot)
    assert f.last_reject[smekf.POSITION] == smekf.FUTURE
    assert not f.update_gps_position(f.t_s, math.inf, 0.0, 0.0, rot)
    assert f.last_reject[smekf.POSITION] == smekf.INVALID
    assert not f.update_quaternion(f.t_s, 0.0, 0.0, 0.0, 2.0)
    assert f.last_reject[smekf.QUATERNION] == smekf.INVALID
    assert not f.update_gps_position(f.t_s, f.x[0] + 1e4, f.x[1], f.x[2], rot)  # 10 km off
    assert f.last_reject[smekf.POSITION] == smekf.GATE
    assert f.status & smekf.POS_REJECTED
    assert w.update(0) and not f.status & smekf.POS_REJECTED
    st = f.propagate(f.t_s + 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert st & smekf.TIME_JUMP and st & smekf.NOT_INITIALIZED  # stale: re-initialise
    assert not w.update(0) and f.last_reject[smekf.POSITION] == smekf.NOT_INIT


def test_scalar_filter_declares_divergence_on_a_corrupted_covariance():
    w = Workload()
    w.f.P[0] = -1.0  # an upset that makes a variance negative
    for _ in range(20):
        st = w.propagate()
    assert st & smekf.DIVERGED
    assert not w.update(0) and w.f.last_reject[smekf.POSITION] == smekf.NOT_INIT


def _board(**changes):
    """A copy of the board's config with ``{"section.key": value}`` changes."""
    cfg = {k: dict(v) for k, v in BOARD_CONFIG.items()}
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        cfg.setdefault(section, {})[key] = value
    return cfg


@pytest.mark.parametrize("key, value", [
    ("filter.blocks", ["b_q", "b_g", "s_g"]),  # a block the scalar filter does not have
    ("filter.consider", ["b_a"]),  # not estimated
    ("filter.covariance_mode", "accumulated"),
    ("filter.lever_arm_body_m", [0.1, 0.0, 0.0]),
    ("filter.eclipse_attitude", "magnetometer"),  # the vector update is not there
    ("filter.omitted", "consider"),
    ("process_noise.gyro_bias_rad_s2_per_sqrt_hz", 1e-5),  # the gyro bias walk
    ("process_noise.accel_bias_m_s3_per_sqrt_hz", 1e-5),
    ("filter.omited", "ignore"),  # a typo on a board's literal config
    ("filters.blocks", ["b_g"]),  # an unknown section
])
def test_config_the_scalar_filter_cannot_honour_is_refused_naming_the_key(key, value):
    cfg = _board(**{key: value})
    name = key.split(".")[0] if key.startswith("filters") else key
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        ScalarMekf(cfg)


def test_added_noise_without_process_noise_treatment_is_refused():
    cfg = _board(**{"filter.omitted": "ignore"})
    with pytest.raises(ValueError, match=r"filter\.omitted_accel_noise_m_s2_per_sqrt_hz"):
        ScalarMekf(cfg)


def test_scalar_filter_knows_every_key_of_the_schema():
    """Every key of flight.nav.mekf_config.SCHEMA is one the scalar filter reads or checks (a
    key added to the numpy filter must be implemented or refused here, not dropped)."""
    assert set(smekf._KEYS) == set(SCHEMA)
    for section, fields in SCHEMA.items():
        assert set(smekf._KEYS[section]) == set(fields), section


def test_scalar_filter_reinitialises_after_consecutive_position_rejections():
    """As Mekf: max_consecutive_rejections GPS positions gated out in a row (a state every
    fix contradicts) ask for re-initialisation; an accepted position restarts the count."""
    w = Workload()
    f = w.f
    rot = w.rot
    limit = BOARD_CONFIG["filter"]["max_consecutive_rejections"]
    for _ in range(limit - 1):
        assert not f.update_gps_position(f.t_s, f.x[0] + 1e4, f.x[1], f.x[2], rot)
    assert not f.status & smekf.NOT_INITIALIZED
    assert w.update(0)  # accepted: the run restarts
    for _ in range(limit - 1):
        assert not f.update_gps_position(f.t_s, f.x[0] + 1e4, f.x[1], f.x[2], rot)
    assert not f.status & smekf.NOT_INITIALIZED and f.gate_reinits == 0
    assert not f.update_gps_position(f.t_s, f.x[0] + 1e4, f.x[1], f.x[2], rot)
    assert f.status & smekf.NOT_INITIALIZED and f.gate_reinits == 1
    assert not w.update(0) and f.last_reject[smekf.POSITION] == smekf.NOT_INIT


@pytest.mark.parametrize("variant", ["reduced", "consider"])
def test_steady_cycle_allocates_nothing_on_cpython(variant):
    # measured in a fresh interpreter: tracemalloc counts every thread of the process, and a
    # thread an earlier test left in this worker spoiled the peak under load (5.3 kB, seen
    # three times at load 15-30; the cycle alone stays far below the bound)
    code = ("import json, sys\n"
            f"sys.path[:0] = [{str(ROOT)!r}, {str(MP_DIR)!r}]\n"
            "from tests.alloc import measure\n"
            "from workload import Workload\n"
            f"w = Workload({variant!r})\n"
            "net, peak = measure(w.cycle, cycles=40, attempts=2)\n"
            "print(json.dumps([net, peak, list(w.f.rejected)]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    net, peak, rejected = json.loads(out.stdout.strip().splitlines()[-1])
    assert net <= 64
    # transient: float temporaries and the small tuples the kernels return (a 9-tuple of
    # floats is ~350 B); nothing array-sized (one 21 x 21 list of floats would be ~14 kB)
    assert peak < 4096
    assert rejected == [0, 0, 0]


def test_shared_modules_import_without_numpy(monkeypatch):
    """What MicroPython sees: numpy (and enum, flight.config) absent; the shared modules
    still import, and their flight variants run on compat buffers."""
    import builtins
    import importlib

    real_import = builtins.__import__
    blocked = ("numpy", "enum", "flight.config", "tomllib")

    def fake_import(name, *args, **kwargs):
        if name in blocked or name.split(".")[0] == "numpy":
            raise ImportError(f"blocked: {name}")
        return real_import(name, *args, **kwargs)

    saved = {k: v for k, v in sys.modules.items()
             if k in ("flight.core.compat", "flight.math.quat", "flight.nav.triad", "flight.env.sun")}
    try:
        for k in saved:
            del sys.modules[k]
        monkeypatch.setattr(builtins, "__import__", fake_import)
        compat = importlib.import_module("flight.core.compat")
        fq = importlib.import_module("flight.math.quat")
        ft = importlib.import_module("flight.nav.triad")
        fs = importlib.import_module("flight.env.sun")
        assert compat.np is None
        m = compat.Mat(3, 3)
        fq.to_dcm(compat.array("d", (0.0, 0.0, math.sin(0.5), math.cos(0.5))), out=m)
        assert m[0, 1] == pytest.approx(math.sin(1.0))  # A(q) of a frame rotation about z
        q = compat.array("d", [0.0] * 4)
        st = ft.TriadSolver().solve(compat.Vec((1.0, 0.0, 0.0)), compat.Vec((0.0, 1.0, 0.0)),
                                    compat.Vec((1.0, 0.0, 0.0)), compat.Vec((0.0, 1.0, 0.0)),
                                    0.01, 0.01, q, compat.Mat(3, 3))
        assert st == 0 and abs(q[3]) == pytest.approx(1.0)
        assert fs.sun_position_gcrf(2460000.5, compat.array("d", [0.0] * 3)) == 0
    finally:
        monkeypatch.undo()
        for k in ("flight.core.compat", "flight.math.quat", "flight.nav.triad", "flight.env.sun"):
            sys.modules.pop(k, None)
        sys.modules.update(saved)
        for k in ("flight.core.compat", "flight.math.quat", "flight.nav.triad", "flight.env.sun"):
            parent, _, name = k.rpartition(".")  # the package attributes rebound above
            if k in saved:
                setattr(sys.modules[parent], name, saved[k])
            elif hasattr(sys.modules[parent], name):
                delattr(sys.modules[parent], name)


# ----------------------------------------------------------------- MicroPython


def test_micropython_suite():
    node = _require_node()
    res = _run_mp(node, "suite")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "micropython mekf:" in res.stdout
    assert res.stdout.strip().splitlines()[-1].endswith(" passed, 0 failed")


def _gpsd_corpus_file(tmp_path):
    """The shared gpsd logs, comment lines removed, as one stream (skip when absent)."""
    if not GPSD_CORPUS.is_dir():
        pytest.skip(f"gpsd receiver corpus not found at {GPSD_CORPUS} (../shared absent)")
    data = b"".join(ln for p in sorted(GPSD_CORPUS.glob("*.log"))
                    for ln in p.read_bytes().splitlines(keepends=True) if not ln.startswith(b"#"))
    path = tmp_path / "gpsd.nmea"
    path.write_bytes(data)
    return path


def test_micropython_decodes_the_gpsd_corpus_like_cpython(tmp_path):
    """drivers.nmea under MicroPython on all 55 gpsd receiver logs (in 97-byte reads):
    every record, field for field (floats bit for bit), and every counter and reason
    identical to the CPython decoding of the same bytes."""
    path = _gpsd_corpus_file(tmp_path)
    want = nmea_stream.main([str(path)])
    node = _require_node()
    out = tmp_path / "mp.json"
    res = _run_mp(node, "nmea_stream", f"@{path}", out=out)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    records, counters = json.loads(want)
    assert len(records) > 10_000 and dict(counters)["malformed"] > 0  # real work, real defects
    assert out.read_text() == want


def test_nmea_without_numpy_decodes_like_with_it(tmp_path, monkeypatch):
    """What MicroPython sees: drivers.nmea imported with numpy absent (per-line checksums
    only) decodes the gpsd corpus in 4 kB reads exactly as the numpy prefix-XOR path."""
    import builtins
    import importlib

    path = _gpsd_corpus_file(tmp_path)
    data = path.read_bytes()
    want = nmea_stream.records_json(*nmea_stream.decode_bytes(data, 4096))
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name.split(".")[0] == "numpy":
            raise ImportError(f"blocked: {name}")
        return real_import(name, *args, **kwargs)

    saved = sys.modules.pop("drivers.nmea")
    try:
        monkeypatch.setattr(builtins, "__import__", fake_import)
        bare = importlib.import_module("drivers.nmea")
        monkeypatch.undo()
        assert bare.np is None
        r = bare.NmeaReader()
        recs = []
        for i in range(0, len(data), 4096):
            recs += r.feed(data[i:i + 4096])
        # the records are bare's own classes: compare through the canonical text
        assert nmea_stream.records_json(recs, r.counters) == want
    finally:
        monkeypatch.undo()
        sys.modules["drivers.nmea"] = saved
        import drivers
        drivers.nmea = saved


def test_micropython_harness_fails_on_an_exception(tmp_path):
    """The harness exits non-zero when the MicroPython code raises (unlike micropython.mjs)."""
    node = _require_node()
    vec = json.loads((MP_DIR / "data" / "vectors.json").read_text())
    case = vec["quat"][0]
    case["pq"] = suite.enc([2.0, 0.0, 0.0, 0.0])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(vec))
    res = _run_mp(node, "suite", f"@{path}")
    assert res.returncode == 1
    assert "MicroPython raised" in res.stderr and "AssertionError" in res.stderr


@pytest.mark.parametrize("variant", ["reduced", "consider"])
def test_micropython_steady_cycle_retains_nothing(variant):
    node = _require_node()
    res = _run_mp(node, "alloc_check", variant)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "retained" in res.stdout


def test_micropython_heap_check_catches_a_leak():
    """The heap check fails when one float is kept every 200 cycles (5 in its 1000 cycles)."""
    node = _require_node()
    res = _run_mp(node, "alloc_check", "reduced", 200)
    assert res.returncode == 1
    assert "AssertionError" in res.stderr and "B retained over 1000 cycles" in res.stdout


def test_cpython_scalar_filter_matches_mekf_on_the_paper_stream(mekf_reference):
    """The CPython half of the acceptance comparison: the board's filter on CPython, on the
    stream with Mekf's Earth rotations, against Mekf with the reduced TOML (the
    MicroPython run below is held to the same reference)."""
    f, rows = paper_stream.fly(str(mekf_reference["stream"]), BOARD_CONFIG)
    _assert_rows_match_mekf(np.array(rows), mekf_reference["rows"], 1e-6)
    assert list(f.accepted) == mekf_reference["accepted"] == [300, 300, 300]


def test_micropython_flies_the_paper_stream_like_cpython_mekf(mekf_reference, tmp_path):
    """Issue 23's acceptance: the reduced filter (21 states, from the generated copy of
    mekf_reduced_paper.toml) under MicroPython-wasm flies the paper scenario's recorded
    sensor stream, and its errors and sigmas at all 301 epochs match the CPython reduced
    filter's (flight.nav.mekf.Mekf loaded from that TOML) within 1e-6 relative."""
    node = _require_node()
    out = tmp_path / "mp.json"
    res = _run_mp(node, "paper_run", f"@{mekf_reference['stream']}", out=out)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    mp = json.loads(out.read_text())
    assert mp["runtime"] == "micropython" and mp["n"] == mekf_reference["n"] == 21
    got = np.array([suite.dec(r) for r in mp["rows"]])
    _assert_rows_match_mekf(got, mekf_reference["rows"], 1e-6)
    assert mp["accepted"] == mekf_reference["accepted"] == [300, 300, 300]
    assert mp["status"] == 0


def test_micropython_paper_run_equals_cpython_scalar_run(stream, cpython_paper, tmp_path):
    """The same scalar code on both runtimes, element for element (1e-6 relative), on the
    stream's own exact rotations."""
    node = _require_node()
    out = tmp_path / "mp.json"
    res = _run_mp(node, "paper_run", f"@{stream}", out=out)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    mp = json.loads(out.read_text())
    got = np.array([suite.dec(r) for r in mp["rows"]])
    want = np.array([suite.dec(r) for r in cpython_paper["rows"]])
    assert got.shape == want.shape == (301, 19)
    rel = np.abs(got[:, 1:] - want[:, 1:]) / np.maximum(np.abs(want[:, 1:]), 1e-300)
    assert np.max(rel) < 1e-6
    assert mp["accepted"] == cpython_paper["accepted"] == [300, 300, 300]


# ----------------------------------------------------------------- executive and board


def test_executive_counts_slips_catchups_and_skips():
    """Frames of 100 ms; a task that overruns by a known amount gives the slips and skips
    the design says (flight.fsw.executive): catch up at most twice, then skip what has passed."""
    from flight.core.executive import Executive, SimulatedClock

    clock = SimulatedClock(0)
    cost = {"us": 10_000}
    seen = []

    def work():
        seen.append(clock.now())
        clock.advance(cost["us"])

    def boom():
        raise RuntimeError("sensor gone")

    exe = Executive((("fast", 1, 0, (("work", work), ("boom", boom))),
                     ("slow", 2, 1, (("noop", lambda: None),))), clock, 10,
                    max_catchup=2, max_consecutive_failures=3)
    exe.start(0)
    exe.run(5)  # 10 ms of work in 100 ms frames: on time
    assert exe.slips == 0 and seen == [0, 100_000, 200_000, 300_000, 400_000]
    cost["us"] = 250_000  # every frame now overruns by 150 ms
    exe.run(1)  # frame 5 ends at 750 ms > 600 ms: slip 1, catch-up
    assert (exe.slips, exe.catchups, exe.skips) == (1, 1, 0)
    exe.run(1)  # frame 6 starts late at 750, ends 1000 > 700: catch-up 2
    exe.run(1)  # frame 7 at 1000, ends 1250 > 800: third slip in a row -> skip
    # late by 450 ms after frame 7: frames 8..12 (starts 800..1200) have passed
    assert (exe.slips, exe.catchups, exe.skips) == (3, 2, 5)
    assert exe.frame == 13
    assert exe.groups[1].missed == 2  # the slow group (every 2nd, offset 1): frames 9 and 11
    cost["us"] = 0
    exe.run(1)
    assert seen[-1] == 1_300_000  # phase-locked: frame 13 at its nominal start
    fast = exe.groups[0]
    assert fast.failures[1] == 3 and not fast.enabled[1] and fast.enabled[0]


def _sim_main_loop(stream, seconds=60.0, hz=10):
    import main_loop

    return json.loads(main_loop.main([str(stream), "sim", seconds, hz]))


def test_board_main_loop_flies_the_paper_stream(stream):
    """deploy/micropython/main.py on the replay board (simulated clock): the filter starts
    from the first GPS fix and attitude, fuses every measurement, ends inside 3 sigma."""
    r = _sim_main_loop(stream)
    assert r["status"] == 0 and r["slips"] == 0 and r["skips"] == 0
    assert r["frames"] == 601 and r["reports"] == 60
    assert r["accepted"][0] >= 295 and r["accepted"][2] >= 295 and r["rejected"] == [0, 0, 0]
    err, sig = np.array(r["error"]), np.array(r["sigma"])
    assert np.all(np.abs(err) < 3.0 * sig)
    assert sig[0] < 2.0 and sig[6] < 0.05  # converged from 4 m and 0.1 rad


def test_board_main_loop_under_micropython(stream, tmp_path):
    node = _require_node()
    out = tmp_path / "ml.json"
    res = _run_mp(node, "main_loop", f"@{stream}", "sim", 60, 10, out=out)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    mp = json.loads(out.read_text())
    cp = _sim_main_loop(stream)
    assert mp["accepted"] == cp["accepted"] and mp["frames"] == cp["frames"]
    rel = np.abs(np.array(mp["error"]) - cp["error"]) / np.array(cp["sigma"])
    assert np.max(rel) < 1e-6


def test_board_image_compiles_and_runs_from_mpy(tmp_path):
    """deploy/micropython/build.py (mpy-cross) builds the board tree, and the test vectors
    pass from the .mpy files."""
    pytest.importorskip("mpy_cross", reason="mpy-cross (dev extra) is not installed")
    node = _require_node()
    tree = tmp_path / "board"
    res = subprocess.run([sys.executable, str(ROOT / "deploy" / "micropython" / "build.py"),
                          "--out", str(tree)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert (tree / "flight" / "core" / "mekf.mpy").is_file()
    assert (tree / "main.py").is_file() and not (tree / "flight" / "quat.py").exists()
    env = dict(os.environ, HALFSAT_MP_TREE=str(tree))
    run = subprocess.run([node, str(MP_DIR / "run.mjs"), "suite"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1].endswith(" passed, 0 failed")


def test_board_main_loop_reinitialises_after_a_divergence(stream):
    """An upset of the covariance mid-flight: the filter declares divergence, the main loop
    starts it again from the next GPS fix and attitude, and it converges again."""
    import board_replay
    import main as board_main

    from flight.core.executive import SimulatedClock

    clock = SimulatedClock(0)
    board_replay.FRAME_HZ = 10
    board_replay.CONFIG["filter"]["imu_rate_hz"] = 10.0
    board_replay.open_stream(str(stream), clock)
    nav = board_main.build(board_replay, clock)
    exe = nav.exe
    exe.start(0)
    exe.run(200)  # 20 s
    assert nav.f.status == 0
    nav.f.P[0] = -1.0  # a memory upset
    exe.run(5)
    assert nav.f.divergences == 1
    exe.run(200)
    exe.stop()
    assert not nav.f.status & smekf.NOT_INITIALIZED
    assert nav.f.sigma(0) < 3.0  # converging again from the 4 m prior
