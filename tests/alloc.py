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
    ground-station receiver) can add a few hundred bytes to one window. A real
    per-cycle allocation shows in every window, so the smallest figures are
    kept (net and peak each the smallest over all windows).
    """
    best_net, best_peak = None, None
    for _ in range(max(attempts, 1)):  # every window: a thread can spoil the peak of any one
        net, peak = _measure_once(fn, cycles)
        best_net = net if best_net is None else min(best_net, net)
        best_peak = peak if best_peak is None else min(best_peak, peak)
    return best_net, best_peak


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
