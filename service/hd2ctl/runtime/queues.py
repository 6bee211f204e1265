"""Handing items from the loop thread to the threads that carry them onward."""

from __future__ import annotations

import queue
from collections.abc import Iterator
from typing import TypeVar

__all__ = ["drain"]

_T = TypeVar("_T")


def drain(q: queue.SimpleQueue[_T]) -> Iterator[_T]:
    """Everything on ``q`` now, without blocking. The thread that carries the loop's frames
    onward polls with it: a blocking get() would wake it (and hand it the GIL) on every tick
    the loop puts."""
    while True:
        try:
            yield q.get_nowait()
        except queue.Empty:
            return
