"""The API process's telemetry hub: the frames of the control process's telemetry ring
(messages/ring.py), read at the rate the readers ask.

Nothing reads the ring but the readers: a WebSocket client asks for the frames due since its
cursor (:meth:`FrameHub.frames_since`, at its own rate and decimation), the 3D viewer for the
newest (:meth:`latest`, 30 Hz). A frame is read from the shared memory and encoded to JSON
once, whoever asks first, and kept (by index) for the others, so ten clients at full rate
cost one encoding per frame and no client costs anything while none is connected. A reader
that falls behind by more than half the ring loses the oldest frames (the jump of its cursor
counts them, as does a slot overwritten while it was read): no client can slow the control
process, which never waits for a reader.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import msgspec

from hd2ctl.messages import Frame, encode
from hd2ctl.messages.ring import FrameRing, frame_of

__all__ = ["FrameHub"]

_KEPT = 8192  # encoded frames kept for the other readers (8 s at 1 ms)


class FrameHub:
    """``ring``: the control process's telemetry ring (:meth:`attach` it once the control
    process says its name); by default one of the hub's own, which :meth:`publish` feeds (a
    hub fed by hand)."""

    def __init__(self, ring: FrameRing | None = None) -> None:
        self._ring = ring
        self._lock = threading.Lock()
        self._encoded: OrderedDict[int, msgspec.Raw] = OrderedDict()
        self._latest: tuple[int, Frame] | None = None  # the newest frame, once decoded

    def attach(self, ring: FrameRing) -> None:
        """Read the frames of ``ring`` from now on."""
        with self._lock:
            self._ring = ring
            self._encoded.clear()
            self._latest = None

    def close(self) -> None:
        with self._lock:
            ring, self._ring = self._ring, None
        if ring is not None:
            ring.close()

    def publish(self, frame: Frame) -> None:
        """Feed a frame by hand (a hub without a control process: the viewer's tests)."""
        with self._lock:
            if self._ring is None:
                self._ring = FrameRing.local()
            self._ring.write_frame(frame)

    @property
    def count(self) -> int:
        """Frames written so far (the index the next frame will get)."""
        ring = self._ring
        return 0 if ring is None else ring.written

    def _frame(self, ring: FrameRing, index: int) -> tuple[Frame, msgspec.Raw] | None:
        values = ring.read(index)
        if values is None:
            return None
        frame = frame_of(values)
        return frame, msgspec.Raw(encode(frame))

    def latest(self) -> Frame | None:
        """The newest frame, decoded (read once per frame, whoever asks)."""
        with self._lock:
            ring = self._ring
            if ring is None or ring.written == 0:
                return None
            index = ring.written - 1
            cached = self._latest
            if cached is not None and cached[0] == index:
                return cached[1]
            got = self._frame(ring, index)
            if got is None:
                return None if cached is None else cached[1]
            self._latest = (index, got[0])
            return got[0]

    def frames_since(self, cursor: int, *, every: int = 1) -> tuple[list[msgspec.Raw], int]:
        """The encoded frames with index >= cursor whose index is a multiple of ``every``,
        and the new cursor (frames the ring no longer held are not among them). ``every``
        decimates on the frame index, so readers at the same rate see the same frames."""
        with self._lock:
            ring = self._ring
            if ring is None:
                return [], max(cursor, 0)
            head = ring.written
            if cursor >= head:
                return [], max(cursor, 0)
            first = max(cursor, head - ring.slots // 2, 0)  # latest wins for a slow reader
            first += -first % every
            picked: list[msgspec.Raw] = []
            encoded = self._encoded
            for i in range(first, head, every):
                raw = encoded.get(i)
                if raw is None:
                    got = self._frame(ring, i)
                    if got is None:
                        continue  # overwritten while it was read: counted by the caller
                    raw = encoded[i] = got[1]
                    if len(encoded) > _KEPT:
                        encoded.popitem(last=False)
                picked.append(raw)
            return picked, head
