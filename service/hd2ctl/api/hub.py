"""The API process's telemetry hub: every frame the control process sent, as it sent it.

The client's reader thread publishes each frame's bytes (a slice of the control process's
batch datagram, never decoded: messages.FramesBatch reads them as msgspec.Raw) with
:meth:`FrameHub.publish` (a lock and a deque append). WebSocket clients take the bytes of the
frames due and put them into their messages as they are, so a frame is encoded once, in the
control process, whatever the number of clients (api/app.py); the 3D viewer decodes the
newest frame only, at its own rate (:meth:`latest`). A reader that falls behind by more than
the ring's length loses the oldest frames (counted in its cursor jump): no client can slow
the control process.
"""

from __future__ import annotations

import threading
from collections import deque
from itertools import islice

import msgspec

from hd2ctl.messages import Frame
from hd2ctl.messages.wire import decoder

__all__ = ["FrameHub"]

_FRAME = decoder(Frame)


class FrameHub:
    def __init__(self, capacity: int = 4096) -> None:
        self._frames: deque[tuple[int, msgspec.Raw]] = deque(maxlen=capacity)
        self._lock = threading.Lock()
        self._count = 0
        self._latest: tuple[int, Frame] | None = None  # the newest frame, once decoded

    @property
    def count(self) -> int:
        """Frames published so far (the index the next frame will get)."""
        return self._count

    def publish(self, frame: bytes | msgspec.Raw) -> None:
        """One frame's JSON, as the control process encoded it."""
        raw = frame if isinstance(frame, msgspec.Raw) else msgspec.Raw(frame)
        with self._lock:
            self._frames.append((self._count, raw))
            self._count += 1

    def latest(self) -> Frame | None:
        """The newest frame, decoded (once per frame, whoever asks)."""
        with self._lock:
            if not self._frames:
                return None
            index, raw = self._frames[-1]
            cached = self._latest
        if cached is not None and cached[0] == index:
            return cached[1]
        frame = _FRAME(bytes(raw))
        self._latest = (index, frame)
        return frame

    def frames_since(self, cursor: int, *, every: int = 1) -> tuple[list[msgspec.Raw], int]:
        """The encoded frames with index >= cursor whose index is a multiple of ``every``,
        and the new cursor. ``every`` decimates on the frame index, so readers at the same
        rate see the same frames."""
        with self._lock:
            if not self._frames or cursor >= self._count:
                return [], max(cursor, 0)
            first = self._frames[0][0]
            start = max(cursor, first) - first
            picked = [f for i, f in islice(self._frames, start, None) if i % every == 0]
            return picked, self._count
