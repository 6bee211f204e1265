"""The loop delay in ticks, measured from the link and held with hysteresis.

Every telemetry sample says which command the robot applied over the interval it reports
(applied_command_seq, docs/protocol.md). The commands sent after that one are still in
flight: their number is the loop delay in ticks at that moment, measured without any clock
synchronisation. The estimate l is the median over a short window, and it only moves when
the median has stayed at least one tick away for ``hold`` ticks, so jitter does not make it
flap. It sets the time-delay RHONN's l in the paper scheme, and is shown on the dashboard.
"""

from __future__ import annotations

from collections import deque
from statistics import median_low


class DelayEstimator:
    def __init__(self, *, window: int = 33, hold: int = 33, max_ticks: int = 50) -> None:
        self._samples: deque[int] = deque(maxlen=window)
        self._hold = hold
        self._max = max_ticks
        self._away = 0  # consecutive updates with the median away from l
        self.l = 0
        self.changes = 0

    @property
    def median(self) -> int | None:
        return median_low(self._samples) if self._samples else None

    def update(self, in_flight: int) -> int:
        """One measurement (commands in flight when a sample arrived); returns l."""
        self._samples.append(max(0, min(self._max, in_flight)))
        m = median_low(self._samples)
        if abs(m - self.l) >= 1:
            self._away += 1
            if self._away >= self._hold:
                self.l, self._away = m, 0
                self.changes += 1
        else:
            self._away = 0
        return self.l
