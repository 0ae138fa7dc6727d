"""The telemetry log: a standard ``.tlog``, written live and read back.

Each packet is preceded by its receive time as an 8-byte big-endian count of
microseconds since the Unix epoch, the format ``mavlogdump.py --dialect halfsat`` and
MAVProxy read. :class:`TlogWriter` appends; :func:`read_tlog` splits a log into raw
packets (it stops at a torn tail); :func:`read_tlog_messages` decodes one with
pymavlink's resynchronising reader (what :class:`ground.replay.Replay` plays).
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

from flight.link.mavlink import halfsat as mav
from ground.commands import GCS_COMPID, GCS_SYSID

__all__ = ["TlogWriter", "read_tlog", "read_tlog_messages"]


class TlogWriter:
    """Append packets to a ``.tlog``: ``>Q`` microseconds since the Unix epoch, then the packet."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f = open(self.path, "ab")
        self._lock = threading.Lock()

    def write(self, buf: bytes, t_unix_s: float | None = None) -> None:
        t = time.time() if t_unix_s is None else t_unix_s
        with self._lock:
            self._f.write(struct.pack(">Q", int(t * 1e6)) + bytes(buf))
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            self._f.close()


def _packet_len(data: bytes, i: int) -> int:
    """Length of the MAVLink packet starting at data[i], or 0 if not a start byte."""
    if data[i] == 0xFD and i + 3 <= len(data):
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if data[i] == 0xFE and i + 2 <= len(data):
        return 8 + data[i + 1]
    return 0


def read_tlog(path: str | Path) -> list[tuple[float, bytes]]:
    """Read a tlog into ``[(t_unix_s, packet_bytes)]``; stops at a torn tail."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i + 9 <= len(data):
        t = struct.unpack_from(">Q", data, i)[0] * 1e-6
        n = _packet_len(data, i + 8)
        if n == 0 or i + 8 + n > len(data):
            break
        out.append((t, data[i + 8:i + 8 + n]))
        i += 8 + n
    return out


def read_tlog_messages(path: str | Path) -> tuple[list, int]:
    """Decode a tlog with pymavlink's own reader: ``([(t_unix_s, message)], bad_chunks)``.

    pymavlink's ``mavlogfile`` resynchronises after damage (a corrupt byte costs the
    packet it hits, its timestamp scan finds the next plausible one), where
    :func:`read_tlog` stops at the first broken length. Messages are decoded with the
    halfsat dialect (the reader's parser is replaced; its protocol auto-switch, which
    would bring back pymavlink's default dialect, is disabled).
    """
    from pymavlink import mavutil  # ground only

    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    conn.mav = mav.MAVLink(conn, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    conn.mav.robust_parsing = True
    conn.auto_mavlink_version = lambda buf: None
    out, bad = [], 0
    try:
        for _ in range(conn.filesize + 1):  # each message consumes at least one byte
            m = conn.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                bad += 1
                continue
            out.append((m._timestamp, m))
    finally:
        conn.close()
    return out, bad
