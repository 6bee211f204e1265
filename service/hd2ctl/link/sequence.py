"""The downlink's sequence numbers (docs/link.md §1): which telemetry is new, late
(reordered), a duplicate or too old to tell, how many were expected and lost (RFC 3550
§6.4.1, "cumulative number of packets lost"), the loss over a sliding window, and the bursts
of consecutive losses. A late packet fills its gap."""

from __future__ import annotations

from collections import deque
from enum import StrEnum
from typing import Final

from hd2ctl.link.loss_test import LossCusum
from hd2ctl.link.window import TimedWindow

__all__ = ["RESYNC_AFTER", "Arrival", "SequenceTracker"]

SEQ_MOD: Final = 1 << 32
_SEQ_HALF: Final = 1 << 31
_SEEN_BITS: Final = 1024  # how far back a late packet can still be told from a duplicate
RESYNC_AFTER: Final = 8  # consecutive too-old packets that mean the robot restarted its count


class Arrival(StrEnum):
    """How one telemetry packet relates to the ones before it."""

    NEW = "new"  # newer than any seen: the one to use
    LATE = "late"  # older than the newest, not seen before (reordered)
    DUPLICATE = "duplicate"  # seen before
    STALE = "stale"  # too far behind to tell; ignored


class SequenceTracker:
    """The robot's sequence numbers as they arrive; ``loss_test`` is fed every gap and
    arrival (the downlink's sequential loss test)."""

    def __init__(self, loss_test: LossCusum, max_samples: int) -> None:
        self._loss_test = loss_test
        self._first_ext: int | None = None
        self._max_ext = 0
        self._seen = 0  # bit i: sequence number (max_ext - i) received
        self._run_received = 0  # unique packets since the first of this run
        self._prior_expected = 0  # totals of the runs before the last reset()
        self._prior_received = 0
        self.reordered = 0
        self.duplicates = 0
        self.stale = 0
        self._stale_run = 0
        self._window = TimedWindow(max_samples)  # (t, gap before)
        self._window_gaps = 0
        self._window_received = 0
        self.burst_count = 0
        self.burst_total = 0
        self.burst_max = 0
        self._bursts: deque[tuple[float, int]] = deque(maxlen=max_samples)

    @property
    def needs_resync(self) -> bool:
        """RESYNC_AFTER packets in a row too old to tell: the robot restarted its count."""
        return self._stale_run >= RESYNC_AFTER

    def observe(self, seq: int, now: float) -> Arrival:
        """Where ``seq`` (u32, wraps) stands among the numbers seen; counts it."""
        seq &= SEQ_MOD - 1
        if self._first_ext is None:
            self._first_ext = self._max_ext = seq
            self._seen = 1
            self._run_received = 1
            self._loss_test.update(0, 1)
            return Arrival.NEW
        delta = (seq - self._max_ext) % SEQ_MOD
        if 0 < delta < _SEQ_HALF:  # newer
            self._stale_run = 0
            self._max_ext += delta
            self._seen = ((self._seen << delta) | 1) & ((1 << _SEEN_BITS) - 1)
            self._run_received += 1
            gap = delta - 1
            self._window.append(now, gap)
            self._window_gaps += gap
            self._window_received += 1
            self._loss_test.update(gap, 1)
            if gap > 0:
                self.burst_count += 1
                self.burst_total += gap
                self.burst_max = max(self.burst_max, gap)
                self._bursts.append((now, gap))
            return Arrival.NEW
        behind = (self._max_ext - seq) % SEQ_MOD
        if behind < _SEEN_BITS:
            bit = 1 << behind
            self._stale_run = 0
            if self._seen & bit:
                self.duplicates += 1
                return Arrival.DUPLICATE
            self._seen |= bit
            self._run_received += 1
            self.reordered += 1
            self._window.append(now, -1)
            self._window_gaps -= 1
            self._window_received += 1
            self._loss_test.update(-1, 1)  # it filled a gap counted as lost
            return Arrival.LATE
        self.stale += 1
        self._stale_run += 1
        return Arrival.STALE

    def reset(self) -> None:
        """Forget the numbers (a restarted robot counts from anew); totals are kept."""
        if self._first_ext is not None:
            self._prior_expected += self._max_ext - self._first_ext + 1
            self._prior_received += self._run_received
        self._first_ext = None
        self._run_received = 0
        self._stale_run = 0

    def evict(self, horizon: float) -> None:
        """Drop the window entries older than ``horizon``."""
        window = self._window
        while window and window.oldest_time() < horizon:
            self._window_gaps -= int(window.pop_oldest())
            self._window_received -= 1
        while self._bursts and self._bursts[0][0] < horizon:
            self._bursts.popleft()

    @property
    def expected(self) -> int:
        extra = 0 if self._first_ext is None else self._max_ext - self._first_ext + 1
        return self._prior_expected + extra

    @property
    def received(self) -> int:
        return self._prior_received + self._run_received

    @property
    def lost(self) -> int:
        return max(0, self.expected - self.received)

    @property
    def window_counts(self) -> tuple[int, int]:
        """(lost, expected) over the window."""
        return self._window_gaps, self._window_gaps + self._window_received

    @property
    def window_bursts(self) -> list[int]:
        return [g for _, g in self._bursts]
