"""Web viewer in a real headless browser (Debian chromium + chromedriver, via selenium).

Live: the page loads, values update, an alarm shows, a signed command and a
parameter change go through the page. Replay: a recorded tlog seeks to the
requested time. Screenshots go to ``artifacts/`` (gitignored).
"""

import json
import re
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

import pytest

from flight.link import telemetry
from flight.link.mavlink import halfsat as mav
from flight.link.store_forward import RecordStore
from flight.link.telemetry_link import UdpLink
from ground.replay import Replay
from ground.station import Station
from ground.tlog import read_tlog
from ground.viewer.server import ViewerServer
from tests.telemetry_fixtures import filled_snapshot

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium (PyPI) not installed")
pytest.importorskip("plotly", reason="plotly (PyPI; ships plotly.js for the viewer) not installed")
if not (CHROMIUM and CHROMEDRIVER):
    pytest.skip("Debian chromium and chromium-driver are not installed "
                "(apt-get install -y chromium chromium-driver)", allow_module_level=True)

from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
KEY = bytes(range(7, 39))
PATIENCE_S = 300.0
"""Bound of every wait here (page load, conditions, command ACKs): waits end on their
condition; this only ends a hung test. At load ~13 loading the page (plotly.js) alone
took over the old 30 s page-load bound."""


@pytest.fixture
def browser():
    profile = tempfile.mkdtemp(prefix="halfsat-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                 f"--user-data-dir={profile}", "--window-size=1500,1400"):
        opts.add_argument(flag)
    drv = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    # selenium's own HTTP wait on chromedriver (120 s): one command took longer at load ~20
    drv.command_executor.client_config.timeout = PATIENCE_S
    drv.set_page_load_timeout(PATIENCE_S)
    drv.set_script_timeout(PATIENCE_S)
    try:
        yield drv
    finally:
        drv.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Flight(threading.Thread):
    """Spacecraft telemetry ticking in real time at 10 Hz over UDP loopback."""

    def __init__(self, tmp, port):
        super().__init__(daemon=True)
        cfg = telemetry.validate_config({"telemetry": {"link_bit_s": 115200.0, "rates_hz": {
            "halfsat_nav_state": 2.0, "attitude_quaternion_cov": 5.0,
            "halfsat_imu_errors": 1.0, "halfsat_aiding_errors": 1.0,
            "halfsat_exec_stats": 1.0}}})
        self.t = telemetry.Telemetry(cfg, UdpLink("127.0.0.1", port), RecordStore(tmp / "rec"),
                                     KEY, tmp / "fstate")
        self.resets = 0

        def reset(m):
            self.resets += 1
            return mav.MAV_RESULT_ACCEPTED

        self.t.register_command(mav.MAV_CMD_HALFSAT_RESET_FILTER, reset)
        self.snap = filled_snapshot()
        self.stop = threading.Event()
        self.inject: list = []   # messages the flight thread downlinks (signed) on its next tick
        self.on_tick = None      # f(snapshot, t_s): move the spacecraft before each tick

    def run(self):
        t0 = time.monotonic()
        while not self.stop.is_set():   # every test sets stop; a time cap ended slow runs
            now = time.monotonic() - t0
            self.snap.t_s = 100.0 + now
            while self.inject:
                self.t._send(self.inject.pop(0))
            if self.on_tick is not None:
                self.on_tick(self.snap, now)
            self.t.tick(self.snap, now)
            time.sleep(0.1)


def _text(drv, elem_id):
    return drv.find_element(By.ID, elem_id).text


def test_viewer_live_alarm_command_and_replay_seek(tmp_path, browser):
    ARTIFACTS.mkdir(exist_ok=True)
    port = _port()
    tlog = tmp_path / "live.tlog"
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, tlog=tlog, state_dir=tmp_path / "g").start()
    fl = Flight(tmp_path, port)
    fl.start()
    viewer = ViewerServer(st.state, station=st, port=0, ack_timeout_s=PATIENCE_S).start()
    wait = WebDriverWait(browser, PATIENCE_S, poll_frequency=0.1)
    try:
        browser.get(f"http://127.0.0.1:{viewer.port}/")
        assert "halfsat" in browser.title
        wait.until(lambda d: _text(d, "v_t") not in ("", "-"))
        t_first = float(_text(browser, "v_t"))
        wait.until(lambda d: float(_text(d, "v_t")) > t_first + 0.5)   # live values update
        wait.until(lambda d: d.execute_script(
            "return document.getElementById('p_quat').data[0].x.length") > 3)
        assert browser.execute_script("return typeof Plotly") == "object"
        assert not browser.find_elements(By.CSS_SELECTOR, "#alarms .alarm[data-name=cpu]")
        fl.snap.cpu_load = 0.97                                          # over the 0.8 limit
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#alarms .alarm[data-name=cpu]"))
        assert "CPU load 97%" in _text(browser, "alarms")
        # a signed command and a parameter change through the page
        browser.find_element(By.ID, "cmd_send").click()                 # reset_filter
        wait.until(lambda d: '"result":0' in _text(d, "cmd_result"))
        assert fl.resets == 1
        browser.find_element(By.ID, "param_name").send_keys("TLM_NAV_HZ")
        browser.find_element(By.ID, "param_value").send_keys("4")
        browser.find_element(By.ID, "param_set").click()
        wait.until(lambda d: '"value":4' in _text(d, "param_result"))
        assert fl.t.rates_hz["halfsat_nav_state"] == 4.0
        wait.until(lambda d: "TLM_NAV_HZ" in _text(d, "t_params"))   # echo drawn: screenshot
        browser.save_screenshot(str(ARTIFACTS / "viewer_live.png"))
    finally:
        fl.stop.set()
        fl.join(5)
        viewer.stop()
        st.stop()

    # ---- replay of the tlog just recorded, with seek
    rp = Replay(tlog).start()
    viewer = ViewerServer(rp.state, replay=rp, port=0).start()
    try:
        browser.get(f"http://127.0.0.1:{viewer.port}/")
        wait.until(lambda d: d.find_element(By.ID, "replaybar").is_displayed())
        browser.find_element(By.ID, "play").click()                       # pause
        wait.until(lambda _: not rp.playing)
        target = rp.t0 + 0.5 * (rp.t1 - rp.t0)
        browser.execute_script(
            "const s = document.getElementById('seek'); s.value = arguments[0];"
            "s.dispatchEvent(new Event('change'));", target)
        wait.until(lambda _: abs(rp.pos - target) < 0.05)
        # expected flight time: the last timestamped packet logged at or before the position
        # sought (the range input snaps the value to its 0.1 s step, so the replay stands up
        # to 0.05 s from the target: a packet logged in between made the old reference, taken
        # at the target, wrong by one packet, and the wait below time out now and then)
        from flight.link.mavlink import halfsat as dialect
        dec = dialect.MAVLink(None)
        expect = None
        pos = rp.pos
        for t_rx, buf in read_tlog(tlog):
            if t_rx > pos:
                break
            m = dec.decode(bytearray(buf))
            if hasattr(m, "time_usec") and m.get_type() != "GPS_RAW_INT":
                expect = m.time_usec * 1e-6
        wait.until(lambda d: abs(float(_text(d, "v_t")) - expect) < 0.06)
        # the plots were rebuilt from the server's history up to the seek point
        xs = browser.execute_script("return document.getElementById('p_quat').data[0].x")
        assert len(xs) > 10 and abs(xs[-1] - expect) < 0.06
        assert "[replay]" in _text(browser, "mode")
        browser.save_screenshot(str(ARTIFACTS / "viewer_replay.png"))
    finally:
        viewer.stop()
        rp.stop()


# ----------------------------------------------------------------------------------------
# Issue 24: the operator panels (ground track, event history, alarm acknowledge, command log)

def _click(drv, css):
    """Click the element ``css`` selects; False while it is missing or being redrawn."""
    from selenium.common.exceptions import StaleElementReferenceException

    try:
        els = drv.find_elements(By.CSS_SELECTOR, css)
        if not els:
            return False
        els[0].click()
        return True
    except StaleElementReferenceException:
        return False


class _Said:
    """A WebDriverWait whose timeout names the waiting line (a failure says which wait)."""

    def __init__(self, wait):
        self.wait = wait

    def until(self, cond):
        import inspect

        line = inspect.stack()[1].lineno
        return self.wait.until(cond, message=f"condition of test line {line} never held")


def _track(drv):
    return drv.execute_script("const d = document.getElementById('p_track').data;"
                              "return [d[0].x, d[0].y, d[1].x, d[1].y];")


def test_viewer_operator_panels(tmp_path, browser):
    """Ground track on the offline lat/lon grid (across the antimeridian), the event history
    beyond the last five with severity and text filters (hostile markup shown as text), an
    alarm that stays until acknowledged (the acknowledgement logged), and the command log
    with each command's decoded ACK."""
    import math

    ARTIFACTS.mkdir(exist_ok=True)
    port = _port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    fl = Flight(tmp_path, port)
    sent_lon = []                      # the sub-satellite longitudes the spacecraft flew

    def fly(snap, now):
        lon = (178.0 + 1.5 * now + 180.0) % 360.0 - 180.0    # crosses 180 E after ~1.3 s
        snap.lat_rad, snap.lon_rad = math.radians(20.0), math.radians(lon)
        sent_lon.append(lon)

    fl.on_tick = fly
    fl.start()
    viewer = ViewerServer(st.state, station=st, port=0, ack_timeout_s=PATIENCE_S).start()
    wait = _Said(WebDriverWait(browser, PATIENCE_S, poll_frequency=0.1))
    script = '<img src=x onerror="window.__pwned=1">'
    try:
        browser.get(f"http://127.0.0.1:{viewer.port}/")
        # ---- ground track: points where the spacecraft was, the line broken at 180 deg
        wait.until(lambda d: sum(x is not None and x < 0 for x in _track(d)[0]) >= 3)
        xs, ys, now_x, now_y = _track(browser)
        pts = [(x, y) for x, y in zip(xs, ys, strict=True) if x is not None]
        assert len(pts) >= 6 and all(y == pytest.approx(20.0, abs=1e-6) for _, y in pts)
        for x, _ in pts:           # each drawn point is a longitude flown (1e-7 deg in NAV_STATE)
            assert min(abs(x - lon) for lon in list(sent_lon)) < 2e-7
        assert any(x > 170 for x, _ in pts) and any(x < -170 for x, _ in pts)
        for a, b in zip(xs, xs[1:], strict=False):              # no segment across the map
            assert a is None or b is None or abs(a - b) < 180
        assert None in xs and len(now_x) == 1 and now_y == [pytest.approx(20.0, abs=1e-6)]
        # ---- event history: 12 events (the old panel kept 5), filters, markup as text
        texts = [f"checkpoint {k} saved" for k in range(12)]
        fl.inject += [mav.MAVLink_statustext_message(6, t.encode()) for t in texts]
        fl.inject += [mav.MAVLink_statustext_message(2, b"valve A stuck open"),
                      mav.MAVLink_statustext_message(4, script.encode())]
        wait.until(lambda d: script in _text(d, "events"))
        shown = _text(browser, "events")
        assert all(t in shown for t in texts) and "valve A stuck open" in shown
        assert browser.execute_script("return window.__pwned") is None
        assert not browser.find_elements(By.CSS_SELECTOR, "#events img")
        browser.find_element(By.CSS_SELECTOR, "#ev_sev option[value='3']").click()  # error+
        wait.until(lambda d: "checkpoint" not in _text(d, "events"))
        rows = browser.find_elements(By.CSS_SELECTOR, "#events div")
        assert [r.get_attribute("data-severity") for r in rows] == ["2"]
        assert "critical" in rows[0].text and "valve A stuck open" in rows[0].text
        browser.find_element(By.CSS_SELECTOR, "#ev_sev option[value='7']").click()
        browser.find_element(By.ID, "ev_text").send_keys("checkpoint 1")
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#events div")) == 3)
        assert sorted(r.text.split("  ")[-1] for r in browser.find_elements(
            By.CSS_SELECTOR, "#events div")) == ["checkpoint 1 saved", "checkpoint 10 saved",
                                                 "checkpoint 11 saved"]
        browser.find_element(By.ID, "ev_text").clear()
        browser.execute_script("document.getElementById('ev_text').dispatchEvent(new Event('input'))")
        # ---- alarm: raised, cleared unseen, still shown until acknowledged
        fl.snap.cpu_load = 0.97
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#alarms .alarm[data-key=cpu]"))
        fl.snap.cpu_load = 0.2
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#alarms .alarm.cleared[data-key=cpu]"))
        assert "CPU load 97%" in _text(browser, "alarms") and "(cleared)" in _text(browser, "alarms")
        wait.until(lambda d: _click(d, "#alarms button[data-ack=cpu]"))
        wait.until(lambda d: not d.find_elements(By.CSS_SELECTOR, "#alarms [data-key=cpu]"))
        wait.until(lambda d: "alarm acknowledged (cleared, by viewer): CPU load 97%"
                   in _text(d, "events"))
        assert [(e["key"], e["state"]) for e in st.state.acks_log] == [("cpu", "cleared")]
        # acknowledged while active: stays (marked) until the condition ends
        fl.snap.cpu_load = 0.95
        wait.until(lambda d: _click(d, "#alarms button[data-ack=cpu]"))
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#alarms .alarm.acked[data-key=cpu]"))
        assert "(acknowledged)" in _text(browser, "alarms")
        fl.snap.cpu_load = 0.2
        wait.until(lambda d: not d.find_elements(By.CSS_SELECTOR, "#alarms [data-key=cpu]"))
        assert [e["state"] for e in st.state.acks_log] == ["cleared", "active"]
        # ---- command log: each command with its decoded ACK, the parameter echo
        browser.find_element(By.ID, "cmd_send").click()                 # reset_filter
        wait.until(lambda d: '"result":0' in _text(d, "cmd_result"))
        browser.find_element(By.CSS_SELECTOR, "#cmd option:nth-child(2)").click()  # save_checkpoint
        browser.find_element(By.ID, "cmd_send").click()
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#t_cmdlog tr:not([data-result=pending])")) == 2)
        browser.find_element(By.ID, "param_name").send_keys("TLM_NAV_HZ")
        browser.find_element(By.ID, "param_value").send_keys("4")
        browser.find_element(By.ID, "param_set").click()
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#t_cmdlog tr:not([data-result=pending])")) == 3)
        rows = [r.text for r in browser.find_elements(By.CSS_SELECTOR, "#t_cmdlog tr")]
        assert fl.resets == 1
        # newest first; results as the flight's ACKs gave them (its handler table decides)
        unsupported = mav.enums["MAV_RESULT"][mav.MAV_RESULT_UNSUPPORTED].name.removeprefix("MAV_RESULT_")
        assert "param_set TLM_NAV_HZ 4" in rows[0] and "value 4" in rows[0]
        assert "save_checkpoint" in rows[1] and unsupported in rows[1]
        assert "reset_filter" in rows[2] and "ACCEPTED" in rows[2]
        assert all(re.match(r"20\d\d-\d\d-\d\d \d\d:\d\d:\d\d ", r) for r in rows)   # UTC
        browser.save_screenshot(str(ARTIFACTS / "viewer_operator_panels.png"))
    finally:
        fl.stop.set()
        fl.join(5)
        viewer.stop()
        st.stop()


# ----------------------------------------------------------------------------------------
# Issue 17: the viewer under attack (script in telemetry text, cross-origin requests,
# DNS rebinding), reproduced in the real browser where a browser is what matters.

ATTACK_PAGE = """<!DOCTYPE html><html><head><title>attacker</title></head><body><script>
const target = "http://127.0.0.1:%d/api/command";
const body = JSON.stringify({name: "reset_filter", args: []});
// a "simple" request: no preflight, the classic CSRF
fetch(target, {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"}, body})
  .catch(() => null)
  // with a guessed token and JSON: the browser must preflight, and the viewer never says yes
  .then(() => fetch(target, {method: "POST", headers: {"Content-Type": "application/json",
                                                       "X-Halfsat-Token": "guess"}, body}))
  .catch(() => null)
  .finally(() => { document.title = "done"; });
</script></body></html>"""


def _attacker_site(viewer_port):
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    page = (ATTACK_PAGE % viewer_port).encode()

    class H(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

    srv = ThreadingHTTPServer(("127.0.0.1", 0), H)
    threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True).start()
    return srv


def test_viewer_shows_hostile_text_as_text_and_refuses_cross_origin_posts(tmp_path, browser):
    """Three STATUSTEXT packets with a script made the old viewer send 40 signed REBOOTs;
    a parameter id went into innerHTML; any web page could POST /api/command. Here: markup in
    an (authentic) event and parameter id shows as text and runs nothing; a cross-origin
    page's POSTs, with and without a guessed token, command nothing."""
    from tests.test_ground import Forger

    port = _port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    fl = Flight(tmp_path, port)
    fl.start()
    viewer = ViewerServer(st.state, station=st, port=0, ack_timeout_s=PATIENCE_S).start()
    attacker = _attacker_site(viewer.port)
    wait = WebDriverWait(browser, PATIENCE_S, poll_frequency=0.1)
    script = '<img src=x onerror="window.__pwned=1">'
    pid = "<b id=pwnd>x</b>"                          # 16 characters: a full param_id
    try:
        browser.get(f"http://127.0.0.1:{viewer.port}/")
        wait.until(lambda d: _text(d, "v_t") not in ("", "-"))
        # the unsigned path the attack used: never shown at all
        Forger(port).send(mav.MAVLink_statustext_message(6, b"forged <b id=forged>x</b>"))
        fl.inject += [mav.MAVLink_statustext_message(4, script.encode()),
                      mav.MAVLink_param_value_message(pid.encode(), 1.0,
                                                      mav.MAV_PARAM_TYPE_REAL32, 1, 0)]
        # until both arrived: shown as text, or (the old viewer) parsed as markup
        wait.until(lambda d: (script in _text(d, "events") and pid in _text(d, "t_params"))
                   or d.find_elements(By.CSS_SELECTOR, "#events img, #pwnd"))
        assert browser.execute_script("return window.__pwned") is None
        assert script in _text(browser, "events") and pid in _text(browser, "t_params")
        assert not browser.find_elements(By.CSS_SELECTOR, "#events img, #pwnd, #forged")
        assert "forged" not in _text(browser, "events")
        browser.save_screenshot(str(ARTIFACTS / "viewer_hostile_text.png"))
        # another origin (a page the operator happens to open) tries to command
        refused = viewer.refused
        browser.get(f"http://127.0.0.1:{attacker.server_address[1]}/")
        wait.until(lambda d: d.title == "done")
        assert fl.resets == 0 and fl.t.verifier.accepted == 0
        assert viewer.refused > refused
    finally:
        attacker.shutdown()
        attacker.server_close()
        fl.stop.set()
        fl.join(5)
        viewer.stop()
        st.stop()


def _request(port, method, path, headers=None, body=None):
    import http.client

    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.putrequest(method, path, skip_host=True)
    for k, v in (headers or {}).items():
        c.putheader(k, v)
    data = json.dumps(body).encode() if body is not None else b""
    c.putheader("Content-Length", str(len(data)))
    c.endheaders(data)
    r = c.getresponse()
    out = r.status, dict(r.getheaders()), r.read()
    c.close()
    return out


def test_viewer_token_origin_host_and_csp(tmp_path):
    """Outside the browser: the token is needed and sufficient only with the right Host and
    Origin; a rebinding Host is refused even for reads; every response carries the CSP."""
    port = _port()
    st = Station(f"udpin:127.0.0.1:{port}", key=KEY, state_dir=tmp_path / "g").start()
    fl = Flight(tmp_path, port)
    fl.start()
    viewer = ViewerServer(st.state, station=st, port=0, ack_timeout_s=PATIENCE_S).start()
    vp = viewer.port
    host = {"Host": f"127.0.0.1:{vp}"}
    try:
        code, hdr, page = _request(vp, "GET", "/", host)
        assert code == 200 and "script-src 'self'" in hdr["Content-Security-Policy"]
        token = re.search(rb'name="halfsat-token" content="([^"]+)"', page).group(1).decode()
        assert len(token) >= 40 and token == viewer.token
        assert ViewerServer(st.state, station=st, port=0).token != token   # per session
        js = {"Content-Type": "application/json"}
        ok = dict(host, **js, **{"X-Halfsat-Token": token})
        cmd = {"name": "reset_filter", "args": []}
        # DNS rebinding: the attacker's name for 127.0.0.1, even for reads, even with a token
        for method, path in (("GET", "/"), ("GET", "/state"), ("POST", "/api/command")):
            code, _, _ = _request(vp, method, path, dict(ok, Host=f"evil.example:{vp}"), cmd)
            assert code == 421
        assert _request(vp, "POST", "/api/command", dict(host, **js), cmd)[0] == 403
        # another origin's EventSource or fetch: unreadable anyway, and refused (each held
        # stream costs the station a thread)
        for path in ("/events", "/state", "/history"):
            assert _request(vp, "GET", path, dict(host, Origin="http://evil.example"))[0] == 403
            assert _request(vp, "GET", path, dict(host, **{"Sec-Fetch-Site": "cross-site"}))[0] == 403
        assert _request(vp, "GET", "/state", host)[0] == 200
        assert _request(vp, "POST", "/api/command", dict(ok, **{"X-Halfsat-Token": token[:-1] + "A"
                                                            if token[-1] != "A" else "B"}), cmd)[0] == 403
        assert _request(vp, "POST", "/api/command", dict(ok, Origin="http://evil.example"), cmd)[0] == 403
        assert _request(vp, "POST", "/api/command", dict(ok, **{"Content-Type": "text/plain"}), cmd)[0] == 403
        assert fl.resets == 0
        assert wait_until(lambda: st.state.last_rx is not None)
        code, _, out = _request(vp, "POST", "/api/command",
                                dict(ok, Origin=f"http://127.0.0.1:{vp}"), cmd)
        assert code == 200 and json.loads(out)["result"] == mav.MAV_RESULT_ACCEPTED
        assert fl.resets == 1
    finally:
        fl.stop.set()
        fl.join(5)
        viewer.stop()
        st.stop()
    # loopback unless told: the default bind is 127.0.0.1
    v = ViewerServer(st.state, port=0)
    try:
        assert v.httpd.server_address[0] == "127.0.0.1"
    finally:
        v.httpd.server_close()


def wait_until(pred, timeout=PATIENCE_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        time.sleep(0.02)
    return pred()
