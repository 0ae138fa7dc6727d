"""Single-event upsets: bit flips in the filter's state, covariance and loaded parameters.

Method. The App flies the paper orbit until its filter has converged; the
filter (:class:`flight.nav.mekf.Mekf`) is copied (``copy.deepcopy`` is exact) and
the App's calls into it over the next ``window_s`` are recorded. Each trial
takes a fresh copy, flips one random bit of one random float64 of one class
of memory, and replays the recorded calls (with the truth of each frame); the same
replay without the flip sets the harm bounds:

* ``state``: r, v and every estimated sensor-error block (the nominal state
  vector) and the quaternion;
* ``covariance``: any element of P (an off-diagonal flip breaks symmetry);
* ``params``: the loaded parameters under :class:`flight.fsw.param_guard.ParamGuard`'s CRC.

Detection is judged where the seal cannot help by construction (issue 18: the trial
used to seal, flip and verify). Each flip is made in the filter's memory at a random
time of a random frame of the replay (:func:`_place_flip`), stratified half *between*
the filter's operations (in a random gap between them) and half *inside* one (after
its work, before its exit seal: the worst case), and the replay is
checked as the App checks it: the operation seal (the state sealed at each operation's
exit, verified with the unit norm of q at the next one's entry and at the frame start), the parameter CRC, the
invariants every 0.1 s, the filter's divergence test; the App's action is applied at the
first finding. Harm is judged against the scenario **truth**, not by a detector: the
filter claiming to be healthy while its attitude or position error against the truth
exceeds the bounds the unflipped replay sets (:func:`_harm_bounds`). Recovered: healthy,
P positive definite, within those bounds and the absolute attitude bound
(hil.faults.result.RECOVERED_ATT_DEG) against the truth at the window end.
:func:`run_outside_seal` upsets the memory this replay never touches (the filter's
steering scalars and working arrays, the App's scalars, the executive) in the App in
the loop.
"""

from __future__ import annotations

import copy
import math
import random
import struct
from pathlib import Path

import numpy as np

from flight.math import quat
from flight.nav.mekf import MekfStatus
from flight.fsw.param_guard import PARAM_SCALARS, ParamGuard, Upset
from hil.faults.result import CampaignResult
from hil.faults.common import build_app

__all__ = ["run_seu", "flip_bit", "SEU_CLASSES"]

SEU_CLASSES = ("state", "covariance", "params")


def flip_bit(arr: np.ndarray, index: int, bit: int) -> None:
    """Flip bit ``bit`` of element ``index`` of ``arr`` (float64: 0 = mantissa LSB, 63 =
    sign; a narrower element, such as a bool, takes ``bit`` modulo its width in bits).
    Little-endian memory, as on x86 and the Pi's ARM cores."""
    flat = arr.reshape(-1)
    b = flat[index : index + 1].view(np.uint8)
    bit %= 8 * b.size
    b[bit // 8] ^= np.uint8(1 << (bit % 8))


def _flip_scalar(obj, name: str, bit: int) -> None:
    (u,) = struct.unpack("<Q", struct.pack("<d", getattr(obj, name)))
    setattr(obj, name, struct.unpack("<d", struct.pack("<Q", u ^ (1 << bit)))[0])


def _record(app, world, t_from: float, t_to: float):
    """Run the App to ``t_to``; the filter copy at ``t_from``, the calls after it (a
    ``("frame", None, None)`` marker at each frame start) and the truth at each frame end
    (attitude, position at the filter time)."""
    exe = app.exe
    calls: list = []
    truth: list = []
    base = None
    exe.start(app.clock.now_ns())
    while app.now_s() < t_to:
        if base is not None:
            calls.append(("frame", None, None))
        exe.step()
        if base is not None:
            ki = world.index(app.mekf.t_s)
            truth.append((np.array(world.q_body_eci_at(ki)), np.array(world.r_eci_at(ki))))
        if base is None and app.now_s() >= t_from and app.filter_healthy():
            mk = app.mekf
            base = copy.deepcopy(mk)

            def rec(name, fn):
                def w(*a, **k):
                    calls.append((name, tuple(np.array(x) if isinstance(x, np.ndarray) else x
                                             for x in a), {kk: (np.array(v) if isinstance(
                                                 v, np.ndarray) else v) for kk, v in k.items()}))
                    return fn(*a, **k)
                return w
            for name in ("propagate", "update_gps_position", "update_gps_velocity",
                         "update_quaternion"):
                setattr(mk, name, rec(name, getattr(mk, name)))
    return base, calls, truth


_NOT_HEALTHY = int(MekfStatus.DIVERGED | MekfStatus.REINIT_PENDING | MekfStatus.NOT_INITIALIZED)
_NO_INVARIANTS = int(MekfStatus.REINIT_PENDING | MekfStatus.NOT_INITIALIZED)
_NOT_PROPAGATED = int(MekfStatus.IMU_INVALID | MekfStatus.TIME_BACKWARDS | MekfStatus.TIME_JUMP
                      | MekfStatus.REINIT_PENDING | MekfStatus.NOT_INITIALIZED)
"""As flight/app/app.py's: while re-initialising the state is not judged."""


def _replay(mk, calls, guard=None, on_frame=None, flip=None) -> None:
    """Replay the recorded calls on ``mk`` the way the App makes them: with ``guard``, the
    frame start's verify and check, every operation's entry verify (seal and unit
    quaternion) and exit seal (flight/app/app.py ``_filter_enter`` / ``_filter_leave``); ``on_frame(mk, frame,
    found)`` at each frame start with what the frame-start and entry checks found since
    the last one; ``flip``: ``(call index, "before" | "inside", apply)``: the upset made
    before that call's entry check, or inside it (after its work, before its exit seal)."""
    frame = -1
    found = 0
    for i, (name, a, k) in enumerate(calls):
        if flip is not None and flip[0] == i and flip[1] == "before":
            flip[2]()
        if name == "frame":
            frame += 1
            if guard is not None:
                found |= guard.verify() | guard.check()
            if on_frame is not None:
                found = on_frame(mk, frame, found)
            continue
        if guard is not None:
            found |= guard.verify()
            if not int(mk.status) & _NO_INVARIANTS:
                found |= guard.unit_quaternion()
            if found and on_frame is not None:  # the App acts at once (_on_upset)
                found = on_frame(mk, frame, found)
        prop = name == "propagate" and guard is not None
        if prop:
            guard.motion_begin()
        st = getattr(mk, name)(*a, **k)
        if flip is not None and flip[0] == i and flip[1] == "inside":
            flip[2]()
        if prop and not int(st) & _NOT_PROPAGATED:
            found |= guard.motion_plausible()  # the App's check at the propagate's exit
            if found and on_frame is not None:
                found = on_frame(mk, frame, found)
        if guard is not None:
            guard.seal()


def _truth_err(mk, tr) -> tuple[float, float]:
    """(attitude error rad, position error m) of ``mk`` against the truth ``tr``."""
    q_true, r_true = tr
    da = quat.to_rotvec(quat.multiply(q_true, quat.conjugate(mk.q_body_eci)))
    e_att = float(np.linalg.norm(da))
    e_r = float(np.linalg.norm(mk.position_eci_m - r_true))
    return (e_att if math.isfinite(e_att) else math.inf, e_r if math.isfinite(e_r) else math.inf)


def _harm_bounds(twin_base, calls, truth) -> tuple[float, float]:
    """The harm bounds from the unflipped replay against the truth: attitude and position
    error allowed while the filter claims to be healthy, each the larger of 3 times the
    unflipped filter's largest sigma and twice its largest error against the truth over
    the window (so the nominal filter itself never counts as harmed)."""
    tw = copy.deepcopy(twin_base)
    acc = {"att": 0.0, "r": 0.0, "s_att": 0.0, "s_r": 0.0}

    def on_frame(m, f, found):
        if f % 10 == 0 and 1 <= f <= len(truth):
            ea, er = _truth_err(m, truth[f - 1])
            acc["att"], acc["r"] = max(acc["att"], ea), max(acc["r"], er)
            acc["s_att"] = max(acc["s_att"], float(np.max(m.sigma("att"))))
            acc["s_r"] = max(acc["s_r"], float(np.max(m.sigma("r"))))
        return found
    _replay(tw, calls, on_frame=on_frame)
    return (max(3.0 * acc["s_att"] * math.sqrt(3.0), 2.0 * acc["att"]),
            max(3.0 * acc["s_r"] * math.sqrt(3.0), 2.0 * acc["r"]))






def run_seu(scn, *, quick: bool, seed: int, work, trials=None) -> CampaignResult:
    """``trials`` bit flips per class of :data:`SEU_CLASSES` (default 20 quick, 1000 full)."""
    per_class = trials if trials is not None else (20 if quick else 1000)
    window = 5.0
    app, world, link, key = build_app(scn, 40.0, work, run_index=seed % 1000)
    base, calls, truth = _record(app, world, 25.0, 25.0 + window)
    period = 1.0 / app.cfg["executive"]["frame_rate_hz"]
    app.shutdown()
    bounds = _harm_bounds(base, calls, truth)
    frames = _frames(calls)
    rng = random.Random(seed)
    res = CampaignResult("seu")
    per = {c: {"trials": 0, "between_operations": 0, "inside_operation": 0,
               "between_detected_by_seal": 0, "detected": 0, "by_operation_seal": 0,
               "by_entry_unit_q": 0, "by_motion": 0,
               "by_invariants": 0, "by_crc": 0, "by_divergence": 0, "undetected_harmless": 0,
               "undetected_harmful": 0, "harmful_before_detection": 0, "recovered": 0,
               "position_outside_3sigma": 0, "raised": 0} for c in SEU_CLASSES}
    res.details = {"per_class": per, "window_s": window,
                   "harm_bounds": {"attitude_deg": round(math.degrees(bounds[0]), 3),
                                   "position_m": round(bounds[1], 3)}}
    ctx = {"base": base, "calls": calls, "truth": truth, "bounds": bounds,
           "frames": frames, "period": period}
    for _ in range(per_class):
        for cls in SEU_CLASSES:
            _trial(cls, ctx, rng, res, per[cls])
    n_out = trials if trials is not None else (4 if quick else 100)
    out = run_outside_seal(scn, quick=quick, seed=seed, work=Path(work) / "outside", per_class=n_out)
    res.details["outside_seal"] = out
    for c in out["per_class"].values():
        res.trials += c["trials"]
        res.injected += c["trials"]
        res.detected += c["detected_in_frame"]  # the between-frames seal is by construction
        for _ in range(c["recovered"]):
            res.note_recovery(0.0)
    res.recovery_s = max(res.recovery_s, *(c["recovery_s_max"] for c in out["per_class"].values()))
    res.crashes += out["unexpected_task_errors"] + (1 if out["crashed"] else 0)
    return res


def _frames(calls) -> list:
    """Per recorded frame: (index of its marker in ``calls``, [call indices of its
    operations])."""
    out = []
    for i, (name, _, _) in enumerate(calls):
        if name == "frame":
            out.append((i, []))
        elif out:
            out[-1][1].append(i)
    return out


def _place_flip(ctx, rng: random.Random) -> tuple:
    """Where in the replay the upset lands: a frame in the window's first second, then,
    stratified (half each, so the residual is measured), *inside* one of its filter
    operations (uniformly among them: after its work, before its exit seal, the worst case
    for the seal) or *between* them (uniformly among the gaps: before the entry check of
    one of its operations, or after the last one, i.e. before the next frame's check).
    Host timing plays no part, so the figures are the same on any machine and executor.
    Returns (call index, "before" | "inside")."""
    frames = ctx["frames"]
    f = rng.randrange(1, min(len(frames) - 1, round(1.0 / ctx["period"])))
    ops = frames[f][1]
    if rng.random() < 0.5 and ops:
        return ops[rng.randrange(len(ops))], "inside"
    k = rng.randrange(len(ops) + 1)
    return (ops[k] if k < len(ops) else frames[f + 1][0]), "before"


def _draw_flip(cls: str, mk, rng: random.Random) -> tuple:
    """A random upset of memory class ``cls``: (target, index, bit)."""
    bit = rng.randrange(64)
    if cls == "state":
        if rng.random() < 4 / (mk.n + 1):
            return ("q", rng.randrange(4), bit)
        idx = rng.randrange(mk.n - 3)
        return ("_xs", idx + 3 if idx >= 6 else idx, bit)  # slot 6..8 (attitude) is scratch
    if cls == "covariance":
        return ("P", rng.randrange(mk.n * mk.n), bit)
    k = rng.randrange(2 + len(mk.stats) + len(PARAM_SCALARS))
    if k < 2 + len(mk.stats):
        a = _param_array(mk, k)
        return (f"param{k}", rng.randrange(a.size), bit)
    return (PARAM_SCALARS[k - 2 - len(mk.stats)], -1, bit)


def _param_array(mk, k: int) -> np.ndarray:
    return [mk.P0_diag, mk.lever_arm_body_m, *(s.threshold for s in mk.stats)][k]


def _apply_flip(mk, spec: tuple) -> None:
    target, idx, bit = spec
    if target in ("q", "_xs", "P"):
        flip_bit(getattr(mk, target), idx, bit)
    elif target.startswith("param"):
        flip_bit(_param_array(mk, int(target[5:])), idx, bit)
    else:
        _flip_scalar(mk, target, bit)


def _app_recovery(mk) -> None:
    """The App's action on a state / covariance upset (flight/app/app.py task_guard_check):
    ``Mekf.request_reinit()``, which also resets implausible sensor-error estimates."""
    mk.request_reinit()


def _trial(cls, ctx, rng, res, p) -> None:
    """One upset of class ``cls`` at a random time of a random frame (:func:`_place_flip`),
    made in the filter's memory (not through an API that seals), the replay checked as
    the App checks it (:func:`_replay`): the frame-start verify and parameter CRC, the
    operation seal (every operation's entry verify, exit seal), the invariants every 10
    frames, the filter's own divergence test. On the first finding the App's action is
    applied there (parameters repaired; otherwise ``Mekf.request_reinit()``).

    Harm is judged against the **truth** of the scenario, not by any detector: harmful
    when, at any 0.1 s check after the flip, the filter claims to be healthy (not
    re-initialising, not diverged) while its attitude or position error against the
    truth exceeds the bounds (:func:`_harm_bounds`). Recovered (a detected upset): at the
    window end healthy, P positive definite, within the bounds and under the absolute
    attitude bound (hil.faults.result.RECOVERED_ATT_DEG) against the truth.
    """
    base, calls, truth = ctx["base"], ctx["calls"], ctx["truth"]
    b_att, b_r = ctx["bounds"]
    mk = copy.deepcopy(base)
    spec = _draw_flip(cls, mk, rng)
    where, how = _place_flip(ctx, rng)
    g = ParamGuard(mk)  # its own: the seal and motion scratch are views of mk's arrays
    g.seal()
    res.trials += 1
    res.injected += 1
    p["trials"] += 1
    p["inside_operation" if how == "inside" else "between_operations"] += 1
    st = {"flipped": False, "seen": None, "harm": False}

    def apply():
        _apply_flip(mk, spec)
        st["flipped"] = True

    def on_frame(m, f, found):
        if st["flipped"] and st["seen"] is None:
            how_seen = ""
            if found & int(Upset.PARAM_CRC):
                how_seen = "crc"
            elif found & int(Upset.IMPLAUSIBLE_MOTION) and not found & int(Upset.STATE_SEAL):
                how_seen = "motion"
            elif found & int(Upset.NON_UNIT_Q) and not found & int(Upset.STATE_SEAL):
                how_seen = "entry_unit_q"
            elif found:
                how_seen = "operation_seal"
            elif f % 10 == 0:
                if g.invariants():
                    how_seen = "invariants"
                elif m.status & MekfStatus.DIVERGED:
                    how_seen = "divergence"
            elif m.status & MekfStatus.DIVERGED:
                how_seen = "divergence"
            if how_seen:
                st["seen"] = how_seen
                if how_seen == "crc":
                    g.repair()
                elif how_seen != "divergence":
                    _app_recovery(m)  # the filter's divergence handling restarts it itself
                g.seal()
        if (st["flipped"] and st["seen"] is None and f % 10 == 0 and 1 <= f <= len(truth)
                and not int(m.status) & _NOT_HEALTHY and _beyond(m, truth[f - 1], b_att, b_r)):
            st["harm"] = True
        return 0

    try:
        _replay(mk, calls, guard=g, on_frame=on_frame, flip=(where, how, apply))
    except Exception as exc:  # noqa: BLE001 - the executive isolates a raising task
        p["raised"] += 1
        res.details.setdefault("raised", []).append(f"{cls} {spec}: {exc!r}")
        return
    ok_end = (not int(mk.status) & _NOT_HEALTHY and mk._cholesky_ok()
              and not _beyond(mk, truth[-1], b_att, b_r))
    if st["seen"] is not None:
        res.detected += 1
        p["detected"] += 1
        p[f"by_{st['seen']}"] += 1
        if how == "before" and st["seen"] == "operation_seal":
            p["between_detected_by_seal"] += 1
        if st["harm"]:
            p["harmful_before_detection"] += 1
        if ok_end:
            res.note_recovery(0.0)
            p["recovered"] += 1
        else:
            res.details.setdefault("not_recovered", []).append([cls, *spec, how])
    elif not st["harm"] and ok_end:
        p["undetected_harmless"] += 1
        res.note_recovery(0.0)
        p["recovered"] += 1
    else:
        p["undetected_harmful"] += 1
        res.details.setdefault("undetected_harmful", []).append([cls, *spec, how])
    if np.any(np.abs(mk.position_eci_m - truth[-1][1]) > 3.0 * mk.sigma("r")):
        # attitude is the stated promise; a position still off at the window end is reported
        p["position_outside_3sigma"] += 1


def _beyond(mk, tr, b_att: float, b_r: float) -> bool:
    """``mk``'s error against the truth ``tr`` beyond what it may be: attitude above the
    larger of ``b_att`` and its own 3-sigma (norm of three axes) or above the absolute
    bound (hil.faults.result.RECOVERED_ATT_DEG); position above the larger of ``b_r`` and
    its own 3-sigma (a filter restarted after a detection claims, and may have, the
    larger errors of a fresh start; a flip that only inflates P keeps the filter honest)."""
    from hil.faults.result import RECOVERED_ATT_DEG

    ea, er = _truth_err(mk, tr)
    k = 3.0 * math.sqrt(3.0)
    s_att = float(np.max(mk.sigma("att")))
    s_r = float(np.max(mk.sigma("r")))
    if not (math.isfinite(s_att) and math.isfinite(s_r)):
        return True
    return (ea > max(b_att, k * s_att) or ea >= math.radians(RECOVERED_ATT_DEG)
            or er > max(b_r, k * s_r))




# ---------------------------------------------------------------- outside the seal (issue 18)

OUTSIDE_CLASSES = ("filter_scalars", "rate_arrays", "app_scalars", "executive")
"""Memory the replay above never upsets: the filter's steering scalars (its time, status
word, rate-estimate counters: flight.fsw.param_guard.FILTER_SCALARS), its working arrays
(the rate-estimate means, the previous gyro sample: FILTER_ARRAYS), the App's own
steering values (the clock offset, the initialised flag, the guard's period:
flight.app.app.APP_SCALARS) and the executive's rate table and frame index."""

_HOLD_S = 1.0  # recovered for this long before the next upset


def _flip_value(x, bit: int):
    """``x`` (float, int or bool) with one bit of its representation flipped."""
    if type(x) is bool:
        return not x
    if type(x) is int:
        return x ^ (1 << (bit % 63))
    (u,) = struct.unpack("<Q", struct.pack("<d", float(x)))
    return struct.unpack("<d", struct.pack("<Q", u ^ (1 << bit)))[0]


def _draw_outside(cls: str, app, rng: random.Random):
    """(description, apply) of one random upset of class ``cls`` in the running App."""
    from flight.app.app import APP_SCALARS
    from flight.fsw.scalar_seal import owner_of
    from flight.fsw.param_guard import FILTER_ARRAYS, FILTER_SCALARS

    bit = rng.randrange(64)
    mk, exe = app.mekf, app.exe
    if cls == "filter_scalars":
        name = rng.choice([n for n in FILTER_SCALARS if hasattr(mk, n)])
        return f"Mekf.{name} bit {bit}", lambda: setattr(mk, name, _flip_value(getattr(mk, name),
                                                                                bit))
    if cls == "rate_arrays":
        name = rng.choice([n for n in FILTER_ARRAYS if hasattr(mk, n)])
        arr = getattr(mk, name)
        i = rng.randrange(arr.size)
        return f"Mekf.{name}[{i}] bit {bit}", lambda: flip_bit(arr, i, bit)
    if cls == "app_scalars":
        name = rng.choice(APP_SCALARS)
        obj, attr = owner_of(app, name)  # (dotted: a member's attribute)
        return f"App.{name} bit {bit}", lambda: setattr(obj, attr, _flip_value(getattr(obj, attr),
                                                                                bit))
    k = rng.randrange(len(exe.groups) * 2 + 2)
    if k < 2 * len(exe.groups):
        g, field = exe.groups[k // 2], ("divisor", "offset")[k % 2]
        return (f"RateGroup[{g.name}].{field} bit {bit % 63}",
                lambda: setattr(g, field, _flip_value(getattr(g, field), bit)))
    name = ("frame", "_next_ns")[k - 2 * len(exe.groups)]
    return f"Executive.{name} bit {bit % 63}", lambda: setattr(exe, name,
                                                               _flip_value(getattr(exe, name), bit))


def run_outside_seal(scn, *, quick: bool, seed: int, work, per_class: int) -> dict:
    """Upsets of :data:`OUTSIDE_CLASSES` in the App in the loop, one at a time, each
    between frames (the scalar seal's or the executive's check sees it at the next frame
    start) or inside a frame (in the checkpoint task: after the frame's check, before its
    seal, so only the per-frame plausibility checks can see it). Detected: an
    UPSET_DETECTED event or an executive repair. Recovered: attitude inside the filter's
    3 sigma and under the absolute bound (hil.faults.result.RECOVERED_ATT_DEG) against the
    truth, held 1 s, within RECOVERY_BOUND_S."""
    from hil.faults.result import RECOVERED_ATT_DEG, RECOVERY_BOUND_S, recovered
    from hil.faults.common import TaskErrors

    rng = random.Random(seed * 7919 + 18)
    n_trials = per_class * len(OUTSIDE_CLASSES)
    dur = 40.0 + n_trials * (RECOVERY_BOUND_S + 8.0)
    app, world, link, key = build_app(scn, dur, work, run_index=seed % 1000)
    errs = TaskErrors(app.exe)
    exe = app.exe
    out = {c: {"trials": 0, "between_frames": 0, "in_frame": 0, "detected_between": 0,
               "detected_in_frame": 0, "undetected_harmless": 0, "undetected_harmful": 0,
               "recovered": 0, "recovery_s_max": 0.0} for c in OUTSIDE_CLASSES}
    failures: list = []
    order = [c for _ in range(per_class) for c in OUTSIDE_CLASSES]
    rng.shuffle(order)
    exe.start(app.clock.now_ns())
    rate = app.cfg["executive"]["frame_rate_hz"]

    def step_until(pred, limit_s):
        t_end = app.now_s() + limit_s
        while app.now_s() < t_end:
            exe.step()
            if pred():
                return True
        return False

    def settled():
        return recovered(app, world)

    crashed = None
    try:
        step_until(lambda: app.now_s() > 30.0 and settled(), 40.0)
        hold = {"t": None}

        def held():
            if settled():
                if hold["t"] is None:
                    hold["t"] = app.now_s()
                return app.now_s() - hold["t"] >= _HOLD_S
            hold["t"] = None
            return False
        for cls in order:
            hold["t"] = None
            if not step_until(held, RECOVERY_BOUND_S):
                failures.append([cls, "did not settle before the upset"])
                continue
            p = out[cls]
            p["trials"] += 1
            what, apply = _draw_outside(cls, app, rng)
            in_frame = cls != "executive" and rng.random() < 0.5
            det0 = app.counters["upsets_detected"] + exe.integrity_repairs
            if in_frame:
                task = exe.task("checkpoint")
                real = task.fn

                def once(real=real, task=task, apply=apply):
                    apply()
                    task.fn = real
                    return real()
                task.fn = once
                p["in_frame"] += 1
            else:
                apply()
                p["between_frames"] += 1
            t0 = app.now_s()
            hold["t"] = None
            ok = step_until(held, RECOVERY_BOUND_S + _HOLD_S)
            detected = app.counters["upsets_detected"] + exe.integrity_repairs > det0
            if detected:
                p["detected_in_frame" if in_frame else "detected_between"] += 1
            elif ok:
                p["undetected_harmless"] += 1
            else:
                p["undetected_harmful"] += 1
            if ok:
                p["recovered"] += 1
                p["recovery_s_max"] = round(max(p["recovery_s_max"], hold["t"] - t0), 3)
            else:
                failures.append([cls, what, "in frame" if in_frame else "between frames",
                                 "detected" if detected else "undetected"])
            for _ in range(round(rate)):  # 1 s before the next upset
                exe.step()
    except Exception as exc:  # noqa: BLE001 - an exception out of the App is a crash
        crashed = repr(exc)
    app.shutdown()
    return {"per_class": out, "not_recovered": failures, "task_errors": dict(errs.counts),
            "unexpected_task_errors": errs.unexpected, "crashed": crashed,
            "recovered_att_deg": RECOVERED_ATT_DEG}
