"""halfsat as a DroneCAN node: NodeStatus, the dynamic node-id allocator, bus retry.

Sources: DroneCAN specification, "CAN bus transport layer" (frame identifiers,
tail byte, multi-frame transfers and their CRC), "Application level functions"
("Node status reporting", "Dynamic node ID allocation"), and the DSDL files
``uavcan.protocol.341.NodeStatus`` and ``uavcan.protocol.dynamic_node_id.1.Allocation``
(signatures below, checked against the ``dronecan`` package by the tests).

NodeStatus (DTID 341, 7 bytes, one frame): ``uptime_sec`` uint32, ``health``
uint2 (0 OK, 1 WARNING, 2 ERROR, 3 CRITICAL), ``mode`` uint3 (0 OPERATIONAL,
1 INITIALIZATION, 2 MAINTENANCE, 3 SOFTWARE_UPDATE, 7 OFFLINE), ``sub_mode``
uint3, ``vendor_specific_status_code`` uint16; published every
``1 / status_hz`` s (the spec allows 2 ms .. 1 s; a node silent for 3 s is offline).

Allocation (DTID 1): ``node_id`` uint7, ``first_part_of_unique_id`` bool,
``unique_id`` uint8[<=16] (tail array). An allocatee without a node id sends
anonymous single-frame requests (source 0; the identifier holds a random
14-bit discriminator and only the two low bits of the DTID) carrying at most
6 bytes of its 128-bit unique id; the allocator answers each stage with a
normal (non-anonymous) Allocation holding the unique id received so far, so the
allocatee sends the next part after a random 0..400 ms follow-up delay, and
answers the stage that completes the 16 bytes with the granted node id. The
allocator forgets a partial unique id when no follow-up arrives within
``FOLLOWUP_TIMEOUT_S`` (500 ms) and accepts a follow-up only if it continues
the bytes it holds (first stage 1..6 bytes, later stages 1..6 bytes, 16 in
all). Node id choice (the DSDL's ``findFreeNodeID``): the id already granted to
that unique id, else upward from the preferred id (125 if none) to 125, then
downward to 1, skipping ids in use: halfsat's own, the configured static
peripherals', every id already granted and every id seen as a source on the
bus. 126 and 127 are never granted (reserved for maintenance tools).

The allocation table lives in memory: after a restart, peripherals that kept
their granted id go on publishing under it (seen on the bus, so never granted
twice); one that asks again gets the highest free id again.

Counters (all ints): ``status_sent``, ``allocation_requests``,
``allocations`` (node ids granted), ``allocation_rejected`` (a stage out of
order, a follow-up too late, a malformed request), ``allocation_table_full``,
``tx_errors``, ``bus_errors``, ``reopens``; ``up`` / ``changes`` /
``last_error`` describe the link (the App turns a change into an event and a
status, as it does for the radio). A failed receive or open closes the link and
retries it every ``retry_s``; nothing here raises for bus trouble.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from drivers.dronecan import DronecanDecoder, DronecanReceiver, crc16, signature_crc
from drivers.types import Status

__all__ = ["DTID_NODE_STATUS", "DTID_ALLOCATION", "SIG_NODE_STATUS", "SIG_ALLOCATION",
           "FOLLOWUP_TIMEOUT_S", "HEALTH_OK", "HEALTH_WARNING", "HEALTH_ERROR",
           "HEALTH_CRITICAL", "MODE_OPERATIONAL", "MODE_INITIALIZATION", "MODE_OFFLINE",
           "transfer_frames", "NodeIdAllocator", "DronecanNode"]

DTID_NODE_STATUS = 341
DTID_ALLOCATION = 1
SIG_NODE_STATUS = 0x0F0868D0C1A7C6F1
SIG_ALLOCATION = 0x0B2A812620A11D40
_SEED_ALLOCATION = signature_crc(SIG_ALLOCATION)

FOLLOWUP_TIMEOUT_S = 0.5
"""Allocation.FOLLOWUP_TIMEOUT_MS: the allocator resets without a follow-up this long."""
_MAX_UID_PER_REQUEST = 6  # Allocation.MAX_LENGTH_OF_UNIQUE_ID_IN_REQUEST (classic CAN)
_UID_LEN = 16
_MAX_NODE_ID = 125  # 126, 127: maintenance tools

HEALTH_OK, HEALTH_WARNING, HEALTH_ERROR, HEALTH_CRITICAL = 0, 1, 2, 3
MODE_OPERATIONAL, MODE_INITIALIZATION, MODE_OFFLINE = 0, 1, 7

PRIORITY_STATUS = 30  # NodeStatus is housekeeping: low priority (0 highest .. 31)
PRIORITY_ALLOCATION = 30


def message_id(dtid: int, source: int, priority: int) -> int:
    """29-bit identifier of a (non-anonymous) message frame."""
    return ((priority & 0x1F) << 24) | ((dtid & 0xFFFF) << 8) | (source & 0x7F)


def transfer_frames(payload: bytes | bytearray, n: int, seed: int, tid: int
                    ) -> list[bytes]:
    """Classic-CAN frames (data bytes, tail byte last) of a ``n``-byte transfer.

    Single frame up to 7 bytes; longer: the transfer CRC (CRC-16-CCITT-FALSE seeded
    with the data type signature, over the payload) little endian first, 7 bytes of
    data per frame after that, the toggle bit alternating from 0 (transport layer
    chapter). Fault/housekeeping path (1 Hz at most): allocates its frames.
    """
    tid &= 0x1F
    if n <= 7:
        return [bytes(payload[:n]) + bytes((0xC0 | tid,))]
    crc = crc16(payload, seed, 0, n)
    stream = bytes((crc & 0xFF, crc >> 8)) + bytes(payload[:n])
    out = []
    toggle = 0
    for i in range(0, len(stream), 7):
        chunk = stream[i:i + 7]
        tail = tid | (toggle << 5)
        if i == 0:
            tail |= 0x80
        if i + 7 >= len(stream):
            tail |= 0x40
        out.append(chunk + bytes((tail,)))
        toggle ^= 1
    return out


class NodeIdAllocator:
    """The non-redundant dynamic node-id allocator (module docstring).

    :meth:`on_request` takes one anonymous Allocation payload and returns the
    response as ``(node_id, unique_id_bytes)`` (``node_id`` 0 for a partial answer),
    or None when the request is rejected (counted) and nothing is to be sent.
    ``reserved``: node ids never granted (halfsat's own, static peripherals).
    """

    def __init__(self, reserved=()) -> None:
        self.reserved = {int(x) for x in reserved if x}
        self.table: dict[bytes, int] = {}
        self.seen: set[int] = set()
        self._uid = bytearray(_UID_LEN)
        self._n = 0
        self._t = -math.inf
        self.allocation_requests = 0
        self.allocations = 0
        self.allocation_rejected = 0
        self.allocation_table_full = 0

    def note_source(self, node_id: int) -> None:
        """A node id seen as the source of a frame: in use."""
        if node_id not in self.seen:
            self.seen.add(node_id)

    def _occupied(self, nid: int) -> bool:
        return nid in self.reserved or nid in self.seen or nid in self.table.values()

    def _free_id(self, preferred: int) -> int:
        """``findFreeNodeID`` of the Allocation DSDL; -1 when every id is taken."""
        start = preferred if 0 < preferred <= _MAX_NODE_ID else _MAX_NODE_ID
        for nid in range(start, _MAX_NODE_ID + 1):
            if not self._occupied(nid):
                return nid
        for nid in range(start, 0, -1):
            if not self._occupied(nid):
                return nid
        return -1

    def _reject(self) -> None:
        self.allocation_rejected += 1
        self._n = 0

    def on_request(self, data: bytes | bytearray, n: int, t_s: float
                   ) -> tuple[int, bytes] | None:
        """One anonymous Allocation request (``data[:n]``, tail byte excluded)."""
        self.allocation_requests += 1
        if n < 2 or n > 1 + _MAX_UID_PER_REQUEST:
            self._reject()
            return None
        preferred = data[0] >> 1
        first = data[0] & 1
        k = n - 1
        if first:
            self._n = 0
        elif self._n == 0 or t_s - self._t > FOLLOWUP_TIMEOUT_S or self._n + k > _UID_LEN:
            self._reject()  # a follow-up with nothing to follow, too late, or too long
            return None
        self._uid[self._n:self._n + k] = data[1:n]
        self._n += k
        self._t = t_s
        if self._n < _UID_LEN:
            return 0, bytes(self._uid[:self._n])
        uid = bytes(self._uid)
        self._n = 0
        nid = self.table.get(uid)
        if nid is None:
            nid = self._free_id(preferred)
            if nid < 0:
                self.allocation_table_full += 1
                return None
            self.table[uid] = nid
        self.allocations += 1
        return nid, uid


class DronecanNode(DronecanReceiver):
    """halfsat's node on a CAN link: receive (decode), NodeStatus, allocator, retry.

    ``link``: a :class:`drivers.can_link.CanLink` (or a wrapper with ``open``,
    ``close``, ``recv``, ``send``, ``last_error``, ``is_open``); ``node_id`` 1..125,
    or 0 for a listen-only node (no NodeStatus, no allocator); ``allocator``: serve
    dynamic node ids; ``clock``: sensor clock, s.

    :meth:`poll` ``(max_frames)`` drains up to that many frames (bounded work per
    call) and returns bits ``FIX`` | ``MAG`` for what completed; the decoded
    values are in ``decoder.fix`` / ``decoder.mag``, with ``fix_t_s`` / ``mag_t_s``
    the sensor-clock time of the frame that completed them. :meth:`publish_status`
    sends NodeStatus when it is due.
    """

    FIX = 1
    MAG = 2

    def __init__(self, link, node_id: int, *, allocator: bool = False,
                 reserved=(), status_hz: float = 1.0, retry_s: float = 1.0,
                 clock: Callable[[], float], transfer_timeout_s: float = 2.0) -> None:
        if not 0 <= node_id <= _MAX_NODE_ID:
            raise ValueError(f"node id {node_id} outside 0..{_MAX_NODE_ID}")
        if allocator and node_id == 0:
            raise ValueError("the allocator needs a node id (an anonymous node cannot answer)")
        super().__init__(link, DronecanDecoder(transfer_timeout_s=transfer_timeout_s,
                                               clock=clock))
        self.node_id = node_id
        self.clock = clock
        self.allocator = (NodeIdAllocator(reserved=(node_id, *reserved))
                          if allocator else None)
        self.status_period_s = 1.0 / status_hz
        self.retry_s = retry_s
        self.t_start_s = clock()
        self._next_status = -math.inf
        self._next_retry = -math.inf
        self._tid_status = 0
        self._tid_alloc = 0
        self._status = bytearray(7)
        self._alloc_payload = bytearray(1 + _UID_LEN)
        self.up = False
        self.changes = 0
        self.last_error = ""
        self.status_sent = 0
        self.tx_errors = 0
        self.bus_errors = 0
        self.reopens = 0
        self.anonymous_ignored = 0

    # ------------------------------------------------------------ link state

    def _set_up(self, up: bool) -> None:
        if up != self.up:
            self.up = up
            self.changes += 1

    def _down(self) -> None:
        self.bus_errors += 1
        self.last_error = getattr(self.link, "last_error", "") or "CAN bus error"
        self.link.close()
        self._next_retry = self.clock() + self.retry_s
        self._set_up(False)

    def open(self) -> Status:
        """Open the link (retried by :meth:`poll` every ``retry_s`` while it fails)."""
        st = self.link.open()
        if st == Status.OK:
            self._set_up(True)
        else:
            self.last_error = getattr(self.link, "last_error", "") or st.name
            self._next_retry = self.clock() + self.retry_s
            if self.changes == 0:
                self.changes = 1  # down at start is a change the App reports
        return st

    def close(self, health: int = HEALTH_OK) -> None:
        """Say MODE_OFFLINE (the spec's shutdown notice: others need not wait the 3 s
        offline timeout), then close the link."""
        if self.node_id and self.up:
            self._next_status = -math.inf
            self.publish_status(health, MODE_OFFLINE)
        self.link.close()
        self._set_up(False)

    # ------------------------------------------------------------ receive

    def poll(self, max_frames: int = 64) -> int:  # type: ignore[override]
        """Retry a down link when due, drain up to ``max_frames`` frames; bits FIX | MAG."""
        if not self.up:
            if self.clock() < self._next_retry:
                return 0
            self.reopens += 1
            if self.open() != Status.OK:
                return 0
        nf, nm = self.fix_updates, self.mag_updates
        if super().poll(max_frames) == Status.BUS_ERROR:
            self._down()
        return ((self.FIX if self.fix_updates != nf else 0)
                | (self.MAG if self.mag_updates != nm else 0))

    def _frame(self, msg: Any) -> Status:
        can_id = msg.arbitration_id
        if msg.is_extended_id and not can_id & 0x80 and not msg.is_error_frame:
            src = can_id & 0x7F
            if src == 0:
                self._anonymous(can_id, msg.data)
                return Status.NOT_READY
            if self.allocator is not None:
                self.allocator.note_source(src)
        return self.decoder.feed_message(msg)

    def _anonymous(self, can_id: int, data) -> None:
        """An anonymous message frame: an Allocation request (DTID low bits 1, one frame)."""
        alloc = self.allocator
        n = len(data)
        if (alloc is None or (can_id >> 8) & 0x3 != DTID_ALLOCATION & 0x3 or n < 1
                or data[n - 1] & 0xC0 != 0xC0):
            self.anonymous_ignored += 1
            return
        resp = alloc.on_request(data, n - 1, self.clock())
        if resp is None:
            return
        nid, uid = resp
        p = self._alloc_payload
        p[0] = (nid & 0x7F) << 1  # first_part_of_unique_id = 0 in a response
        p[1:1 + len(uid)] = uid
        self._send(message_id(DTID_ALLOCATION, self.node_id, PRIORITY_ALLOCATION),
                   transfer_frames(p, 1 + len(uid), _SEED_ALLOCATION, self._tid_alloc))
        self._tid_alloc += 1

    # ------------------------------------------------------------ transmit

    def _send(self, can_id: int, frames: list[bytes]) -> bool:
        for fr in frames:
            st = self.link.send(can_id, fr, True)
            if st != Status.OK:
                self.tx_errors += 1
                if st == Status.BUS_ERROR:
                    self._down()
                return False
        return True

    def status_due(self) -> bool:
        """A NodeStatus is due (every ``1 / status_hz`` s, node id set, link up)."""
        return self.node_id != 0 and self.up and self.clock() >= self._next_status

    def publish_status(self, health: int, mode: int, vendor_code: int = 0) -> bool:
        """NodeStatus if due (:meth:`status_due`); True when one was sent."""
        if not self.status_due():
            return False
        now = self.clock()
        period = self.status_period_s
        # keep the 1/status_hz grid; after a gap (link down) restart it from now
        self._next_status = (now if now - self._next_status > period else self._next_status) + period
        up_s = int(max(now - self.t_start_s, 0.0)) & 0xFFFFFFFF
        b = self._status
        b[0:4] = up_s.to_bytes(4, "little")
        b[4] = ((health & 0x3) << 6) | ((mode & 0x7) << 3)  # sub_mode 0
        b[5] = vendor_code & 0xFF
        b[6] = (vendor_code >> 8) & 0xFF
        ok = self._send(message_id(DTID_NODE_STATUS, self.node_id, PRIORITY_STATUS),
                        transfer_frames(b, 7, 0, self._tid_status))
        self._tid_status += 1
        if ok:
            self.status_sent += 1
        return ok

    def counters(self) -> dict[str, Any]:
        """Plain-value counters (summary, tests)."""
        d = self.decoder
        out = {k: getattr(d, k) for k in ("frames", "transfers_ok", "crc_errors",
                                           "toggle_errors", "missing_frames", "malformed",
                                           "timeouts", "ignored")}
        out.update(status_sent=self.status_sent, tx_errors=self.tx_errors,
                   bus_errors=self.bus_errors, reopens=self.reopens,
                   anonymous_ignored=self.anonymous_ignored)
        a = self.allocator
        if a is not None:
            out.update(allocation_requests=a.allocation_requests, allocations=a.allocations,
                       allocation_rejected=a.allocation_rejected,
                       allocation_table_full=a.allocation_table_full)
        return out
