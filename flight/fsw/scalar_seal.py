"""Seal of an object's scalar attributes, with the sealed copy kept (issue 18).

A single-event upset of a value that steers software between its uses (a time, a
counter, a limit, a flag) is found by comparing it, at the next use, with a copy packed
at the last legitimate write, and undone from that copy. The copy carries its own CRC
(zlib's CRC-32), so a hit of the copy is told from a hit of the value. Used for the
filter's steering scalars (:class:`flight.fsw.param_guard.ParamGuard`), the App's
(``flight.app.app.APP_SCALARS``) and the health monitor's heartbeat table
(:class:`flight.fsw.health.Health`). Standard library only, and the compiled
:func:`flight.fsw._guard_core.pack_scalars` where it is built: the attributes read and
packed in one call, byte for byte what ``struct`` packs (the reference, and the fallback:
``tests/test_guard_core.py`` compares the two, and their seal decisions on random flips).
"""

from __future__ import annotations

import struct
import sys
import zlib
from functools import partial
from operator import attrgetter

try:
    from flight.fsw._guard_core import pack_scalars as _pack_c
except ImportError:  # extension not built: struct (slower, the same bytes)
    _pack_c = None

__all__ = ["ScalarSeal", "owner_of"]


def owner_of(obj, name: str):
    """(object, attribute) that the possibly dotted ``name`` ("att_schedule.in_eclipse")
    designates under ``obj``: what ``setattr`` must be given to write it."""
    *path, last = name.split(".")
    for p in path:
        obj = getattr(obj, p)
    return obj, last


class ScalarSeal:
    """Seal of an object's scalar attributes between frames, with the sealed copy kept.

    :meth:`seal` packs the attributes (float64, int64 or bool, by their type at
    construction) into a buffer and records its CRC; :meth:`verify` packs them again
    and compares the bytes. On a difference the sealed copy, if its own CRC still
    holds, is written back (:meth:`verify` returns True and ``repairs`` counts it): a
    single upset of either the live value or the copy is thus detected, and one of the
    live value is undone exactly. ``last_damaged`` names the first attribute found
    different. A name may be dotted (``"att_schedule.in_eclipse"``: an attribute of a
    member object, :func:`owner_of`). Allocation: none with the compiled packer (the
    values are read and packed in one call); the transient tuple of the attribute values
    with ``struct`` (``compiled=False``, or the extension not built).
    """

    def __init__(self, obj, names, *, compiled: bool = True) -> None:
        self.obj = obj
        self.names = tuple(names)
        self._packer = _pack_c if compiled else None
        self._paths = tuple(tuple(sys.intern(p) for p in n.split(".")) for n in self.names)
        self._get = attrgetter(*self.names)
        self._get1 = tuple(attrgetter(n) for n in self.names)
        self._build()
        self._crc = 0
        self._have = False
        self.repairs = 0
        self.detections = 0
        self.last_damaged = ""

    def _build(self) -> None:
        """The packing format from the attributes' current types."""
        fmt = "="
        for g in self._get1:
            v = g(self.obj)
            fmt += "?" if type(v) is bool else ("q" if type(v) is int else "d")
        self._st = struct.Struct(fmt)
        self._kinds = fmt[1:].encode()
        if self._packer is not None:  # _pack(buf) as one C call (no Python frame)
            self._pack = partial(self._packer, self.obj, self._paths, self._kinds)
        if len(getattr(self, "_sealed", b"")) != self._st.size:
            self._sealed = bytearray(self._st.size)
            self._now = bytearray(self._st.size)

    def _pack(self, buf: bytearray) -> None:
        """The attributes into ``buf`` with struct (the reference; with the compiled
        packer, :meth:`_build` shadows this by the same bytes packed in one call)."""
        v = self._get(self.obj)
        self._st.pack_into(buf, 0, *(v if len(self.names) > 1 else (v,)))

    def seal(self) -> None:
        try:
            self._pack(self._sealed)
        except (struct.error, TypeError, OverflowError):  # a type changed in the frame
            self._build()
            try:
                self._pack(self._sealed)
            except (struct.error, TypeError, OverflowError):  # an int beyond 64 bits
                self._have = False  # nothing to seal: the plausibility checks judge it
                return
        self._crc = zlib.crc32(self._sealed)
        self._have = True

    def verify(self) -> int:
        """0 when unchanged since :meth:`seal`; else 1 when restored from the sealed
        copy, 2 when the sealed copy itself was hit (live values kept), 3 when both
        differ from the seal's CRC (nothing trustworthy: the caller restarts)."""
        if self.last_damaged:
            self.last_damaged = ""  # names this verify's finding only
        if not self._have:
            return 0
        try:
            self._pack(self._now)
        except (struct.error, TypeError, OverflowError):  # an int attribute turned float
            self._now[0] ^= 0xFF  # force the mismatch path
        if self._now == self._sealed:
            return 0
        self.detections += 1
        vals = self._st.unpack_from(self._sealed)
        for i, n in enumerate(self.names):
            if self._get1[i](self.obj) != vals[i] and not (vals[i] != vals[i]):
                self.last_damaged = n
                break
        if zlib.crc32(self._sealed) == self._crc:
            for n, v in zip(self.names, vals, strict=True):
                setattr(*owner_of(self.obj, n), v)
            self.repairs += 1
            return 1
        if zlib.crc32(self._now) == self._crc:
            self._sealed[:] = self._now
            return 2
        return 3
