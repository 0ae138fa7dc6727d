"""Cost of the App's ``can_rx`` work per executive frame (``[can]``, issue 24).

One second of traffic from a DroneCAN GNSS + compass unit: Fix2 at 5 Hz (21-element
covariance and the ECEF block: a multi-frame transfer) and MagneticFieldStrength2 at
20 Hz, framed by the ``dronecan`` package, sent on a python-can ``virtual`` bus over
100 executive frames (the frames of each transfer in the executive frame it is due).
Timed per executive frame: ``ours`` = :meth:`drivers.dronecan_node.DronecanNode.poll`
(reassembly, CRC, decode) + :func:`drivers.dronecan_sensors.fill_gps_fix` for each fix
+ the NodeStatus check; baseline in the same run = the bare python-can receive of the
same frames (``CanLink.recv`` until empty: the transport alone). Sending is outside
the timed part. ``RUNS`` runs of ``REPEATS`` interleaved repeats; the JSON gives the
median and range over the runs of each run's median, in microseconds per executive
frame, and the load average. Run: ``python bench/can_rx.py``.
"""

import json
import statistics
import sys
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import dronecan  # noqa: E402

from drivers.can_link import CanLink  # noqa: E402
from drivers.dronecan_node import DronecanNode  # noqa: E402
from drivers.dronecan_sensors import fill_gps_fix  # noqa: E402
from drivers.gps import GpsFix  # noqa: E402

import numpy as np  # noqa: E402

RUNS = 3
REPEATS = 5
FRAMES = 100  # one second at 100 Hz


def _loadavg():
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def _traffic():
    """Per executive frame, the CAN messages due (prebuilt)."""
    gnss, ahrs = dronecan.uavcan.equipment.gnss, dronecan.uavcan.equipment.ahrs
    per_frame = [[] for _ in range(FRAMES)]
    for k in range(FRAMES):
        payloads = []
        if k % 20 == 0:
            m = gnss.Fix2(latitude_deg_1e8=4_885_660_000, longitude_deg_1e8=235_220_000,
                          height_ellipsoid_mm=80_000, height_msl_mm=35_000, status=3,
                          ned_velocity=[0.1, -0.2, 0.0], covariance=[4.0] * 21, pdop=1.2,
                          gnss_time_standard=2, num_leap_seconds=27)
            m.gnss_timestamp.usec = 1_748_779_200_000_000 + k * 10_000
            m.ecef_position_velocity = [gnss.ECEFPositionVelocity(
                velocity_xyz=[0.0, 0.0, 0.0], position_xyz_mm=[4_200_000_000, 170_000_000,
                                                               4_780_000_000], covariance=[])]
            payloads.append(m)
        if k % 5 == 0:
            payloads.append(ahrs.MagneticFieldStrength2(magnetic_field_ga=[0.2, 0.0, 0.4]))
        for p in payloads:
            t = dronecan.transport.Transfer(transfer_id=k % 32, source_node_id=125, payload=p)
            per_frame[k] += [can.Message(arbitration_id=f.message_id, data=bytes(f.bytes))
                             for f in t.to_frames()]
    return per_frame


def main():
    ch = f"halfsat-bench-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=ch)
    t = [0.0]
    node = DronecanNode(CanLink("virtual", ch), 10, allocator=True, clock=lambda: t[0])
    node.open()
    raw = CanLink("virtual", ch + "-raw")
    raw.open()
    tx_raw = can.Bus(interface="virtual", channel=ch + "-raw")
    traffic = _traffic()
    fix, r = GpsFix(), np.zeros(3)

    def ours():
        total = 0.0
        for k in range(FRAMES):
            for m in traffic[k]:
                tx.send(m)
            t[0] += 0.01
            t0 = time.perf_counter()
            got = node.poll(64)
            if got & node.FIX:
                fill_gps_fix(node.decoder.fix, fix, r)
            if node.status_due():
                node.publish_status(0, 0, 0)
            total += time.perf_counter() - t0
            while tx.recv(0.0) is not None:  # halfsat's NodeStatus
                pass
        return total / FRAMES

    def baseline():
        total = 0.0
        for k in range(FRAMES):
            for m in traffic[k]:
                tx_raw.send(m)
            t0 = time.perf_counter()
            while raw.recv(0.0)[1] is not None:
                pass
            total += time.perf_counter() - t0
        return total / FRAMES

    runs = []
    for _ in range(RUNS):
        rs = {"ours": [], "baseline": []}
        for _ in range(REPEATS):
            rs["ours"].append(ours() * 1e6)
            rs["baseline"].append(baseline() * 1e6)
        runs.append({k: statistics.median(v) for k, v in rs.items()})
    fixes = node.fix_updates
    for b in (tx, tx_raw):
        b.shutdown()
    node.close()
    raw.close()

    def summary(key):
        vals = [r[key] for r in runs]
        return {"median": round(statistics.median(vals), 1),
                "range": [round(min(vals), 1), round(max(vals), 1)]}

    print(json.dumps({
        "bench": "can_rx", "unit": "us per executive frame (100 Hz), 5 Hz Fix2 + 20 Hz mag",
        "runs": RUNS, "repeats": REPEATS,
        "can_rx_us_per_frame": summary("ours"),
        "baseline_python_can_recv_us_per_frame": summary("baseline"),
        "frames_per_s": sum(len(x) for x in traffic), "fixes_decoded": fixes,
        "loadavg": _loadavg()}))


if __name__ == "__main__":
    main()
