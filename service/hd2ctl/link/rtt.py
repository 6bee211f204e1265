"""Round-trip times over a sliding window (docs/link.md §1): ``rtt = t_arrival -
t_sent(echoed command) - hold``, no clock synchronisation needed; the one-way delay estimate
``median(rtt) / 2`` (a symmetric link assumed)."""

from __future__ import annotations

from typing import Final

import numpy as np

from hd2ctl.link.window import TimedWindow

__all__ = ["RttWindow"]

_ONE_WAY_REFRESH_S: Final = 0.05


class RttWindow:
    """The RTT samples of the last window; ``degraded_s``: the RTT above which a sample
    counts towards DEGRADED."""

    def __init__(self, degraded_s: float, max_samples: int) -> None:
        self._degraded_s = degraded_s
        self.samples = TimedWindow(max_samples)  # (t, rtt)
        self.above = 0  # samples in the window above degraded_s
        self.last: float | None = None
        self.count = 0  # every sample since the start
        self._median_cache: tuple[float, float | None] = (0.0, None)  # (computed at, s)

    def add(self, now: float, rtt: float) -> None:
        self.samples.append(now, rtt)
        self.last = rtt
        self.count += 1
        if rtt > self._degraded_s:
            self.above += 1

    def evict(self, horizon: float) -> None:
        samples = self.samples
        while samples and samples.oldest_time() < horizon:
            if samples.pop_oldest() > self._degraded_s:
                self.above -= 1

    def one_way(self, now: float) -> float | None:
        """Median RTT / 2 over the window, recomputed at most every 50 ms: the median of the
        2000 samples of a 2 s window at 1 ms costs ~0.1-0.15 ms (tests/bench/bench_monitor.py
        prints what a capture, which includes it when due, costs)."""
        if not self.samples:
            return None
        t_cached, median = self._median_cache
        if median is None or now - t_cached >= _ONE_WAY_REFRESH_S or now < t_cached:
            median = float(np.median(np.frombuffer(self.samples.values(), dtype=np.float64)))
            self._median_cache = (now, median)
        return 0.5 * median
