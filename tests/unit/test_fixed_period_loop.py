"""FixedPeriodLoop: absolute deadlines, skipped periods after a stall, the storm window."""

from __future__ import annotations

import asyncio
import time

import pytest

from hd2ctl.runtime.loop import FixedPeriodLoop

PERIOD = 0.005


def test_deadlines_are_absolute_so_a_slow_tick_does_not_shift_the_next_ones() -> None:
    async def main() -> tuple[float, list[tuple[float, float, int]]]:
        loop = FixedPeriodLoop(PERIOD)
        loop.start()
        t0 = loop.last_deadline
        ticks = []
        for k in range(6):
            await loop.wait()
            ticks.append((time.perf_counter(), loop.last_deadline, loop.missed))
            if k == 2:
                time.sleep(0.6 * PERIOD)  # a slow tick, shorter than a period
            loop.end_tick()
        return t0, ticks

    t0, ticks = asyncio.run(main())
    for k, (started, deadline, missed) in enumerate(ticks, start=1):
        # tick k is due at t0 + k T (plus any periods skipped after a stall of the machine),
        # not at the previous tick's end + T: no drift
        assert deadline - t0 == pytest.approx((k + missed) * PERIOD, abs=1e-9)
        assert started >= deadline


def test_a_stall_longer_than_a_period_skips_whole_periods_and_counts_them_missed() -> None:
    async def main() -> tuple[FixedPeriodLoop, float, int, float]:
        loop = FixedPeriodLoop(PERIOD)
        loop.start()
        t0 = loop.last_deadline
        await loop.wait()
        loop.end_tick()
        time.sleep(3.5 * PERIOD)  # the tick overran: the next deadlines have passed
        await loop.wait()
        skipped = loop.last_skipped
        loop.end_tick()
        await loop.wait()  # the tick after: back on the grid
        started = time.perf_counter()
        loop.end_tick()
        return loop, t0, skipped, started

    loop, t0, skipped, started = asyncio.run(main())
    assert skipped >= 2 and loop.missed >= skipped
    assert loop.ticks == 3  # skipped periods are not run late
    assert loop.last_deadline - t0 == pytest.approx((3 + loop.missed) * PERIOD, abs=1e-9)
    assert started >= loop.last_deadline
    assert loop.missed_in_last(10.0) >= 1  # one stall, one event (more if the VM stalled too)


def test_missed_in_last_counts_only_the_events_inside_the_window() -> None:
    loop = FixedPeriodLoop(PERIOD)
    now = time.perf_counter()
    for age in (30.0, 20.0, 5.0, 0.9, 0.5, 0.1):  # oldest first, as the loop appends them
        loop._recent_missed.append(now - age)
    assert loop.missed_in_last(1.0) == 3
    assert loop.missed_in_last(10.0) == 4
    assert loop.missed_in_last(60.0) == 6
    assert loop.missed_in_last(0.05) == 0
