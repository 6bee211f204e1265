"""A log-bucketed histogram for timings: O(1) to add, O(buckets) to summarise.

The loop records the lateness and the stage durations of every tick here instead of in
sample windows, so a summary (median, p99, max, Prometheus buckets) costs tens of
microseconds and never holds the GIL for a millisecond of sorting, whoever asks and however
long the service has run. Quantiles are read to the bucket: 40 buckets per decade, so
within 6 % of the true value (values at or below ``lo`` count in the first bucket).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class LogHistogram:
    def __init__(self, lo: float = 1e-7, hi: float = 10.0, per_decade: int = 40) -> None:
        if not (0 < lo < hi and per_decade > 0):
            raise ValueError("need 0 < lo < hi and per_decade > 0")
        self.lo, self.hi, self.per_decade = lo, hi, per_decade
        self._log_lo = math.log10(lo)
        self._n = math.ceil(per_decade * (math.log10(hi) - self._log_lo)) + 1
        self._counts = [0] * (self._n + 1)  # the last bucket holds everything above hi
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def _index(self, x: float) -> int:
        if x <= self.lo:
            return 0
        if x > self.hi:
            return self._n
        return min(self._n - 1, 1 + int(self.per_decade * (math.log10(x) - self._log_lo)))

    def upper_edge(self, i: int) -> float:
        """The upper edge of bucket i (the first holds x <= lo)."""
        if i >= self._n:
            return math.inf
        return 10 ** (self._log_lo + i / self.per_decade)

    def add(self, x: float) -> None:
        self._counts[self._index(x)] += 1
        self.count += 1
        self.total += x
        if x > self.max:
            self.max = x

    def quantile(self, q: float) -> float:
        """The value below which a fraction q of the samples lies (to the bucket)."""
        if self.count == 0:
            return 0.0
        rank = q * self.count
        seen = 0
        for i, c in enumerate(self._counts):
            seen += c
            if seen >= rank and c:
                return min(self.upper_edge(i), self.max)
        return self.max

    def cumulative(self, edges: Sequence[float]) -> list[int]:
        """Counts of samples <= each edge, to the bucket (Prometheus ``le`` buckets)."""
        out = []
        for edge in edges:
            if math.isinf(edge):
                out.append(self.count)
                continue
            limit = self._index(edge)
            out.append(sum(self._counts[: limit + 1]))
        return out
