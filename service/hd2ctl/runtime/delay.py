"""The loop delay in ticks, measured from the link and held with hysteresis.

Every telemetry sample says which command the robot applied over the interval it reports
(applied_command_seq, docs/protocol.md). The commands sent after that one are still in
flight: their number is the loop delay in ticks at that moment, measured without any clock
synchronisation. The estimate l is the median over a short window, and it only moves when
the median has stayed at least one tick away for ``hold`` ticks, so jitter does not make it
flap. It sets the time-delay RHONN's l in the paper scheme, and is shown on the dashboard.
"""

from __future__ import annotations

from bisect import bisect_left, insort
from collections import deque


class DelayEstimator:
    def __init__(self, *, window: int = 33, hold: int = 33, max_ticks: int = 50) -> None:
        self._samples: deque[int] = deque(maxlen=window)
        self._sorted: list[int] = []  # the same samples, sorted: the median is an index
        self._hold = hold
        self._max = max_ticks
        self._away = 0  # consecutive updates with the median away from l
        self.l = 0
        self.changes = 0

    @property
    def median(self) -> int | None:
        return self._median_low() if self._samples else None

    def _median_low(self) -> int:
        """statistics.median_low of the window: the lower middle of the sorted samples."""
        return self._sorted[(len(self._sorted) - 1) // 2]

    def update(self, in_flight: int) -> int:
        """One measurement (commands in flight when a sample arrived); returns l."""
        if len(self._samples) == self._samples.maxlen:
            del self._sorted[bisect_left(self._sorted, self._samples[0])]
        value = max(0, min(self._max, in_flight))
        self._samples.append(value)
        insort(self._sorted, value)
        m = self._median_low()
        if abs(m - self.l) >= 1:
            self._away += 1
            if self._away >= self._hold:
                self.l, self._away = m, 0
                self.changes += 1
        else:
            self._away = 0
        return self.l
