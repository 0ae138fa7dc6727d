"""The upset guard's tasks of the App: ``guard_check`` at the frame start (seals of the
filter parameters and the App's scalars, time plausibility, invariants) and
``guard_seal`` at the frame end (the App's scalars; the filter is sealed at each of its
operations' exit, :meth:`GuardTasks._filter_leave`, and verified at the next entry,
:meth:`GuardTasks._filter_enter`), and the response to an upset (repair, clock
restart, filter re-initialisation). A mixin of :class:`flight.app.app.App`.
"""

from __future__ import annotations

import math

from flight.fsw.events import Severity

from flight.app.status import (
    _OFFSET_LEAK_S_PER_S, AppEvent, _PARAM_CRC, _SCALAR_SEAL, _BAD_TIME, _BAD_SCALAR,
    _NOT_STATE, _TIME_AHEAD_S, _NO_INVARIANTS)


class GuardTasks:
    """The upset guard's ``guard_check`` / ``guard_seal`` tasks and the upset response (mixed into App)."""

    def task_guard_check(self) -> None:
        """Frame start: parameter CRC and state seal every frame, invariants every
        ``frame_rate / guard.invariants_hz`` frames (docs/faults.md; ~50 us per run)."""
        g = self.guard
        if g is None:
            return
        bad = g.verify()
        app_seal = self._app_seal.verify() if self._app_seal is not None else 0
        if app_seal:
            bad |= _SCALAR_SEAL
        if not self._repair_failed:
            bad |= g.check()
        o, oc = self.offset_s, self._offset_copy
        if o != oc and (o == o or oc == oc):  # the offset is written with its copy only
            bad |= _BAD_TIME
        p = self._prop_t
        if self.initialized and p == p:
            # every frame, from the first propagated sample on: the filter time against
            # the App's copy of it and the executive clock (a flip inside a frame escapes
            # the seal, and a wrong filter time stops every IMU sample and gate)
            bad |= g.time_plausible(p, self.now_s() + self.offset_s, self._time_behind_s,
                                    _TIME_AHEAD_S + _OFFSET_LEAK_S_PER_S * self._sync_gap_s)
        self._guard_frame += 1
        if not 0 < self._guard_inv_every <= 10**6:  # (sealed; a flip inside a frame)
            self._guard_inv_every = self._guard_inv_default
        if self._guard_frame >= self._guard_inv_every:
            self._guard_frame = 0
            # before the start and while re-initialising the state is not yet meaningful
            if self.initialized and not (int(self.mekf.status) & _NO_INVARIANTS):
                bad |= g.invariants() | g.rate_plausible()
        if bad:
            self._on_upset(bad, app_seal == 3)

    def task_guard_seal(self) -> None:
        """Frame end: seal the App's steering scalars the frame's tasks produced. The
        filter is not sealed here: its seal is the one its last operation (or the last
        legitimate write) left (:meth:`_filter_leave`), so a flip after that operation,
        in the rest of this frame or between frames, breaks it and the next frame start
        (or the next operation's entry) sees it."""
        if self.guard is not None and self._app_seal is not None:
            self._app_seal.seal()

    def _filter_enter(self) -> int:
        """Entry of a filter operation (propagate, the GPS updates, the attitude update):
        the state, covariance, working arrays and steering scalars must be as the previous
        operation's exit (or the last legitimate write) sealed them. A flip between two
        operations inside a frame is thus found at the next one, not ~25 GPS rejections
        later (issue 18); it is handled as at the frame start (:meth:`_on_upset`: a scalar
        is restored from the sealed copy, a state or covariance upset re-initialises).
        Also the unit norm of q (``ParamGuard.unit_quaternion``): a quaternion element
        flipped inside the previous operation, after its work and before its exit seal,
        is sealed, but leaves q off the unit sphere. Cyclic path: two CRCs, a pack and
        four products, no allocation. Returns what was found (0: nothing); a task that
        reads the filter before its operation calls this before the first read and skips
        the epoch on an upset (the attitude task: the TRIAD is built from the filter's
        position, epoch and status)."""
        g = self.guard
        bad = 0
        if g is not None:
            bad = g.verify()
            if self.initialized and not (int(self.mekf.status) & _NO_INVARIANTS):
                bad |= g.unit_quaternion()  # (a restart replaces q: not judged then)
            if bad:
                self._on_upset(bad)
        return bad

    def _filter_leave(self) -> None:
        """Exit of a filter operation, or of a legitimate write to the filter (restart
        request, initialisation, restore, rate-estimate restart): seal what it left."""
        g = self.guard
        if g is not None:
            g.seal()

    def _on_upset(self, bad: int, app_unrepaired: bool = False) -> None:
        """The documented recovery (docs/faults.md): parameters from the sealed reference
        copy; a state/covariance upset re-initialises the filter from the next fix + TRIAD;
        a steering scalar changed between frames is put back from the sealed copy (by the
        seal itself); a filter time or clock offset inconsistent with the executive clock,
        or a scalar upset the seal could not undo, restarts the filter from the next fix +
        TRIAD with a fresh clock offset (the time itself is what is wrong); an implausible
        rate-estimate state restarts that estimate. Fault path: allocation allowed. The
        filter is sealed again after the action (its writes are legitimate)."""
        try:
            self._upset_action(bad, app_unrepaired)
        finally:
            self._filter_leave()

    def _upset_action(self, bad: int, app_unrepaired: bool) -> None:
        c = self.counters
        c["upsets_detected"] += 1
        self._upset_t = self.now_s()
        now_ns = self.clock.now_ns()
        self.events.emit(now_ns, int(Severity.WARNING), AppEvent.UPSET_DETECTED, bad)
        if bad & _PARAM_CRC:
            ok = self.guard.repair()
            if ok:
                c["param_repairs"] += 1
            else:  # both copies upset: stop re-checking (no event flood), tell the ground
                self._repair_failed = True
            self.events.emit(now_ns, int(Severity.NOTICE if ok else Severity.CRITICAL),
                             AppEvent.PARAMS_REPAIRED, int(ok))
        mk = self.mekf
        g = self.guard
        if bad & _SCALAR_SEAL:
            a = self._app_seal
            c["scalar_repairs"] += (g.scalars.repairs - self._scalar_repairs_seen[0]
                                    + (a.repairs if a else 0) - self._scalar_repairs_seen[1])
            self._scalar_repairs_seen[:] = [g.scalars.repairs, a.repairs if a else 0]
            names = [x.last_damaged for x in (g.scalars, a) if x is not None and x.last_damaged]
            self.log(f"halfsat: upset of {', '.join(names) or 'a sealed copy'} (scalar seal)")
        if bad & _BAD_SCALAR:
            g.restart_rate_estimate()
        if (bad & _BAD_TIME or app_unrepaired or (bad & _SCALAR_SEAL and g.scalar_unrepaired)):
            if self.initialized:
                c["upset_reinits"] += 1
            self._restart_clock()
            return
        if bad & ~_NOT_STATE and self.initialized and not (int(mk.status) & _NO_INVARIANTS):
            # the filter's restart request resets implausible sensor-error estimates itself
            # (a flipped exponent would otherwise stay and propagate NaN into the new state)
            self._request_filter_reinit()
            c["upset_reinits"] += 1

    def _restart_clock(self) -> None:
        """Start again from the next fix + TRIAD, the clock offset from the next fix (as
        after a time re-synchronisation; the sensor-error estimates are kept when they
        are plausible). Fault path."""
        self.counters["upset_restarts"] += 1
        self.guard.restart_rate_estimate()
        self.initialized = False
        self.offset_s = self._offset_copy = math.nan
        self._prop_t = math.nan

    def _request_filter_reinit(self) -> None:
        """Ask the filter to restart from the next position, velocity and attitude.

        The MEKF has no public re-initialisation request yet (the lead is adding
        ``Mekf.request_reinit()``); until it exists this helper is the ONE place that
        calls the private ``_request_reinit``: swap it here.
        """
        mk = self.mekf
        req = getattr(mk, "request_reinit", None)
        if req is None:
            req = mk._request_reinit
        req()
        self._filter_leave()
