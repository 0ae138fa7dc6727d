"""Replay of a tlog into the viewer state, with seek and speed (``python -m ground replay``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from ground.tlog import read_tlog_messages
from ground.view_state import ViewState

__all__ = ["Replay"]


class Replay:
    """Play a tlog into a :class:`ViewState` with seek and speed control."""

    def __init__(self, tlog: str | Path, state: ViewState | None = None):
        self.state = state or ViewState()
        self.msgs, self.bad_data = read_tlog_messages(tlog)
        if not self.msgs:
            raise ValueError(f"{tlog}: no decodable MAVLink packets")
        self.t0, self.t1 = self.msgs[0][0], self.msgs[-1][0]
        self.pos = self.t0
        self.speed = 1.0
        self.playing = True
        self._i = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _feed_to(self, t: float) -> None:
        while self._i < len(self.msgs) and self.msgs[self._i][0] <= t:
            tt, m = self.msgs[self._i]
            self.state.update(m, tt)
            self._i += 1

    def seek(self, t: float) -> None:
        """Jump to log time ``t`` (Unix s, clamped): rebuild the view from the start."""
        with self._lock:
            t = min(max(t, self.t0), self.t1)
            if t < self.pos or self._i == 0:
                self.state.reset()
                self._i = 0
            self.pos = t
            self._feed_to(t)

    def set_speed(self, speed: float) -> None:
        if not (0.0 < speed <= 1000.0):
            raise ValueError("speed must be in (0, 1000]")
        self.speed = speed

    def step(self, dt: float) -> None:
        with self._lock:
            if self.playing:
                self.pos = min(self.pos + dt * self.speed, self.t1)
                self._feed_to(self.pos)

    def info(self) -> dict:
        return {"replay": {"t0": self.t0, "t1": self.t1, "pos": self.pos, "speed": self.speed,
                           "playing": self.playing}}

    def start(self) -> Replay:
        def run():
            last = time.monotonic()
            while not self._stop.is_set():
                time.sleep(0.05)
                now = time.monotonic()
                self.step(now - last)
                last = now
        self.seek(self.t0)
        self._thread = threading.Thread(target=run, name="replay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
