"""A sliding window of timed samples in preallocated arrays (the link monitor's windows).

The monitor adds a sample to a window on every tick or telemetry packet and drops the ones
older than its horizon: kept in a deque of tuples, each sample was a tuple allocated and
freed, and a capture copied the tuples. Here a window is ``capacity`` slots in one array of
times and one per value column (C doubles), used as a ring: adding writes two or three
doubles, evicting moves an index, and :meth:`TimedWindow.values` copies a column as one
array slice.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator

__all__ = ["TimedWindow"]


class TimedWindow:
    """The newest ``capacity`` samples (time, value...), oldest first; when full, adding
    drops the oldest (a deque with maxlen)."""

    __slots__ = ("_cap", "_cols", "_len", "_start", "_t")

    def __init__(self, capacity: int, columns: int = 1) -> None:
        if capacity < 1 or columns < 1:
            raise ValueError("a window needs capacity >= 1 and columns >= 1")
        self._cap = capacity
        self._t = array("d", bytes(8 * capacity))
        self._cols = tuple(array("d", bytes(8 * capacity)) for _ in range(columns))
        self._start = 0
        self._len = 0

    def __len__(self) -> int:
        return self._len

    def __bool__(self) -> bool:
        return self._len > 0

    def clear(self) -> None:
        self._start = self._len = 0

    def append(self, t: float, value: float, *more: float) -> None:
        cap = self._cap
        n = self._len
        i = self._start + n
        if i >= cap:
            i -= cap
        self._t[i] = t
        self._cols[0][i] = value
        for col, v in zip(self._cols[1:], more, strict=True):
            col[i] = v
        if n < cap:
            self._len = n + 1
        else:
            self._start = i + 1 if i + 1 < cap else 0

    def oldest_time(self) -> float:
        """The oldest sample's time (the window must not be empty)."""
        return self._t[self._start]

    def value(self, index: int, column: int = 0) -> float:
        """Sample ``index``'s value (0: the oldest, -1: the newest)."""
        n = self._len
        if not -n <= index < n:
            raise IndexError("window index out of range")
        i = self._start + (index % n)
        return self._cols[column][i - self._cap if i >= self._cap else i]

    def pop_oldest(self) -> float:
        """Drop the oldest sample; its (first) value."""
        if self._len == 0:
            raise IndexError("pop from an empty window")
        i = self._start
        v = self._cols[0][i]
        self._start = i + 1 if i + 1 < self._cap else 0
        self._len -= 1
        return v

    def evict(self, horizon: float) -> None:
        """Drop the samples older than ``horizon``."""
        t = self._t
        while self._len and t[self._start] < horizon:
            self.pop_oldest()

    def _slices(self, a: array[float]) -> array[float]:
        start, n, cap = self._start, self._len, self._cap
        if start + n <= cap:
            return a[start : start + n]
        return a[start:] + a[: start + n - cap]

    def times(self) -> array[float]:
        """The times, oldest first (a copy)."""
        return self._slices(self._t)

    def values(self, column: int = 0) -> array[float]:
        """A value column, oldest first (a copy)."""
        return self._slices(self._cols[column])

    def __iter__(self) -> Iterator[tuple[float, ...]]:
        """(time, value, ...) tuples, oldest first (a capture's, not the tick's)."""
        return zip(self.times(), *(self.values(c) for c in range(len(self._cols))), strict=True)
