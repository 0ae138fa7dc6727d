"""Fly the board's filter through an exported paper-scenario stream (both runtimes).

``main([stream_path])`` flies :class:`flight.core.mekf.ScalarMekf` configured
by :data:`flight.core.mekf_reduced_paper.CONFIG` (issue 22's recommended
21-state filter, the generated copy of ``flight/data/mekf_reduced_paper.toml``)
through the records written by :func:`paper_stream.export`, and returns a JSON
string: the output rows (``[t, 9 errors, 9 sigmas]`` as IEEE-754 hex), the RMS
errors, the counts of accepted updates, the wall time of the flight, and under
MicroPython the heap left after a collection at the start and the end
(``gc.mem_free()``: nothing may be retained).
"""

import gc
import json
import sys
import time

from paper_stream import fly, summary

from flight.core.mekf_reduced_paper import CONFIG
from suite import enc


def _ticks_us():
    if hasattr(time, "ticks_us"):
        return time.ticks_us()
    return time.perf_counter_ns() // 1000


def main(args=()):
    path = args[0]
    gc.collect()
    free0 = gc.mem_free() if hasattr(gc, "mem_free") else -1
    t0 = _ticks_us()
    f, rows = fly(path, CONFIG)
    t1 = _ticks_us()
    gc.collect()
    free1 = gc.mem_free() if hasattr(gc, "mem_free") else -1
    out = {"runtime": sys.implementation.name, "blocks": list(f.blocks), "n": f.n,
           "rows": [enc(r) for r in rows], "rms": summary(rows),
           "accepted": list(f.accepted), "rejected": list(f.rejected), "status": f.status,
           "wall_s": (t1 - t0) * 1e-6, "mem_free_start": free0, "mem_free_end": free1}
    print(f"{out['runtime']}: {f.n}-state scalar MEKF on the paper stream: RMS errors "
          f"{out['rms']} (m, m/s, rad), accepted {out['accepted']}, {out['wall_s']:.1f} s")
    return json.dumps(out)
