"""Locking the tick's phase to the robot's telemetry (docs/architecture.md, "Phase lock").

The robot samples on its own clock every T and the laptop ticks every T on its own: left
alone, the arrival of a sample drifts across the tick, and at the boundary jitter gives
some ticks two samples and others none (the link then looks lossy when it is not). The lock
measures, at each tick with a fresh sample, how long before the deadline the newest sample
arrived (its lead), and moves the deadlines by a small bounded step so that the median lead
settles at ``margin``: the tick runs just after the sample lands, with room for jitter.
"""

from __future__ import annotations

from bisect import bisect_left, insort
from collections import deque


class PhaseLock:
    """Median-of-window, rate-limited phase correction; pure (times passed in).

    Args:
        period: the tick period T, s.
        margin: the wanted lead of the sample before the deadline, s (default T / 5).
        window: leads kept for the median.
        max_step: largest correction per tick, s (default T / 100: a full period in 100 ticks).
    """

    def __init__(
        self,
        period: float,
        *,
        margin: float | None = None,
        window: int = 32,
        max_step: float | None = None,
    ) -> None:
        self.period = period
        self.margin = period / 5 if margin is None else margin
        self.max_step = period / 100 if max_step is None else max_step
        self._leads: deque[float] = deque(maxlen=window)
        # the same leads kept sorted (insort and one deletion per tick, in C): the median is
        # read by index, not by sorting the window every tick
        self._sorted: list[float] = []
        self.total_shift = 0.0

    @property
    def lead(self) -> float | None:
        """Median lead of the newest sample before the deadline, s (None before any)."""
        return self._median() if self._leads else None

    def _median(self) -> float:
        s = self._sorted
        n = len(s)
        mid = n // 2
        return s[mid] if n % 2 else 0.5 * (s[mid - 1] + s[mid])

    def update(self, deadline: float, arrival: float) -> float:
        """Record a sample that arrived at ``arrival`` for the tick due at ``deadline``;
        returns the shift to apply to the deadlines (positive = later), s."""
        lead = (deadline - arrival) % self.period  # a sample a period old is as good as new
        leads, ordered = self._leads, self._sorted
        if len(leads) == leads.maxlen:
            del ordered[bisect_left(ordered, leads[0])]  # the oldest leaves the window
        leads.append(lead)
        insort(ordered, lead)
        if len(leads) < leads.maxlen // 2:  # type: ignore[operator]
            return 0.0
        error = self.margin - self._median()  # lead too small -> tick later
        step = max(-self.max_step, min(self.max_step, 0.5 * error))
        self.total_shift += step
        return step
