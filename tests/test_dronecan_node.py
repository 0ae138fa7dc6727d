"""halfsat as a DroneCAN node (drivers.dronecan_node) against the ``dronecan`` package.

References: the ``dronecan`` package's DSDL types, signatures, framing and decoding
(an independent implementation); the Allocation DSDL's own rules for which node id
an allocator grants (highest free id 125 without a preference, upward from a
preference) and its follow-up timeout (500 ms). The peripheral is
:class:`tests.dronecan_peripheral.Peripheral` (dronecan on a python-can virtual bus).
Time is a test clock advanced in 10 ms steps; every wait is a bounded loop on an
observable condition.
"""

import uuid

import can
import dronecan
import pytest

from drivers import dronecan_node as dn
from drivers.can_link import CanLink
from drivers.dronecan import DTID_FIX2
from drivers.types import Status
from tests.dronecan_peripheral import ALLOC, Peripheral

GNSS = dronecan.uavcan.equipment.gnss
NODE_STATUS = dronecan.uavcan.protocol.NodeStatus


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def bus():
    ch = f"halfsat-node-{uuid.uuid4().hex}"
    clock = Clock()
    link = CanLink("virtual", ch)
    node = dn.DronecanNode(link, 10, allocator=True, reserved=(21,), clock=clock)
    assert node.open() == Status.OK
    peers = []

    def peripheral(uid, **kw):
        p = Peripheral(ch, uid, **kw)
        peers.append(p)
        return p

    yield node, clock, peripheral, ch
    node.close()
    for p in peers:
        p.close()


def run_until(node, clock, peers, cond, max_s=30.0, dt=0.01):
    """Step node and peripherals on the test clock until ``cond()`` (bounded)."""
    t_end = clock.t + max_s
    while clock.t < t_end:
        node.poll(64)
        for p in peers:
            p.step(clock.t)
        node.poll(64)
        if cond():
            return True
        clock.t += dt
    return False


def uid(k):
    return bytes((k * 17 + i) & 0xFF for i in range(16))


def test_type_ids_and_signatures_match_dronecan():
    for dtype, dtid, sig in ((NODE_STATUS, dn.DTID_NODE_STATUS, dn.SIG_NODE_STATUS),
                             (ALLOC, dn.DTID_ALLOCATION, dn.SIG_ALLOCATION)):
        t = dronecan.get_dronecan_data_type(dtype())
        assert (t.default_dtid, t.get_data_type_signature()) == (dtid, sig)
    assert dn.FOLLOWUP_TIMEOUT_S * 1000 == ALLOC().FOLLOWUP_TIMEOUT_MS


def test_transfer_frames_decode_with_dronecan():
    """Our multi-frame encoder (CRC, toggles, tail bytes) against dronecan's reassembly."""
    from tests.test_dronecan import reference_decode

    for k in range(0, 17):
        payload = bytearray([7 << 1]) + bytearray(uid(3)[:k])
        frames = dn.transfer_frames(payload, len(payload), dn._SEED_ALLOCATION, 9)
        assert all(len(f) <= 8 for f in frames)
        ref = reference_decode([(dn.message_id(dn.DTID_ALLOCATION, 10, 30), f)
                                for f in frames])
        assert ref.node_id == 7 and bytes(ref.unique_id) == uid(3)[:k]


def test_node_status_is_decoded_by_dronecan_at_1_hz(bus):
    """REQ-CAN-NODESTATUS: halfsat's NodeStatus, as dronecan decodes it: source node,
    uptime, health, mode, vendor code, and the 1 s period."""
    node, clock, peripheral, _ = bus
    p = peripheral(uid(1))
    t0 = clock.t
    vendor = 0xBEEF
    seen = []

    def publish():
        if node.status_due():
            node.publish_status(dn.HEALTH_WARNING, dn.MODE_INITIALIZATION, vendor)
        p.step(clock.t)
        seen[:] = p.of_type(NODE_STATUS)
        return len(seen) >= 6

    assert run_until(node, clock, [], publish, max_s=10.0)
    assert all(t.source_node_id == 10 for t in seen)
    m = seen[-1].payload
    assert (m.health, m.mode, m.sub_mode, m.vendor_specific_status_code) == (
        NODE_STATUS().HEALTH_WARNING, NODE_STATUS().MODE_INITIALIZATION, 0, vendor)
    assert [t.payload.uptime_sec for t in seen] == list(range(6))
    assert 5.0 <= clock.t - t0 < 5.0 + 0.02  # the sixth at 5 s: one per second
    assert node.status_sent == 6 and not p.errors


def test_dronecan_peripheral_with_dynamic_node_id_gets_one(bus):
    """REQ-CAN-ALLOC: a peripheral with no node id runs the 3-stage exchange and gets the
    highest free id (125, the DSDL's rule without a preference); a second gets 124; the
    first, asking again (a restart), gets its 125 again; a preference is honoured
    upward from it, skipping halfsat's own id and the static peripherals'."""
    node, clock, peripheral, _ = bus
    a = peripheral(uid(1), seed=1)
    assert run_until(node, clock, [a], lambda: a.node_id is not None)
    assert a.node_id == 125
    answers = [t for t in a.of_type(ALLOC) if t.source_node_id == 10]
    assert [len(t.payload.unique_id) for t in answers] == [6, 12, 16]  # three stages
    b = peripheral(uid(2), seed=2)
    assert run_until(node, clock, [b], lambda: b.node_id is not None)
    assert b.node_id == 124
    a2 = peripheral(uid(1), seed=3)
    assert run_until(node, clock, [a2], lambda: a2.node_id is not None)
    assert a2.node_id == 125
    c = peripheral(uid(4), seed=4, preferred=10)  # 10 is halfsat's
    assert run_until(node, clock, [c], lambda: c.node_id is not None)
    assert c.node_id == 11
    d = peripheral(uid(5), seed=5, preferred=21)  # 21: a configured static peripheral
    assert run_until(node, clock, [d], lambda: d.node_id is not None)
    assert d.node_id == 22
    alloc = node.allocator
    assert alloc.allocations == 5 and alloc.allocation_rejected == 0


def test_allocator_skips_ids_seen_on_the_bus(bus):
    """A node already publishing as 125 (e.g. granted before a halfsat restart) is never
    granted twice."""
    node, clock, peripheral, ch = bus
    other = can.Bus(interface="virtual", channel=ch)
    try:
        t = dronecan.transport.Transfer(transfer_id=0, source_node_id=125,
                                        payload=NODE_STATUS(uptime_sec=5))
        for f in t.to_frames():
            other.send(can.Message(arbitration_id=f.message_id, data=bytes(f.bytes)))
        node.poll(64)
        a = peripheral(uid(6))
        assert run_until(node, clock, [a], lambda: a.node_id is not None)
        assert a.node_id == 124
    finally:
        other.shutdown()


def _anon(ch, payload, disc=77):
    b = can.Bus(interface="virtual", channel=ch)
    t = dronecan.transport.Transfer(transfer_id=0, source_node_id=0, payload=payload,
                                    discriminator=disc)
    for f in t.to_frames():
        b.send(can.Message(arbitration_id=f.message_id, data=bytes(f.bytes)))
    b.shutdown()


def test_allocator_follow_up_timeout_and_out_of_order_stages(bus):
    """A second stage later than FOLLOWUP_TIMEOUT_MS after the first, or without a
    first, is rejected with a counter and not answered (the DSDL's allocator rule)."""
    node, clock, peripheral, ch = bus
    watch = peripheral(uid(9))
    u = uid(7)
    _anon(ch, ALLOC(node_id=0, first_part_of_unique_id=False, unique_id=list(u[6:12])))
    node.poll(64)
    assert node.allocator.allocation_rejected == 1
    _anon(ch, ALLOC(node_id=0, first_part_of_unique_id=True, unique_id=list(u[:6])))
    node.poll(64)
    clock.t += 0.51
    _anon(ch, ALLOC(node_id=0, first_part_of_unique_id=False, unique_id=list(u[6:12])))
    node.poll(64)
    assert node.allocator.allocation_rejected == 2
    watch.step(clock.t)
    answers = [t for t in watch.of_type(ALLOC) if t.source_node_id == 10]
    assert [len(t.payload.unique_id) for t in answers] == [6]  # only the first stage
    assert node.allocator.allocations == 0


def _fix2_frames(node_id, tid=0):
    m = GNSS.Fix2(latitude_deg_1e8=4_885_660_000, longitude_deg_1e8=235_220_000, status=3,
                  covariance=[1.0] * 21, pdop=1.0)
    m.gnss_timestamp.usec = 1_748_779_200_000_000
    t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=node_id, payload=m)
    return [(f.message_id, bytes(f.bytes)) for f in t.to_frames()]


def test_hostile_frames_are_counted_and_never_stall(bus):
    """REQ-CAN-HOSTILE: a multi-frame transfer with a bad CRC, one with a toggle error,
    an oversized one, and a flood of 20 000 junk frames: each is rejected with its
    counter, every poll does bounded work (64 frames), and a good fix sent after the
    flood is decoded."""
    node, clock, peripheral, ch = bus
    tx = can.Bus(interface="virtual", channel=ch)

    def send(frames):
        for i, d in frames:
            tx.send(can.Message(arbitration_id=i, data=d))

    try:
        good = _fix2_frames(30)
        bad_crc = list(good)
        i0, d0 = bad_crc[0]
        bad_crc[0] = (i0, bytes([d0[0] ^ 0x01]) + d0[1:])
        send(bad_crc)
        toggled = list(_fix2_frames(30, 1))
        i2, d2 = toggled[2]
        toggled[2] = (i2, d2[:-1] + bytes([d2[-1] ^ 0x20]))
        send(toggled)
        big = good[:-1]  # never ends: continues with more full frames than Fix2 can hold
        last_tail = big[-1][1][-1]
        for k in range(40):
            tog = ((last_tail >> 5) & 1) ^ ((k + 1) & 1)
            big.append((good[0][0], bytes(7) + bytes([(last_tail & 0x1F) | (tog << 5)])))
        send(big)
        for k in range(20_000):
            tx.send(can.Message(arbitration_id=(16 << 24) | (DTID_FIX2 << 8) | 31,
                                data=bytes([k & 0xFF, 0, 0, 0, 0, 0, 0, k & 0x1F])))
        send(_fix2_frames(30, 5))
        dec = node.decoder
        polls = 0
        while dec.fix.count == 0 and polls < 2000:
            before = dec.frames
            node.poll(64)
            assert dec.frames - before <= 64  # bounded work per call
            polls += 1
        assert dec.fix.count == 1 and dec.fix.source_node == 30
        assert dec.crc_errors >= 1 and dec.toggle_errors >= 1 and dec.malformed >= 1
        assert dec.missing_frames >= 10_000  # the flood: continuations of nothing
        assert polls > 20_000 // 64
    finally:
        tx.shutdown()


def test_missing_interface_is_retried_never_raises():
    """REQ-CAN-RETRY: a missing socketcan interface: the node is down with the OS error,
    poll() does nothing until retry_s has passed, then tries again (counted)."""
    clock = Clock()
    node = dn.DronecanNode(CanLink("socketcan", "halfsat-no-such-if"), 10, clock=clock,
                           retry_s=2.0)
    assert node.open() == Status.BUS_ERROR
    assert not node.up and node.changes == 1 and "halfsat-no-such-if" in node.last_error
    for _ in range(150):
        assert node.poll(64) == 0
        assert not node.publish_status(0, 0)
        clock.t += 0.01
    assert node.reopens == 0
    clock.t += 0.6
    node.poll(64)
    assert node.reopens == 1 and not node.up


def test_node_id_and_allocator_arguments():
    with pytest.raises(ValueError, match="allocator needs a node id"):
        dn.DronecanNode(CanLink("virtual", "x"), 0, allocator=True, clock=Clock())
    with pytest.raises(ValueError, match="outside"):
        dn.DronecanNode(CanLink("virtual", "x"), 126, clock=Clock())
