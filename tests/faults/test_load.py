"""Load on the API while the robot runs: 50 WebSocket clients at the dashboard's rate and a
burst of 1,000 REST requests. The control loop runs in a process of its own (runtime/
worker.py), so this load must not reach its timing.

Measured from the recording, i.e. from every tick's own ``loop.lateness_s``, over three equal
windows of one run: unloaded, loaded, unloaded again. docs/reliability.md has the figures.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import websockets
from faultrig import (
    Case,
    Emu,
    RunData,
    Svc,
    emulator,
    faulted,
    reference,
    run_attempts,
    service,
    start_running,
    stop_run,
    to_idle,
    tracking,
)

pytestmark = pytest.mark.integration

CLIENTS = 50
REQUESTS = 1000
CONCURRENCY = 25
WINDOW_S = 6.0
REF = {"mode": "constant", "v": 0.3, "omega": 0.3}
PATHS = [
    ("GET", "/api/status"),
    ("GET", "/api/link"),
    ("GET", "/api/loop"),
    ("GET", "/metrics"),
    ("GET", "/api/events?limit=100"),
    ("GET", "/api/gains"),
    ("GET", "/api/reference"),
    ("PUT", "/api/reference"),  # the same setting again: applied by the loop, no change
    ("GET", "/api/recordings"),
    ("GET", "/openapi.json"),
]
Rig = tuple[Emu, Svc]


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp = tmp_path_factory.mktemp("load")
    with emulator() as emu, service(tmp, "--robot", f"127.0.0.1:{emu.port}") as svc:
        yield emu, svc


async def _load(url: str, seconds: float) -> dict[str, Any]:
    """CLIENTS WebSocket clients for ``seconds``; REQUESTS REST requests fired at the start."""
    ws_url = url.replace("http://", "ws://") + "/ws/telemetry"  # default rate: 50 Hz
    frames = [0] * CLIENTS
    connected = asyncio.Event()
    n_connected = 0
    t_end = 0.0

    async def client(i: int) -> None:
        nonlocal n_connected
        async with websockets.connect(ws_url, max_size=None) as ws:
            await ws.recv()  # hello
            n_connected += 1
            if n_connected == CLIENTS:
                connected.set()
            await connected.wait()
            while time.monotonic() < t_end:
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
                except TimeoutError:
                    continue
                frames[i] += len(msg["frames"])

    codes: dict[int, int] = {}
    latencies: list[float] = []

    async def rest(http: httpx.AsyncClient, sem: asyncio.Semaphore, i: int) -> None:
        method, path = PATHS[i % len(PATHS)]
        async with sem:
            t0 = time.perf_counter()
            try:
                r = await http.request(method, path, json=REF if method == "PUT" else None)
                code = r.status_code
            except httpx.HTTPError:
                code = -1
            latencies.append(time.perf_counter() - t0)
            codes[code] = codes.get(code, 0) + 1

    t_end = time.monotonic() + 60  # until all are connected
    tasks = [asyncio.create_task(client(i)) for i in range(CLIENTS)]
    await asyncio.wait_for(connected.wait(), 30)
    t_start = time.monotonic()
    t_end = t_start + seconds
    sem = asyncio.Semaphore(CONCURRENCY)
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as http:
        await asyncio.gather(*(rest(http, sem, i) for i in range(REQUESTS)))
    t_rest = time.monotonic() - t_start
    await asyncio.gather(*tasks)
    latencies.sort()
    return {
        "t_start": t_start,
        "ws_frames_min": min(frames),
        "ws_frames_median": sorted(frames)[CLIENTS // 2],
        "rest_codes": codes,
        "rest_burst_s": round(t_rest, 3),
        "rest_latency_p50_s": latencies[len(latencies) // 2],
        "rest_latency_p99_s": latencies[int(0.99 * len(latencies))],
    }


def _window(run: RunData, t0: float, t1: float) -> dict[str, Any]:
    frames = [f for f in run.ticks if t0 <= f["t"] < t1]
    fig = tracking(frames)
    missed = frames[-1]["loop"]["missed"] - frames[0]["loop"]["missed"] if frames else None
    return {
        "ticks": len(frames),
        "missed_deadlines": missed,
        "lateness_p50_s": fig["lateness_p50"],
        "lateness_p99_s": fig["lateness_p99"],
        "lateness_max_s": max((f["loop"]["lateness_s"] for f in frames), default=None),
        "rmse": [fig["rmse_x"], fig["rmse_y"], fig["rmse_theta"]],
    }


def test_api_load_leaves_the_control_loop_timing_alone(rig: Rig) -> None:
    _, svc = rig
    case = Case(
        "api_load",
        "load",
        f"{CLIENTS} WebSocket clients (50 Hz) and {REQUESTS} REST requests ({CONCURRENCY} at a "
        f"time, 10 % writes) over {WINDOW_S:g} s, between two unloaded windows as long",
        clients=CLIENTS,
        requests=REQUESTS,
    )
    trim = 0.2

    def attempt() -> tuple[RunData, dict[str, Any]]:
        to_idle(svc)
        rid = start_running(svc)
        reference(svc, REF)
        offset = time.monotonic() - svc.status()["uptime_s"]  # service t = monotonic - offset
        time.sleep(1.5)
        t_u1 = time.monotonic() - offset
        time.sleep(WINDOW_S)
        load = asyncio.run(_load(svc.url, WINDOW_S))
        t_l = load.pop("t_start") - offset
        time.sleep(0.5)
        t_u2 = time.monotonic() - offset
        time.sleep(WINDOW_S)
        run = RunData.read(stop_run(svc, rid))
        windows = {
            "unloaded_before": _window(run, t_u1 + trim, t_u1 + WINDOW_S - trim),
            "loaded": _window(run, t_l + trim, t_l + WINDOW_S - trim),
            "unloaded_after": _window(run, t_u2 + trim, t_u2 + WINDOW_S - trim),
        }
        return run, {"windows": windows, "load": load}

    run, extra = run_attempts(case, attempt)
    case.run_figures(run)
    windows, load = extra["windows"], extra["load"]
    case["windows"] = windows
    case["load"] = load
    case.check("ran_through_without_fault", not faulted(run), run.states())
    codes = load["rest_codes"]
    case.check("every_rest_request_answered_2xx", set(codes) == {200}, codes)
    expected = WINDOW_S / (7 * 0.003)  # every 7th tick at 3 ms
    case.check(
        "every_websocket_client_kept_up",
        load["ws_frames_min"] >= 0.8 * expected,
        [load["ws_frames_min"], round(expected)],
    )
    p99_u = windows["unloaded_before"]["lateness_p99_s"]
    p99_l = windows["loaded"]["lateness_p99_s"]
    case["p99_ratio"] = p99_l / p99_u if p99_u and p99_l is not None else None
    case.check(
        "p99_lateness_within_20_percent_of_unloaded",
        p99_u is not None and p99_l is not None and p99_l <= 1.2 * p99_u,
        {"unloaded": p99_u, "loaded": p99_l, "after": windows["unloaded_after"]["lateness_p99_s"]},
    )
    case.finish()
