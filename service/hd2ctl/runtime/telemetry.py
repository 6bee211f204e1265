"""The telemetry hub: the loop publishes one frame per tick; readers take what they want.

The loop thread calls :meth:`TelemetryHub.publish` (a lock and a deque append: about a
microsecond) and never waits for anyone. Readers (WebSocket clients, the 3D viewer, /metrics)
keep a cursor and call :meth:`frames_since`; a reader that falls behind by more than the
ring's length simply loses the oldest frames (counted in its cursor jump), so a slow client
can never slow the loop. The frame schema is documented in docs/api.md ("Telemetry frame").
"""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from collections.abc import Iterator
from itertools import islice
from typing import Any, TypeVar

import numpy as np

Frame = dict[str, Any]
_T = TypeVar("_T")


def drain(q: queue.SimpleQueue[_T]) -> Iterator[_T]:
    """Everything on ``q`` now, without blocking. The threads that feed the loop's frames
    onward poll with it: a blocking get() would wake them (and hand them the GIL) on every
    tick the loop puts."""
    while True:
        try:
            yield q.get_nowait()
        except queue.Empty:
            return


class TelemetryHub:
    def __init__(self, capacity: int = 4096) -> None:
        self._frames: deque[tuple[int, Frame]] = deque(maxlen=capacity)
        self._lock = threading.Lock()
        self._count = 0

    @property
    def count(self) -> int:
        """Frames published so far (the index the next frame will get)."""
        return self._count

    def publish(self, frame: Frame) -> None:
        with self._lock:
            self._frames.append((self._count, frame))
            self._count += 1

    def latest(self) -> Frame | None:
        with self._lock:
            return self._frames[-1][1] if self._frames else None

    def frames_since(self, cursor: int, *, every: int = 1) -> tuple[list[Frame], int]:
        """Frames with index >= cursor whose index is a multiple of ``every``; new cursor.

        ``every`` decimates on the frame index, so readers at the same rate see the same
        frames.
        """
        with self._lock:
            if not self._frames or cursor >= self._count:
                return [], max(cursor, 0)
            first = self._frames[0][0]
            start = max(cursor, first) - first
            picked = [f for i, f in islice(self._frames, start, None) if i % every == 0]
            return picked, self._count


def rounded(values: Any, digits: int = 9) -> list[float | None]:
    """A list of floats rounded for the wire (NaN and inf as None: JSON has neither)."""
    inf = math.inf
    return [
        round(v, digits) if v == v and v != inf and v != -inf else None
        for v in np.asarray(values, dtype=np.float64).tolist()
    ]
