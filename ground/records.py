"""Store and forward, ground half: number live packets, find the holes, merge backlog replays.

The on-board half is ``flight/link/store_forward.py``: every live packet is numbered
with its 32-bit on-board record number (its ``seq`` byte is the low byte;
HALFSAT_NAV_STATE carries the full number), so :class:`RecordTracker` knows which
records are missing and :meth:`ground.station.Station.request_backlog` asks for exactly
those; replayed HALFSAT_BACKLOG_RECORD packets fill the holes, duplicates are dropped.
O(log r) per packet for r runs of consecutive record numbers, bounded memory.
"""

from __future__ import annotations

import bisect
import collections

__all__ = ["RecordTracker"]


class RecordTracker:
    """Numbers live packets with their on-board record numbers; merges backlog replays.

    Live numbering: while packets keep coming (gaps shorter than ``gap_timeout_s``)
    the record number advances by the ``seq`` step (mod 256). After an outage
    packets wait in ``pending`` until the next HALFSAT_NAV_STATE anchor gives the
    full number; they are then numbered backwards from it (valid while fewer than
    256 records pass between anchors: the default set sends ~5 per anchor).

    Bookkeeping cost and memory (issue 18): the record numbers ever received are
    kept as sorted runs of consecutive numbers (two parallel lists); a new number
    is placed by binary search (O(log r) comparisons for r runs) and extends,
    joins or opens a run, and :attr:`missing_count` is kept up to date, so a packet
    costs O(log r), never a sort of every record. Live packets arrive in order and
    extend the last run (O(1)). Memory is bounded: at most ``max_runs`` runs (past
    it the oldest gap is given up and counted in :attr:`abandoned`; a record that
    arrives in it later is dropped as a duplicate) and at most
    ``max_records`` packet bodies in :attr:`records` (the oldest leave first; the
    tlog is the archive). :meth:`missing` lists the gaps in O(r).
    """

    MAX_PENDING = 200

    def __init__(self, gap_timeout_s: float = 3.0, max_records: int = 200_000,
                 max_runs: int = 4096):
        self.gap_timeout_s = gap_timeout_s
        self.max_records = max_records
        self.max_runs = max_runs
        self.records: dict[int, bytes] = {}
        self.duplicates = 0
        self.live_count = 0
        self.abandoned = 0
        self.missing_count = 0
        self._starts: list[int] = []
        self._ends: list[int] = []
        self._last_n: int | None = None
        self._last_seq = 0
        self._last_t = -1e18
        self._pending: list[tuple[int, bytes]] = []
        self._recent: collections.deque = collections.deque()

    def _seen(self, n: int) -> bool:
        i = bisect.bisect_right(self._starts, n) - 1
        return i >= 0 and n <= self._ends[i]

    def _mark(self, n: int) -> None:
        """Add ``n`` (not yet seen) to the runs, keeping :attr:`missing_count` exact."""
        st, en = self._starts, self._ends
        if not st:
            st.append(n)
            en.append(n)
            return
        if n == en[-1] + 1:                     # the live case: extend the last run
            en[-1] = n
            return
        i = bisect.bisect_right(st, n) - 1      # run at or before n (-1: none)
        if i == len(st) - 1 and n > en[-1]:     # beyond every run: a new gap opens
            self.missing_count += n - en[-1] - 1
        elif i < 0 and n < st[0]:               # before every run
            self.missing_count += st[0] - n - 1
        else:
            self.missing_count -= 1             # fills a hole between runs
        join_left = i >= 0 and en[i] == n - 1
        join_right = i + 1 < len(st) and st[i + 1] == n + 1
        if join_left and join_right:
            en[i] = en[i + 1]
            del st[i + 1], en[i + 1]
        elif join_left:
            en[i] = n
        elif join_right:
            st[i + 1] = n
        else:
            st.insert(i + 1, n)
            en.insert(i + 1, n)
            if len(st) > self.max_runs:         # bounded memory: give up the oldest gap
                gap = st[1] - en[0] - 1
                self.abandoned += gap
                self.missing_count -= gap
                en[0] = en[1]
                del st[1], en[1]

    def _store(self, n: int, buf: bytes) -> bool:
        if n < 0:
            return False
        if n in self.records or self._seen(n):
            self.duplicates += 1
            return False
        self._mark(n)
        self.records[n] = bytes(buf)
        if len(self.records) > self.max_records:  # dicts keep insertion order: oldest first
            del self.records[next(iter(self.records))]
        return True

    def live(self, seq: int, buf: bytes, t: float, anchor: int | None = None) -> int | None:
        """Record one live packet; return its record number if known now."""
        self.live_count += 1
        if anchor is not None:
            for s, b in self._pending:
                self._store(anchor - ((seq - s) & 0xFF), b)
            self._pending.clear()
            n = anchor
        elif (self._last_n is not None and t - self._last_t <= self.gap_timeout_s
              and ((seq - self._last_seq) & 0xFF) < 128):
            n = self._last_n + ((seq - self._last_seq) & 0xFF)
        else:
            self._last_n = None
            if self._pending and (t - self._last_t > self.gap_timeout_s
                                  or ((seq - self._pending[-1][0]) & 0xFF) >= 128):
                self._pending.clear()  # a second outage while unsynced: cannot number those
            self._pending.append((seq, bytes(buf)))
            del self._pending[:-self.MAX_PENDING]
            self._last_t = t
            return None
        self._store(n, buf)
        self._last_n, self._last_seq, self._last_t = n, seq, t
        self._recent.append((t, n))
        while self._recent and self._recent[0][0] < t - 10.0:
            self._recent.popleft()
        return n

    def backlog(self, n: int, buf: bytes) -> bool:
        """Merge one replayed record; False if it was a duplicate."""
        return self._store(n, buf)

    def missing(self) -> list[tuple[int, int]]:
        """Inclusive ranges of record numbers not on the ground, between the first and last held."""
        st, en = self._starts, self._ends
        return [(en[i] + 1, st[i + 1] - 1) for i in range(len(st) - 1)]

    def ordered(self) -> list[tuple[int, bytes]]:
        return sorted(self.records.items())

    def recent_loss_pct(self) -> float:
        """Loss over the last 10 s of live packets, from their record numbers."""
        if len(self._recent) < 2:
            return 0.0
        ns = [n for _, n in self._recent]
        span = max(ns) - min(ns) + 1
        return 100.0 * max(0.0, 1.0 - len(set(ns)) / span)
