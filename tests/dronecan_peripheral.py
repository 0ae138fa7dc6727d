"""A stock DroneCAN peripheral for tests, built from the ``dronecan`` package.

Everything on the wire is the ``dronecan`` package's: its DSDL types
(``uavcan.protocol.dynamic_node_id.Allocation``, ``uavcan.protocol.NodeStatus``,
``uavcan.equipment.gnss.Fix2``, ``uavcan.equipment.ahrs.MagneticFieldStrength2``), its
framing (``transport.Transfer.to_frames``, anonymous frames with a discriminator) and
its reassembly and decoding (``transport.TransferManager``, ``Transfer.from_frames``).
The package has no allocatee (its ``app.dynamic_node_id`` is an allocator), so the
allocatee's rules A-E of the Allocation DSDL are followed here, on a python-can
``virtual`` bus: a first-stage request every random 600..1000 ms (rule B), a follow-up
0..400 ms after an allocator's answer that matches the unique id so far (rule D), the
node id taken from the answer that holds the whole unique id (rule E). Time is the
caller's clock (``step(now_s)``), so runs on a simulated clock are deterministic.
"""

from __future__ import annotations

import random

import can
import dronecan

ALLOC = dronecan.uavcan.protocol.dynamic_node_id.Allocation


def is_type(transfer, dtype) -> bool:
    """``transfer`` carries a message of the dronecan type ``dtype`` (e.g. ``ALLOC``)."""
    name = dronecan.get_dronecan_data_type(dtype()).full_name
    return dronecan.get_dronecan_data_type(transfer.payload).full_name == name


class Peripheral:
    """A DroneCAN node without a node id that gets one, then publishes.

    ``received``: every decoded transfer (``dronecan.transport.Transfer``) seen on the
    bus, from any node, in order; ``node_id`` is None until allocated.
    """

    def __init__(self, channel: str, unique_id: bytes, *, seed: int = 1,
                 preferred: int = 0) -> None:
        assert len(unique_id) == 16
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.uid = bytes(unique_id)
        self.rng = random.Random(seed)
        self.discriminator = self.rng.randrange(1, 1 << 14)
        self.preferred = preferred
        self.node_id: int | None = None
        self._tm = dronecan.transport.TransferManager()
        self.received: list = []
        self.keep = True  # False: received transfers are not kept (memory measurements)
        self.errors: list[str] = []
        self._next_request = None
        self._followup_at = None
        self._followup_offset = 0
        self._tid = {}
        self.requests_sent = 0

    def close(self) -> None:
        self.bus.shutdown()

    # ------------------------------------------------------------ wire

    def send(self, payload, priority: int = 16) -> None:
        """Broadcast ``payload`` (a dronecan message object): anonymous without a node id."""
        dtid = dronecan.get_dronecan_data_type(payload).default_dtid
        tid = self._tid.get(dtid, 0)
        self._tid[dtid] = (tid + 1) % 32
        if self.node_id is None:
            t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=0, payload=payload,
                                            transfer_priority=priority,
                                            discriminator=self.discriminator)
        else:
            t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=self.node_id,
                                            payload=payload, transfer_priority=priority)
        for f in t.to_frames():
            self.bus.send(can.Message(arbitration_id=f.message_id, data=bytes(f.bytes),
                                      is_extended_id=True))

    def _receive(self) -> list:
        out = []
        while True:
            m = self.bus.recv(0.0)
            if m is None:
                return out
            fr = dronecan.transport.Frame(m.arbitration_id, bytes(m.data))
            frames = self._tm.receive_frame(fr)
            if frames:
                t = dronecan.transport.Transfer()
                try:
                    t.from_frames(frames)
                except Exception as exc:  # noqa: BLE001 - a bad transfer is test data
                    self.errors.append(f"{type(exc).__name__}: {exc}")
                    continue
                out.append(t)
                if self.keep:
                    self.received.append(t)

    # ------------------------------------------------------------ allocatee (rules A-E)

    def _request(self, first: bool, offset: int) -> None:
        part = self.uid[offset:offset + 6]
        self.send(ALLOC(node_id=self.preferred, first_part_of_unique_id=first,
                        unique_id=list(part)))
        self.requests_sent += 1

    def step(self, now_s: float) -> None:
        """Run the allocatee (until a node id is granted) and drain the bus."""
        if self._next_request is None:  # rule A
            self._next_request = now_s + self.rng.uniform(0.6, 1.0)
        for t in self._receive():
            if self.node_id is not None or not is_type(t, ALLOC):
                continue
            if t.source_node_id == 0:
                continue  # another allocatee's request
            self._next_request = now_s + self.rng.uniform(0.6, 1.0)  # rule C
            self._followup_at = None
            got = bytes(t.payload.unique_id)
            if not self.uid.startswith(got):
                continue
            if len(got) == 16 and t.payload.node_id:  # rule E
                self.node_id = int(t.payload.node_id)
            elif len(got) < 16:  # rule D
                self._followup_at = now_s + self.rng.uniform(0.0, 0.4)
                self._followup_offset = len(got)
        if self.node_id is not None:
            return
        if self._followup_at is not None and now_s >= self._followup_at:
            self._followup_at = None
            self._request(False, self._followup_offset)
        elif now_s >= self._next_request:  # rule B
            self._next_request = now_s + self.rng.uniform(0.6, 1.0)
            self._request(True, 0)

    def of_type(self, dtype) -> list:
        return [t for t in self.received if is_type(t, dtype)]
