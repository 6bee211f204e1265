"""Benchmark of one engine tick (identify + control, no I/O), at nanosecond resolution.

Run it from the repository root (docs/benchmarks.md, "The engine tick")::

    python tests/bench/bench_tick.py                 # the default settings, T = 1 ms
    python tests/bench/bench_tick.py --json out.json # also write the figures as JSON

What it does:

1. Records a closed loop of the default laptop side (``ControllerSettings()``: the
   inverse optimal controller, the action-time scheme with its predictor) on the default
   plant with the HD2-like sensor noise, T = 1 ms, on a figure-eight reference: per tick the
   samples that arrived, the reference and the instant.
2. Replays the recording into fresh engines (same seed: the replay reproduces the recorded
   commands exactly, which the script checks and prints) and times ``ControlEngine.tick``
   alone with ``time.perf_counter_ns``:

   * warm: back to back;
   * cold: a sleep-and-spin of 1 ms and of 3 ms between the start of one tick and the next
     (the fixed-period loop's wait: the caches go cold while the process sleeps).

   Beside each, the bare-loop floor measured in the same run: the same loop calling a
   function that does nothing.
3. Counts the Python calls per tick (cProfile over a replay, every function call the
   profiler sees, primitive and recursive, divided by the ticks) and lists the ten most
   called functions.

The output states the machine (CPU model, cores), the load average before and after, and the
numba mode (``NUMBA_DISABLE_JIT=1`` runs the kernels as plain Python).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import math
import os
import platform
import pstats
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

T = 1e-3


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


Recording = list[tuple[list[Any], Any, float]]


def record(ticks: int, seed: int) -> tuple[Recording, np.ndarray]:
    """A closed loop of the default settings: per tick (samples, reference, now), and the
    commands the engine sent."""
    from hd2ctl.control.reference import FigureEight
    from hd2ctl.robot.plant import PlantParams, SensorModel, TrackedRobotPlant
    from hd2ctl.runtime.factory import ControllerSettings, build_engine
    from hd2ctl.runtime.references import ReferenceGenerator
    from hd2ctl.types import Measurement

    params = PlantParams()
    plant = TrackedRobotPlant(params)
    sensor = SensorModel.hd2_like()
    rng = np.random.default_rng(seed)
    settings = ControllerSettings()
    engine = build_engine(params.geometry, T, settings, "inverse_optimal", seed=seed)
    refgen = ReferenceGenerator(T)
    refgen.apply_profile(FigureEight())
    refgen.restart_at(np.zeros(7))
    rec: Recording = []
    commands = np.empty((ticks, 2))
    u = np.zeros(2)
    applied = -1
    for k in range(ticks):
        now = k * T
        x = sensor.measure(plant.x, rng)
        sample = Measurement(
            t=now, x=x, u_applied=plant.u_applied, seq=k, applied_command_seq=applied,
            t_local=now, t_arrival=now,
        )  # fmt: skip
        samples = [sample]
        reference = refgen.next()
        out = engine.tick(samples, reference, now=now)
        rec.append((samples, reference, now))
        u = np.array(out.command.u)
        commands[k] = u
        applied = out.seq
        plant.step(u, T)
    return rec, commands


def _fresh_engine(seed: int) -> Any:
    from hd2ctl.robot.plant import PlantParams
    from hd2ctl.runtime.factory import ControllerSettings, build_engine

    return build_engine(
        PlantParams().geometry, T, ControllerSettings(), "inverse_optimal", seed=seed
    )


def _noop(samples: Sequence[Any], reference: Any, *, now: float) -> None:
    return None


def time_ticks(
    rec: Recording, tick: Callable[..., Any], gap_s: float, n: int, start: int = 0
) -> np.ndarray:
    """Wall time of each call tick(samples, reference, now=...), ns. gap_s > 0: each call
    starts gap_s after the previous one started (sleep to 0.2 ms before, then spin)."""
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    gap_ns = int(gap_s * 1e9)
    spin_ns = 200_000
    next_ns = clock()
    for j in range(n):
        samples, reference, now = rec[start + j]
        if gap_ns:
            next_ns += gap_ns
            wait = next_ns - clock() - spin_ns
            if wait > 0:
                time.sleep(wait / 1e9)
            while clock() < next_ns:
                pass
        t0 = clock()
        tick(samples, reference, now=now)
        out[j] = clock() - t0
    return out


def _stats(ns: np.ndarray) -> dict[str, float]:
    return {
        "n": int(ns.size),
        "median_us": float(np.median(ns)) / 1e3,
        "p99_us": float(np.percentile(ns, 99)) / 1e3,
        "mean_us": float(ns.mean()) / 1e3,
    }


def replay_check(rec: Recording, commands: np.ndarray, seed: int) -> float:
    """Largest |u| difference between a replay and the recorded loop (0: exact)."""
    engine = _fresh_engine(seed)
    worst = 0.0
    for k, (samples, reference, now) in enumerate(rec):
        out = engine.tick(samples, reference, now=now)
        worst = max(worst, float(np.max(np.abs(np.asarray(out.command.u) - commands[k]))))
    return worst


def measure_mode(rec: Recording, seed: int, gap_s: float, n: int, skip: int) -> dict[str, Any]:
    """The tick and the floor at one gap, in the same run: the engine is replayed from tick
    0 (its first ``skip`` ticks untimed, to reach the steady loop), then timed over n."""
    engine = _fresh_engine(seed)
    for samples, reference, now in rec[:skip]:
        engine.tick(samples, reference, now=now)
    floor = time_ticks(rec, _noop, gap_s, n, skip)
    ticks = time_ticks(rec, engine.tick, gap_s, n, skip)
    f, t = _stats(floor), _stats(ticks)
    return {
        "gap_ms": gap_s * 1e3,
        "floor": f,
        "tick": t,
        "tick_minus_floor_median_us": t["median_us"] - f["median_us"],
    }


def profile_calls(rec: Recording, seed: int, n: int, skip: int) -> dict[str, Any]:
    engine = _fresh_engine(seed)
    for samples, reference, now in rec[:skip]:
        engine.tick(samples, reference, now=now)
    prof = cProfile.Profile()
    prof.enable()
    for samples, reference, now in rec[skip : skip + n]:
        engine.tick(samples, reference, now=now)
    prof.disable()
    st = pstats.Stats(prof)
    raw: dict[Any, Any] = st.stats  # type: ignore[attr-defined]
    total = sum(v[1] for v in raw.values())  # nc: every call, recursive ones included
    top = sorted(raw.items(), key=lambda kv: kv[1][1], reverse=True)[:10]
    return {
        "ticks": n,
        "calls_per_tick": total / n,
        "top": [
            {"function": f"{Path(k[0]).name}:{k[1]}({k[2]})", "calls_per_tick": v[1] / n}
            for k, v in top
        ],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--warm", type=int, default=20_000, help="ticks timed back to back")
    p.add_argument("--cold", type=int, default=3_000, help="ticks timed at each gap")
    p.add_argument("--profile", type=int, default=3_000, help="ticks profiled")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write the figures here too")
    args = p.parse_args(argv)

    load_before = os.getloadavg()
    skip = 2_000  # untimed: the start phase (0.5 s) and the first transient
    n_rec = skip + max(args.warm, args.cold, args.profile)
    rec, commands = record(n_rec, args.seed)
    replay_du = replay_check(rec, commands, args.seed)
    modes = [measure_mode(rec, args.seed, 0.0, args.warm, skip)]
    for gap in (1e-3, 3e-3):
        modes.append(measure_mode(rec, args.seed, gap, args.cold, skip))
    prof = profile_calls(rec, args.seed, args.profile, skip)
    load_after = os.getloadavg()

    result = {
        "machine": {
            "cpu": _cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "numba_disable_jit": os.environ.get("NUMBA_DISABLE_JIT", "0"),
            "load_before": [round(v, 2) for v in load_before],
            "load_after": [round(v, 2) for v in load_after],
        },
        "settings": "ControllerSettings() defaults: inverse_optimal, action_time, T = 1 ms",
        "replay_max_abs_du": replay_du,
        "modes": modes,
        "profile": prof,
    }
    m = result["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
          f"NUMBA_DISABLE_JIT={m['numba_disable_jit']}")  # fmt: skip
    print(f"load average (1, 5, 15 min): before {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f}, after {load_after[0]:.2f} {load_after[1]:.2f} "
          f"{load_after[2]:.2f}")  # fmt: skip
    print(f"settings: {result['settings']}; replay reproduces the loop's commands to "
          f"{replay_du:.3g} V")  # fmt: skip
    print()
    print("ControlEngine.tick, us (perf_counter_ns):")
    print(f"{'gap':>8} {'n':>6} {'floor med':>10} {'floor p99':>10} {'tick med':>9} "
          f"{'tick p99':>9} {'tick mean':>9} {'med/floor':>10}")  # fmt: skip
    for md in modes:
        f, t = md["floor"], md["tick"]
        gap = "warm" if md["gap_ms"] == 0 else f"{md['gap_ms']:g} ms"
        ratio = t["median_us"] / f["median_us"] if f["median_us"] > 0 else math.inf
        print(f"{gap:>8} {t['n']:>6} {f['median_us']:>10.3f} {f['p99_us']:>10.3f} "
              f"{t['median_us']:>9.2f} {t['p99_us']:>9.2f} {t['mean_us']:>9.2f} "
              f"{ratio:>10.0f}")  # fmt: skip
    warm, cold1, cold3 = (md["tick"]["median_us"] for md in modes)
    print(f"cold / warm median: {cold1 / warm:.2f} at 1 ms, {cold3 / warm:.2f} at 3 ms")
    print()
    print(f"Python calls per tick (cProfile, {prof['ticks']} ticks): "
          f"{prof['calls_per_tick']:.1f}; the most called:")  # fmt: skip
    for row in prof["top"]:
        print(f"  {row['calls_per_tick']:7.2f}  {row['function']}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
