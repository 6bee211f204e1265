"""The control service's whole tick in process, warm and cold (a script, not a test).

    python tests/bench/bench_service_tick.py [--ticks 5000] [--period 0.001] [--controller NAME]
                                     [--profile OUT.prof]

The service as `hd2ctl serve` builds it, on a SimulatedRobot (tests/sim.py: the same
RobotLink code on an in-memory transport, the firmware model, a virtual clock), running and
tracking the figure-eight profile. Each tick is timed by the loop itself (GET /api/loop's
``recent_ns``: read, identify, control, write, publish and the whole tick, perf_counter_ns)
in three ways, in one run:

* warm: ticks back to back (the robot's side runs between them, as little as it can);
* cold at T: after each tick the thread sleeps and spins until T has passed since it began,
  as the live loop does (caches and branch predictors cool down meanwhile);
* cold at 3 T.

``service.tick`` is the same call timed from outside (what a tree without the loop's
nanosecond record, before issue 12, can be compared on), and "its CPU time" the thread's CPU
time over it (time.thread_time_ns: what a loaded machine's preemption does not inflate, to
the clock's resolution). The figures exclude the robot's side (the firmware model and the
plant) but include the link's code on the in-memory transport. With --profile, cProfile of
the warm ticks goes to OUT.prof (read it with python -m pstats).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_service import machine  # the machine line, as bench_service.py prints it

from hd2ctl.config import ServiceConfig
from hd2ctl.link.monitor import LinkState
from hd2ctl.messages import RunAction, SetReference
from sim import SimulatedService


def _running(period: float, controller: str) -> SimulatedService:
    cfg = ServiceConfig.model_validate(
        {
            "service": {"period": period, "record": False},
            "control": {"controller": controller, "storm_misses": 1_000_000},
        }
    )
    try:
        sim = SimulatedService(cfg, collect=False)  # the live loop reads no frame back
    except TypeError:  # a tree before the telemetry ring: its frames are built in the tick
        sim = SimulatedService(cfg)
    sim.run_until(lambda: sim.service.link.monitor.state is LinkState.OK, timeout_s=5.0)
    sim.apply(RunAction("start"))
    sim.apply(SetReference(mode="profile", profile="figure_eight"))
    sim.run(0.5)
    assert sim.state == "RUNNING", sim.service.machine.reason
    return sim


def _measure(sim: SimulatedService, n: int, gap: float) -> dict[str, dict[str, int]]:
    """n ticks, each followed by a sleep-and-spin to ``gap`` s after its start (0: none);
    the loop's exact figures over them, and ``service.tick()`` timed from outside (the
    tick, the loop's bookkeeping and the 10 Hz snapshot work after it), as "service.tick"."""
    service = sim.service
    outside, cpu = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        sim.robot.advance_to(service.next_tick_at)
        c = time.thread_time_ns()
        a = time.perf_counter_ns()
        service.tick()
        outside.append(time.perf_counter_ns() - a)
        cpu.append(time.thread_time_ns() - c)
        if gap > 0:
            end = t0 + gap
            rest = end - time.perf_counter()
            if rest > 2e-4:
                time.sleep(rest - 2e-4)
            while time.perf_counter() < end:
                pass
    recent_of = getattr(service.loop, "recent", None)  # a tree before it: none
    recent: dict[str, dict[str, int]] = recent_of()[0] if recent_of is not None else {}
    for name, values in (("service.tick", outside), ("its CPU time", cpu)):
        values.sort()
        recent[name] = {
            "median_ns": values[n // 2],
            "p99_ns": values[int(0.99 * n)],
            "max_ns": values[-1],
        }
    return recent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=4000, help="ticks per case (at most 4096)")
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--controller", default="inverse_optimal")
    ap.add_argument("--profile", type=Path)
    args = ap.parse_args()
    n = min(args.ticks, 4096)
    print(f"machine: {machine()}; load average: {os.getloadavg()}")
    print(f"controller {args.controller}, T = {args.period * 1e3:g} ms, {n} ticks per case")
    sim = _running(args.period, args.controller)
    ms = args.period * 1e3
    cases = [
        ("warm (back to back)", 0.0),
        (f"cold (one tick per {ms:g} ms)", args.period),
        (f"cold (one tick per {3 * ms:g} ms)", 3 * args.period),
    ]
    for name, gap in cases:
        _measure(sim, 200, gap)  # settle into the case's rhythm
        recent = _measure(sim, n, gap)
        print(
            f"{name:30s} "
            + ", ".join(
                f"{k} {v['median_ns'] / 1e3:.1f}/{v['p99_ns'] / 1e3:.1f}" for k, v in recent.items()
            )
            + "  (median/p99 us)",
            flush=True,
        )
    if args.profile is not None:
        import cProfile

        prof = cProfile.Profile()
        prof.runcall(_measure, sim, n, 0.0)
        prof.dump_stats(str(args.profile))
        print(f"cProfile of {n} warm ticks -> {args.profile}")
    print(f"state {sim.state}; load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
