"""The ground station's transports: a UDP socket or a pymavlink serial connection.

:func:`check_connect` checks a ``--connect`` URL without opening it (the CLI's argument
type); :func:`_open_port` opens it for :class:`ground.station.Station` as a
:class:`_UdpPort` (a datagram is a unit; replies go to one peer, configured or learned
from authenticated downlink) or a :class:`_SerialPort` (a byte stream). The port
classes are private to the ground package: the station is their only user.
"""

from __future__ import annotations

import socket

from flight.link import signing
from ground.commands import GCS_COMPID, GCS_SYSID

__all__ = ["check_connect"]


class _UdpPort:
    """The station's UDP socket: a datagram is a unit, replies go to one peer only.

    ``udpin:HOST:PORT`` binds HOST:PORT; its peer is ``peer`` if configured, else
    the first sender of an *authenticated* downlink datagram (:meth:`Station.receive`
    confirms it), never merely the last address that sent something, pinned until it
    has sent nothing authenticated for 30 s (:class:`flight.link.signing.PeerPin`: a relay
    of a fresh genuine datagram that outruns the original cannot take the peer).
    ``udpout:HOST:PORT`` sends to HOST:PORT and accepts datagrams from it only.
    """

    datagrams = True

    def __init__(self, kind: str, host: str, port: int, peer: tuple[str, int] | None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if kind == "udpout":
            self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
            self.peer = (socket.gethostbyname(host), port)
            self.fixed = True
        else:
            self.sock.bind((host, port))
            self.peer = (socket.gethostbyname(peer[0]), peer[1]) if peer else None
            self.fixed = peer is not None
        self.last_addr = None
        self.foreign = 0
        self._pin = signing.PeerPin()

    def recv(self) -> bytes:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return b""
            if self.fixed and addr != self.peer:
                self.foreign += 1   # not from the configured spacecraft: never looked at
                continue
            self.last_addr = addr
            return data

    def confirm(self) -> bool:
        """The last datagram was authenticated; True when it moved the peer (reported)."""
        if self.fixed or self.last_addr is None:
            return False
        changed = self._pin.confirm(self.last_addr)
        self.peer = self._pin.peer
        return changed

    def write(self, buf: bytes) -> None:
        if self.peer is None:
            raise RuntimeError("no spacecraft address yet: no authenticated downlink received "
                               "(or give --peer HOST:PORT)")
        self.sock.sendto(buf, self.peer)

    def close(self) -> None:
        self.sock.close()


class _SerialPort:
    """A pymavlink serial connection as a byte stream (the radio has one peer)."""

    datagrams = False

    def __init__(self, connect: str, baud: int):
        from pymavlink import mavutil  # ground only: transport

        try:
            self.conn = mavutil.mavlink_connection(connect, baud=baud, source_system=GCS_SYSID,
                                                   source_component=GCS_COMPID,
                                                   autoreconnect=True)
        except OSError as exc:  # pyserial's SerialException is an OSError
            raise OSError(f"cannot open {connect}: "
                          f"{getattr(exc, 'strerror', None) or exc}") from None
        self.foreign = 0

    def recv(self) -> bytes:
        data = self.conn.recv()
        return data.encode("latin-1") if isinstance(data, str) else (data or b"")

    def confirm(self) -> None:
        pass

    def write(self, buf: bytes) -> None:
        self.conn.write(buf)

    def close(self) -> None:
        self.conn.close()


def check_connect(connect: str) -> str:
    """Check a ``--connect`` URL without opening it; raises ValueError with one clear line.

    ``udpin:HOST:PORT``, ``udp:HOST:PORT``, ``udpout:HOST:PORT`` (the same rules as the
    spacecraft's links, :func:`flight.link.telemetry_link.parse_url`) or a serial device path
    (``/dev/...``, opened through pymavlink).
    """
    from flight.link.telemetry_link import LinkError, parse_url

    if connect.startswith("/dev/") and ":" not in connect and connect.strip() == connect:
        return connect
    if connect.split(":", 1)[0] in ("udpin", "udp", "udpout"):
        parts = connect.split(":")
        # udpin may bind port 0 (any free port: the tests, a second station)
        probe = (":".join(parts[:2] + ["1"]) if len(parts) == 3 and parts[0] != "udpout"
                 and parts[2] == "0" else connect)
        try:
            parse_url(probe)
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        return connect
    raise ValueError(f"{connect!r}: expected udpin:HOST:PORT, udpout:HOST:PORT "
                     "or a serial device /dev/NAME (with --baud)")


def _open_port(connect: str, baud: int, peer: str | None):
    check_connect(connect)
    parts = connect.split(":")
    if parts[0] in ("udpin", "udp", "udpout") and len(parts) == 3:
        pa = None
        if peer:
            host, _, port = peer.rpartition(":")
            if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
                raise ValueError(f"peer {peer!r}: expected HOST:PORT")
            pa = (host, int(port))
        return _UdpPort("udpout" if parts[0] == "udpout" else "udpin", parts[1], int(parts[2]), pa)
    return _SerialPort(connect, baud)
