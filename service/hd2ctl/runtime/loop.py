"""Fixed-period scheduling with absolute deadlines (docs/architecture.md, "The loop").

Deadlines are t0 + n T on the monotonic clock, so the period never drifts. Waiting is done
in three stages, because asyncio's timer alone rounds to about a millisecond:

  1. ``await asyncio.sleep`` until ``coarse_margin`` before the deadline (lets the link's
     datagrams and other callbacks of this thread's loop run);
  2. a blocking ``time.sleep`` until ``spin_margin`` before it (Linux hrtimers: tens of us);
  3. a spin on ``time.perf_counter`` for the rest.

A tick that starts more than a period late has missed its deadline: the missed periods are
skipped (counted, never run late one after another), as ros2_control does.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from array import array
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from hd2ctl.messages import LoopFigures
from hd2ctl.runtime.histogram import LogHistogram

STAGES = ("read", "identify", "control", "write", "publish")
# the columns of the per-tick record (runtime/loop.py ``recent``): each stage, then the tick
RECENT_COLUMNS = (*STAGES, "tick")
RECENT_TICKS = 4096  # ticks kept at nanosecond resolution (4 s at 1 ms)
_COLUMN = {name: i for i, name in enumerate(RECENT_COLUMNS)}
_NCOL = len(RECENT_COLUMNS)

# Lateness histogram bucket edges, s: 0, 10 us, 20 us, 50 us, ... 50 ms, then +inf.
HISTOGRAM_EDGES = (0.0, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 5e-2)


@dataclass(frozen=True, slots=True)
class LoopStats:
    """A snapshot of the loop's timing (seconds).

    All since the start. lateness: start of the tick minus its deadline (lateness_sum: their
    sum, over ``ticks`` samples); histogram: cumulative counts per edge in HISTOGRAM_EDGES
    (Prometheus style, le=edge); stages: median, p99, sum and count of each stage's duration.
    """

    period_s: float
    ticks: int
    late_ticks: int
    missed_deadlines: int
    missed_fraction: float
    lateness_median: float
    lateness_p99: float
    lateness_max: float
    lateness_sum: float
    histogram: tuple[tuple[float, int], ...]
    stages: dict[str, dict[str, float]]
    tick_duration_p99: float
    recent: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    recent_ticks: int = 0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], period: float) -> LoopStats:
        """The inverse of :meth:`as_dict` (an empty dict gives zeros)."""
        lat = d.get("lateness_s", {})
        return cls(
            period_s=float(d.get("period_s", period)),
            ticks=int(d.get("ticks", 0)),
            late_ticks=int(d.get("late_ticks", 0)),
            missed_deadlines=int(d.get("missed_deadlines", 0)),
            missed_fraction=float(d.get("missed_fraction", 0.0)),
            lateness_median=float(lat.get("median", 0.0)),
            lateness_p99=float(lat.get("p99", 0.0)),
            lateness_max=float(lat.get("max", 0.0)),
            lateness_sum=float(lat.get("sum", 0.0)),
            histogram=tuple(
                (math.inf if b["le"] is None else float(b["le"]), int(b["count"]))
                for b in d.get("lateness_histogram", [])
            ),
            stages={k: dict(v) for k, v in d.get("stages_s", {}).items()},
            tick_duration_p99=float(d.get("tick_duration_p99_s", 0.0)),
            recent={k: dict(v) for k, v in d.get("recent_ns", {}).items()},
            recent_ticks=int(d.get("recent_ticks", 0)),
        )

    def message(self) -> LoopFigures:
        """As the message set's LoopFigures (what GET /api/loop returns)."""
        return msgspec.convert(self.as_dict(), LoopFigures)

    def as_dict(self) -> dict[str, Any]:
        return {
            "period_s": self.period_s,
            "ticks": self.ticks,
            "late_ticks": self.late_ticks,
            "missed_deadlines": self.missed_deadlines,
            "missed_fraction": self.missed_fraction,
            "lateness_s": {
                "median": self.lateness_median,
                "p99": self.lateness_p99,
                "max": self.lateness_max,
                "sum": self.lateness_sum,
            },
            "lateness_histogram": [
                {"le": None if math.isinf(le) else le, "count": c} for le, c in self.histogram
            ],
            "stages_s": self.stages,
            "tick_duration_p99_s": self.tick_duration_p99,
            "recent_ns": self.recent,
            "recent_ticks": self.recent_ticks,
        }


class FixedPeriodLoop:
    """Deadline bookkeeping and precise waiting for one periodic task.

    Usage, in the thread that owns the loop::

        loop = FixedPeriodLoop(0.003)
        while running:
            await loop.wait()          # returns at the next deadline (or skips missed ones)
            ... one tick, timing stages with loop.stage("read") etc. ...
            loop.end_tick()
    """

    def __init__(
        self,
        period: float,
        *,
        coarse_margin: float = 2e-3,
        spin_margin: float = 2e-4,
        late_threshold: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        """``clock``: the deadlines' clock (a simulation's virtual one); the stages are
        always timed on time.perf_counter."""
        if not (math.isfinite(period) and 2e-4 <= period <= 1.0):
            raise ValueError(f"period must be in [0.2 ms, 1 s], got {period}")
        self.period = period
        self._clock = clock
        self._coarse = coarse_margin
        self._spin = spin_margin
        # a tick is "late" when it starts more than this after its deadline (default T / 10)
        self._late = period / 10 if late_threshold is None else late_threshold
        self._t0 = 0.0
        self._n = 0
        self.ticks = 0
        self.late_ticks = 0
        self.missed = 0
        self._lateness = LogHistogram()
        self._durations = LogHistogram()
        self._stages = {s: LogHistogram() for s in STAGES}
        self.last_lateness = 0.0
        self.last_skipped = 0  # periods skipped before the current tick
        # this tick's stage durations, ns (-1: not timed this tick), and the last
        # RECENT_TICKS ticks' rows (stages, then the whole tick) in one preallocated array:
        # nothing is allocated per tick but the ints themselves
        self._tick_start_ns = 0
        self._stage_ns = 0
        self._current = [-1] * _NCOL
        self._recent = array("q", bytes(8 * RECENT_TICKS * _NCOL))
        self._recent_n = 0
        self._recent_missed: deque[float] = deque(maxlen=1000)  # times of missed deadlines

    def start(self, now: float | None = None) -> None:
        self._t0 = self._clock() if now is None else now
        self._n = 0

    def shift(self, delta: float) -> None:
        """Move every future deadline by ``delta`` seconds (the phase lock does this)."""
        self._t0 += delta

    @property
    def last_deadline(self) -> float:
        """The deadline of the tick in progress (or last run)."""
        return self._t0 + self._n * self.period

    @property
    def deadline(self) -> float:
        return self._t0 + self._n * self.period

    async def wait(self) -> float:
        """Wait for the next deadline; returns the lateness of this tick, s."""
        if self._t0 == 0.0:
            self.start()
        self._n += 1
        deadline = self.deadline
        now = time.perf_counter()
        if deadline - now > self._coarse:
            await asyncio.sleep(deadline - now - self._coarse)
        else:
            await asyncio.sleep(0)  # always let this thread's I/O callbacks run
        await asyncio.sleep(0)
        now = time.perf_counter()
        if deadline - now > self._spin:
            time.sleep(deadline - now - self._spin)
        while time.perf_counter() < deadline:
            pass
        self._begin(deadline, time.perf_counter())
        return self.last_lateness

    @property
    def next_deadline(self) -> float:
        """The deadline of the next tick (after the one in progress), on the loop's clock
        (the loop starts now when it has not started yet)."""
        if self._t0 == 0.0:
            self.start()
        return self._t0 + (self._n + 1) * self.period

    def advance(self) -> float:
        """Begin the next tick without waiting for it: the caller's clock is at its deadline
        already (a simulation, runtime/service.py ``ControlService.tick``); its lateness."""
        if self._t0 == 0.0:
            self.start()
        self._n += 1
        self._begin(self.deadline, self._clock())
        return self.last_lateness

    def _begin(self, deadline: float, start: float) -> None:
        """The bookkeeping of a tick that starts at ``start`` for ``deadline``."""
        lateness = start - deadline
        skipped = 0
        if lateness >= self.period:  # missed: skip whole periods, never run them late
            skipped = int(lateness // self.period)
            self._n += skipped
            self.missed += skipped
            self._recent_missed.append(start)
        self.last_skipped = skipped
        self.ticks += 1
        if lateness > self._late:
            self.late_ticks += 1
        self._lateness.add(lateness)
        self.last_lateness = lateness
        # the stages are timed on the real clock, whatever the deadlines' clock
        self._tick_start_ns = self._stage_ns = time.perf_counter_ns()
        current = self._current
        for i in range(_NCOL):
            current[i] = -1

    def stage(self, name: str) -> None:
        """Mark the end of stage ``name`` (one of STAGES) within the current tick."""
        now = time.perf_counter_ns()
        self._current[_COLUMN[name]] = now - self._stage_ns
        self._stage_ns = now

    def split(self, first: str, first_s: float, second: str, second_s: float) -> None:
        """Record two stages whose durations were measured by the caller (the engine)."""
        self._current[_COLUMN[first]] = round(first_s * 1e9)
        self._current[_COLUMN[second]] = round(second_s * 1e9)
        self._stage_ns = time.perf_counter_ns()

    def end_tick(self) -> float:
        """Close the tick; returns its duration, s."""
        now = time.perf_counter_ns()
        current = self._current
        current[-1] = duration_ns = now - self._tick_start_ns
        for i, name in enumerate(STAGES):
            d = current[i]
            if d >= 0:
                self._stages[name].add(d * 1e-9)
        duration = duration_ns * 1e-9
        self._durations.add(duration)
        row = (self._recent_n % RECENT_TICKS) * _NCOL
        recent = self._recent
        for i in range(_NCOL):
            recent[row + i] = current[i]
        self._recent_n += 1
        return duration

    def recent(self) -> tuple[dict[str, dict[str, int]], int]:
        """Each stage's and the whole tick's median, p99 and max over the last RECENT_TICKS
        ticks, ns, exact (not to the bucket), and how many ticks they cover. Safe from
        another thread: it copies the array first (a row the loop is writing meanwhile may
        be mixed, one of 4096)."""
        n = min(self._recent_n, RECENT_TICKS)
        rows = np.frombuffer(self._recent, dtype=np.int64).reshape(RECENT_TICKS, _NCOL)[:n].copy()
        out: dict[str, dict[str, int]] = {}
        for i, name in enumerate(RECENT_COLUMNS):
            col = rows[:, i]
            col = col[col >= 0]
            if col.size == 0:
                continue
            med, p99 = np.percentile(col, (50, 99), method="lower")
            out[name] = {"median_ns": int(med), "p99_ns": int(p99), "max_ns": int(col.max())}
        return out, n

    def missed_in_last(self, seconds: float) -> int:
        """Missed-deadline events in the last ``seconds`` (for the deadline-storm guard)."""
        horizon = self._clock() - seconds
        count = 0
        for t in reversed(self._recent_missed):  # newest first: O(misses in the window)
            if t < horizon:
                break
            count += 1
        return count

    def stats(self) -> LoopStats:
        """Since the start; quantiles to within 6 % (runtime/histogram.py). Cheap (~0.1 ms)
        and safe from another thread (it reads counters only)."""
        lat = self._lateness
        scheduled = self.ticks + self.missed
        edges = (*HISTOGRAM_EDGES, math.inf)
        recent, recent_ticks = self.recent()
        return LoopStats(
            period_s=self.period,
            ticks=self.ticks,
            late_ticks=self.late_ticks,
            missed_deadlines=self.missed,
            missed_fraction=self.missed / scheduled if scheduled else 0.0,
            lateness_median=lat.quantile(0.5),
            lateness_p99=lat.quantile(0.99),
            lateness_max=lat.max,
            lateness_sum=lat.total,
            histogram=tuple(zip(edges, lat.cumulative(edges), strict=True)),
            stages={
                name: {
                    "median": h.quantile(0.5),
                    "p99": h.quantile(0.99),
                    "sum": h.total,
                    "count": h.count,
                }
                for name, h in self._stages.items()
            },
            tick_duration_p99=self._durations.quantile(0.99),
            recent=recent,
            recent_ticks=recent_ticks,
        )
