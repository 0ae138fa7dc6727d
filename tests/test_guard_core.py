"""flight.fsw._guard_core (the upset guard's compiled checks) against independent references.

* CRC-32C: the test vectors of RFC 3720 appendix B.4 and the catalogue check
  value (0xE3069283 for b"123456789"), and a bit-at-a-time implementation
  written here from the polynomial's definition, on random buffers of every
  alignment; the CPU-instruction and table paths against each other.
* covariance_symmetry: against the numpy formulation the guard falls back to
  (flight/fsw/param_guard.py), on symmetric, rounding-asymmetric, bit-flipped and
  non-finite matrices.
* The guard itself detects the same upsets on both paths.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gc = pytest.importorskip("flight.fsw._guard_core", reason="flight.fsw._guard_core not built")

from flight.fsw import param_guard  # noqa: E402
from flight.nav.mekf import Mekf  # noqa: E402
from flight.fsw.param_guard import ASYMMETRY_TOL, ParamGuard, Upset  # noqa: E402

PATHS = [gc.crc32c, gc.crc32c_table]


def crc32c_bitwise(data: bytes, crc: int = 0) -> int:
    """CRC-32C by definition: reflected polynomial 0x82F63B78, init/xorout 0xFFFFFFFF."""
    c = crc ^ 0xFFFFFFFF
    for byte in data:
        c ^= byte
        for _ in range(8):
            c = (c >> 1) ^ (0x82F63B78 if c & 1 else 0)
    return c ^ 0xFFFFFFFF


@pytest.mark.parametrize("crc", PATHS)
def test_crc32c_rfc3720_vectors_and_check_value(crc):
    assert crc(b"123456789") == 0xE3069283
    assert crc(bytes(32)) == 0x8A9136AA  # RFC 3720 B.4: 32 bytes of zeros
    assert crc(b"\xff" * 32) == 0x62A8AB43  # 32 bytes of ones
    assert crc(bytes(range(32))) == 0x46DD794E  # incrementing
    assert crc(bytes(range(31, -1, -1))) == 0x113FDB5C  # decrementing
    assert crc(b"") == 0


@settings(max_examples=60, deadline=None)
@given(data=st.binary(min_size=0, max_size=300), offset=st.integers(0, 7),
       split=st.integers(0, 300), start=st.integers(0, 2**32 - 1))
def test_crc32c_matches_the_definition_at_every_alignment(data, offset, split, start):
    buf = bytearray(offset) + bytearray(data)
    view = memoryview(buf)[offset:]  # the payload starts at every address modulo 8
    want = crc32c_bitwise(data, start)
    for crc in PATHS:
        assert crc(view, start) == want
        k = min(split, len(data))
        assert crc(view[k:], crc(view[:k], start)) == want  # continuation as zlib.crc32


def test_crc32c_of_the_filter_arrays_and_every_single_bit_flip():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(42, 42))
    want = crc32c_bitwise(p.tobytes())
    assert gc.crc32c(p) == gc.crc32c_table(p) == want
    u = p.reshape(-1).view(np.uint64)
    for k in rng.choice(u.size, 40, replace=False):
        for bit in (0, 17, 51, 52, 62, 63):  # mantissa, exponent and sign bits
            u[k] ^= np.uint64(1) << np.uint64(bit)
            assert gc.crc32c(p) != want
            u[k] ^= np.uint64(1) << np.uint64(bit)
    assert gc.crc32c(p) == want


def test_crc32c_rejects_what_is_not_a_buffer():
    with pytest.raises(TypeError):
        gc.crc32c(3.0)
    with pytest.raises(TypeError):
        gc.crc32c()
    with pytest.raises((ValueError, BufferError)):  # not contiguous: no silent copy
        gc.crc32c(np.zeros((4, 4))[:, 1])


def _symmetry_numpy(p, tol):
    """The guard's numpy formulation (flight/fsw/param_guard.py ParamGuard.invariants)."""
    d = np.abs(p - p.T)
    sd = np.sqrt(np.abs(np.diag(p)))
    if not np.isfinite(d.sum()) or not np.isfinite(sd.sum()):
        return 1
    return 2 if (d > np.outer(sd, sd) * tol).any() else 0


def _spd(rng, n=42):
    a = rng.normal(size=(n, n)) * np.logspace(-8, 3, n)
    return a @ a.T + np.diag(np.logspace(-12, 4, n))


def test_covariance_symmetry_agrees_with_numpy_on_flips_and_rounding():
    rng = np.random.default_rng(5)
    seen = set()
    for trial in range(300):
        p = _spd(rng)
        if trial % 3 == 1:  # rounding-level asymmetry (what the filter leaves): symmetric
            p = p * (1.0 + 1e-15 * rng.normal(size=p.shape))
        elif trial % 3 == 2:  # one bit flipped anywhere
            u = p.reshape(-1).view(np.uint64)
            u[rng.integers(u.size)] ^= np.uint64(1) << np.uint64(rng.integers(64))
        with np.errstate(all="ignore"):
            want = _symmetry_numpy(p, ASYMMETRY_TOL)
        got = gc.covariance_symmetry(p, ASYMMETRY_TOL)
        assert got == want, trial
        seen.add(got)
    assert seen == {0, 1, 2} or seen == {0, 2}  # flips of exponents can make Inf/NaN


@pytest.mark.parametrize("where", [(3, 3), (3, 7), (7, 3)])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_covariance_symmetry_non_finite_is_1(where, value):
    p = _spd(np.random.default_rng(1))
    p[where] = value
    assert gc.covariance_symmetry(p, ASYMMETRY_TOL) == 1


def test_covariance_symmetry_threshold_is_relative_to_the_variances():
    p = np.diag([1e-12, 1e6, 4.0])
    p[0, 2] = 2e-6 * ASYMMETRY_TOL * 0.9  # below tol * sqrt(1e-12 * 4) = 2e-6 tol
    assert gc.covariance_symmetry(p, ASYMMETRY_TOL) == 0
    p[0, 2] = 2e-6 * ASYMMETRY_TOL * 1.1
    assert gc.covariance_symmetry(p, ASYMMETRY_TOL) == 2


def test_covariance_symmetry_rejects_misuse():
    with pytest.raises(ValueError):
        gc.covariance_symmetry(np.zeros((3, 4)), 1e-9)
    with pytest.raises(ValueError):
        gc.covariance_symmetry(np.zeros((3, 3), dtype=np.float32), 1e-9)
    with pytest.raises((ValueError, BufferError)):
        gc.covariance_symmetry(np.zeros((6, 6))[::2, ::2], 1e-9)


def _filter():
    mk = Mekf()
    mk.initialize(0.0, [6.778e6, 0.0, 0.0], [0.0, 7.67e3, 0.0], [0.0, 0.0, 0.0, 1.0])
    return mk


def _guarded_filter(monkeypatch, compiled):
    """A filter and its guard, on the compiled path or the zlib/numpy reference."""
    if not compiled:
        monkeypatch.setattr(param_guard, "_core", None)
        monkeypatch.setattr(param_guard, "_seal_crc", zlib.crc32)
    mk = _filter()
    return mk, ParamGuard(mk)


@pytest.mark.parametrize("compiled", [True, False])
def test_guard_detects_the_same_upsets_on_both_paths(monkeypatch, compiled):
    mk, g = _guarded_filter(monkeypatch, compiled)
    assert g.invariants() == 0
    rng = np.random.default_rng(11)
    p = mk.P  # the filter's own memory, as an upset hits it
    u = p.reshape(-1).view(np.uint64)
    for _ in range(40):
        g.seal()
        k, bit = int(rng.integers(u.size)), int(rng.integers(64))
        i, j = divmod(k, mk.n)
        u[k] ^= np.uint64(1) << np.uint64(bit)
        assert g.verify() == int(Upset.STATE_SEAL)  # any flip at rest breaks the seal
        with np.errstate(all="ignore"):
            bad = g.invariants()
            want = _symmetry_numpy(p, ASYMMETRY_TOL)
        if i != j:  # off the diagonal: the symmetry test sees it unless it is tiny
            assert bool(bad & (Upset.ASYMMETRIC | Upset.NON_FINITE)) == (want != 0)
        u[k] ^= np.uint64(1) << np.uint64(bit)
        assert g.invariants() == 0



@pytest.mark.parametrize("compiled", [True, False])
def test_overflowing_finite_asymmetry_is_asymmetric_on_both_paths(monkeypatch, compiled):
    """Ten upper-triangle entries of 1e307 with zeros below: every element and every
    difference is finite, only the sum of |P - P^T| (2e308) overflows. The element-wise
    definition (IEEE 754: finite operands) calls it an asymmetry; the numpy path called it
    NON_FINITE from the overflowed sum (review, issue 18), the compiled path ASYMMETRIC."""
    mk, g = _guarded_filter(monkeypatch, compiled)
    assert g.invariants() == 0
    iu = np.triu_indices(mk.n, 1)
    rows, cols = iu[0][:10], iu[1][:10]
    mk.P[rows, cols] = 1e307
    assert np.isfinite(mk.P).all() and np.isfinite(mk.P - mk.P.T).all()
    with np.errstate(over="ignore"):
        assert not np.isfinite(np.abs(mk.P - mk.P.T).sum())  # the case: only the sum overflows
    bad = g.invariants()
    assert bad & Upset.ASYMMETRIC and not bad & Upset.NON_FINITE
    mk.P[rows, cols] = np.inf  # a non-finite element stays NON_FINITE on both
    assert g.invariants() & Upset.NON_FINITE


# ------------------------------------------- one call per seal (issue 25): C against struct/zlib

@pytest.mark.parametrize("n", [3071, 3072, 3073, 3095, 14112, 14113, 14119, 40000])
def test_crc32c_three_streams_on_large_buffers_match_the_definition(n):
    """Buffers from 3072 bytes run as three interleaved CRC streams joined by GF(2)
    multiplication (the hardware path): the definition and the table path decide."""
    rng = np.random.default_rng(n)
    for offset in (0, 3, 8):
        buf = rng.integers(0, 256, n + offset, dtype=np.uint8).tobytes()
        data = memoryview(buf)[offset:]
        start = int(rng.integers(2**32))
        want = crc32c_bitwise(bytes(data), start) if n <= 14113 else gc.crc32c_table(data, start)
        assert gc.crc32c(data, start) == want
        assert gc.crc32c_table(data, start) == want

def test_crc32c_many_is_the_crc_of_the_concatenation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        parts = [rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
                 for _ in range(int(rng.integers(1, 8)))]
        start = int(rng.integers(2**32))
        want = crc32c_bitwise(b"".join(parts), start)  # the definition, on one buffer
        assert gc.crc32c_many(tuple(parts), start) == want
        assert gc.crc32c_many(tuple(np.frombuffer(p, np.uint8) for p in parts), start) == want
    assert gc.crc32c_many(()) == 0
    with pytest.raises(TypeError):
        gc.crc32c_many([b"a list"])
    with pytest.raises((ValueError, BufferError)):
        gc.crc32c_many((np.zeros((6, 6))[::2, ::2],))  # not contiguous


class _Obj:
    def __init__(self):
        self.t = 12.5
        self.k = 7
        self.flag = True


class _Deep:
    def __init__(self):
        self.inner = _Obj()
        self.x = -0.0


def _flip_float(v: float, bit: int) -> float:
    return float(np.array([v]).view(np.uint64)[0:1].__ixor__(np.uint64(1) << np.uint64(bit))
                 .view(np.float64)[0])


@settings(max_examples=80, deadline=None)
@given(t=st.floats(allow_nan=True, allow_infinity=True), k=st.integers(-2**63, 2**63 - 1),
       flag=st.booleans(), x=st.floats(allow_nan=False))
def test_pack_scalars_packs_the_bytes_struct_packs(t, k, flag, x):
    import struct

    o = _Deep()
    o.inner.t, o.inner.k, o.inner.flag, o.x = t, k, flag, x
    paths = (("inner", "t"), ("inner", "k"), ("inner", "flag"), ("x",))
    buf = bytearray(25)
    gc.pack_scalars(o, paths, b"dq?d", buf)
    assert bytes(buf) == struct.pack("=dq?d", t, k, flag, x)
    o.inner.flag = 5  # '?' packs any value's truth, as struct does
    o.x = np.float64(2.5)
    gc.pack_scalars(o, paths, b"dq?d", buf)
    assert bytes(buf) == struct.pack("=dq?d", t, k, 5, np.float64(2.5))


@pytest.mark.parametrize("value,kind,exc", [(2.5, b"q", TypeError), (1 << 64, b"q", OverflowError),
                                            ("s", b"d", TypeError), (None, b"d", TypeError),
                                            (1 << 1100, b"d", OverflowError)])
def test_pack_scalars_raises_where_struct_raises(value, kind, exc):
    import struct

    o = _Obj()
    o.t = value
    with pytest.raises((struct.error, TypeError, OverflowError)):
        struct.pack("=" + kind.decode(), value)  # the reference fails too
    with pytest.raises(exc):
        gc.pack_scalars(o, (("t",),), kind, bytearray(8))


def test_pack_scalars_rejects_misuse():
    o = _Obj()
    with pytest.raises(ValueError):
        gc.pack_scalars(o, (("t",),), b"d", bytearray(7))  # not the size the kinds need
    with pytest.raises(ValueError):
        gc.pack_scalars(o, (("t",),), b"x", bytearray(8))
    with pytest.raises(ValueError):
        gc.pack_scalars(o, (("t",), ("k",)), b"d", bytearray(8))
    with pytest.raises(AttributeError):
        gc.pack_scalars(o, (("missing",),), b"d", bytearray(8))
    with pytest.raises((TypeError, BufferError)):
        gc.pack_scalars(o, (("t",),), b"d", b"readonly")


def _seal_outcome(compiled: bool, setup, names, hit) -> tuple:
    from flight.fsw.param_guard import ScalarSeal

    o = setup()
    s = ScalarSeal(o, names, compiled=compiled)
    s.seal()
    hit(o, s)
    r = s.verify()
    return r, s.last_damaged, tuple(repr(getattr(o.inner, a)) for a in ("t", "k", "flag")), \
        repr(o.x), s.verify()


def test_scalar_seal_decisions_are_the_same_on_both_packers_on_random_flips():
    rng = np.random.default_rng(25)
    names = ("inner.t", "inner.k", "inner.flag", "x")
    seen = set()
    for _ in range(300):
        what = int(rng.integers(4))
        bit = int(rng.integers(64))
        where = int(rng.integers(25))
        byte_bit = int(rng.integers(8))

        def hit(o, s, what=what, bit=bit, where=where, byte_bit=byte_bit):
            if what == 0:  # a live float
                o.inner.t = _flip_float(o.inner.t, bit)
            elif what == 1:  # a live int (a flip into bit 63 stays in 64 bits)
                o.inner.k ^= 1 << min(bit, 62)
            elif what == 2:  # the sealed copy
                s._sealed[where] ^= 1 << byte_bit
            else:  # both
                o.x = _flip_float(o.x, bit)
                s._sealed[where] ^= 1 << byte_bit

        c = _seal_outcome(True, _Deep, names, hit)
        f = _seal_outcome(False, _Deep, names, hit)
        assert c == f
        seen.add(c[0])
    assert seen == {1, 2, 3}  # every finding exercised (any flip changes the packed bytes)


@pytest.mark.parametrize("seed", [1, 2])
def test_guard_seal_and_parameter_crc_decisions_are_the_same_on_both_paths(seed):
    """The compiled guard (one CRC-32C call over the state, scalars packed in C, the
    parameter CRC in one call) and the zlib/struct reference on the same random flips of
    the filter's state, covariance, working arrays, steering scalars and parameters."""
    rng = np.random.default_rng(seed)
    mk = _filter()
    gcomp, gref = ParamGuard(mk), ParamGuard(mk, compiled=False)
    assert gcomp._compiled and not gref._compiled
    arrays = [mk._xs, mk.q, mk.P] + [getattr(mk, a) for a in param_guard.FILTER_ARRAYS]
    params = [mk.P0_diag, mk.lever_arm_body_m]
    for _ in range(60):
        kind = int(rng.integers(4))
        if kind == 0:  # state, covariance, working array
            a = arrays[int(rng.integers(len(arrays)))]  # float64, or bool (restart flags)
            u = a.reshape(-1).view(np.uint8)  # any bit of any byte
            k, bit = int(rng.integers(u.size)), np.uint8(int(rng.integers(8)))
        elif kind == 1:  # a parameter array
            a = params[int(rng.integers(len(params)))]
            u = a.reshape(-1).view(np.uint64)
            k, bit = int(rng.integers(u.size)), np.uint64(int(rng.integers(64)))
        name = param_guard.FILTER_SCALARS[int(rng.integers(len(param_guard.FILTER_SCALARS)))]
        pname = param_guard.PARAM_SCALARS[int(rng.integers(len(param_guard.PARAM_SCALARS)))]
        out = []
        for g in (gcomp, gref):
            g.seal()
            assert g.verify() == 0 and g.check() == 0
            before = getattr(mk, name), getattr(mk, pname)
            if kind in (0, 1):
                u[k] ^= u.dtype.type(1) << bit
            elif kind == 2:  # a steering scalar
                v = getattr(mk, name)
                setattr(mk, name, (not v) if type(v) is bool else
                        (v ^ 4) if type(v) is int else _flip_float(v, int(rng.integers(64))))
            else:  # a scalar parameter
                setattr(mk, pname, _flip_float(getattr(mk, pname), 40))
            out.append((g.verify(), g.check(), getattr(mk, name) == before[0]
                        or getattr(mk, name) != getattr(mk, name)))
            if kind in (0, 1):
                u[k] ^= u.dtype.type(1) << bit
            setattr(mk, name, before[0])
            setattr(mk, pname, before[1])
        assert out[0] == out[1]
        if kind in (0, 1):
            assert out[0][:2] == ((int(Upset.STATE_SEAL), 0) if kind == 0
                                  else (0, int(Upset.PARAM_CRC)))


def test_unit_quaternion_and_motion_decisions_are_the_same_on_both_paths():
    """unit_norm and motion_ok against ParamGuard's Python formulas, with values placed
    on their thresholds (a rounding that differed would change a decision there)."""
    rng = np.random.default_rng(7)
    mk = _filter()
    gcomp, gref = ParamGuard(mk), ParamGuard(mk, compiled=False)
    q0 = mk.q.copy()
    decisions = set()
    for _ in range(400):
        u = rng.normal(size=4)
        u /= np.linalg.norm(u)
        eps = 1e-6 * (1.0 + float(rng.choice([-1, 1])) * float(rng.uniform(0, 1e-9)))
        scale = np.sqrt(1.0 + float(rng.choice([-1, 1])) * eps) if rng.random() < 0.8 \
            else float(rng.choice([np.nan, np.inf, 1.0]))
        mk.q[:] = u * scale
        a, b = gcomp.unit_quaternion(), gref.unit_quaternion()
        assert a == b
        decisions.add(a)
    mk.q[:] = q0
    assert decisions == {0, int(Upset.NON_UNIT_Q)}
    decisions = set()
    xs = mk._xs[0:6]
    x_saved = xs.copy()
    for _ in range(400):
        xs[:] = x_saved
        dt = float(rng.uniform(1e-3, 2e-2))
        gcomp.motion_begin()
        gref.motion_begin()
        a_max = gcomp._a_max
        lv, lr = 2.0 * a_max * dt + 1e-6, a_max * dt * dt + 1e-6
        dv = rng.normal(size=3)
        dv *= lv / np.linalg.norm(dv) * (1.0 + float(rng.normal()) * 1e-15)
        dr = rng.normal(size=3)
        dr *= lr / np.linalg.norm(dr) * (1.0 + float(rng.normal()) * 1e-15)
        xs[3:6] = x_saved[3:6] + dv
        xs[0:3] = x_saved[0:3] + x_saved[3:6] * dt + dr
        mk.t_s += dt
        a, b = gcomp.motion_plausible(), gref.motion_plausible()
        mk.t_s -= dt
        assert a == b
        decisions.add(a)
    xs[:] = x_saved
    assert decisions == {0, int(Upset.IMPLAUSIBLE_MOTION)}


def test_unit_norm_and_motion_ok_reject_misuse():
    with pytest.raises(ValueError):
        gc.unit_norm(np.zeros(3), 1e-6)
    with pytest.raises(ValueError):
        gc.motion_ok(np.zeros(6), np.zeros(5), 0.01, 1.0)
    with pytest.raises(ValueError):
        gc.motion_ok(np.zeros(6, dtype=np.float32), np.zeros(6), 0.01, 1.0)
    with pytest.raises(TypeError):
        gc.motion_ok(np.zeros(6), np.zeros(6), "dt", 1.0)


def test_compiled_guard_calls_allocate_nothing_per_call():
    """The cyclic calls on the compiled path (issue 25): state seal verify and seal, the
    parameter CRC, the unit-q and motion checks, a scalar seal's verify and seal."""
    from tests.alloc import measure

    mk = _filter()
    g = ParamGuard(mk)
    assert g._compiled
    calls = [0]
    real_motion_ok = gc.motion_ok
    dr = np.zeros(3)

    def counted(*a):
        calls[0] += 1
        return real_motion_ok(*a)

    def cycle():
        g.seal()
        g.verify()
        g.check()
        g.unit_quaternion()
        g.motion_begin()
        # a coasting propagate's step (r += v dt): at dt = 0 motion_plausible returns early
        mk.t_s += 0.01
        np.multiply(mk.v, 0.01, out=dr)
        np.add(mk.r, dr, out=mk.r)
        assert g.motion_plausible() == 0

    param_guard._core.motion_ok = counted  # the cycle reaches the compiled motion check
    try:
        cycle()
    finally:
        param_guard._core.motion_ok = real_motion_ok
    assert calls[0] == 1  # (not its early return at dt = 0)
    net, peak = measure(cycle, 2000)
    assert net <= 64 and peak <= 512, (net, peak)
    o = _Deep()
    from flight.fsw.param_guard import ScalarSeal

    s = ScalarSeal(o, ("inner.t", "inner.k", "inner.flag", "x"))

    def cycle2():
        s.seal()
        s.verify()

    net, peak = measure(cycle2, 2000)
    assert net <= 64 and peak <= 512, (net, peak)


def test_compiled_guard_does_not_need_the_crc_instruction():
    """The Pi's ARM cores have no x86 CRC-32C instruction: the guard's compiled path (one
    CRC call over every buffer, the scalars packed in C, no allocation) must still be taken
    there, on the extension's table CRC, and detect a flip. Run in a fresh interpreter with
    the extension's ``hardware()`` made False before the guard module is imported."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    code = ("import json, sys\n"
            f"sys.path.insert(0, {str(root)!r})\n"
            "import flight.fsw._guard_core as c\n"
            "c.hardware = lambda: False\n"
            "from flight.fsw.param_guard import ParamGuard\n"
            "from flight.nav.mekf import Mekf\n"
            "mk = Mekf({})\n"
            "mk.initialize(0.0, [7.0e6, 0.0, 0.0], [0.0, 7.5e3, 0.0], [0.0, 0.0, 0.0, 1.0])\n"
            "g = ParamGuard(mk)\n"
            "g.seal(); ok = g.verify()\n"
            "mk.P[3, 3] *= 1.0 + 2.0 ** -40\n"
            "print(json.dumps([g._compiled, ok, int(g.verify())]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=root, timeout=300)
    assert out.returncode == 0, out.stderr
    compiled, clean, flipped = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled, "the guard fell back to the allocating zlib/struct path"
    assert clean == 0 and flipped & int(Upset.STATE_SEAL)
