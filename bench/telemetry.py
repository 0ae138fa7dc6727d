"""Benchmark: cost of the telemetry tick on the OBC.

Run ``python bench/telemetry.py``; prints ONE JSON object.

* ``tick_us_median``: one ``Telemetry.tick`` at 10 Hz with the default
  message set (about 0.5 packets per tick: encode, sign, record, send to a
  null link), averaged over 60 s of simulated time, median of 5 repeats.
* ``pack_sign_us_median`` (baseline, same run): pymavlink's encoder packing and
  signing one HALFSAT_NAV_STATE, the irreducible per-packet cost.
* ``packets_per_tick``: how many packets a tick sends on average.
* ``ground_us_per_packet``: the ground's per-packet bookkeeping
  (``RecordTracker.live`` and the missing count the station shows) with 1k and 50k
  records held (a gap every 100 records), median of 5; baseline in the same run: the
  bookkeeping before issue 18 (``sorted`` over every record on each packet, as
  ``missing()`` did), ``old_us_per_packet``.
"""

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flight.link import telemetry  # noqa: E402
from flight.link.mavlink import halfsat as mav  # noqa: E402
from flight.link.store_forward import RecordStore  # noqa: E402
from tests.telemetry_fixtures import filled_snapshot  # noqa: E402


class NullLink:
    def write(self, b):
        pass

    def read(self):
        return b""


def run_ticks(tmp, n=600):
    t = telemetry.Telemetry(telemetry.validate_config({}), NullLink(),
                            RecordStore(Path(tmp) / "rec"), bytes(32), Path(tmp) / "st")
    s = filled_snapshot()
    t0 = time.perf_counter()
    for i in range(n):
        t.tick(s, i * 0.1)
    dt = time.perf_counter() - t0
    return dt / n * 1e6, t.sent_packets / n


def run_pack(n=2000):
    enc = mav.MAVLink(None, 1, 1)
    enc.signing.secret_key, enc.signing.sign_outgoing = bytes(32), True
    m = mav.MAVLink_halfsat_nav_state_message(1, 2, 3, 4, [7e6, 1.0, 2.0], [1.0] * 3, [1.0, 0, 0, 0],
                                              [1.0] * 3, [1.0] * 3, [1.0] * 3, [1.0] * 4, 1, 2, 3, 4)
    t0 = time.perf_counter()
    for _ in range(n):
        m.pack(enc)
    return (time.perf_counter() - t0) / n * 1e6


def _ground_cost(n_records: int, old: bool, n: int = 200) -> float:
    from ground.records import RecordTracker

    tr = RecordTracker()
    for k in range(n_records):
        if k % 100 != 50:
            tr.backlog(k, b"x")
    seq = n_records & 0xFF
    tr.live(seq, b"p", 0.0, anchor=n_records)
    t0 = time.perf_counter()
    for i in range(1, n + 1):
        tr.live((seq + i) & 0xFF, b"p", 0.001 * i)
        if old:  # the pre-issue-18 missing(): sort every record, walk the pairs
            keys = sorted(tr.records)
            sum(b - a - 1 for a, b in zip(keys, keys[1:], strict=False) if b > a + 1)
        else:
            _ = tr.missing_count
    return (time.perf_counter() - t0) / n * 1e6


def main():
    ground = {f"{k}_{m}": statistics.median(_ground_cost(n, m == "old") for _ in range(5))
              for k, n in (("1k", 1000), ("50k", 50_000)) for m in ("new", "old")}
    ticks, packs, ppt = [], [], 0.0
    for _ in range(5):
        with tempfile.TemporaryDirectory() as tmp:
            us, ppt = run_ticks(tmp)
        ticks.append(us)
        packs.append(run_pack())
    print(json.dumps({"tick_us_median": round(statistics.median(ticks), 1),
                      "pack_sign_us_median": round(statistics.median(packs), 1),
                      "packets_per_tick": round(ppt, 3), "tick_rate_hz": 10.0,
                      "ground_us_per_packet": {k: round(ground[f"{k}_new"], 2) for k in ("1k", "50k")},
                      "old_us_per_packet": {k: round(ground[f"{k}_old"], 1) for k in ("1k", "50k")},
                      "repeats": 5}))


if __name__ == "__main__":
    main()
