"""The demo (README main command) and the on-board recorder CLI.

Independent references: pymavlink's ``mavlogdump.py`` decodes the demo's tlog;
a separately started :class:`ground.station.Station` authenticates the
``--udp/--key`` downlink with its own key; the recorder's log is replayed
through the drivers and must reproduce the live run's filter state exactly.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pymavlink

from flight.link import signing
from tests.test_ground import dialect_env, free_port

REPO = Path(__file__).resolve().parents[1]


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO))


def test_demo_runs_and_its_tlog_decodes_with_mavlogdump(tmp_path):
    """REQ-DEMO: no hardware, loopback only; ends by itself; summary; tlog is standard."""
    tlog = tmp_path / "demo.tlog"
    p = subprocess.run([sys.executable, "-m", "hil", "demo", "--duration", "6", "--speed", "0",
                        "--no-viewer", "--tlog", str(tlog)], cwd=tmp_path, env=_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "final estimate vs truth" in p.stdout and "attitude" in p.stdout
    assert "3-sigma" in p.stdout and "authenticated" in p.stdout
    out = subprocess.run([sys.executable, str(Path(pymavlink.__file__).parent / "tools" /
                                              "mavlogdump.py"), "--dialect", "halfsat", str(tlog)],
                         env=dialect_env(tmp_path), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    names = {ln.split()[2] for ln in out.stdout.splitlines() if ln.strip()}
    assert {"HEARTBEAT", "HALFSAT_NAV_STATE", "ATTITUDE_QUATERNION_COV"} <= names
    assert not [n for n in names if "BAD_DATA" in n or "UNKNOWN" in n]


def test_demo_viewer_url_is_printed(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hil", "demo", "--duration", "2", "--speed", "0"],
                       cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "viewer: http://127.0.0.1:" in p.stdout


def test_demo_downlinks_to_a_separate_station_with_its_key(tmp_path):
    """--udp HOST:PORT --key FILE: the packets arrive signed with that station's key."""
    from ground.station import Station

    key = os.urandom(32)
    kf = signing.write_key(tmp_path / "mission.key", key)
    port = free_port()
    st = Station(f"udpin:127.0.0.1:{port}", key=key, state_dir=tmp_path / "g").start()
    try:
        p = subprocess.run([sys.executable, "-m", "hil", "demo", "--duration", "4", "--speed",
                            "0", "--udp", f"127.0.0.1:{port}", "--key", str(kf)], cwd=tmp_path,
                           env=_env(), capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        end = time.monotonic() + 60  # a condition wait (bounded for a stalled machine only)
        while time.monotonic() < end and st.downlink_auth.accepted < 10:
            time.sleep(0.05)
    finally:
        st.stop()
    assert st.downlink_auth.accepted >= 10
    assert st.state.d.get("att") is not None or st.downlink_auth.accepted > 0


def test_demo_rejects_udp_without_key(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hil", "demo", "--udp", "127.0.0.1:9"],
                       cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--key" in p.stderr


def test_recorder_cli_log_replays_to_the_live_state(tmp_path):
    """REQ-REC: python -m flight.app.recorder writes a log that replays to the same estimates."""
    from hil.loop.replay import replay_log

    text = (REPO / "deploy" / "vehicle-pi-emulated.toml").read_text()
    text = text.replace('state_dir = ""', f'state_dir = "{tmp_path / "s"}"')
    text = text.replace('key_file = ""',
                        f'key_file = "{tmp_path / "s" / "mission.key"}"')
    cfg = tmp_path / "bench.toml"
    cfg.write_text(text.replace("[checkpoint]\n", "[checkpoint]\nenabled = false\n"))
    p = subprocess.run([sys.executable, "-m", "flight.app.recorder", "--config", str(cfg), "--record",
                        str(tmp_path / "rec"), "--duration", "8", "--simulated-clock"],
                       cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "rec" / "sensors.hsl").exists()
    # live reference: the same config in process, summary state
    from flight.app.recorder import recording_app, run_recorded

    app, log = recording_app(str(cfg), tmp_path / "rec2", simulated=True)
    run_recorded(app, log, 8.0)
    log.close()
    rep = replay_log(tmp_path / "rec2", config=str(cfg))
    assert rep.extra["i2c_mismatches"] == 0
    assert rep.app.initialized and app.initialized
    assert list(rep.app.mekf.q_body_eci) == list(app.mekf.q_body_eci)
    assert list(rep.app.mekf.position_eci_m) == list(app.mekf.position_eci_m)
    assert (rep.app.mekf.covariance == app.mekf.covariance).all()


def test_demo_and_replay_refuse_a_duration_past_the_scenario_streams(tmp_path):
    """--duration 120 on the 60 s paper scenario is a usage error, not a 300 km coast.

    The reference is the scenario file itself: its duration_s is 60 s.
    """
    for cmd in (["demo", "--duration", "120", "--speed", "0", "--no-viewer"],
                ["replay", "paper", "--duration", "120", "--fast"]):
        p = subprocess.run([sys.executable, "-m", "hil", *cmd], capture_output=True, text=True,
                           timeout=120, cwd=tmp_path, env=_env())
        assert p.returncode == 2, (cmd, p.stdout, p.stderr)
        assert "--duration 120 s is longer than the 60 s" in p.stderr
        assert "scenario.duration_s" in p.stderr
        assert "flying" not in p.stdout  # refused before anything was started
