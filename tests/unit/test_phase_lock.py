"""The phase lock (runtime/phase.py): its median lead is the median of its window, kept
sorted as it slides (not sorted again every tick), and its correction is bounded and
settles the lead at the margin."""

from __future__ import annotations

import random
from collections import deque
from statistics import median

import pytest

from hd2ctl.runtime.phase import PhaseLock

T = 0.001


def test_the_lead_is_the_median_of_the_last_window_of_leads_as_the_window_slides() -> None:
    rng = random.Random(4)
    lock = PhaseLock(T, window=9, max_step=0.0)  # no correction: the leads are as given
    window: deque[float] = deque(maxlen=9)
    for _ in range(500):
        arrival = -rng.choice([rng.uniform(0, T), 0.25 * T, 0.5 * T])  # ties too
        lock.update(0.0, arrival)
        window.append((0.0 - arrival) % T)
        assert lock.lead == pytest.approx(median(window), abs=1e-15)
    even = PhaseLock(T, window=4)
    for lead in (1e-4, 3e-4, 2e-4, 9e-4):
        even.update(0.0, -lead)
    assert even.lead == pytest.approx(2.5e-4)  # the mean of the middle two


def test_the_corrections_are_those_of_the_median_of_the_window_sorted_each_tick() -> None:
    """The lock's steps, tick by tick, against the rule written out with statistics.median
    (the implementation before the sorted window): equal, and never above T/100."""
    rng = random.Random(7)
    lock = PhaseLock(T)
    leads: deque[float] = deque(maxlen=32)
    shift = 0.0
    for k in range(3000):
        deadline = k * T + shift
        arrival = k * T - 0.9 * T + rng.gauss(0, 5e-5)
        step = lock.update(deadline, arrival)
        leads.append((deadline - arrival) % T)
        want = 0.0
        if len(leads) >= 16:
            want = max(-T / 100, min(T / 100, 0.5 * (T / 5 - median(leads))))
        assert step == pytest.approx(want, abs=1e-15)
        shift += step
