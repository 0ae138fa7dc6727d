"""Single-event upsets: bit flips in the filter's state, covariance and loaded parameters.

Method. The App flies the paper orbit until its filter has converged; the
filter (:class:`flight.mekf.Mekf`) is copied (``copy.deepcopy`` is exact) and
the App's calls into it over the next ``window_s`` are recorded. Each trial
takes a fresh copy, flips one random bit of one random float64 of one class
of memory, and replays the recorded calls; the *unflipped twin* (the same
replay without the flip, run once) is the reference:

* ``state``: r, v and every estimated sensor-error block (the nominal state
  vector) and the quaternion;
* ``covariance``: any element of P (an off-diagonal flip breaks symmetry);
* ``params``: the loaded parameters under :class:`flight.param_guard.ParamGuard`'s CRC.

Detection (:class:`flight.param_guard.ParamGuard`, checked where the App would,
at the start of the next frame, then every 0.1 s of the replay): the seal
(state CRC between frames), the invariants (finite, unit q, exactly symmetric
and positive-definite P) and the filter's own divergence detection
(``MekfStatus.DIVERGED``), the parameter CRC. An upset found only by the seal
is also compared against the twin at the end of the window: *shown harmless*
when the attitude differs by less than 0.1 sigma and position / velocity by
less than 0.1 sigma. Recovery: parameters are repaired from the reference
(:meth:`ParamGuard.repair`); a state or covariance upset gets the App's
action (implausible sensor-error estimates back to nominal, then
``Mekf.request_reinit()``); recovered when the attitude is within 3 sigma of
the twin's with P positive definite. Reported besides: trials whose position
is still outside 3 sigma of the twin's at the end of the window, and upsets
that made the unguarded filter raise (``raised_without_guard``: the probe has
no guard; in the App the seal catches the flip before the next propagate).
"""

from __future__ import annotations

import copy
import math
import random
import struct

import numpy as np

from flight import quat
from flight.mekf import MekfStatus
from flight.param_guard import PARAM_SCALARS, ParamGuard
from hil.faults import CampaignResult
from hil.faults_common import build_app

__all__ = ["run_seu", "flip_bit", "SEU_CLASSES"]

SEU_CLASSES = ("state", "covariance", "params")


def flip_bit(arr: np.ndarray, index: int, bit: int) -> None:
    """Flip bit ``bit`` (0 = mantissa LSB, 63 = sign) of float64 element ``index`` of ``arr``."""
    flat = arr.reshape(-1)
    v = flat[index : index + 1].view(np.uint64)
    v ^= np.uint64(1) << np.uint64(bit)


def _flip_scalar(obj, name: str, bit: int) -> None:
    (u,) = struct.unpack("<Q", struct.pack("<d", getattr(obj, name)))
    setattr(obj, name, struct.unpack("<d", struct.pack("<Q", u ^ (1 << bit)))[0])


def _record(app, t_from: float, t_to: float):
    """Run the App to ``t_to``; the filter copy at ``t_from`` and the calls after it."""
    exe = app.exe
    calls: list = []
    base = None
    exe.start(app.clock.now_ns())
    while app.now_s() < t_to:
        exe.step()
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
    return base, calls


def _replay(mk, calls, guard=None, on_check=None) -> None:
    n = 0
    for name, a, k in calls:
        getattr(mk, name)(*a, **k)
        if name == "propagate":
            n += 1
            if on_check is not None and n % 10 == 0:
                on_check(mk)


def _diff_sigma(mk, twin) -> float:
    """Largest |difference| / sigma over attitude, position, velocity (twin's sigma)."""
    da = quat.to_rotvec(quat.multiply(twin.q_body_eci, quat.conjugate(mk.q_body_eci)))
    out = 0.0
    for d, s in ((da, twin.sigma("att")), (mk.position_eci_m - twin.position_eci_m, twin.sigma("r")),
                 (mk.velocity_eci_m_s - twin.velocity_eci_m_s, twin.sigma("v"))):
        r = np.abs(d) / s
        out = max(out, float(np.max(r))) if np.all(np.isfinite(r)) else math.inf
    return out


def _recovered(mk, twin) -> bool:
    if mk.status & (MekfStatus.DIVERGED | MekfStatus.REINIT_PENDING | MekfStatus.NOT_INITIALIZED):
        return False
    da = quat.to_rotvec(quat.multiply(twin.q_body_eci, quat.conjugate(mk.q_body_eci)))
    s = mk.sigma("att")
    return bool(np.all(np.abs(da) <= 3.0 * s)) and mk._cholesky_ok()


def run_seu(scn, *, quick: bool, seed: int, work, trials=None) -> CampaignResult:
    """``trials`` bit flips per class of :data:`SEU_CLASSES` (default 20 quick, 1000 full)."""
    per_class = trials if trials is not None else (20 if quick else 1000)
    window = 5.0
    app, world, link, key = build_app(scn, 40.0, work, run_index=seed % 1000)
    base, calls = _record(app, 25.0, 25.0 + window)
    app.shutdown()
    twin = copy.deepcopy(base)
    _replay(twin, calls)
    guard = ParamGuard(base)
    rng = random.Random(seed)
    res = CampaignResult("seu")
    per = {c: {"trials": 0, "detected": 0, "by_invariants": 0, "by_crc": 0, "seal_only": 0,
               "shown_harmless": 0, "seal_only_harmful": 0, "recovered": 0,
               "position_outside_3sigma": 0, "raised_without_guard": 0} for c in SEU_CLASSES}
    res.details = {"per_class": per, "window_s": window}
    for _ in range(per_class):
        for cls in SEU_CLASSES:
            _trial(cls, base, calls, twin, guard, rng, res, per[cls])
    return res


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
    """The App's action on a state / covariance upset (flight/app.py task_guard_check):
    ``Mekf.request_reinit()``, which also resets implausible sensor-error estimates."""
    mk.request_reinit()


def _trial(cls, base, calls, twin, guard, rng, res, p) -> None:
    mk = copy.deepcopy(base)
    spec = _draw_flip(cls, mk, rng)
    guard.mk = mk
    guard.seal()
    _apply_flip(mk, spec)
    res.trials += 1
    res.injected += 1
    p["trials"] += 1
    seal, inv, crc = guard.verify(), guard.invariants(), guard.check()
    if cls != "params":
        # what the invariants alone would have seen, and whether it mattered (twin);
        # the probe has no guard, so an exception out of the filter here is a finding
        # about the filter (recorded), not a crash of the guarded system
        probe = copy.deepcopy(base)
        _apply_flip(probe, spec)
        seen = {"inv": bool(inv)}

        def later(m):
            if not seen["inv"] and (guard.invariants() or m.status & MekfStatus.DIVERGED):
                seen["inv"] = True
        guard.mk = probe
        try:
            _replay(probe, calls, on_check=later)
            raised = None
        except Exception as exc:  # noqa: BLE001
            raised = f"{cls} {spec}: {exc!r}"
            p["raised_without_guard"] += 1
            res.details.setdefault("raised_without_guard", []).append(raised)
        guard.mk = mk
        if seen["inv"]:
            p["by_invariants"] += 1
        else:
            p["seal_only"] += 1
            if not raised and _diff_sigma(probe, twin) < 0.1:
                p["shown_harmless"] += 1
            else:
                p["seal_only_harmful"] += 1
                res.details.setdefault("seal_only_harmful", []).append(list(spec))
    try:
        if crc:
            p["by_crc"] += 1
            guard.repair()
        elif seal or inv:
            _app_recovery(mk)
        t0 = mk.t_s
        rec = {"t": None}

        def watch(m):
            if rec["t"] is None and _recovered(m, twin):
                rec["t"] = m.t_s - t0
        _replay(mk, calls, on_check=watch)
    except Exception as exc:  # noqa: BLE001 - an exception out of the filter is a crash
        res.crashes += 1
        res.details.setdefault("exceptions", []).append(f"{cls} {spec}: {exc!r}")
        return
    if seal or inv or crc:
        res.detected += 1
        p["detected"] += 1
    if np.any(np.abs(mk.position_eci_m - twin.position_eci_m) > 3.0 * mk.sigma("r")):
        # attitude is the stated promise; a position still off at the window end is reported
        p["position_outside_3sigma"] += 1
        res.details.setdefault("position_outside_3sigma", []).append([cls, *spec])
    if rec["t"] is not None and _recovered(mk, twin):
        res.note_recovery(rec["t"])
        p["recovered"] += 1
    else:
        res.details.setdefault("not_recovered", []).append([cls, *spec])
