"""FixedPeriodLoop: absolute deadlines, skipped periods after a stall, the storm window."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from hd2ctl.runtime.loop import HISTOGRAM_EDGES, FixedPeriodLoop, LoopStats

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


@pytest.mark.parametrize("period", [2e-4, 0.003, 1.0])
def test_periods_from_0_2_ms_to_1_s_are_accepted(period: float) -> None:
    assert FixedPeriodLoop(period).period == period


@pytest.mark.parametrize("period", [1.9e-4, 1.0001, 0.0, -0.003, math.nan, math.inf])
def test_a_period_outside_0_2_ms_to_1_s_is_refused_naming_it(period: float) -> None:
    with pytest.raises(ValueError, match=r"period must be in \[0.2 ms, 1 s\], got"):
        FixedPeriodLoop(period)


def _ticks(loop: FixedPeriodLoop, n: int, work_s: float = 0.0) -> None:
    async def main() -> None:
        for _ in range(n):
            await loop.wait()
            loop.stage("read")
            loop.split("identify", 1e-4, "control", 2e-4)
            if work_s:
                time.sleep(work_s)
            loop.stage("write")
            loop.end_tick()

    asyncio.run(main())


def test_a_fresh_loop_starts_at_its_first_wait_with_zero_counters() -> None:
    loop = FixedPeriodLoop(PERIOD)
    assert (loop.ticks, loop.late_ticks, loop.missed, loop.last_skipped) == (0, 0, 0, 0)
    assert loop.last_lateness == 0.0 and loop.last_deadline == 0.0
    before = time.perf_counter()
    _ticks(loop, 1)
    # started by the first wait: its deadline one period after that
    assert before < loop.last_deadline - PERIOD < time.perf_counter()
    assert loop.ticks == 1 and loop.last_lateness >= 0.0


def test_start_at_a_given_time_and_shift_move_every_deadline() -> None:
    loop = FixedPeriodLoop(PERIOD)
    loop.start(100.0)
    assert loop.last_deadline == 100.0 and loop.deadline == 100.0
    loop.shift(0.002)
    assert loop.last_deadline == pytest.approx(100.002)
    loop.shift(-0.001)
    assert loop.last_deadline == pytest.approx(100.001)
    loop.start(50.0)  # start again: from that time, tick count back to 0
    assert loop.last_deadline == 50.0


def test_stats_count_ticks_late_ticks_and_the_stages_of_each_tick() -> None:
    loop = FixedPeriodLoop(PERIOD, late_threshold=0.0)  # every tick counts as late
    _ticks(loop, 20, work_s=0.001)
    s = loop.stats()
    assert (s.period_s, s.ticks, s.missed_deadlines) == (PERIOD, 20, loop.missed)
    assert s.late_ticks == 20 and loop.late_ticks == 20
    assert s.missed_fraction == loop.missed / (20 + loop.missed)
    assert set(s.stages) == {"read", "identify", "control", "write", "publish"}
    # the stages measured by the caller are taken as given; the others are timed
    assert s.stages["identify"]["median"] == pytest.approx(1e-4, rel=0.07)
    assert s.stages["control"]["p99"] == pytest.approx(2e-4, rel=0.07)
    assert s.stages["write"]["median"] >= 0.001 * 0.9  # the 1 ms of work before it
    assert s.stages["read"]["median"] < 0.001
    assert s.stages["publish"] == {"median": 0.0, "p99": 0.0, "sum": 0.0, "count": 0}  # unmarked
    assert 0.001 * 0.9 <= s.tick_duration_p99 < 0.5
    assert 0.0 <= s.lateness_median <= s.lateness_p99 <= s.lateness_max
    edges = [le for le, _ in s.histogram]
    assert edges[-1] == math.inf and edges[:-1] == list(HISTOGRAM_EDGES)
    counts = [c for _, c in s.histogram]
    assert counts == sorted(counts) and counts[-1] == 20  # cumulative, every tick counted


def test_the_default_late_threshold_is_a_tenth_of_the_period() -> None:
    loop = FixedPeriodLoop(PERIOD)
    assert loop._late == PERIOD / 10
    assert FixedPeriodLoop(PERIOD, late_threshold=0.002)._late == 0.002


def test_loop_stats_round_trip_through_their_dict() -> None:
    loop = FixedPeriodLoop(PERIOD)
    _ticks(loop, 5)
    s = loop.stats()
    d = s.as_dict()
    assert d["lateness_s"] == {
        "median": s.lateness_median,
        "p99": s.lateness_p99,
        "max": s.lateness_max,
        "sum": s.lateness_sum,
    }
    assert d["lateness_histogram"][-1] == {"le": None, "count": 5}
    assert LoopStats.from_dict(d, PERIOD) == s
    empty = LoopStats.from_dict({}, 0.004)
    assert (empty.period_s, empty.ticks, empty.missed_fraction, empty.histogram) == (
        0.004,
        0,
        0.0,
        (),
    )


def test_missed_in_last_counts_an_event_exactly_at_the_horizon() -> None:
    loop = FixedPeriodLoop(PERIOD)
    t = time.perf_counter() + 100.0  # in the future: never older than the horizon
    loop._recent_missed.extend([t, t])
    assert loop.missed_in_last(1.0) == 2


def test_the_storm_window_keeps_the_last_1000_missed_deadlines() -> None:
    loop = FixedPeriodLoop(PERIOD)
    t = time.perf_counter()
    loop._recent_missed.extend([t] * 1500)
    assert len(loop._recent_missed) == 1000 and loop.missed_in_last(1e6) == 1000


def test_a_start_three_and_a_half_periods_ago_skips_three_periods_on_the_first_wait() -> None:
    loop = FixedPeriodLoop(PERIOD)

    async def main() -> tuple[int, int, int]:
        loop.start(time.perf_counter() - 3.5 * PERIOD)
        await loop.wait()  # deadline 1 T after the start: 2.5 T late (plus the wait itself)
        first = loop.last_skipped
        loop.end_tick()
        await loop.wait()
        second = loop.last_skipped
        loop.end_tick()
        return first, second, loop.missed

    first, second, missed = asyncio.run(main())
    assert first == 2 and missed >= 2 and second in (0, missed - 2)  # the VM may stall too
    s = loop.stats()
    assert s.missed_deadlines == loop.missed and s.ticks == 2
    assert s.missed_fraction == loop.missed / (2 + loop.missed) > 0.0


def test_stats_of_a_loop_that_never_ran_are_zeros() -> None:
    s = FixedPeriodLoop(PERIOD).stats()
    assert (s.ticks, s.late_ticks, s.missed_deadlines, s.missed_fraction) == (0, 0, 0, 0.0)


def test_lateness_quantiles_are_the_median_and_the_99th_percentile() -> None:
    loop = FixedPeriodLoop(PERIOD)
    for k in range(1, 1001):
        loop._lateness.add(k * 1e-6)  # 1 us .. 1 ms
    s = loop.stats()
    assert s.lateness_median == pytest.approx(500e-6, rel=0.07)
    assert s.lateness_p99 == pytest.approx(990e-6, rel=0.07)
    assert s.lateness_max == pytest.approx(1e-3, rel=1e-9)


def test_loop_stats_dict_has_the_documented_keys() -> None:
    loop = FixedPeriodLoop(PERIOD, late_threshold=0.0)
    _ticks(loop, 3)
    d = loop.stats().as_dict()
    assert set(d) == {
        "period_s", "ticks", "late_ticks", "missed_deadlines", "missed_fraction", "lateness_s",
        "lateness_histogram", "stages_s", "tick_duration_p99_s", "recent_ns", "recent_ticks",
    }  # fmt: skip
    assert (d["period_s"], d["ticks"], d["late_ticks"]) == (PERIOD, 3, 3)
    assert (d["missed_deadlines"], d["missed_fraction"]) == (
        loop.missed,
        loop.stats().missed_fraction,
    )
    back = LoopStats.from_dict({}, 0.004)
    assert (back.late_ticks, back.missed_deadlines, back.tick_duration_p99) == (0, 0, 0.0)
    assert back.stages == {} and back.lateness_max == 0.0


# --- on a virtual clock (advance(): the simulation's tick), every figure is exact ---------
class _Clock:
    def __init__(self, t: float = 10.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_advance_on_time_is_one_tick_neither_late_nor_skipped() -> None:
    clock = _Clock()
    loop = FixedPeriodLoop(0.004, clock=clock)
    loop.start()
    assert (loop.deadline, loop.next_deadline) == (10.0, 10.004)
    for k in range(1, 4):
        clock.t = 10.0 + 0.004 * k  # each tick at its deadline
        assert loop.advance() == pytest.approx(0.0, abs=1e-12)
        assert (loop.last_skipped, loop.missed, loop.ticks, loop.late_ticks) == (0, 0, k, 0)
    assert loop.last_deadline == pytest.approx(10.012, abs=1e-12)
    assert loop.next_deadline == pytest.approx(10.016, abs=1e-12)
    assert list(loop._recent_missed) == [] and loop.missed_in_last(1e6) == 0


def test_advance_late_by_whole_periods_skips_them_and_each_stall_adds_its_own() -> None:
    clock = _Clock()
    loop = FixedPeriodLoop(0.004, clock=clock)
    loop.start()
    clock.t = 10.004 + 0.0105  # tick 1, 2.6 periods late: periods 2 and 3 are skipped
    assert loop.advance() == pytest.approx(0.0105, abs=1e-12)
    assert (loop.last_skipped, loop.missed, loop.ticks, loop.late_ticks) == (2, 2, 1, 1)
    assert loop.last_deadline == pytest.approx(10.012, abs=1e-12)  # back on the grid
    assert list(loop._recent_missed) == [clock.t]  # one stall, one event at its start
    clock.t = 10.016  # the next tick on time
    assert loop.advance() == pytest.approx(0.0, abs=1e-12)
    assert (loop.last_skipped, loop.missed, loop.ticks) == (0, 2, 2)
    clock.t = 10.020 + 0.0041  # a second stall of one period
    loop.advance()
    assert (loop.last_skipped, loop.missed, loop.ticks) == (1, 3, 3)
    assert loop.missed_in_last(1.0) == 2
    s = loop.stats()
    assert (s.ticks, s.missed_deadlines, s.late_ticks) == (3, 3, 2)
    assert s.missed_fraction == 3 / 6


def test_a_tick_late_by_less_than_a_period_is_late_but_skips_nothing() -> None:
    clock = _Clock()
    loop = FixedPeriodLoop(0.004, clock=clock)  # late: more than 0.4 ms after the deadline
    loop.start()
    clock.t = 10.004 + 0.0039
    assert loop.advance() == pytest.approx(0.0039, abs=1e-12)
    assert (loop.last_skipped, loop.missed, loop.late_ticks) == (0, 0, 1)
    clock.t = 10.008 + 0.0003  # within the late threshold
    loop.advance()
    assert (loop.late_ticks, loop.ticks) == (1, 2)
    assert loop.stats().lateness_max == pytest.approx(0.0039, rel=1e-9)
    assert loop.stats().lateness_sum == pytest.approx(0.0042, rel=1e-9)


def test_advance_and_next_deadline_start_a_loop_that_was_not_started() -> None:
    clock = _Clock(5.0)
    loop = FixedPeriodLoop(0.004, clock=clock)
    assert loop.next_deadline == pytest.approx(5.004)  # starts it now
    clock.t = 7.0
    fresh = FixedPeriodLoop(0.004, clock=clock)
    fresh.advance()  # starts at 7.0: the first deadline is 7.004, the clock is before it
    assert fresh.last_deadline == pytest.approx(7.004)
    assert fresh.last_lateness == pytest.approx(-0.004)
    assert (fresh.ticks, fresh.missed) == (1, 0)


def test_the_storm_window_is_on_the_loops_clock() -> None:
    clock = _Clock(100.0)
    loop = FixedPeriodLoop(0.004, clock=clock)
    loop._recent_missed.extend([90.0, 98.5, 99.5])
    assert loop.missed_in_last(1.0) == 1 and loop.missed_in_last(2.0) == 2
    clock.t = 1000.0
    assert loop.missed_in_last(10.0) == 0


def test_the_histogram_counts_each_tick_at_or_below_each_edge() -> None:
    clock = _Clock()
    loop = FixedPeriodLoop(0.01, clock=clock)
    loop.start()
    for k, late in enumerate((0.0, 3e-5, 3e-5, 4e-3), start=1):
        clock.t = 10.0 + 0.01 * k + late
        loop.advance()
    hist = dict(loop.stats().histogram)
    assert (hist[0.0], hist[1e-5], hist[5e-5], hist[2e-3], hist[5e-3], hist[math.inf]) == (
        1, 1, 3, 3, 4, 4,
    )  # fmt: skip


def test_the_stage_figures_are_the_median_the_p99_the_sum_and_the_count() -> None:
    clock = _Clock()
    loop = FixedPeriodLoop(0.01, clock=clock)
    loop.start()
    for k, d in enumerate((1e-4, 2e-4, 3e-4), start=1):
        clock.t = 10.0 + 0.01 * k
        loop.advance()
        loop.split("identify", d, "control", 2 * d)
        loop.end_tick()
    st = loop.stats().stages
    assert st["identify"]["count"] == 3 and st["control"]["count"] == 3
    assert st["identify"]["sum"] == pytest.approx(6e-4, rel=1e-12)
    assert st["control"]["sum"] == pytest.approx(1.2e-3, rel=1e-12)
    assert st["identify"]["median"] == pytest.approx(2e-4, rel=0.07)
    assert st["identify"]["p99"] == pytest.approx(3e-4, rel=0.07)
    assert st["read"]["count"] == 0


def test_from_dict_reads_every_key_of_as_dict_and_defaults_each_missing_one() -> None:
    full = LoopStats(
        period_s=0.004, ticks=7, late_ticks=3, missed_deadlines=2, missed_fraction=2 / 9,
        lateness_median=1e-5, lateness_p99=2e-5, lateness_max=3e-5, lateness_sum=4e-5,
        histogram=((0.0, 1), (math.inf, 7)), stages={"read": {"median": 1.0}},
        tick_duration_p99=5e-4,
    )  # fmt: skip
    d = full.as_dict()
    assert LoopStats.from_dict(d, 1.0) == full
    defaults = {
        "period_s": ("period_s", 1.0), "ticks": ("ticks", 0), "late_ticks": ("late_ticks", 0),
        "missed_deadlines": ("missed_deadlines", 0), "missed_fraction": ("missed_fraction", 0.0),
        "lateness_histogram": ("histogram", ()), "stages_s": ("stages", {}),
        "tick_duration_p99_s": ("tick_duration_p99", 0.0),
    }  # fmt: skip
    for key, (attr, default) in defaults.items():
        partial = {k: v for k, v in d.items() if k != key}
        got = LoopStats.from_dict(partial, 1.0)
        assert getattr(got, attr) == default, key
        others = {f: getattr(full, f) for f in full.__slots__ if f != attr}
        assert {f: getattr(got, f) for f in others} == others, key
    for key, attr in (("median", "lateness_median"), ("p99", "lateness_p99"),
                      ("max", "lateness_max"), ("sum", "lateness_sum")):  # fmt: skip
        lat = {k: v for k, v in d["lateness_s"].items() if k != key}
        got = LoopStats.from_dict({**d, "lateness_s": lat}, 1.0)
        assert getattr(got, attr) == 0.0, key
        assert got.lateness_max == (0.0 if key == "max" else 3e-5)


def test_recent_stage_figures_are_exact_nanoseconds_over_the_last_ticks() -> None:
    """The per-tick record: the engine's split durations come back to the nanosecond, the
    window keeps only the last RECENT_TICKS ticks, and a stage never timed has no entry."""
    from hd2ctl.runtime.loop import RECENT_TICKS

    loop = FixedPeriodLoop(PERIOD)
    loop.start(time.perf_counter())
    for k in range(RECENT_TICKS + 100):
        loop.advance()
        loop.stage("read")
        # identify: k ns; after the window has turned, the first 100 are gone
        loop.split("identify", k * 1e-9, "control", 2e-6)
        loop.end_tick()
    recent, n = loop.recent()
    assert n == RECENT_TICKS
    ident = recent["identify"]
    assert ident["max_ns"] == RECENT_TICKS + 99
    assert ident["median_ns"] == 100 + RECENT_TICKS // 2 - 1  # method="lower"
    assert recent["control"] == {"median_ns": 2000, "p99_ns": 2000, "max_ns": 2000}
    assert "write" not in recent and "publish" not in recent
    assert recent["tick"]["median_ns"] >= recent["read"]["median_ns"] > 0
    figures = loop.stats().message()
    assert figures.recent_ticks == RECENT_TICKS
    assert figures.recent_ns["control"].p99_ns == 2000


def test_a_tick_late_by_exactly_one_period_has_missed_it() -> None:
    clock = _Clock(1.0)  # binary-exact times: deadline 1.25, the tick at 1.5
    loop = FixedPeriodLoop(0.25, clock=clock, late_threshold=0.125)
    loop.start()
    clock.t = 1.5
    assert loop.advance() == 0.25
    assert (loop.last_skipped, loop.missed) == (1, 1)


def test_a_tick_late_by_exactly_the_threshold_is_not_late() -> None:
    clock = _Clock(1.0)
    loop = FixedPeriodLoop(0.25, clock=clock, late_threshold=0.125)
    loop.start()
    clock.t = 1.375
    assert loop.advance() == 0.125 and loop.late_ticks == 0


def test_skipped_periods_are_the_whole_periods_in_the_lateness() -> None:
    # 0.1 s in binary is a little more than 0.1: a lateness of exactly 1.0 s holds 9 whole
    # periods of it (the floor), though 1.0 / 0.1 rounds to 10.0
    clock = _Clock(1.0)
    loop = FixedPeriodLoop(0.1, clock=clock)
    loop.start()
    clock.t = 2.1
    assert loop.advance() == 1.0
    assert loop.last_skipped == 9 and 1.0 // 0.1 == 9.0 and 1.0 / 0.1 == 10.0


def test_loop_stats_as_a_message_carry_the_same_figures() -> None:
    clock = _Clock(1.0)
    loop = FixedPeriodLoop(0.25, clock=clock)
    loop.start()
    clock.t = 1.5
    loop.advance()
    s = loop.stats()
    m = s.message()
    assert type(m).__name__ == "LoopFigures"
    assert (m.ticks, m.missed_deadlines) == (1, 1)
