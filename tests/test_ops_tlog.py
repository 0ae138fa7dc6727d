"""`ground replay` reads tlogs through pymavlink's reader: damage costs a packet, not the
rest of the log (issue 24, item 5)."""

import os
import struct

import pytest

from flight.link import telemetry
from flight.link.store_forward import RecordStore
from ground.replay import Replay
from ground.tlog import TlogWriter, read_tlog
from tests.telemetry_fixtures import FakeLink, filled_snapshot


def _tlog(tmp_path, seconds=30):
    """A tlog of what the spacecraft really sends (signed), one record per packet."""
    link = FakeLink()
    tlm = telemetry.Telemetry(telemetry.validate_config({"telemetry": {}}), link,
                              RecordStore(tmp_path / "rec"), os.urandom(32), tmp_path / "st")
    for k in range(seconds * 10):
        tlm.tick(filled_snapshot(10.0 + k / 10), k / 10)
    path = tmp_path / "pass.tlog"
    w = TlogWriter(path)
    t0 = 1.7e9
    for i, b in enumerate(link.out):
        w.write(b, t0 + i * 0.01)
    w.close()
    return path, link.out


@pytest.mark.parametrize("where", ["start_byte", "length_byte", "payload_byte"])
def test_replay_recovers_after_a_corrupt_byte(tmp_path, where):
    path, packets = _tlog(tmp_path)
    data = bytearray(path.read_bytes())
    # the packet in the middle: its offset from the lengths written (8-byte stamp + packet)
    k = len(packets) // 2
    off = sum(8 + len(p) for p in packets[:k]) + 8
    assert data[off] == 0xFD
    data[off + {"start_byte": 0, "length_byte": 1, "payload_byte": 12}[where]] ^= 0x5A
    path.write_bytes(bytes(data))
    rp = Replay(path)
    n = len(rp.msgs)
    # a broken length swallows the next packets it claims (pymavlink resynchronises after)
    assert n >= len(packets) - (4 if where == "length_byte" else 1), (n, len(packets))
    if where != "payload_byte":  # the old reader stopped there: half the log lost
        assert len(read_tlog(path)) <= k + 1
    types = {m.get_type() for _, m in rp.msgs[k:]}
    assert {"HALFSAT_NAV_STATE", "HEARTBEAT", "ATTITUDE"} <= types  # the halfsat dialect
    # timestamps are the tlog's, in order
    ts = [t for t, _ in rp.msgs]
    assert ts == sorted(ts) and abs(ts[0] - 1.7e9) < 1.0


def test_replay_of_an_intact_log_gives_every_packet(tmp_path):
    path, packets = _tlog(tmp_path, seconds=5)
    rp = Replay(path)
    assert len(rp.msgs) == len(packets) and rp.bad_data == 0
    first = struct.unpack(">Q", path.read_bytes()[:8])[0] * 1e-6
    assert rp.msgs[0][0] == pytest.approx(first)


def _mavlogdump(tmp_path, site_dir, tlog):
    import shutil
    import subprocess
    import sys

    script = shutil.which("mavlogdump.py")
    if script is None:
        pytest.skip("mavlogdump.py not installed")
    code = ("import runpy, site, sys\n"
            f"{'site.addsitedir(sys.argv.pop(1))' if site_dir else 'sys.argv.pop(1)'}\n"
            "sys.argv = sys.argv[1:]\n"
            "runpy.run_path(sys.argv[0], run_name='__main__')\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MAVLINK20"] = "1"
    return subprocess.run([sys.executable, "-c", code, str(site_dir), script, "--dialect",
                           "halfsat", "--types", "HALFSAT_NAV_STATE", str(tlog)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)


def test_mavlogdump_reads_the_dialect_right_after_install(tmp_path):
    """The wheel's halfsat_dialect.pth makes `mavlogdump.py --dialect halfsat` work with no
    install script; without it (the old install) mavlogdump cannot find the dialect."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    build = tmp_path / "site"
    egg = tmp_path / "egg"  # egg_info (run by build_py) writes here, not into the source tree
    egg.mkdir()
    subprocess.run([sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(egg),
                    "build_py", "--build-lib", str(build)],
                   cwd=root, check=True, capture_output=True, timeout=120)
    assert (build / "halfsat_dialect.pth").read_text().strip() == "import halfsat_dialect_hook"
    path, packets = _tlog(tmp_path, seconds=5)
    navs = sum(1 for p in packets if int.from_bytes(p[7:10], "little") == 44900)
    r = _mavlogdump(tmp_path, build, path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("HALFSAT_NAV_STATE") == navs and navs >= 4, r.stdout[-500:]
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "flight").symlink_to(build / "flight")  # the package without the .pth
    r = _mavlogdump(tmp_path, bare, path)
    assert r.stdout.count("HALFSAT_NAV_STATE") == 0
