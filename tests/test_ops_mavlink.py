"""Standard MAVLink as QGroundControl and MAVProxy use it (issue 24, item 1).

The ground side is pymavlink's ``mavutil`` with its stock dialect (ardupilotmega,
which includes common.xml): no halfsat code decodes what it receives. It signs
with the uplink key, as a commanding QGroundControl would; the spacecraft runs
with ``telemetry.sign_downlink = false`` so the single-key tool can read the
telemetry (it accepts unsigned packets through ``allow_unsigned_callback``).
References: scipy's Rotation for the Euler angles, common.xml for the
AUTOPILOT_VERSION version encoding and the mission protocol.
"""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from scipy.spatial.transform import Rotation

from flight.link import signing
from flight.app.app import App, config_from_mapping
from flight.nav.mekf import MekfStatus
from flight.link.mavlink.modes import CUSTOM_MODES

ROOT = Path(__file__).resolve().parents[1]
EMULATED = ROOT / "deploy" / "vehicle-pi-emulated.toml"
ML = mavutil.mavlink


class Qgc:
    """A spacecraft App on udpout and a mavutil udpin ground, stepped together."""

    def __init__(self, tmp_path, rates=None):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                               source_component=190)
        port = self.conn.port.getsockname()[1]
        raw = tomllib.loads(EMULATED.read_text())
        raw["vehicle"]["state_dir"] = str(tmp_path)
        key_file = tmp_path / "mission.key"
        mission = os.urandom(32)
        signing.write_key(key_file, mission)
        raw["downlink"].update(enabled=True, url=f"udpout:127.0.0.1:{port}",
                               key_file=str(key_file), create_key=False)
        raw["telemetry"] = {"sign_downlink": False}
        if rates:
            raw["telemetry"]["rates_hz"] = rates
        self.app = App(config_from_mapping(raw, "<qgc>"), "<qgc>", simulated=True,
                       log=lambda m: None)
        # MAVLink 2 before signing: mavutil's switch at the first MAVLink 2 byte received
        # builds a new encoder without the signing setup (unless MAVLINK20 is already set in
        # the environment, as another test may have left it), and the commands go unsigned
        self.conn.auto_mavlink_version(b"\xfd")
        self.conn.setup_signing(signing.derive_key(mission, signing.UPLINK), sign_outgoing=True,
                                allow_unsigned_callback=lambda mav, msgid: True)
        self.seen: dict[str, list] = {}

    def step(self, frames=1):
        for _ in range(frames):
            self.app.exe.step()
            while True:
                m = self.conn.recv_match(blocking=False)
                if m is None:
                    break
                self.seen.setdefault(m.get_type(), []).append(m)

    def wait(self, cond, seconds=30.0):
        """Step up to ``seconds`` of simulated time until ``cond()`` holds."""
        for _ in range(int(seconds * 10)):
            self.step(10)
            r = cond()
            if r:
                return r
        raise AssertionError("condition not reached")

    def first(self, typ, pred=lambda m: True):
        return next((m for m in self.seen.get(typ, []) if pred(m)), None)

    def ack(self, command, send):
        """Send (after telemetry has taught mavutil the spacecraft's address) and wait."""
        self.wait(lambda: "HEARTBEAT" in self.seen)
        self.seen.pop("COMMAND_ACK", None)
        send()
        return self.wait(lambda: self.first("COMMAND_ACK", lambda a: a.command == command))

    def long(self, command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return self.ack(command, lambda: self.conn.mav.command_long_send(1, 1, command, 0, *p))

    def close(self):
        self.conn.close()
        self.app.ckpt_writer.close()


@pytest.fixture
def qgc(tmp_path):
    q = Qgc(tmp_path)
    yield q
    q.close()


def test_heartbeat_mode_name_and_attitude_reach_a_stock_mavutil(qgc, monkeypatch):
    """REQ-OPS-MAV: HEARTBEAT with a named custom mode, ATTITUDE and ATTITUDE_QUATERNION."""
    from ground import modes

    monkeypatch.setattr(mavutil, "AP_MAV_TYPE_MODE_MAP", dict(mavutil.AP_MAV_TYPE_MODE_MAP))
    modes.register()
    qgc.wait(lambda: qgc.app.initialized and "ATTITUDE" in qgc.seen
             and "ATTITUDE_QUATERNION" in qgc.seen)
    hb = qgc.seen["HEARTBEAT"][-1]
    assert hb.type == ML.MAV_TYPE_SPACECRAFT_ORBITER
    assert mavutil.mode_string_v10(hb) == "NOMINAL"
    assert qgc.conn.flightmode == "NOMINAL"  # what MAVProxy's prompt shows
    # the attitude the spacecraft sends, checked against its own filter through scipy
    qgc.wait(lambda: qgc.seen["ATTITUDE_QUATERNION"][-1].time_boot_ms > 4000)
    att, aq = qgc.seen["ATTITUDE"][-1], qgc.seen["ATTITUDE_QUATERNION"][-1]
    q = np.array([aq.q2, aq.q3, aq.q4, aq.q1])  # scipy: scalar last; body -> NED, active
    assert abs(np.linalg.norm(q) - 1.0) < 1e-6
    yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX")
    # the two messages are sent in different ticks of a static bench: same attitude
    np.testing.assert_allclose([att.roll, att.pitch, att.yaw], [roll, pitch, yaw], atol=2e-3)
    # the bench truth (deploy/vehicle-pi-emulated.toml: yaw 30, pitch 5, roll -3 deg)
    np.testing.assert_allclose(np.degrees([att.yaw, att.pitch, att.roll]), [30.0, 5.0, -3.0],
                               atol=2.0)


def test_mode_names_decode_in_a_process_without_halfsat_code(tmp_path):
    """`python -m ground modes --install` writes pymavlink's custom_mode_map.json: a plain
    mavutil (MAVProxy's) then names the mode; before it, the old `Mode(1)`."""
    env = dict(os.environ, HOME=str(tmp_path))
    hb = ML.MAVLink_heartbeat_message(ML.MAV_TYPE_SPACECRAFT_ORBITER, ML.MAV_AUTOPILOT_GENERIC,
                                      ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 4, 3)
    probe = ("import sys; from pymavlink import mavutil as u; m = u.mavlink;"
             f"print(u.mode_string_v10(m.MAVLink_heartbeat_message({hb.type}, {hb.autopilot},"
             f" {hb.base_mode}, 1, 4, 3)))")
    before = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                            text=True, check=True).stdout.strip()
    assert before == "Mode(1)"
    subprocess.run([sys.executable, "-m", "ground", "modes", "--install"], env=env,
                   check=True, capture_output=True, cwd=ROOT)
    path = tmp_path / ".pymavlink" / "custom_mode_map.json"
    assert json.loads(path.read_text())[str(ML.MAV_TYPE_SPACECRAFT_ORBITER)] == {
        str(k): v for k, v in CUSTOM_MODES.items()}
    after = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                           text=True, check=True).stdout.strip()
    assert after == "SAFE"


def test_set_message_interval_for_attitude_is_accepted_and_obeyed(qgc):
    """REQ-OPS-MAV: SET_MESSAGE_INTERVAL(ATTITUDE, 0.25 s) ACCEPTED (was DENIED), then 4 Hz."""
    ack = qgc.long(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, 250000)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    qgc.seen.pop("ATTITUDE", None)
    qgc.step(500)  # 5 s
    n = len(qgc.seen.get("ATTITUDE", []))
    assert 18 <= n <= 22
    ack = qgc.long(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 2000000)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    # a rate that would saturate the 9600 bit/s radio is refused
    ack = qgc.long(ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, 20000)
    assert ack.result == ML.MAV_RESULT_DENIED


def test_autopilot_version_on_request(qgc):
    """REQ-OPS-MAV: REQUEST_MESSAGE(AUTOPILOT_VERSION) and the deprecated capabilities request."""
    ack = qgc.long(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    av = qgc.wait(lambda: qgc.first("AUTOPILOT_VERSION"))
    assert av.capabilities & ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    # common.xml: major in bits 24..31, minor 16..23, patch 8..15 (setup.cfg: 0.1.0)
    version = next(ln.split("=")[1].strip() for ln in (ROOT / "setup.cfg").read_text().splitlines()
                   if ln.startswith("version"))
    assert [(av.flight_sw_version >> s) & 0xFF for s in (24, 16, 8)] == \
        [int(x) for x in version.split(".")]
    qgc.seen.pop("AUTOPILOT_VERSION")
    ack = qgc.long(ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    qgc.wait(lambda: qgc.first("AUTOPILOT_VERSION"))


def test_home_and_mission_requests_get_documented_answers(qgc):
    """REQ-OPS-MAV: GET_HOME_POSITION DENIED (no home in orbit, not UNSUPPORTED); the mission
    list is empty (MISSION_COUNT 0), an upload is DENIED, a clear is ACCEPTED."""
    ack = qgc.long(ML.MAV_CMD_GET_HOME_POSITION)
    assert ack.result == ML.MAV_RESULT_DENIED
    ack = qgc.long(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == ML.MAV_RESULT_DENIED
    qgc.conn.waypoint_request_list_send()
    mc = qgc.wait(lambda: qgc.first("MISSION_COUNT"))
    assert mc.count == 0 and mc.target_system == 255
    qgc.conn.mav.mission_count_send(1, 1, 3, 0)
    ma = qgc.wait(lambda: qgc.first("MISSION_ACK"))
    assert ma.type == ML.MAV_MISSION_DENIED
    qgc.seen.pop("MISSION_ACK")
    qgc.conn.waypoint_clear_all_send()
    ma = qgc.wait(lambda: qgc.first("MISSION_ACK"))
    assert ma.type == ML.MAV_MISSION_ACCEPTED


def test_every_cli_and_viewer_command_is_implemented(qgc):
    """REQ-OPS-MAV: each command the ground CLI and viewer offer is ACCEPTED or refused as
    documented, never UNSUPPORTED; reset_filter restarts the filter, reboot stops the
    executive through its normal path."""
    from ground.commands import COMMANDS, encode_command

    html = (ROOT / "ground" / "viewer" / "index.html").read_text()
    offered = {n for n in COMMANDS if f"<option>{n}</option>" in html}
    assert offered == set(COMMANDS)
    args = {"set_message_interval": ["ATTITUDE", "1"], "request_backlog": ["0", "10"]}
    qgc.wait(lambda: qgc.app.initialized)
    order = [n for n in COMMANDS if n != "reboot"] + ["reboot"]
    for name in order:
        msg = encode_command(name, args.get(name, []), target=1)
        ack = qgc.ack(msg.command, lambda m=msg: qgc.conn.mav.send(m))
        assert ack.result == ML.MAV_RESULT_ACCEPTED, name
        if name == "reset_filter":
            mk = qgc.app.mekf
            assert qgc.app.counters["ground_resets"] == 1
            assert mk.status & MekfStatus.REINIT_PENDING  # restarts from the next fix
            n0 = mk.counters["reinitializations"]
            qgc.wait(lambda mk=mk, n0=n0: mk.counters["reinitializations"] == n0 + 1
                     and qgc.app.filter_healthy())
        if name == "reboot":
            assert qgc.app.reboot_requested and qgc.app.exe.stop_requested


def test_reboot_exits_75_and_the_unit_restarts_on_it():
    """The reboot exit status is the one deploy/halfsat.service restarts on."""
    from flight.app.app import REBOOT_EXIT_STATUS

    unit = (ROOT / "deploy" / "halfsat.service").read_text().splitlines()
    assert f"RestartForceExitStatus={REBOOT_EXIT_STATUS}" in unit


def test_reset_filter_before_initialisation_is_temporarily_rejected(qgc):
    assert not qgc.app.initialized
    assert qgc.app._cmd_reset_filter(None) == ML.MAV_RESULT_TEMPORARILY_REJECTED


def test_ground_view_names_the_mode():
    """The station's view (and the viewer's executive table) shows SAFE, not 1."""
    from ground.view_state import ViewState

    vs = ViewState()
    vs.update(ML.MAVLink_heartbeat_message(ML.MAV_TYPE_SPACECRAFT_ORBITER, ML.MAV_AUTOPILOT_GENERIC,
                                           ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 4, 3), 0.0)
    assert vs.d["health"]["mode_name"] == "SAFE"
    js = (ROOT / "ground" / "viewer" / "app.js").read_text()
    assert '["mode", h.mode_name' in js
