"""The link monitor's sliding windows (link/window.py): the samples a deque with maxlen
would hold, in order, through wrap-around, eviction and clearing."""

from __future__ import annotations

import random
from collections import deque

import pytest

from hd2ctl.link.window import TimedWindow


def test_the_window_holds_what_a_deque_with_maxlen_holds_through_wraps_and_evictions() -> None:
    rng = random.Random(2)
    win = TimedWindow(7, columns=2)
    ref: deque[tuple[float, float, float]] = deque(maxlen=7)
    t = 0.0
    for _ in range(2000):
        op = rng.random()
        if op < 0.7:
            t += rng.uniform(0, 1)
            a, b = rng.uniform(-5, 5), float(rng.randrange(100))
            win.append(t, a, b)
            ref.append((t, a, b))
        elif op < 0.9:
            horizon = t - rng.uniform(0, 4)
            win.evict(horizon)
            while ref and ref[0][0] < horizon:
                ref.popleft()
        elif op < 0.97 and ref:
            assert win.pop_oldest() == ref.popleft()[1]
        else:
            win.clear()
            ref.clear()
        assert len(win) == len(ref) and bool(win) == bool(ref)
        assert list(win) == list(ref)
        assert win.values(1).tolist() == [r[2] for r in ref]
        if ref:
            assert win.oldest_time() == ref[0][0]
            assert (win.value(0), win.value(-1, 1)) == (ref[0][1], ref[-1][2])


def test_an_empty_window_refuses_to_pop_and_to_index() -> None:
    win = TimedWindow(3)
    with pytest.raises(IndexError):
        win.pop_oldest()
    with pytest.raises(IndexError):
        win.value(0)
    with pytest.raises(ValueError):
        TimedWindow(0)
