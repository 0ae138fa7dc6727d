"""HTTP server of the viewer: static page, plotly.js, SSE telemetry, JSON API.

The viewer can command the spacecraft, so (threat model in docs/telemetry_ground.md):

* it binds 127.0.0.1 unless told otherwise (``host``);
* every request must name this server in ``Host`` (loopback names or the bound
  address, with the port): a DNS-rebinding page that reaches it under its own
  name is refused (421);
* data endpoints (``/state``, ``/history``, ``/events``) refuse requests from another
  origin (``Origin``, ``Sec-Fetch-Site``): unreadable to it anyway, but each held
  stream costs a thread;
* every POST (all are state-changing) needs the per-session token the page
  carries (``X-Halfsat-Token`` header; 32 random bytes from :mod:`secrets`, in
  a ``<meta>`` of the page, which another origin cannot read), a JSON
  Content-Type and, when the browser sends one, an ``Origin`` equal to this
  server's own; anything else is 403. No CORS headers are ever sent;
* a Content-Security-Policy allows scripts from this origin only (no inline
  script, no eval), and the page inserts all telemetry text as text.

Endpoints:

* ``GET /`` page, ``GET /app.js``, ``GET /plotly.min.js`` (from the plotly package)
* ``GET /state`` one ViewState JSON, ``GET /history`` the plot history
* ``GET /events`` - Server-Sent Events, one ViewState JSON every ``period_s``
* ``POST /api/command`` ``{"name": ..., "args": [...]}`` -> ``{"result": MAV_RESULT}``
* ``POST /api/param`` ``{"name": ..., "value": ...}`` -> ``{"value": echoed}``
* ``POST /api/params/refresh``, ``POST /api/backlog``
* ``POST /api/replay`` ``{"action": "seek"|"speed"|"play"|"pause", "value": ...}``
* ``POST /api/alarm/ack`` ``{"key": ...}`` -> the alarm's entry (live and replay):
  logged as a ground event and on stderr (:meth:`ground.view_state.ViewState.acknowledge`)
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import secrets
import socket
import sys
import threading
import time
from functools import lru_cache
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

__all__ = ["ViewerServer"]

_HERE = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def _plotly_js() -> bytes:
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:  # viewer still serves data; the page says why plots are missing
        return b"console.error('plotly Python package not installed: pip install plotly');"
    return get_plotlyjs().encode("utf-8")


CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; connect-src 'self'; worker-src blob:; "
       "frame-ancestors 'none'; base-uri 'none'; form-action 'none'")
"""Content-Security-Policy of every response (inline styles only: plotly sets them)."""
MAX_BODY = 65536
TOKEN_META = b'<meta name="halfsat-token" content="{token}">'


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _own_names() -> set[str]:
    """This machine's host name, FQDN and their IPv4 addresses (for a wildcard bind)."""
    out = set()
    for name in {socket.gethostname(), socket.getfqdn()}:
        out.add(name.lower())
        try:
            out.update(socket.gethostbyname_ex(name)[2])
        except OSError:
            pass
    return out


class ViewerServer:
    """Serve the viewer for a live :class:`Station` or a :class:`Replay` (exactly one).

    ``host``: the address to bind, 127.0.0.1 by default. ``token``: the session
    token (default: fresh from :func:`secrets.token_urlsafe`). ``ack_timeout_s``: how long
    a command or parameter request waits for its COMMAND_ACK / PARAM_VALUE.
    """

    def __init__(self, state, station=None, replay=None, port: int = 8765,
                 period_s: float = 0.2, max_stream_s: float = 24 * 3600.0,
                 host: str = "127.0.0.1", token: str | None = None, ack_timeout_s: float = 3.0):
        self.state, self.station, self.replay = state, station, replay
        self.period_s, self.max_stream_s = period_s, max_stream_s
        self.token = token or secrets.token_urlsafe(32)
        self.ack_timeout_s = ack_timeout_s
        self._stop = threading.Event()
        self.refused = 0
        viewer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):  # quiet: the station prints its own status
                pass

            def _headers(self):
                self.send_header("Cache-Control", "no-store")
                self.send_header("Content-Security-Policy", CSP)
                self.send_header("X-Content-Type-Options", "nosniff")
                self.send_header("X-Frame-Options", "DENY")
                self.send_header("Referrer-Policy", "no-referrer")

            def _send(self, code, body: bytes, ctype: str):
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self._headers()
                self.end_headers()
                self.wfile.write(body)

            def _refuse(self, code: int, why: str) -> None:
                viewer.refused += 1
                self.close_connection = True
                self._send(code, json.dumps({"error": why}).encode(), "application/json")

            def _host_ok(self) -> bool:
                if viewer.host_allowed(self.headers.get("Host")):
                    return True
                self._refuse(421, "unexpected Host header")
                return False

            def do_GET(self):
                if not self._host_ok():
                    return
                if self.path in ("/", "/index.html"):
                    page = (_HERE / "index.html").read_bytes().replace(
                        b"<!--TOKEN-->", TOKEN_META.replace(b"{token}", viewer.token.encode()))
                    self._send(200, page, "text/html; charset=utf-8")
                elif self.path == "/app.js":
                    self._send(200, (_HERE / "app.js").read_bytes(), "text/javascript")
                elif self.path == "/plotly.min.js":
                    self._send(200, _plotly_js(), "text/javascript")
                elif self.path in ("/state", "/history", "/events") and viewer.cross_site(self.headers):
                    self._refuse(403, "cross-origin read")  # not readable, but each costs a thread
                elif self.path == "/state":
                    self._send(200, viewer.snapshot().encode(), "application/json")
                elif self.path == "/history":
                    self._send(200, viewer.state.history().encode(), "application/json")
                elif self.path == "/events":
                    self._stream()
                else:
                    self._send(404, b"not found", "text/plain")

            def _stream(self):
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self._headers()
                self.end_headers()
                end = time.monotonic() + viewer.max_stream_s
                try:
                    while not viewer._stop.is_set() and time.monotonic() < end:
                        self.wfile.write(b"data: " + viewer.snapshot().encode() + b"\n\n")
                        self.wfile.flush()
                        viewer._stop.wait(viewer.period_s)
                except (BrokenPipeError, ConnectionResetError):
                    return

            def do_POST(self):
                if not self._host_ok():
                    return
                why = viewer.post_refusal(self.headers)
                if why:
                    self._refuse(403, why)
                    return
                try:
                    n = int(self.headers.get("Content-Length") or 0)
                except ValueError:
                    n = -1
                if not 0 <= n <= MAX_BODY:
                    self._refuse(413, "body too large")
                    return
                try:
                    body = json.loads(self.rfile.read(n) or b"{}")
                    if not isinstance(body, dict):
                        raise ValueError("expected a JSON object")
                    out = viewer.api(self.path, body)
                    self._send(200, json.dumps(out).encode(), "application/json")
                except (ValueError, RuntimeError, KeyError, TypeError) as exc:
                    self._send(400, json.dumps({"error": str(exc)}).encode(), "application/json")

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.host = host
        self.port = self.httpd.server_address[1]
        names = {"127.0.0.1", "localhost", "[::1]"} if _is_loopback(host) else set()
        if host in ("0.0.0.0", "::"):  # every address: this machine's own names only
            names |= {"127.0.0.1", "localhost", "[::1]"} | _own_names()
        else:
            names.add(f"[{host}]" if ":" in host else host)
        self._hosts = {f"{h}:{self.port}" for h in names}
        self._origins = {f"http://{h}" for h in self._hosts}
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        h = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{h}:{self.port}/"

    def allow_host(self, name: str) -> None:
        """Also accept ``name`` (a DNS name or address of this machine) in Host and Origin."""
        self._hosts.add(f"{name}:{self.port}")
        self._origins.add(f"http://{name}:{self.port}")

    def host_allowed(self, host: str | None) -> bool:
        return host is not None and host.lower() in self._hosts

    def cross_site(self, headers) -> bool:
        """The request comes from another origin (its Origin or Sec-Fetch-Site says so)."""
        origin = headers.get("Origin")
        return ((origin is not None and origin.lower() not in self._origins)
                or headers.get("Sec-Fetch-Site") not in (None, "same-origin", "none"))

    def post_refusal(self, headers) -> str | None:
        """Why a state-changing request is refused (None: allowed)."""
        if self.cross_site(headers):
            return "cross-origin request"
        token = headers.get("X-Halfsat-Token") or ""
        if not hmac.compare_digest(token.encode(), self.token.encode()):
            return "missing or wrong session token"
        if (headers.get("Content-Type") or "").split(";")[0].strip() != "application/json":
            return "Content-Type must be application/json"
        return None

    def snapshot(self) -> str:
        if self.replay is not None:
            return self.state.snapshot(now=self.replay.pos, extra=self.replay.info())
        return self.state.snapshot(extra={"replay": None})

    def api(self, path: str, body: dict) -> dict:
        st, rp = self.station, self.replay
        if path == "/api/alarm/ack":
            now = rp.pos if rp is not None else None
            e = self.state.acknowledge(str(body["key"]), now=now)
            print(f"ground: alarm acknowledged: {e['key']}: {e['text']}", file=sys.stderr,
                  flush=True)
            return e
        if path == "/api/replay":
            if rp is None:
                raise ValueError("not in replay mode")
            action = body.get("action")
            if action == "seek":
                rp.seek(float(body["value"]))
            elif action == "speed":
                rp.set_speed(float(body["value"]))
            elif action in ("play", "pause"):
                rp.playing = action == "play"
            else:
                raise ValueError(f"unknown replay action {action!r}")
            return rp.info()
        if st is None:
            raise ValueError("commanding needs a live station (not a replay)")
        if path == "/api/command":
            ack = st.command(str(body["name"]), [str(a) for a in body.get("args", [])],
                             timeout=self.ack_timeout_s)
            return {"result": None if ack is None else ack.result,
                    "result_param2": None if ack is None else ack.result_param2}
        if path == "/api/param":
            pv = st.set_param(str(body["name"]), float(body["value"]), timeout=self.ack_timeout_s)
            return {"value": None if pv is None else pv.param_value}
        if path == "/api/params/refresh":
            st.request_params()
            return {"ok": True}
        if path == "/api/backlog":
            return {"ranges": st.request_backlog()}
        raise ValueError(f"unknown endpoint {path}")

    def start(self) -> ViewerServer:
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
