"""Benchmark: cost of the filter's operation seal (issue 18), one JSON.

Run ``python bench/op_seal.py [--sim-s S] [--repeats N] [--runs R]``.

The App (:func:`hil.faults.common.build_app`, the paper scenario, as the fault campaign
builds it) seals the filter at every operation's exit and verifies the seal at the next
operation's entry (``App._filter_enter`` / ``_filter_leave``). The baseline in the same run,
interleaved with it so both see the same load, is the arrangement before: no seal or
check around the operations, the filter sealed once at the frame end with the App's
scalars (``task_guard_seal``). Each repeat flies ``--sim-s`` simulated seconds from 40 s
after the cold start (the filter converged); the figure is wall microseconds per frame
(10 ms), median over the repeats of a run, and the median and range of ``--runs`` runs.

Also reported: the guard's calls alone on the converged filter (timeit, best of 5 x
2000): ``verify`` (state CRC-32C + scalar pack and compare) and ``seal`` (state CRC +
scalar pack + CRC), microseconds per call; per frame the new scheme adds one verify (at
the propagate's entry; the propagate's exit seal replaces the frame-end one) and, at the
5 Hz GPS position, velocity and attitude updates, a verify and a seal each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _old_arrangement(app) -> None:
    """The baseline: no operation seal; the filter sealed at the frame end."""
    app._filter_enter = lambda: None
    app._filter_leave = lambda: None

    def frame_end():
        if app.guard is not None:
            app.guard.seal()
            if app._app_seal is not None:
                app._app_seal.seal()
    app.exe.task("guard_seal").fn = frame_end


def _run(scn, sim_s: float, work: Path, old: bool) -> float:
    from hil.faults.common import build_app

    app, world, link, _key = build_app(scn, 40.0 + sim_s + 1.0, work, run_index=3)
    link.keep = False
    exe = app.exe
    exe.start(app.clock.now_ns())
    hz = app.cfg["executive"]["frame_rate_hz"]
    for _ in range(int(round(40.0 * hz))):
        exe.step()
    if old:
        _old_arrangement(app)
    n = int(round(sim_s * hz))
    t0 = time.perf_counter()
    for _ in range(n):
        exe.step()
    dt = time.perf_counter() - t0
    bad = app.counters["upsets_detected"]
    app.shutdown()
    if bad:
        raise RuntimeError(f"{bad} upsets detected in a nominal flight (false alarm)")
    return dt / n * 1e6


def _calls(scn, work: Path) -> dict:
    from hil.faults.common import build_app

    app, world, link, _key = build_app(scn, 41.0, work, run_index=3)
    exe = app.exe
    exe.start(app.clock.now_ns())
    for _ in range(4000):
        exe.step()
    g = app.guard
    g.seal()
    out = {}
    for name, fn in (("verify_us", g.verify), ("seal_us", g.seal)):
        out[name] = round(min(timeit.repeat(fn, number=2000, repeat=5)) / 2000 * 1e6, 2)
    app.shutdown()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    from hil.world.scenario import load_scenario

    scn = load_scenario("paper")
    load = [os.getloadavg()[0]]
    runs = []
    with tempfile.TemporaryDirectory() as d:
        calls = _calls(scn, Path(d) / "calls")
        for r in range(a.runs):
            new, old = [], []
            for k in range(a.repeats):
                new.append(_run(scn, a.sim_s, Path(d) / f"n{r}_{k}", old=False))
                old.append(_run(scn, a.sim_s, Path(d) / f"o{r}_{k}", old=True))
            runs.append({"op_seal_us_per_frame": statistics.median(new),
                         "baseline_us_per_frame": statistics.median(old),
                         "added_us_per_frame": statistics.median(
                             [x - y for x, y in zip(new, old, strict=True)])})
            load.append(os.getloadavg()[0])

    def summary(key):
        v = [r[key] for r in runs]
        return {"median": round(statistics.median(v), 1), "range": [round(min(v), 1),
                                                                    round(max(v), 1)]}

    print(json.dumps({"bench": "op_seal", "sim_s": a.sim_s, "repeats": a.repeats,
                      "runs": a.runs, "calls": calls,
                      **{k: summary(k) for k in ("op_seal_us_per_frame", "baseline_us_per_frame",
                                                 "added_us_per_frame")},
                      "per_run": [{k: round(v, 1) for k, v in r.items()} for r in runs],
                      "loadavg_1min": [round(x, 2) for x in load]}, indent=1))


if __name__ == "__main__":
    main()
