"""The uplink's loss, from the robot's own counters (docs/link.md §1): it counts the commands
received and missed (gaps in their sequence numbers); loss = missed / (received + missed),
from the counters' change since the first telemetry (cumulative) or across the window."""

from __future__ import annotations

from hd2ctl.link.loss_test import LossCusum
from hd2ctl.link.window import TimedWindow

__all__ = ["UplinkCounters"]


class UplinkCounters:
    """``loss_test`` is fed each change of the counters (the uplink's sequential test)."""

    def __init__(self, loss_test: LossCusum, max_samples: int) -> None:
        self._loss_test = loss_test
        self._base: tuple[int, int] | None = None
        self._prior: tuple[int, int] = (0, 0)
        self._last: tuple[int, int] = (0, 0)
        self._window = TimedWindow(max_samples, columns=2)  # (t, received, missed)

    def observe(self, now: float, received: int, missed: int) -> None:
        counters = (int(received), int(missed))
        if self._base is None:
            self._base = counters
        else:
            dr, dm = counters[0] - self._last[0], counters[1] - self._last[1]
            self._loss_test.update(dm, dr)
        self._last = counters
        self._window.append(now, counters[0], counters[1])

    def reset(self) -> None:
        """A restarted robot counts from zero: keep the totals, forget the baseline."""
        self._prior = self.totals()
        self._base = None
        self._window.clear()

    def evict(self, horizon: float) -> None:
        window = self._window
        while len(window) > 1 and window.oldest_time() < horizon:
            window.pop_oldest()

    def totals(self) -> tuple[int, int]:
        """(received, missed) since the start."""
        r, m = self._prior
        if self._base is not None:
            r += self._last[0] - self._base[0]
            m += self._last[1] - self._base[1]
        return r, m

    def window_counts(self) -> tuple[int, int]:
        """(missed, received + missed) commands the robot counted within the window."""
        if len(self._window) < 2:
            return 0, 0
        w = self._window
        r0, m0 = w.value(0, 0), w.value(0, 1)
        r1, m1 = w.value(-1, 0), w.value(-1, 1)
        return int(m1 - m0), int((r1 - r0) + (m1 - m0))
