"""CAN transport (python-can) with a status result instead of exceptions.

Interfaces chosen by config: ``socketcan`` (Linux, e.g. ``can0`` or a
``vcan0`` virtual device), ``slcan`` (a serial-line adapter, channel =
its device, bitrate required), ``virtual`` (python-can's in-process bus: every
bus object on the same channel name sees the others' frames; used by tests
and HIL), ``udp_multicast`` (python-can's bus over IP multicast between
processes, channel = multicast group address).

* :meth:`CanLink.open` -> ``Status``
* :meth:`CanLink.recv` ``(timeout_s=0.0)`` -> ``(Status, can.Message | None)``
* :meth:`CanLink.send` ``(arbitration_id, data, extended=True)`` -> ``Status``
* :meth:`CanLink.close`

Status mapping: frame received / sent -> OK; nothing within the timeout ->
NOT_READY (non-blocking) or TIMEOUT; interface missing, bus-off, OS error,
transmit buffer full -> BUS_ERROR (text in :attr:`CanLink.last_error`); a
frame that cannot exist (identifier over 29 bits, over 8 bytes) -> BAD_DATA.
python-can allocates a ``can.Message`` per received frame; that is bounded
and freed by the caller's next receive.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import can

from drivers.types import Status
from flight.config import Field, non_negative, one_of, validate

__all__ = ["CanLink", "SCHEMA", "INTERFACES"]

INTERFACES = ("socketcan", "slcan", "virtual", "udp_multicast")

SCHEMA: dict[str, Field] = {
    "interface": Field(str, "socketcan", check=one_of(*INTERFACES)),
    "channel": Field(str, "can0", doc="can0 / vcan0; any name for virtual; group IP for "
                                      "udp_multicast (e.g. 239.74.163.2)"),
    "bitrate": Field(int, 0, check=non_negative, unit="bit/s",
                     doc="0 = leave as configured by the OS (socketcan: ip link)"),
    "receive_own_messages": Field(bool, False),
}
"""Schema of a ``[can]`` table."""


class CanLink:
    """A python-can bus that reports :class:`Status`.

    Counters: ``frames_rx``, ``frames_tx``, ``errors``, ``error_frames``
    (CAN error frames seen on the bus, e.g. from a socketcan error filter).
    """

    def __init__(self, interface: str = "socketcan", channel: str = "can0", bitrate: int = 0,
                 receive_own_messages: bool = False) -> None:
        if interface not in INTERFACES:
            raise ValueError(f"CAN interface {interface!r} not supported; choose {INTERFACES}")
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.receive_own_messages = receive_own_messages
        self._bus: Any = None
        self.last_error = ""
        self.frames_rx = 0
        self.frames_tx = 0
        self.errors = 0
        self.error_frames = 0

    @classmethod
    def from_config(cls, table: Mapping[str, Any], source: str = "<config>") -> CanLink:
        cfg = validate(table, SCHEMA, source)
        return cls(cfg["interface"], cfg["channel"], cfg["bitrate"], cfg["receive_own_messages"])

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    def _fail(self, exc: BaseException) -> Status:
        self.errors += 1
        self.last_error = f"{self.interface}:{self.channel}: {type(exc).__name__}: {exc}"
        return Status.BUS_ERROR

    def open(self) -> Status:
        if self._bus is not None:
            return Status.OK
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel,
                              "receive_own_messages": self.receive_own_messages}
        if self.bitrate:
            kw["bitrate"] = self.bitrate
        try:
            self._bus = can.Bus(**kw)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            self._bus = None
            return self._fail(exc)
        return Status.OK

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError):
                pass

    def recv(self, timeout_s: float = 0.0) -> tuple[Status, can.Message | None]:
        """One frame; NOT_READY (timeout 0) or TIMEOUT if none arrived."""
        bus = self._bus
        if bus is None:
            self.errors += 1
            self.last_error = f"{self.interface}:{self.channel}: receive on a closed bus"
            return Status.BUS_ERROR, None
        try:
            msg = bus.recv(timeout=timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            return self._fail(exc), None
        if msg is None:
            return (Status.TIMEOUT if timeout_s > 0 else Status.NOT_READY), None
        if msg.is_error_frame:
            self.error_frames += 1
            return Status.BUS_ERROR, msg
        self.frames_rx += 1
        return Status.OK, msg

    def send(self, arbitration_id: int, data: bytes | bytearray, extended: bool = True,
             timeout_s: float = 0.01) -> Status:
        """Send one classic CAN frame (up to 8 data bytes).

        BAD_DATA (nothing sent) if the identifier does not fit 29 (or 11) bits
        or there are more than 8 data bytes.
        """
        if not 0 <= arbitration_id < (1 << (29 if extended else 11)) or len(data) > 8:
            self.last_error = (f"{self.interface}:{self.channel}: invalid frame id "
                               f"{arbitration_id:#x} / {len(data)} bytes")
            return Status.BAD_DATA
        bus = self._bus
        if bus is None:
            self.errors += 1
            self.last_error = f"{self.interface}:{self.channel}: send on a closed bus"
            return Status.BUS_ERROR
        try:
            bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                 is_extended_id=extended), timeout=timeout_s)
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            return self._fail(exc)
        self.frames_tx += 1
        return Status.OK

    def __enter__(self) -> CanLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
