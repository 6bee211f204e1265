"""Benchmark of the robot emulator's real-time loop (not a test).

Run: PYTHONPATH=service python tests/bench/bench_emulator.py [--seconds 20] [--period 3ms]

Starts ``python -m hd2ctl.robot.emulator_cli`` as its own process (on free ports), drives it
with a RobotLink sending one command per period for the given time, then asks the emulator
over its control channel for its figures and prints:

* CPU use of the emulator process: ``time.process_time()`` over wall time, as measured inside
  the emulator (a fraction of one core), and its loop thread alone (``time.thread_time()``);
* sample-period lateness (sample start minus deadline): median, p99, max;
* overruns: boundaries passed by a whole period before the loop got to them (run without
  telemetry, so skipped rather than sent late);
* what the laptop side saw: telemetry received, link state, RTT median.

The loop sleeps in select() until ``--spin-us`` before each deadline, then spins; ``--spin-us``
trades CPU for lateness. On a shared or virtual machine the tail (p99, max) is set by the
host's scheduling more than by the emulator: see docs/link.md §3.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import select
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hd2ctl.link.udp import LinkConfig, RobotLink
from hd2ctl.types import Command

SERVICE = Path(__file__).resolve().parents[2] / "service"


def _control(port: int, request: dict[str, Any]) -> dict[str, Any]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(2.0)
        s.sendto(json.dumps(request).encode(), ("127.0.0.1", port))
        reply: dict[str, Any] = json.loads(s.recvfrom(65536)[0])
        return reply


async def _drive(port: int, seconds: float, period: float) -> dict[str, Any]:
    link = RobotLink(LinkConfig(robot=("127.0.0.1", port), local=("127.0.0.1", 0)))
    await link.start()
    command = Command(np.array([6.0, 5.0]))
    start = deadline = time.monotonic()
    fresh = 0
    try:
        while time.monotonic() - start < seconds:
            if link.read() is not None:
                fresh += 1
            link.write(command)
            deadline += period
            await asyncio.sleep(max(0.0, deadline - time.monotonic()))
        snap = link.monitor.snapshot(time.monotonic())
    finally:
        await link.close()
    return {"fresh": fresh, "snapshot": snap.as_dict()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--period", default="3ms")
    ap.add_argument("--spin-us", default="200")
    args = ap.parse_args()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SERVICE), env.get("PYTHONPATH")) if p)
    cmd = [sys.executable, "-m", "hd2ctl.robot.emulator_cli", "--port", "0", "--control-port",
           "0", "--period", args.period, "--spin-us", args.spin_us]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        if not ready:
            raise SystemExit("the emulator did not start")
        event = json.loads(proc.stdout.readline())
        period = float(event["period_s"])
        seen = asyncio.run(_drive(event["port"], args.seconds, period))
        status = _control(event["control_port"], {"cmd": "status"})["status"]
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    timing = status["timing"]
    lat = timing["lateness"]
    snap = seen["snapshot"]
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(f"emulator: period {period * 1e3:.3f} ms, spin {args.spin_us} us, {args.seconds:.0f} s")
    print(f"  CPU (process_time / wall): {timing['cpu_process'] * 100:.1f} % of one core")
    print(f"  CPU (loop thread):         {timing['cpu_loop_thread'] * 100:.1f} % of one core")
    print(
        f"  lateness: median {lat['median_s'] * 1e6:.1f} us, p99 {lat['p99_s'] * 1e6:.1f} us, "
        f"max {lat['max_s'] * 1e6:.1f} us over {timing['boundaries']} boundaries"
    )
    print(f"  overruns (skipped periods): {timing['overruns']}")
    print(
        f"laptop: {snap['telemetry_received']} telemetry, {seen['fresh']} fresh ticks, state "
        f"{snap['state']}, rtt median {(snap['rtt_median_s'] or 0) * 1e3:.3f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
