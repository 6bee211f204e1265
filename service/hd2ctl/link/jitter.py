"""The RFC 3550 §6.4.1 / A.8 interarrival jitter (docs/link.md §1): ``J += (|D| - J) / 16``
with ``D = (R_j - R_i) - (S_j - S_i)``, R the laptop's arrival times and S the robot's sample
times, over consecutive arrivals."""

from __future__ import annotations

__all__ = ["InterarrivalJitter"]


class InterarrivalJitter:
    def __init__(self) -> None:
        self.value: float | None = None  # s
        self._prev_transit: float | None = None

    def update(self, arrival: float, sample_time: float) -> None:
        """One arrival at ``arrival`` (laptop clock) of a sample taken at ``sample_time``
        (robot clock)."""
        transit = arrival - sample_time  # RFC 3550 A.8: transit = arrival - timestamp
        if self._prev_transit is not None:
            d = abs(transit - self._prev_transit)
            j = self.value if self.value is not None else 0.0
            self.value = j + (d - j) / 16.0
        self._prev_transit = transit

    def restart(self) -> None:
        """A restarted robot's clock: the next arrival starts a new difference."""
        self._prev_transit = None
