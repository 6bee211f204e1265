"""Benchmark of the live Foxglove bridge's effect on the control loop (a script, not a test):
the loop's p99 lateness with no Foxglove client, with 20 clients connecting, subscribing to
every channel and leaving over and over, and with none again, in one service run.

    python tests/bench/bench_foxglove_bridge.py [--seconds 20] [--clients 20] [--rate 30]

One `hd2ctl serve` (embedded emulator, T = 3 ms, recording on, the bridge on a free port)
runs the figure-eight profile. The lateness of every tick is read back from the run's
recording (/tick's ``loop.lateness_s``), so measuring adds no client; the phases are told
apart by the ticks' log times. Each client connects with the protocol's subprotocol,
subscribes to every channel, reads for 0.5 to 2 s, leaves, and comes back.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from websockets.asyncio.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import bare_loop, machine

from hd2ctl.recordings.listing import list_recordings
from hd2ctl.recordings.reader import read_ticks
from support import free_port, service, start_running


def churn(url: str, n: int, stop: threading.Event, stats: dict[str, int]) -> threading.Thread:
    async def one(i: int) -> None:
        rng = random.Random(i)
        while not stop.is_set():
            try:
                async with connect(url, subprotocols=["foxglove.websocket.v1"]) as ws:  # type: ignore[list-item]
                    stats["connects"] += 1
                    channels: list[dict[str, object]] = []
                    while not channels:
                        msg = await ws.recv()
                        if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                            channels = json.loads(msg)["channels"]
                    subs = [{"id": k, "channelId": c["id"]} for k, c in enumerate(channels)]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    t_end = time.monotonic() + rng.uniform(0.5, 2.0)
                    while time.monotonic() < t_end and not stop.is_set():
                        try:
                            msg = await asyncio.wait_for(ws.recv(), 0.5)
                        except TimeoutError:
                            continue
                        if isinstance(msg, bytes):
                            stats["messages"] += 1
            except OSError:
                await asyncio.sleep(0.1)

    async def all_() -> None:
        await asyncio.gather(*(one(i) for i in range(n)), return_exceptions=True)

    th = threading.Thread(target=lambda: asyncio.run(all_()), daemon=True)
    th.start()
    return th


def p99(xs: list[float]) -> float:
    s = sorted(xs)
    return s[int(0.99 * (len(s) - 1))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="each phase")
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--rate", type=float, default=30.0, help="service.foxglove_rate_hz")
    args = ap.parse_args()
    port = free_port()
    env = {
        "HD2CTL_ROBOT_WATCHDOG": "0.5",
        "HD2CTL_CONTROL_STORM_MISSES": "1000000",
        "HD2CTL_SERVICE_FOXGLOVE_RATE_HZ": str(args.rate),
    }
    phases: list[tuple[str, int, int]] = []
    stats = {"connects": 0, "messages": 0}
    with (
        tempfile.TemporaryDirectory() as tmp,
        service(Path(tmp), "--period", "0.003", "--foxglove-port", str(port), env=env) as svc,
    ):
        c = httpx.Client(base_url=svc.url, timeout=5)
        start_running(c)
        c.put("/api/reference", json={"mode": "profile", "profile": "figure_eight"})
        time.sleep(3.0)
        load0 = os.getloadavg()
        for name, n in (("none", 0), (f"{args.clients} clients", args.clients), ("none again", 0)):
            stop = threading.Event()
            th = churn(f"ws://127.0.0.1:{port}", n, stop, stats) if n else None
            t0 = time.time_ns()
            time.sleep(args.seconds)
            phases.append((name, t0, time.time_ns()))
            stop.set()
            if th is not None:
                th.join(5)
        metrics = c.get("/metrics").text
        status = c.get("/api/status").json()
        c.post("/api/run", json={"action": "stop"})
        time.sleep(1.5)
        load1 = os.getloadavg()
        files = list_recordings(Path(tmp) / "recordings")
        ticks = [m for f in files for m in read_ticks(f.path).messages]
    floor = bare_loop(0.003, 10.0)
    print(
        f"machine: {machine()}; load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end"
    )
    print(f"bare loop floor at 3 ms (10 s): p99 {floor[1] * 1e3:.3f} ms")
    print(
        f"state at the end: {status['state']}; {stats['connects']} connections, "
        f"{stats['messages']} messages received"
    )
    for line in metrics.splitlines():
        if line.startswith("hd2ctl_foxglove_"):
            print("  " + line)
    figures = {}
    for name, a, b in phases:
        lat = [m.data["loop"]["lateness_s"] for m in ticks if a <= m.t_ns < b]
        figures[name] = p99(lat)
        print(
            f"{name:>12}: {len(lat)} ticks, lateness p99 {figures[name] * 1e3:.3f} ms, "
            f"median {sorted(lat)[len(lat) // 2] * 1e3:.3f} ms"
        )
    loaded = figures[f"{args.clients} clients"]
    base = (figures["none"] + figures["none again"]) / 2
    print(
        f"p99 with {args.clients} clients / without (mean of the two phases): "
        f"{loaded / base:.2f} (within 20 %: {loaded <= 1.2 * base})"
    )


if __name__ == "__main__":
    main()
