"""Benchmark of ``hd2ctl campaign``'s throughput on 1 and 2 local workers (not a test).

Run: .venv/bin/python tests/bench/bench_campaign.py [--runs 40] [--spec FILE.toml]

Runs the same campaign (the default spec unless ``--spec``, seed 0, no figures) into a fresh
temporary directory once per worker count, alternating the counts over ``--rounds`` rounds
so that a change in the machine's load hits both, and prints per campaign:

* wall time and rows per second (a row: one closed-loop run with one controller);
* the CPU the workers used (user + system of the finished child processes) per row, and the
  share of one core per worker that they got (CPU / (wall x workers));
* the parent's own CPU per row (submitting, storing Parquet parts, gathering): the serial
  part, which bounds the rate of any number of workers at 1 / (parent CPU per row).

and then what the medians predict for N cores: N x (rate on 1 worker) x (the measured
efficiency of 2 workers, rate_2 / (2 rate_1)), capped by the parent's bound. On a shared
machine the share of a core that each worker gets is the figure to read beside the rate.

A campaign during which this process was stopped (SIGSTOP, as a shared machine's steward
may do to niced work while timing-sensitive tests run) is reported and run again: a thread
watches the monotonic clock every 0.1 s and counts any gap over 1 s as a stall.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import tempfile
import threading
import time
from pathlib import Path

from hd2ctl.experiments.campaign import run_campaign
from hd2ctl.experiments.campaign_spec import load_spec


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _self_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class _StallWatch:
    """The seconds this process was not running (gaps over 1 s in a 0.1 s ticker)."""

    def __init__(self) -> None:
        self.stalled_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    def _watch(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.1):
            now = time.monotonic()
            if now - last > 1.0:
                self.stalled_s += now - last
            last = now

    def __enter__(self) -> _StallWatch:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()


def _one(runs: int, workers: int, spec_path: Path | None) -> dict[str, float]:
    spec, text = load_spec(spec_path)
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as d:
        c0, s0, t0 = _children_cpu(), _self_cpu(), time.perf_counter()
        with _StallWatch() as watch:
            summary = run_campaign(
                Path(d), runs=runs, seed=0, spec=spec, spec_text=text, workers=workers,
                figures=False,
            )  # fmt: skip
        wall = time.perf_counter() - t0
        child, parent = _children_cpu() - c0, _self_cpu() - s0
    rows = int(summary["rows"])
    return {
        "wall_s": wall,
        "rows": rows,
        "rate": rows / wall,
        "worker_cpu_per_row_s": child / rows,
        "core_share": child / (wall * workers),
        "parent_cpu_per_row_s": parent / rows,
        "failed": float(summary["failed"]),
        "stalled_s": watch.stalled_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40, help="draws per campaign (default 40)")
    ap.add_argument("--rounds", type=int, default=2, help="campaigns per worker count")
    ap.add_argument("--spec", type=Path, default=None, help="spec (default: the shipped one)")
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f} at start")  # fmt: skip
    results: dict[int, list[dict[str, float]]] = {1: [], 2: []}
    for r in range(args.rounds):
        for workers in (1, 2) if r % 2 == 0 else (2, 1):
            m = _one(args.runs, workers, args.spec)
            while m["stalled_s"] > 0:
                print(f"round {r} workers {workers}: stopped for {m['stalled_s']:.0f} s of "
                      f"{m['wall_s']:.0f} s; run again", flush=True)  # fmt: skip
                m = _one(args.runs, workers, args.spec)
            results[workers].append(m)
            print(
                f"round {r} workers {workers}: {m['rows']:.0f} rows in {m['wall_s']:.1f} s = "
                f"{m['rate']:.3f} rows/s; worker CPU {m['worker_cpu_per_row_s']:.2f} s/row, "
                f"{m['core_share']:.0%} of a core each; parent CPU "
                f"{m['parent_cpu_per_row_s'] * 1e3:.1f} ms/row; failed {m['failed']:.0f}; "
                f"load {os.getloadavg()[0]:.2f}",
                flush=True,
            )
    med = {w: {k: statistics.median(m[k] for m in ms) for k in ms[0]} for w, ms in results.items()}
    r1, r2 = med[1]["rate"], med[2]["rate"]
    eff = r2 / (2 * r1)
    bound = 1.0 / max(med[1]["parent_cpu_per_row_s"], med[2]["parent_cpu_per_row_s"])
    print(f"median rows/s: 1 worker {r1:.3f}, 2 workers {r2:.3f} (x{r2 / r1:.2f}, "
          f"efficiency {eff:.0%}); worker CPU per row {med[1]['worker_cpu_per_row_s']:.2f} s "
          f"(1) and {med[2]['worker_cpu_per_row_s']:.2f} s (2)")  # fmt: skip
    print(f"parent's bound: {bound:.0f} rows/s")
    for n in (4, 8, 16, 32, 64, 128):
        free = min(bound, n / med[1]["worker_cpu_per_row_s"])
        print(f"predicted on {n} cores: {min(bound, n * r1 * eff):.2f} rows/s "
              f"({free:.2f} rows/s on free cores)")  # fmt: skip


if __name__ == "__main__":
    main()
