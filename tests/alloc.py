"""Allocation measurement for flight-path tests (tracemalloc).

``measure(fn, cycles)`` warms ``fn`` up, then runs it ``cycles`` times under
tracemalloc and returns ``(net_bytes, peak_bytes)``: the memory gained over the second
half of the loop, in steady state (per-cycle lists, dicts, caches,
growing buffers), and the largest transient excess during the loop (numpy
temporaries: a 3-vector costs about 130 B, a 42-vector about 450 B, a 42x42
matrix about 14 KB). Python float temporaries cost 24-32 B each and are freed
at once. A flight function that allocates no arrays shows net <= 64 B and a
peak of a few hundred bytes at most, whatever the cycle count.
"""

import gc
import tracemalloc


def measure(fn, cycles=1000, attempts=3):
    """``(net, peak)`` of the best of up to ``attempts`` windows (see module docstring).

    tracemalloc counts every thread of the process, so a background thread left
    by an earlier test (an idle checkpoint writer finishing a late write, a
    ground-station receiver) can add a few hundred bytes to one window. The
    windows are measured with one frame per block (fast); a net above
    :data:`SUSPECT_NET_B` is measured again counting only the blocks whose
    allocation traceback passes through this module's call of ``fn`` (another
    thread's stack never does), and that figure is the net. The peak cannot be
    split by thread, so it is the smallest over the windows (a real per-cycle
    allocation shows in every window).
    """
    best_net, best_peak = None, None
    for _ in range(max(attempts, 1)):  # every window: a thread can spoil the peak of any one
        net, peak = _measure_once(fn, cycles)
        best_net = net if best_net is None else min(best_net, net)
        best_peak = peak if best_peak is None else min(best_peak, peak)
    if best_net > SUSPECT_NET_B:
        best_net = _measure_this_thread(fn, cycles)
    return best_net, best_peak


SUSPECT_NET_B = 64
"""Net bytes above which a window is measured again by thread (the tightest bound any
test asserts; below it the fast figure stands)."""


def _measure_once(fn, cycles):
    for _ in range(3):
        fn()
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start()
        tracemalloc.reset_peak()
        c0, _ = tracemalloc.get_traced_memory()
        half = max(cycles // 2, 1)
        for _ in range(half):
            fn()
        c_mid, _ = tracemalloc.get_traced_memory()
        for _ in range(half):
            fn()
        c1, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    finally:
        gc.enable()
    return c1 - c_mid, peak - c0


def _measure_this_thread(fn, cycles):
    """Net bytes of the second half of ``cycles`` calls, counting only the blocks
    allocated below this module's call of ``fn`` (deep tracebacks: ~10x slower)."""
    for _ in range(3):
        fn()
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start(_FRAMES)
        half = max(cycles // 2, 1)
        for _ in range(half):
            fn()
        s_mid = tracemalloc.take_snapshot()
        for _ in range(half):
            fn()
        s1 = tracemalloc.take_snapshot()
        tracemalloc.stop()
    finally:
        gc.enable()
    return _this_thread_bytes(s1) - _this_thread_bytes(s_mid)


_FRAMES = 64
"""Traceback depth kept per block: enough to reach this module's call of ``fn`` from the
deepest flight call chain (a block whose chain is deeper is not counted; 64 frames is
several times the deepest seen)."""
_HERE = (tracemalloc.Filter(True, __file__, all_frames=True),  # below the call of fn ...
         tracemalloc.Filter(False, __file__),  # ... not this module's own lines ...
         tracemalloc.Filter(False, tracemalloc.__file__, all_frames=True))  # ... nor snapshots


def _this_thread_bytes(snap):
    """Bytes of the blocks allocated below this module's frames (the measuring thread)."""
    return sum(t.size for t in snap.filter_traces(_HERE).traces)
