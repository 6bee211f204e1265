"""What the link monitor's 10 Hz snapshot costs the control thread.

The control thread takes a :class:`LinkCapture` (``LinkMonitor.capture``) every 0.1 s and
another thread reduces it to a :class:`LinkSnapshot` (the RTT and measurement-age
percentiles). This prints both costs, and the whole snapshot in one call (what the control
thread paid every 0.1 s up to commit 9129759), for a monitor whose 2 s windows are full at
T = 1 ms and 3 ms.

    python tests/bench/bench_monitor.py [--repeats 2000]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from hd2ctl.link.monitor import LinkMonitor


def filled_monitor(T: float, seconds: float = 4.0) -> tuple[LinkMonitor, float]:
    """A monitor fed ``seconds`` of telemetry and ticks every T (RTT ~2 ms with jitter)."""
    mon = LinkMonitor()
    rng = np.random.default_rng(0)
    now = 0.0
    for k in range(round(seconds / T)):
        now = k * T
        mon.on_command_sent(now)
        rtt = 2e-3 + 2e-4 * rng.random()
        mon.on_telemetry(
            now,
            seq=k,
            sample_time_s=k * T,
            echo_sent_s=now - rtt,
            echo_hold_s=0.0,
            commands_received=k,
            commands_missed=0,
        )
        mon.on_tick(now, fresh=True)
    return mon, now


def median_us(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - t0)
    a = np.array(times) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _median_due(mon: LinkMonitor, now: float) -> LinkMonitor:
    """As at the service's 10 Hz: the one-way estimate's cached RTT median (refreshed every
    50 ms) is always due by then, so every timed call recomputes it."""
    mon._rtt_median_cache = (now, None)
    return mon


def cases(T: float) -> dict[str, Callable[[], object]]:
    mon, now = filled_monitor(T)
    cap = mon.capture(now)
    n = cap.scalars["rtt_samples"]
    ms = f"T = {T * 1e3:.0f} ms"

    def capture() -> object:
        return _median_due(mon, now).capture(now)

    def reduce() -> object:
        return cap.snapshot().as_dict()

    def all_at_once() -> object:
        return _median_due(mon, now).snapshot(now).as_dict()

    return {
        f"{ms}, {n} RTT samples: capture (control thread)": capture,
        f"{ms}: capture.snapshot().as_dict() (snapshot thread)": reduce,
        f"{ms}: snapshot(now).as_dict(), all in one call": all_at_once,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=2000)
    args = ap.parse_args()
    cpu = platform.processor() or platform.machine()
    with open("/proc/cpuinfo", encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    print(f"machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"load average before: {os.getloadavg()}")
    print(f"{'case':58s} {'median':>8s} {'p99':>8s}   (microseconds, {args.repeats} calls)")
    for T in (1e-3, 3e-3):
        for name, fn in cases(T).items():
            med, p99 = median_us(fn, args.repeats)
            print(f"{name:58s} {med:8.1f} {p99:8.1f}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
