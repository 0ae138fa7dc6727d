"""flight.fsw.checkpoint: atomic writes, and no corrupt restore whatever happens to the file.

References: the documented file format parsed here with struct and
binascii (not the module's reader); CRC-32/ISO-HDLC check value 0xCBF43926
(Greg Cook's CRC catalogue); the input payload itself for round trips. Crash
safety is tested three ways: SIGKILL of a writer process at random times,
a simulated crash at every system call of the write protocol, and
truncation / corruption of the file at every byte offset.
"""

import binascii
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.fsw import checkpoint as ckpt
from flight.fsw.checkpoint import Checkpoint, Layout, RestoreStatus, SaveStatus

MEKF = Layout([("q", (4,)), ("x", (42,)), ("P", (42, 42)), ("t_s", ())])
SMALL = Layout([("a", (3,)), ("b", ())])
OKS = (RestoreStatus.OK, RestoreStatus.OK_PREVIOUS)
NOW = 1_750_000_000 * 10**9


def mekf_payload(rng):
    a = rng.normal(size=(42, 42))
    return {"q": rng.normal(size=4), "x": rng.normal(size=42), "P": a @ a.T,
            "t_s": float(rng.uniform(0, 1e5))}


def same(p, q):
    return p.keys() == q.keys() and all(np.array_equal(p[k], q[k]) for k in p)


# ------------------------------------------------------------------ CKP-01 round trip


def test_ckp01_round_trip_is_bit_exact(tmp_path):
    """CKP-01: restore returns exactly what was saved (named arrays and floats)."""
    rng = np.random.default_rng(0)
    c = Checkpoint(tmp_path / "mekf.ckpt", MEKF)
    p = mekf_payload(rng)
    assert c.save(p, t_ns=NOW) == SaveStatus.OK
    status, got = Checkpoint(tmp_path / "mekf.ckpt", MEKF).restore(now_ns=NOW, max_age_s=60)
    assert status == RestoreStatus.OK and same(got, p)
    assert isinstance(got["t_s"], float) and got["P"].shape == (42, 42)


def test_ckp01_bad_payload_is_a_software_error(tmp_path):
    """CKP-01: missing/extra keys or wrong shapes raise ValueError naming the problem."""
    c = Checkpoint(tmp_path / "c", SMALL)
    with pytest.raises(ValueError, match="do not match the layout"):
        c.save({"a": np.zeros(3)})
    with pytest.raises(ValueError, match="shape"):
        c.save({"a": np.zeros(4), "b": 1.0})
    with pytest.raises(ValueError, match="twice"):
        Layout([("a", (3,)), ("a", ())])


# ------------------------------------------------------------------ CKP-02 format


def test_ckp02_file_matches_documented_format(tmp_path):
    """CKP-02: header fields and both CRCs as documented, checked with struct + binascii."""
    assert binascii.crc32(b"123456789") == 0xCBF43926  # CRC-32/ISO-HDLC check value
    c = Checkpoint(tmp_path / "c", SMALL, schema_version=7)
    c.save({"a": np.array([1.0, -2.5, 3e300]), "b": 0.125}, t_ns=NOW)
    c.save({"a": np.array([1.0, -2.5, 3e300]), "b": 0.125}, t_ns=NOW + 1)
    raw = (tmp_path / "c").read_bytes()
    assert len(raw) == 44 + 32
    magic, fmt, schema, lid, length, seq, t, pcrc, hcrc = struct.unpack("<8sHHIIQqII", raw[:44])
    assert (magic, fmt, schema, length, seq, t) == (b"HSATCKPT", 1, 7, 32, 2, NOW + 1)
    assert lid == binascii.crc32(b"a:3;b:")
    assert pcrc == binascii.crc32(raw[44:]) and hcrc == binascii.crc32(raw[:40])
    assert struct.unpack("<4d", raw[44:]) == (1.0, -2.5, 3e300, 0.125)
    assert (tmp_path / "c.prev").exists() and not (tmp_path / "c.tmp").exists()


# ------------------------------------------------------------------ CKP-03 killed mid-write

WRITER = textwrap.dedent("""
    import sys, numpy as np
    from flight.fsw.checkpoint import Checkpoint, Layout
    lay = Layout([("big", (200, 200)), ("seq", ())])
    c = Checkpoint(sys.argv[1], lay)
    status, p = c.restore(max_age_s=None)
    k = int(p["seq"]) if p else 0
    big = np.empty((200, 200))
    while True:
        k += 1
        big.fill(k)
        c.save({"big": big, "seq": float(k)})
        print(k, flush=True)  # progress the test waits on (no fixed delay)
""")


def _kill_after_writes(script, path, env, n_writes):
    """Start the writer, SIGKILL it once it reports ``n_writes`` completed writes (it is
    then inside the next one or between two: a random point, found by progress, not by
    a fixed delay that a loaded machine can outrun)."""
    import select

    proc = subprocess.Popen([sys.executable, str(script), path], env=env,
                            stdout=subprocess.PIPE, text=True)
    done, deadline = 0, time.monotonic() + 120.0
    try:
        while done < n_writes:
            left = deadline - time.monotonic()
            assert left > 0, "the writer made no progress within 120 s"
            ready, _, _ = select.select([proc.stdout], [], [], left)
            if ready:
                line = proc.stdout.readline()
                assert line, "the writer died on its own"
                done += 1
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_ckp03_sigkill_at_random_points_never_yields_a_corrupt_restore(tmp_path):
    """CKP-03: SIGKILL a writer at random moments; restore is a consistent state or NO_FILE."""
    path = str(tmp_path / "state.ckpt")
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    lay = Layout([("big", (200, 200)), ("seq", ())])
    env = dict(os.environ, PYTHONPATH=os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rng = np.random.default_rng(3)
    last = 0
    restored = 0
    for _ in range(10):
        _kill_after_writes(script, path, env, int(rng.integers(1, 8)))
        status, p = Checkpoint(path, lay).restore(max_age_s=None)
        if status == RestoreStatus.NO_FILE:
            assert restored == 0, "a checkpoint existed before and vanished"
            continue
        assert status in OKS, status
        k = p["seq"]
        assert np.all(p["big"] == k), "payload mixes two writes"
        assert k >= last  # never goes back more than the one generation kept
        last = k
        restored += 1
    assert restored == 10  # every run completed at least one write before the kill


class Crash(Exception):
    pass


SYSCALLS = ("write", "fsync", "replace", "open")


class CrashAt:
    """Stands in for os.write/fsync/replace/open: the n-th call dies (a write does half)."""

    def __init__(self, n):
        self.n = n
        self.calls = 0
        self.real = {name: getattr(os, name) for name in SYSCALLS}

    def wrap(self, name):
        def f(*a, **k):
            self.calls += 1
            if self.calls == self.n:
                if name == "write":
                    self.real["write"](a[0], bytes(a[1][: len(a[1]) // 2]))
                raise Crash(name)
            return self.real[name](*a, **k)
        return f


@pytest.mark.parametrize("keep_previous", [True, False])
def test_ckp03_crash_at_every_syscall_of_the_protocol(tmp_path, monkeypatch, keep_previous):
    """CKP-03: a crash at the n-th os call of save (partial write first) leaves the old
    state or the new one, never anything else; restore finds one of them."""
    old = {"a": np.array([1.0, 2.0, 3.0]), "b": 4.0}
    new = {"a": np.array([5.0, 6.0, 7.0]), "b": 8.0}
    n_points = 0
    for n in range(1, 30):
        d = tmp_path / f"{keep_previous}-{n}"
        d.mkdir()
        path = d / "c"
        Checkpoint(path, SMALL, keep_previous=keep_previous).save(old, t_ns=NOW)
        crash = CrashAt(n)
        for name in SYSCALLS:
            monkeypatch.setattr(ckpt.os, name, crash.wrap(name))
        c = Checkpoint(path, SMALL, keep_previous=keep_previous)
        try:
            c.save(new, t_ns=NOW + 1)
            crashed = False
        except Crash:
            crashed = True
        finally:
            for name in SYSCALLS:
                monkeypatch.setattr(ckpt.os, name, crash.real[name])
        status, got = Checkpoint(path, SMALL, keep_previous=keep_previous).restore(NOW + 2)
        assert status in OKS, (n, status)
        assert same(got, old) or same(got, new)
        if not crashed:
            assert same(got, new)
            break
        n_points += 1
    assert n_points >= 5  # open, write, fsync, (replace,) replace, open dir ...


# ------------------------------------------------------------------ CKP-04 truncation, corruption


def saved_small(tmp_path, keep_previous):
    c = Checkpoint(tmp_path / "c", SMALL, keep_previous=keep_previous)
    prev = {"a": np.array([0.5, 1.5, 2.5]), "b": -1.0}
    cur = {"a": np.array([1.0, 2.0, 3.0]), "b": 9.0}
    c.save(prev, t_ns=NOW)
    c.save(cur, t_ns=NOW)
    return tmp_path / "c", prev, cur


def test_ckp04_every_truncation_and_byte_flip_is_detected(tmp_path):
    """CKP-04: truncating at every length, or corrupting any byte, never restores OK."""
    path, _, cur = saved_small(tmp_path, keep_previous=False)
    good = path.read_bytes()
    c = Checkpoint(path, SMALL, keep_previous=False)
    for n in range(len(good)):
        path.write_bytes(good[:n])
        status, p = c.restore(NOW)
        assert status == RestoreStatus.TRUNCATED and p is None, (n, status)
    for i in range(len(good)):
        for mask in (0x01, 0x80, 0xFF):
            bad = bytearray(good)
            bad[i] ^= mask
            path.write_bytes(bytes(bad))
            status, p = c.restore(NOW)
            assert status not in OKS and p is None, (i, mask, status)
    path.write_bytes(good + b"\0")
    assert c.restore(NOW)[0] == RestoreStatus.BAD_LENGTH
    path.write_bytes(good)
    assert c.restore(NOW)[0] == RestoreStatus.OK


def test_ckp04_corrupt_main_falls_back_to_previous(tmp_path):
    """CKP-04: with keep_previous, a damaged main file restores the previous state."""
    path, prev, _ = saved_small(tmp_path, keep_previous=True)
    good = path.read_bytes()
    c = Checkpoint(path, SMALL)
    for n in range(0, len(good), 7):
        path.write_bytes(good[:n] + bytes(len(good) - n))  # zero-filled tail (power loss)
        status, p = c.restore(NOW)
        assert status == RestoreStatus.OK_PREVIOUS and same(p, prev), n
        assert c.last_reasons[1] == RestoreStatus.OK
    path.unlink()
    status, p = c.restore(NOW)
    assert status == RestoreStatus.OK_PREVIOUS and same(p, prev)
    (tmp_path / "c.prev").write_bytes(b"junk" * 20)
    assert c.restore(NOW) == (RestoreStatus.BAD_MAGIC, None)  # both gone: a named reason


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 44 + MEKF.size_bytes - 1), st.integers(1, 255)),
                min_size=1, max_size=8))
def test_ckp04_random_multi_byte_corruption(tmp_path_factory, hits):
    """CKP-04 (property): any corruption of a 42-state checkpoint is either detected or
    changes nothing."""
    d = tmp_path_factory.mktemp("h")
    rng = np.random.default_rng(len(hits))
    p = mekf_payload(rng)
    c = Checkpoint(d / "c", MEKF, keep_previous=False)
    c.save(p, t_ns=NOW)
    raw = bytearray((d / "c").read_bytes())
    for i, m in hits:
        raw[i] ^= m
    (d / "c").write_bytes(bytes(raw))
    status, got = c.restore(NOW)
    assert (status not in OKS and got is None) or same(got, p)


# ------------------------------------------------------------------ CKP-05 age


def test_ckp05_stale_and_future_checkpoints_are_cold_starts(tmp_path):
    """CKP-05: older than max_age -> STALE; newer than now + tolerance -> FROM_FUTURE."""
    c = Checkpoint(tmp_path / "c", SMALL, keep_previous=False, future_tolerance_s=5.0)
    c.save({"a": np.zeros(3), "b": 0.0}, t_ns=NOW)
    s = 10**9
    assert c.restore(NOW + 60 * s, max_age_s=60.0)[0] == RestoreStatus.OK
    assert c.restore(NOW + 61 * s, max_age_s=60.0) == (RestoreStatus.STALE, None)
    assert c.restore(NOW + 10**6 * s)[0] == RestoreStatus.OK  # no age limit given
    assert c.restore(NOW - 4 * s)[0] == RestoreStatus.OK
    assert c.restore(NOW - 6 * s) == (RestoreStatus.FROM_FUTURE, None)
    w = Checkpoint(tmp_path / "w", SMALL)  # default time base: the wall clock
    w.save({"a": np.zeros(3), "b": 0.0})
    assert w.restore(max_age_s=60.0)[0] == RestoreStatus.OK
    assert w.restore(now_ns=time.time_ns() + 120 * s, max_age_s=60.0)[0] == RestoreStatus.STALE


# ------------------------------------------------------------------ CKP-06 versions


def test_ckp06_layout_schema_and_format_mismatch(tmp_path):
    """CKP-06: a different layout, schema or format version is a named cold start."""
    c = Checkpoint(tmp_path / "c", SMALL, schema_version=1, keep_previous=False)
    c.save({"a": np.zeros(3), "b": 0.0}, t_ns=NOW)
    other = Layout([("a", (3,)), ("c", ())])  # same size, different meaning
    assert Checkpoint(tmp_path / "c", other).restore(NOW)[0] == RestoreStatus.LAYOUT_MISMATCH
    assert (Checkpoint(tmp_path / "c", SMALL, schema_version=2).restore(NOW)[0]
            == RestoreStatus.SCHEMA_MISMATCH)
    raw = bytearray((tmp_path / "c").read_bytes())
    raw[8:10] = struct.pack("<H", 2)
    (tmp_path / "c").write_bytes(bytes(raw))
    assert c.restore(NOW)[0] == RestoreStatus.BAD_FORMAT_VERSION
    assert Checkpoint(tmp_path / "none", SMALL).restore(NOW) == (RestoreStatus.NO_FILE, None)


# ------------------------------------------------------------------ CKP-07 refusals, I/O errors


def test_ckp07_non_finite_state_is_not_saved(tmp_path):
    """CKP-07: a NaN state is refused and the last good checkpoint survives."""
    c = Checkpoint(tmp_path / "c", SMALL)
    good = {"a": np.ones(3), "b": 2.0}
    c.save(good, t_ns=NOW)
    assert c.save({"a": np.array([1.0, np.nan, 0.0]), "b": 2.0}) == SaveStatus.NON_FINITE
    assert c.save({"a": np.ones(3), "b": float("inf")}) == SaveStatus.NON_FINITE
    status, p = c.restore(NOW)
    assert status == RestoreStatus.OK and same(p, good)


def test_ckp07_io_error_is_a_status_not_an_exception(tmp_path):
    """CKP-07: an unwritable location returns IO_ERROR with the errno."""
    c = Checkpoint(tmp_path / "missing-dir" / "c", SMALL)
    assert c.save({"a": np.ones(3), "b": 2.0}) == SaveStatus.IO_ERROR
    assert c.last_errno != 0
    (tmp_path / "c.tmp").write_bytes(b"leftover")
    assert Checkpoint(tmp_path / "c", SMALL).remove_stale_temp()


# ------------------------------------------------------------------ CKP-08 background writer

from flight.fsw.checkpoint_writer import CheckpointWriter  # noqa: E402


def fill(w, value):
    v = w.staging()
    v["a"][:] = (value, value + 1.0, value + 2.0)
    v["b"][0] = -value


def test_ckp08_writer_keeps_one_pending_snapshot_newest_wins(tmp_path):
    """CKP-08: while a write is in progress a newer snapshot replaces an unwritten older
    one (counted); the file ends with the newest state."""
    c = Checkpoint(tmp_path / "c", SMALL)
    w = CheckpointWriter(c)
    w._io.acquire()  # hold the disk: the first write blocks inside the writer thread
    try:
        fill(w, 1.0)
        assert w.submit(NOW)
        deadline = time.monotonic() + 5.0
        while not w._busy:  # the writer took snapshot 1 and waits for the disk
            assert time.monotonic() < deadline
            time.sleep(0.001)
        fill(w, 2.0)
        w.submit(NOW + 1)
        fill(w, 3.0)
        w.submit(NOW + 2)
        assert w.replaced == 1 and w.submitted == 3
    finally:
        w._io.release()
    assert w.flush(5.0)
    assert w.written == 2 and w.failed == 0
    status, got = Checkpoint(tmp_path / "c", SMALL).restore(NOW + 3)
    assert status == RestoreStatus.OK
    assert same(got, {"a": np.array([3.0, 4.0, 5.0]), "b": -3.0})
    assert w.close(5.0)
    assert not w.submit(NOW + 4)  # closed: refused, nothing written
    assert w.written == 2


class WatchedLock:
    """A lock that records each thread that had to wait for it: a test can wait for
    "thread T is blocked on this lock", an observable state, instead of sleeping."""

    def __init__(self):
        import threading

        self._lock = threading.Lock()
        self._cond = threading.Condition()
        self._get_ident = threading.get_ident
        self.blocked = []  # thread idents, in the order they found the lock held

    def acquire(self):
        if not self._lock.acquire(blocking=False):
            with self._cond:
                self.blocked.append(self._get_ident())
                self._cond.notify_all()
            self._lock.acquire()
        return True

    def release(self):
        self._lock.release()

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()

    def wait_blocked(self, thread, timeout_s):
        """True once ``thread`` waits on the lock (False after ``timeout_s``)."""
        with self._cond:
            return self._cond.wait_for(lambda: thread.ident in self.blocked, timeout_s)


def test_ckp08_save_now_is_synchronous_and_supersedes_a_pending_snapshot(tmp_path):
    import threading

    c = Checkpoint(tmp_path / "c", SMALL)
    w = CheckpointWriter(c)
    w._io = io = WatchedLock()  # before the writer thread exists: both sides use this one
    io.acquire()
    try:
        fill(w, 1.0)
        w.submit(NOW)
        deadline = time.monotonic() + 5.0
        while not w._busy:  # the writer took snapshot 1 and waits for the disk
            assert time.monotonic() < deadline
            time.sleep(0.001)
        fill(w, 2.0)
        w.submit(NOW + 1)  # pending
        fill(w, 5.0)
        result = []
        t = threading.Thread(target=lambda: result.append(w.save_now(NOW + 2)))
        t.start()
        # one writer at a time: save_now waits on the disk lock the writer thread is
        # queued on, and while it waits it cannot have written
        assert io.wait_blocked(t, 10.0), "save_now did not wait for the write in progress"
        assert not result
    finally:
        io.release()
    t.join(5.0)
    assert result == [SaveStatus.OK]
    assert w.close(5.0)
    assert w.replaced == 1 and w.written == 2  # snapshot 1 and the synchronous 5
    status, got = Checkpoint(tmp_path / "c", SMALL).restore(NOW + 3)
    assert status == RestoreStatus.OK and got["b"] == -5.0


def test_ckp08_writer_errors_are_counted_not_raised(tmp_path):
    (tmp_path / "f").write_text("a file, not a directory")
    w = CheckpointWriter(Checkpoint(tmp_path / "f" / "c", SMALL))
    fill(w, 1.0)
    w.submit(NOW)
    assert w.flush(5.0)
    assert w.failed == 1 and w.written == 0 and w.last_status == SaveStatus.IO_ERROR
    v = w.staging()
    v["b"][0] = float("nan")
    w.submit(NOW)
    assert w.flush(5.0)
    assert w.failed == 2 and w.last_status == SaveStatus.NON_FINITE
    assert w._thread.is_alive()
    assert w.close(5.0)


def test_ckp08_staging_and_submit_allocate_nothing(tmp_path):
    from tests.alloc import measure

    c = Checkpoint(tmp_path / "c", MEKF)
    w = CheckpointWriter(c)
    w._io.acquire()  # no disk writes during the measurement: only the hand-over
    src = mekf_payload(np.random.default_rng(1))
    try:
        def cycle():
            v = w.staging()
            np.copyto(v["q"], src["q"])
            np.copyto(v["x"], src["x"])
            np.copyto(v["P"], src["P"])
            v["t_s"][0] = 1.0
            w.submit(NOW)

        net, peak = measure(cycle, 2000)
    finally:
        w._io.release()
    assert net <= 64 and peak < 1024, (net, peak)  # a P copy would be 14 kB
    assert w.close(5.0)


WRITER_THREAD = textwrap.dedent("""
    import sys
    import numpy as np
    from flight.fsw.checkpoint import Checkpoint, Layout
    from flight.fsw.checkpoint_writer import CheckpointWriter
    lay = Layout([("big", (200, 200)), ("seq", ())])
    w = CheckpointWriter(Checkpoint(sys.argv[1], lay))
    k = 0
    while True:
        k += 1
        v = w.staging()
        v["big"].fill(k)
        v["seq"][0] = k
        w.submit(0)
        w.flush(1.0)
        print(k, flush=True)  # progress the test waits on (no fixed delay)
""")


def test_ckp08_sigkill_during_background_writes_never_yields_a_corrupt_restore(tmp_path):
    """CKP-08 / CKP-03 through the writer thread: SIGKILL at random moments."""
    path = str(tmp_path / "state.ckpt")
    script = tmp_path / "writer_thread.py"
    script.write_text(WRITER_THREAD)
    lay = Layout([("big", (200, 200)), ("seq", ())])
    env = dict(os.environ, PYTHONPATH=os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rng = np.random.default_rng(8)
    restored = 0
    for _ in range(8):
        _kill_after_writes(script, path, env, int(rng.integers(1, 8)))
        status, p = Checkpoint(path, lay).restore(now_ns=0, max_age_s=None)
        if status == RestoreStatus.NO_FILE:
            assert restored == 0, "a checkpoint existed before and vanished"
            continue
        assert status in OKS, status
        assert np.all(p["big"] == p["seq"]), "payload mixes two writes"
        restored += 1
    assert restored == 8  # every run completed at least one write before the kill
