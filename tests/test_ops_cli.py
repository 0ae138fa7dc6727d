"""CLI mistakes give one clear line and exit status 2; temporary state never outlives a run
(issue 24, item 4)."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args, tmp_path, timeout=120, **env):
    e = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp_path / "tmp"), **env)
    (tmp_path / "tmp").mkdir(exist_ok=True)
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          cwd=ROOT, env=e, timeout=timeout)


def _one_line_2(r, *words):
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


@pytest.mark.parametrize("args,words", [
    (["hil", "montecarlo", "--runs", "0", "--out", "{tmp}/mc"], ["--runs", "2 runs"]),
    (["ground", "--connect", "bogus:x"], ["--connect", "bogus:x", "udpin"]),
    (["ground", "--connect", "/dev/ttyUSB9", "--no-viewer"], ["cannot open /dev/ttyUSB9"]),
    (["ground", "--connect", "udpin:127.0.0.1:0", "--port", "{busy}"], ["viewer", "--port"]),
    (["hil", "run", "--out", "setup.cfg"], ["--out", "not a folder"]),
    (["hil", "replay", "paper", "--duration", "-5"], ["--duration", "> 0"]),
    (["flight.app.recorder", "--config", "deploy/vehicle-pi-emulated.toml", "--record", "{tmp}/r",
      "--duration", "-5"], ["--duration", "> 0"]),
    (["hil", "demo", "--speed", "-1"], ["--speed", ">= 0"]),
    (["hil", "demo", "--duration", "nan"], ["--duration", "finite"]),
    (["ground", "replay", "{tmp}/none.tlog", "--port", "70000"], ["--port", "65535"]),
])
def test_cli_mistake_is_one_line_and_exit_2(tmp_path, busy_port, args, words):
    args = [a.format(tmp=tmp_path, busy=busy_port) for a in args]
    _one_line_2(_run(args, tmp_path), *words)
    assert not (tmp_path / "mc").exists() and not (tmp_path / "r").exists()


def test_ground_help_lists_every_sub_command(tmp_path):
    r = _run(["ground", "--help"], tmp_path)
    assert r.returncode == 0
    for sub in ("command", "param", "replay", "keys", "keygen", "modes"):
        assert f"\n  {sub} " in r.stdout, sub
    # each listed sub-command exists: its own --help works
    for sub in ("command", "param", "replay", "keys", "keygen", "modes"):
        h = _run(["ground", sub, "--help"], tmp_path)
        assert h.returncode == 0 and "usage: python -m ground" in h.stdout, (sub, h.stderr)


def test_demo_leaves_no_temporary_folder(tmp_path):
    r = _run(["hil", "demo", "--duration", "2", "--speed", "0", "--no-viewer"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert list((tmp_path / "tmp").iterdir()) == []  # the old demo left halfsat-demo-* (a key)


def test_shipped_bench_config_runs_in_its_own_folder_each_time(tmp_path):
    """deploy/vehicle-pi-emulated.toml: state in a per-run folder, removed at exit, so a
    second run is a cold start again and nothing is shared with other runs or tests."""
    args = ["flight", "--config", "deploy/vehicle-pi-emulated.toml", "--duration", "6",
            "--simulated-clock", "--summary"]
    for _ in range(2):
        r = _run(args, tmp_path)
        assert r.returncode == 0, r.stderr
        s = json.loads(r.stdout)
        assert s["start"] == "cold" and s["cold_reason"] == "NO_FILE"
        assert s["counters"]["checkpoints"] >= 1  # it did write state, in its own folder
        assert list((tmp_path / "tmp").iterdir()) == []


def test_hil_replay_leaves_no_temporary_folder_on_success_or_error(tmp_path):
    """`hil replay` ran in a mkdtemp folder holding the replay key and checkpoints and never
    removed it (92 halfsat-* folders in /tmp after a day of runs)."""
    r = _run(["hil", "replay", "paper", "--fast", "--duration", "3"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["sim_s"] == 3.0
    assert list((tmp_path / "tmp").iterdir()) == []
    # an error after the folder exists (the vehicle file is read into it): removed as well
    bad = tmp_path / "bad.toml"
    bad.write_text("[imu]\nchip = 'no-such-chip'\n")
    r = _run(["hil", "replay", "paper", "--fast", "--duration", "3", "--config", str(bad)],
             tmp_path)
    assert r.returncode in (1, 2) and "error:" in r.stderr and "Traceback" not in r.stderr
    assert list((tmp_path / "tmp").iterdir()) == []


def test_replay_state_folder_removed_when_the_run_raises(tmp_path, monkeypatch):
    """In process: an exception in the middle of the run still removes the folder; a
    caller's own ``state_dir`` is kept."""
    import tempfile

    from hil.loop import replay

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    seen = []

    def boom(app, duration_s, **kw):
        seen.append(Path(app.state_dir))
        assert (seen[-1] / "mission.key").is_file()  # the run really uses this folder
        raise RuntimeError("injected")

    monkeypatch.setattr(replay, "run_app", boom)
    with pytest.raises(RuntimeError, match="injected"):
        replay.run_scenario("paper", duration_s=1.0)
    assert seen and seen[0].parent == tmp_path / "tmp"
    assert list((tmp_path / "tmp").iterdir()) == []
    with pytest.raises(RuntimeError, match="injected"):
        replay.run_scenario("paper", duration_s=1.0, state_dir=tmp_path / "mine")
    assert seen[-1] == tmp_path / "mine" and (tmp_path / "mine" / "mission.key").is_file()


def test_ground_replay_leaves_no_temporary_folder(tmp_path):
    from flight.link.mavlink import halfsat as mav
    from ground.tlog import TlogWriter

    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    w = TlogWriter(tmp_path / "a.tlog")
    for k in range(20):
        w.write(bytes(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(enc)),
                1.7e9 + 0.1 * k)
    w.close()
    r = _run(["ground", "replay", str(tmp_path / "a.tlog"), "--port", "0", "--duration", "1"],
             tmp_path)
    assert r.returncode == 0 and "viewer: http://127.0.0.1:" in r.stdout, r.stderr
    assert list((tmp_path / "tmp").iterdir()) == []
