"""Heap check of the steady filter cycle under MicroPython (``gc.mem_alloc()``).

The WebAssembly port collects garbage only at the start of a ``runPython`` call
(a ``gc.collect()`` deeper in a call finds the C stack of the call itself and
frees nothing), so the harness runs the steps of :data:`TOP_LEVEL_CALLS` as
separate calls: build and warm up the cycle, then ``WINDOWS`` times: collect and
note the heap, run ``CYCLES`` cycles. The heap in use after a collection moves by
one or two 16-B blocks from one window to the next without a trend (seen: +-32 B
over six windows of 200 cycles, with the propagate alone and with an update alone
at a fixed time too: the collector is conservative and the port's stack at the
start of a call is not always the same), so nothing is *retained* when the heap
after the last window is at most :data:`NOISE_B` above the heap after the first
(the first window may still settle): over ``(WINDOWS - 1) * CYCLES`` = 1000 cycles,
one 16-B object retained every 333 cycles or more often fails. With the collector
off, the bytes of one cycle's float temporaries are measured too (MicroPython boxes
every float result: 16 B each).
"""

import gc

from workload import Workload

CYCLES = 200
WINDOWS = 6
NOISE_B = 32
_state = {}


def main(args=()):
    w = _state["w"] = Workload(args[0] if args else "reduced")
    # the check's own check: a leak of one float every ``leak_every`` cycles must fail it
    _state["leak_every"] = int(args[1]) if len(args) > 1 else 0
    _state["leak"] = []
    for _ in range(20):
        w.cycle()
    _state["marks"] = []


def mark():
    _state["marks"].append(gc.mem_alloc())


def run():
    w = _state["w"]
    every = _state["leak_every"]
    for i in range(CYCLES):
        w.cycle()
        if every and i % every == 0:
            _state["leak"].append(w.f.t_s + 0.5)


def transient():
    w = _state["w"]
    gc.disable()
    a = gc.mem_alloc()
    for _ in range(10):
        w.cycle()
    b = gc.mem_alloc()
    gc.enable()
    _state["transient"] = (b - a) / 10.0


def report():
    w = _state["w"]
    m = _state["marks"]
    retained = m[-1] - m[1]  # after the first window: it may still settle (interning)
    cycles = (len(m) - 2) * CYCLES
    print(f"micropython {w.f.n}-state {w.variant} cycle: {retained} B retained over {cycles} "
          f"cycles (heap after collections {m} B), "
          f"{_state['transient']:.0f} B of float temporaries per cycle")
    if len(m) != WINDOWS + 1 or retained > NOISE_B or list(w.f.rejected) != [0, 0, 0]:
        raise AssertionError(f"the {w.f.n}-state cycle retained {retained} B over {cycles} "
                             f"cycles (rejected updates {list(w.f.rejected)})")
    print("2 passed, 0 failed")
    return {"n": w.f.n, "variant": w.variant, "retained_b": retained, "transient_b_per_cycle": _state["transient"]}


_MARK = "import gc\ngc.collect()\nalloc_check.mark()"
TOP_LEVEL_CALLS = ((_MARK, "alloc_check.run()") * WINDOWS + (_MARK, "alloc_check.transient()",
                   "_halfsat_out = alloc_check.report()"))
