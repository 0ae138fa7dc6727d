"""Benchmark: the whole App in the loop on the streaming world, as the soak flies it (one JSON).

Run ``python bench/app_loop.py [--sim-s S] [--repeats N] [--no-split]``.

What is timed (``app_speed_x``, simulated seconds per wall second, median of
``--repeats``): :func:`hil.faults.common.build_app` with
:class:`hil.loop.emulation.StreamingOrbitWorld` and the null link, exactly as
:func:`hil.faults.soak.soak_app` builds it (every task wrapped by
:class:`hil.faults.common.TaskErrors`), then ``--sim-s`` simulated seconds of
``exe.step()`` from the cold start, with the soak's once-per-second checks
(covariance Cholesky, attitude against the truth within 3 sigma). World chunk
generation is inside the timed loop, as in the soak. Not timed: the App's
construction (``build_s`` reports it) and the soak's ``tracemalloc`` windows
(:class:`hil.faults.soak.MemWatch`: an instrument that slows the loop to
~20x real time while it traces, 20 s of every ``duration/12`` (at least 60 s);
``tracemalloc_window_x`` reports the loop speed inside one such window, placed
as MemWatch places them, for reference).
``app_speed_x_cpu`` is the same against the process CPU time (all threads:
the checkpoint writer included), which the shared machine disturbs less.

Target (issue 11): >= 60x real time on one core (24 h simulated in <= 24 min).

Baseline in the same run (``filter_only_speed_x``, runs interleaved with the
App's so both see the same load): the MEKF alone fed by the same streaming
world at the same rates (IMU 100 Hz, GPS 5 Hz, derived quaternion 5 Hz: the
loop of :func:`hil.faults.soak.soak_filter`, tracemalloc windows off; world
chunk generation included, no drivers, device models, executive, TRIAD,
telemetry, guard or checkpoints), so the cost of everything the App adds
around the filter is about ``frame_us - filter_only_frame_us``. The machine
is shared: compare figures of one run, or interleave runs of two trees.

The App frame profile (``--repeats`` extra runs of ``--sim-s``, unless
``--no-split``; per-key medians): ``split_us_per_frame`` is the microseconds per
frame (10 ms of simulated time) of each executive task (its mean over all frames,
including frames where its group does not run), of the world (``world_advance``:
truth chunks, device register models, NMEA bursts, at every wake-up) and of the
soak checks; ``executive_and_rest`` is what is left of the loop (the executive's
own bookkeeping: sleeps, jitter and load statistics, the task isolation wrappers
and the timers). ``app_frame_us`` is the App's whole cost per frame: the loop less
the world and the soak checks (what the OBC runs). ``detail_us_per_frame`` times
parts inside the tasks (already counted in their task): the guard's state-seal
verify, parameter CRC, time check, invariants, rate check and seals, the App's
own scalar seal, the telemetry's packing and sending, the Earth orientation of
the snapshot, the executive's integrity check. ``--split-clock cpu`` (default)
times with this thread's CPU time (``time.thread_time_ns``), which a loaded machine
distorts far less than the wall clock (preemption is left out; cache and
frequency effects are not); each timer read is a system call (~0.5 us idle, ~1.7 us
at load 20 here), so the profile carries that cost: ``timer_us_per_frame`` estimates it
(the timed calls per frame times two reads, at ``timer_cost_us`` measured in the same run)
and ``app_frame_us_less_timers`` is the App's figure without it.

``--callgrind`` (instead of the timed runs): the App's load-independent cost, in
instructions per frame, under ``valgrind --tool=callgrind`` (this script runs itself
under it). After ``--cg-warm-s`` simulated seconds (the filter converged), ``--cg-frames``
frames are counted with collection on only inside ``exe.step`` and off inside the
world's ``advance_to`` (C trampolines compiled at run time name the regions; callgrind's
``--toggle-collect``), so ``app_instr_per_frame`` is what the OBC runs: the executive, every
task, the guard. Then as many frames again with a trampoline around each task and each
part named (``instr_per_frame``: inclusive counts per frame, less each call's trampoline,
``tramp_instr_per_call``, and the wrappers of the parts called inside it,
``wrapped_call_instr``, both calibrated on a no-op in the same run);
``executive_and_rest`` is ``app_instr_per_frame`` less the tasks. No soak checks run.
Needs valgrind and a C compiler; ~10 min on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_X = 60.0


def _app_run(scn, sim_s: float, work: Path, split: dict | None = None,
             trace_s: float = 0.0, split_clock: str = "cpu") -> dict:
    """One soak-like App run of ``sim_s``; wall / CPU seconds of the loop (and the split).

    ``trace_s`` > 0: after the timed loop, that many more simulated seconds under
    ``tracemalloc``, starting 10 s after a world chunk boundary as MemWatch places its
    windows (their speed is ``trace_window_x``; not in ``wall_s``)."""
    from hil.loop.emulation import StreamingOrbitWorld
    from hil.faults.result import within_3sigma
    from hil.faults.common import TaskErrors, build_app
    from hil.faults.soak import _pd

    t0 = time.perf_counter()
    lead_s = (math.ceil(sim_s / 60.0) * 60.0 + 10.0 - sim_s) if trace_s > 0 else 0.0
    app, world, link, _key = build_app(scn, sim_s + lead_s + trace_s, work, run_index=3,
                                       world_cls=StreamingOrbitWorld)
    link.keep = False
    exe = app.exe
    TaskErrors(exe)
    build_s = time.perf_counter() - t0
    # the split's timers: this thread's CPU time (the shared machine's preemption left
    # out) or the wall clock
    clock = time.thread_time_ns if split_clock == "cpu" else time.perf_counter_ns
    acc: dict[str, int] = {}
    ncalls = [0, 0]  # timed calls: the App's (tasks and details), the world's
    if split is not None:
        def timed(name, fn):
            acc[name] = 0
            k = 1 if name == "world_advance" else 0

            def run(*a):
                ncalls[k] += 1
                t = clock()
                try:
                    return fn(*a)
                finally:
                    acc[name] += clock() - t
            return run
        for t in exe.tasks:
            t.fn = timed(t.name, t.fn)
        world.advance_to = timed("world_advance", world.advance_to)
        acc["soak_checks"] = 0
        detail = _time_details(app, clock, ncalls)
    hz = app.cfg["executive"]["frame_rate_hz"]
    n = int(round(sim_s * hz))
    per_s = int(round(hz))
    exe.start(app.clock.now_ns())
    w0, c0, k0 = time.perf_counter(), time.process_time(), clock()
    for i in range(n):
        exe.step()
        if i % per_s == per_s - 1:
            tc = clock()
            _pd(app.mekf.covariance)
            if app.now_s() > 30.0:
                within_3sigma(app, world)
            if split is not None:
                acc["soak_checks"] += clock() - tc
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    loop_ns = clock() - k0
    out = {"wall_s": wall, "cpu_s": cpu, "build_s": build_s, "frames": n,
           "slips": exe.slips}
    if trace_s > 0:
        import tracemalloc

        for _ in range(int(round(lead_s * hz))):
            exe.step()
        tracemalloc.start()
        w1 = time.perf_counter()
        for _ in range(int(round(trace_s * hz))):
            exe.step()
        out["trace_window_x"] = trace_s / (time.perf_counter() - w1)
        tracemalloc.stop()
    app.shutdown()
    if split is not None:
        split.update({k: v / 1000.0 / n for k, v in acc.items()})
        split["executive_and_rest"] = loop_ns / 1000.0 / n - sum(split.values())
        split["app_frame"] = loop_ns / 1000.0 / n - split["world_advance"] - split["soak_checks"]
        split["detail"] = detail.finish(n)
        # the timers' own cost inside the App's figure: two clock reads per timed App call,
        # one per world call (the other is inside world_advance), at this run's clock cost
        import timeit

        c_us = statistics.median(timeit.repeat(clock, number=20000, repeat=5)) / 20000 * 1e6
        split["timer_cost_us"] = c_us
        split["timer_us_per_frame"] = (2 * ncalls[0] + ncalls[1]) * c_us / n
    return out


class _Details:
    """Timers inside the tasks (guard seals and checks, telemetry packing, Earth orientation),
    installed for one split run and removed by :meth:`finish` (us per frame)."""

    def __init__(self, clock, ncalls: list | None = None) -> None:
        self.clock, self.acc, self.undo = clock, {}, []
        self.ncalls = ncalls if ncalls is not None else [0, 0]  # (App, world) timed calls

    def wrap(self, owner, attr: str, name: str) -> None:
        fn, acc, clock, ncalls = getattr(owner, attr), self.acc, self.clock, self.ncalls
        acc[name] = 0
        had = attr in getattr(owner, "__dict__", {})

        def run(*a, **k):
            ncalls[0] += 1
            t = clock()
            try:
                return fn(*a, **k)
            finally:
                acc[name] += clock() - t
        setattr(owner, attr, run)
        self.undo.append((owner, attr, fn if had else None))

    def proxy(self, holder, attr: str, method: str, name: str) -> None:
        """``holder.attr`` replaced by a proxy timing its ``method`` (for slotted objects)."""
        target = getattr(holder, attr)

        class _Proxy:
            def __getattr__(self, a):
                return getattr(target, a)
        p = _Proxy()
        p.__dict__[method] = getattr(target, method)
        setattr(holder, attr, p)
        self.wrap(p, method, name)
        self.undo.insert(0, (holder, attr, target))

    def finish(self, n: int) -> dict:
        for owner, attr, fn in reversed(self.undo):
            if fn is None:
                delattr(owner, attr)
            else:
                setattr(owner, attr, fn)
        return {k: v / 1000.0 / n for k, v in self.acc.items()}


def _time_details(app, clock, ncalls: list) -> _Details:
    """The parts of guard_check / guard_seal / nav_snapshot / telemetry the profile names.
    ``ParamGuard`` is wrapped on its class (a rebuilt filter gets a new guard)."""
    from flight.fsw.param_guard import ParamGuard

    d = _Details(clock, ncalls)
    d.wrap(ParamGuard, "verify", "guard_check.state_seal_verify")  # state CRC + filter scalars
    d.wrap(ParamGuard, "check", "guard_check.param_crc")
    d.wrap(ParamGuard, "time_plausible", "guard_check.time_check")
    d.wrap(ParamGuard, "invariants", "guard_check.invariants")
    d.wrap(ParamGuard, "rate_plausible", "guard_check.rate_plausible")
    d.wrap(ParamGuard, "seal", "guard_seal.state_seal")
    if app._app_seal is not None:
        d.wrap(app._app_seal, "verify", "guard_check.app_scalar_verify")
        d.wrap(app._app_seal, "seal", "guard_seal.app_scalar_seal")
    d.proxy(app, "_eo", "update", "nav_snapshot.earth_orientation")  # slotted: a proxy
    if app.telemetry is not None:
        d.wrap(app.telemetry, "tick", "telemetry.pack_and_send")
    d.wrap(app.exe, "_check_integrity", "executive.integrity_check")
    return d


def _filter_run(scn, sim_s: float) -> float:
    """Wall seconds of the filter-only soak loop over ``sim_s`` (tracemalloc windows off)."""
    from hil.faults import soak as faults_soak

    class _NoTrace(faults_soak.MemWatch):
        def tick(self, t_s):
            pass

    saved, faults_soak.MemWatch = faults_soak.MemWatch, _NoTrace
    try:
        t = time.perf_counter()
        faults_soak.soak_filter(scn, sim_s, 3)
        return time.perf_counter() - t
    finally:
        faults_soak.MemWatch = saved


def _median_split(splits: list[dict]) -> dict:
    """Per-key medians of the split runs (``detail`` likewise)."""
    out = {k: statistics.median(s[k] for s in splits) for k in splits[0] if k != "detail"}
    out["detail"] = {k: statistics.median(s["detail"][k] for s in splits)
                     for k in splits[0]["detail"]}
    return out


_CG_PARTS = 40  # trampolines for the per-part counts
_CG_TOGGLES = ("hs_cg_frame_a", "hs_cg_frame_b", "hs_cg_world", "hs_cg_cal", "hs_cg_cal2")


def _cg_library(d: Path) -> Path:
    """Compile the trampolines, a CPython extension module ``_cg_tramp`` in ``d``: each
    ``name(fn, *args)`` returns ``fn(*args)`` from a C function of that name, for the
    regions callgrind toggles collection on (``_CG_TOGGLES``) and ``hs_cg_<k>`` per
    profiled part (their inclusive counts)."""
    import subprocess
    import sysconfig

    names = list(_CG_TOGGLES) + [f"hs_cg_{k}" for k in range(_CG_PARTS)]
    body = "".join(
        f"__attribute__((noinline)) PyObject *{n}(PyObject *s, PyObject *const *a, Py_ssize_t n)"
        f" {{ PyObject *r = PyObject_Vectorcall(a[0], a + 1, n - 1, NULL);"
        f" __asm__ volatile(\"\"); return r; }}\n" for n in names)
    table = "".join(f'{{"{n}", (PyCFunction)(void (*)(void)){n}, METH_FASTCALL, NULL}},\n'
                    for n in names)
    src = d / "_cg_tramp.c"
    src.write_text('#define PY_SSIZE_T_CLEAN\n#include <Python.h>\n' + body
                   + "static PyMethodDef m[] = {\n" + table + "{NULL, NULL, 0, NULL}};\n"
                   "static struct PyModuleDef md = {PyModuleDef_HEAD_INIT, \"_cg_tramp\", NULL,"
                   " -1, m};\nPyMODINIT_FUNC PyInit__cg_tramp(void) { return PyModule_Create(&md); }\n")
    lib = d / ("_cg_tramp" + sysconfig.get_config_var("EXT_SUFFIX"))
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    subprocess.run([cc, "-O1", "-fno-optimize-sibling-calls", "-shared", "-fPIC",
                    "-I", sysconfig.get_paths()["include"], "-o", str(lib), str(src)], check=True)
    return lib


class _CgWrap:
    """Calls of Python callables through named C trampolines (the child's side)."""

    def __init__(self, lib: Path) -> None:
        import importlib.util

        spec = importlib.util.spec_from_file_location("_cg_tramp", lib)
        self.lib = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(self.lib)
        self.names: dict[int, str] = {}
        self.calls: dict[int, int] = {}
        self.nested: dict[int, int] = {}  # calls of other parts made inside each part
        self._stack: list[int] = []

    def through(self, tramp: str, fn):
        """``fn`` called through trampoline ``tramp`` (positional arguments and result kept)."""
        t = getattr(self.lib, tramp)

        def call(*a):
            return t(fn, *a)
        return call

    def part(self, name: str, fn):
        k = len(self.names)
        if k >= _CG_PARTS:
            raise RuntimeError("more profiled parts than trampolines")
        self.names[k] = name
        self.calls[k] = self.nested[k] = 0
        t = getattr(self.lib, f"hs_cg_{k}")
        calls, nested, stack = self.calls, self.nested, self._stack

        def run(*a):
            calls[k] += 1
            for j in stack:  # every enclosing part sees this call's wrapper
                nested[j] += 1
            stack.append(k)
            try:
                return t(fn, *a)
            finally:
                stack.pop()
        return run


_TASK_NAMES = {"guard_check", "imu_read", "propagate", "gps_read", "gps_update", "attitude",
               "nav_snapshot", "telemetry", "health", "checkpoint", "guard_seal"}


def _cg_child(lib: Path, warm_s: float, frames: int, out: Path) -> None:
    """Under callgrind: the App warmed up, then counted frames (see the module docstring)."""
    from hil.faults.common import build_app
    from hil.loop.emulation import StreamingOrbitWorld
    from hil.world.scenario import load_scenario

    from flight.fsw.param_guard import ParamGuard

    w = _CgWrap(lib)
    scn = load_scenario("paper")
    sim_s = warm_s + 2.0 * frames / 100.0 + 2.0
    with tempfile.TemporaryDirectory() as d:
        app, world, link, _key = build_app(scn, sim_s, Path(d), run_index=3,
                                           world_cls=StreamingOrbitWorld)
        link.keep = False
        exe = app.exe
        hz = app.cfg["executive"]["frame_rate_hz"]
        exe.start(app.clock.now_ns())
        for _ in range(int(round(warm_s * hz))):
            exe.step()
        world.advance_to = w.through("hs_cg_world", world.advance_to)
        step_a = w.through("hs_cg_frame_a", exe.step)
        for _ in range(frames):
            step_a()
        # the breakdown: every task and the parts inside them, each through a trampoline
        for t in exe.tasks:
            t.fn = w.part(t.name, t.fn)
        for attr in ("verify", "check", "time_plausible", "invariants", "rate_plausible", "seal",
                     "unit_quaternion", "motion_begin", "motion_plausible"):
            setattr(ParamGuard, attr, w.part(f"guard.{attr}", getattr(ParamGuard, attr)))
        if app._app_seal is not None:
            for attr in ("verify", "seal"):
                setattr(app._app_seal, attr, w.part(f"app_seal.{attr}",
                                                    getattr(app._app_seal, attr)))
        g = app.guard
        g._state_crc = w.part("guard.state_crc", g._state_crc)
        for attr in ("verify", "seal"):
            setattr(g.scalars, attr, w.part(f"guard.scalars.{attr}", getattr(g.scalars, attr)))
        mk = app.mekf
        for attr in ("propagate", "_flush"):
            setattr(mk, attr, w.part(f"mekf.{attr}", getattr(mk, attr)))
        exe._check_integrity = w.part("executive.integrity_check", exe._check_integrity)
        app.imu.read = w.part("imu.driver_read", app.imu.read)
        world.bus.read_block = w.part("imu.bus_read_block (emulated)", world.bus.read_block)
        app._gyro_check = w.part("imu.gyro_check", app._gyro_check)
        app.att_meas.push_accel = w.part("imu.push_accel", app.att_meas.push_accel)
        step_b = w.through("hs_cg_frame_b", exe.step)
        for _ in range(frames):
            step_b()
        # calibration: 1000 bare calls of a no-op (cal), 1000 wrapped ones (cal2; the part
        # "calibration" counts them from inside its trampoline)
        def noop():
            return None
        wrapped = w.part("calibration", noop)

        def calibrate():
            for _ in range(1000):
                noop()

        def calibrate2():
            for _ in range(1000):
                wrapped()
        w.through("hs_cg_cal", calibrate)()
        w.through("hs_cg_cal2", calibrate2)()
        bad = app.counters["upsets_detected"]
        app.shutdown()
    out.write_text(json.dumps({"names": w.names, "calls": w.calls, "nested": w.nested,
                               "frames": frames,
                               "upsets_detected": bad}))


def _cg_inclusive(cg_out: Path) -> dict[str, int]:
    """Inclusive instruction counts of the trampolines (``callgrind_annotate --inclusive``)."""
    import re
    import subprocess

    txt = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100",
                          str(cg_out)], check=True, capture_output=True, text=True).stdout
    out: dict[str, int] = {}
    for line in txt.splitlines():
        m = re.match(r"\s*([\d,]+)\s.*?\b(hs_cg_\w+)\b", line)
        if m:
            out[m.group(2)] = max(out.get(m.group(2), 0), int(m.group(1).replace(",", "")))
    return out


def callgrind(warm_s: float, frames: int) -> dict:
    """Run this script's child under callgrind; instructions per frame (one JSON)."""
    import shutil
    import subprocess

    if shutil.which("valgrind") is None:
        raise SystemExit("--callgrind needs valgrind")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        lib = _cg_library(d)
        res, cg = d / "child.json", d / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}",
               *(f"--toggle-collect={n}" for n in _CG_TOGGLES),
               sys.executable, str(Path(__file__).resolve()), "--_cg-child", str(lib),
               str(warm_s), str(frames), str(res)]
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONHASHSEED": "0"})
        if r.returncode:
            raise SystemExit(f"the callgrind child failed:\n{r.stderr[-3000:]}")
        child = json.loads(res.read_text())
        inc = _cg_inclusive(cg)
    # per wrapped call: what the enclosing part sees beyond a bare call (wrap), and what
    # the part's own count holds beyond the body (tramp: its trampoline's call of it)
    kcal = next(k for k, v in child["names"].items() if v == "calibration")
    bare = inc.get("hs_cg_cal", 0) / 1000.0
    wrap = inc.get("hs_cg_cal2", 0) / 1000.0 - bare
    tramp = max(inc.get(f"hs_cg_{kcal}", 0) / 1000.0 - bare, 0.0)
    n = child["frames"]
    parts, tasks = {}, 0.0
    top = set(child["names"][k] for k in child["names"]) & _TASK_NAMES
    for k, name in child["names"].items():
        c = child["calls"][k]
        if c and name != "calibration":
            # own trampoline out, and the wrappers of the parts called inside it
            v = (inc.get(f"hs_cg_{k}", 0) - tramp * c - wrap * child["nested"][k]) / n
            parts[name] = round(v)
            if name in top:
                tasks += v
    parts["executive_and_rest"] = round(inc.get("hs_cg_frame_a", 0) / n - tasks)
    return {"bench": "app_loop --callgrind", "warm_s": warm_s, "frames": n,
            "app_instr_per_frame": round(inc.get("hs_cg_frame_a", 0) / n),
            "instrumented_frame_instr": round(inc.get("hs_cg_frame_b", 0) / n),
            "tramp_instr_per_call": round(tramp), "wrapped_call_instr": round(wrap),
            "calls_per_frame": {child["names"][k]: round(c / n, 3)
                                for k, c in child["calls"].items()},
            "instr_per_frame": dict(sorted(parts.items(), key=lambda kv: -kv[1])),
            "upsets_detected": child["upsets_detected"],
            "load_avg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=300.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-split", action="store_true", help="skip the per-task split runs")
    ap.add_argument("--split-clock", choices=("cpu", "wall"), default="cpu",
                    help="the split's timers: thread CPU time (default) or wall time")
    ap.add_argument("--callgrind", action="store_true",
                    help="instructions per frame under valgrind instead of the timed runs")
    ap.add_argument("--cg-warm-s", type=float, default=40.0)
    ap.add_argument("--cg-frames", type=int, default=1000)
    ap.add_argument("--_cg-child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._cg_child:
        lib, warm, frames, res = args._cg_child
        _cg_child(Path(lib), float(warm), int(frames), Path(res))
        return {}
    if args.callgrind:
        return callgrind(args.cg_warm_s, args.cg_frames)
    from hil.world.scenario import load_scenario

    scn = load_scenario("paper")
    sim_s = args.sim_s
    runs, filt = [], []
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        for r in range(max(args.repeats, 1)):  # interleaved: the same load for both
            runs.append(_app_run(scn, sim_s, Path(d) / f"app{r}", trace_s=20.0 if r == 0 else 0.0))
            filt.append(_filter_run(scn, sim_s))
        split = None
        if not args.no_split:
            splits = []
            for r in range(max(args.repeats, 1)):
                splits.append({})
                _app_run(scn, sim_s, Path(d) / f"split{r}", split=splits[-1],
                         split_clock=args.split_clock)
            split = _median_split(splits)
    wall = statistics.median(x["wall_s"] for x in runs)
    cpu = statistics.median(x["cpu_s"] for x in runs)
    f_wall = statistics.median(filt)
    n = runs[0]["frames"]
    out = {
        "sim_s": sim_s, "repeats": len(runs), "frames": n,
        "app_speed_x": round(sim_s / wall, 1),
        "app_speed_x_cpu": round(sim_s / cpu, 1),
        "app_speed_x_runs": [round(sim_s / x["wall_s"], 1) for x in runs],
        "frame_us": round(wall / n * 1e6, 1),
        "target_x": TARGET_X, "meets_target": sim_s / wall >= TARGET_X,
        "hours_24_wall_min": round(86400.0 / (sim_s / wall) / 60.0, 1),
        "baseline": {"filter_only_speed_x": round(sim_s / f_wall, 1),
                     "filter_only_frame_us": round(f_wall / n * 1e6, 1)},
        "build_s": round(statistics.median(x["build_s"] for x in runs), 2),
        "tracemalloc_window_x": round(runs[0].get("trace_window_x", float("nan")), 1),
        "slips": sum(x["slips"] for x in runs),
    }
    if split is not None:
        detail = split.pop("detail")
        out["split_clock"] = args.split_clock
        out["app_frame_us"] = round(split.pop("app_frame"), 1)
        out["timer_cost_us"] = round(split.pop("timer_cost_us"), 3)
        tu = split.pop("timer_us_per_frame")
        out["timer_us_per_frame"] = round(tu, 1)
        out["app_frame_us_less_timers"] = round(out["app_frame_us"] - tu, 1)
        out["app_frame_us_runs"] = [round(x["app_frame"], 1) for x in splits]
        out["app_frame_us_less_timers_runs"] = [round(x["app_frame"] - x["timer_us_per_frame"], 1)
                                                for x in splits]
        out["split_us_per_frame"] = {k: round(v, 1) for k, v in
                                     sorted(split.items(), key=lambda kv: -kv[1])}
        out["detail_us_per_frame"] = {k: round(v, 2) for k, v in sorted(detail.items())}
    out["load_avg_1min"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    return out


if __name__ == "__main__":
    _out = main()
    if _out:
        print(json.dumps(_out))
