"""Load on the API while the robot runs: 50 WebSocket clients at the dashboard's rate and
1,000 REST requests (in five bursts). The control loop runs in a process of its own
(runtime/worker.py), so this load must not reach its timing.

Measured from the recording, i.e. from every tick's own ``loop.lateness_s``, over unloaded
and loaded segments of one run that alternate. docs/reliability.md has the figures.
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
)

pytestmark = pytest.mark.integration

CLIENTS = 50
REQUESTS = 1000
CONCURRENCY = 25
SEGMENT_S = 4.0
CYCLES = 5
WATCHDOG_S = 0.5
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
    # a 0.5 s watchdog on both sides (the service proposes it): this case measures timing,
    # and a stall of the VM (up to 0.3 s seen) would otherwise fault the run and end the
    # recording the figures come from
    watchdog = {"HD2CTL_ROBOT_WATCHDOG": str(WATCHDOG_S)}
    with (
        emulator("--watchdog", str(WATCHDOG_S)) as emu,
        service(tmp, "--robot", f"127.0.0.1:{emu.port}", env=watchdog) as svc,
    ):
        yield emu, svc


async def _load(url: str, seconds: float, requests: int) -> dict[str, Any]:
    """CLIENTS WebSocket clients for ``seconds``; ``requests`` REST requests fired at once."""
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
        await asyncio.gather(*(rest(http, sem, i) for i in range(requests)))
    t_rest = time.monotonic() - t_start
    await asyncio.gather(*tasks)
    return {
        "t_start": t_start,
        "ws_frames_min": min(frames),
        "ws_frames_median": sorted(frames)[CLIENTS // 2],
        "rest_codes": codes,
        "rest_burst_s": round(t_rest, 3),
        "rest_latencies": latencies,
    }


def _pooled(run: RunData, spans: list[tuple[float, float]]) -> dict[str, Any]:
    frames = [f for f in run.ticks if any(t0 <= f["t"] < t1 for t0, t1 in spans)]
    lat = sorted(f["loop"]["lateness_s"] for f in frames)
    missed = 0
    for t0, t1 in spans:
        seg = [f for f in frames if t0 <= f["t"] < t1]
        missed += seg[-1]["loop"]["missed"] - seg[0]["loop"]["missed"] if seg else 0
    return {
        "ticks": len(frames),
        "missed_deadlines": missed,
        "lateness_p50_s": lat[len(lat) // 2] if lat else None,
        "lateness_p99_s": lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else None,
        "lateness_max_s": lat[-1] if lat else None,
    }


def test_api_load_leaves_the_control_loop_timing_alone(rig: Rig) -> None:
    """Unloaded and loaded segments alternate (CYCLES of each, SEGMENT_S long, the unloaded
    one first), so that what the neighbours on this shared VM do drifts into both alike; the
    p99 lateness is compared over the pooled ticks of each kind (equal total time)."""
    _, svc = rig
    case = Case(
        "api_load",
        "load",
        f"{CLIENTS} WebSocket clients (50 Hz) and {REQUESTS} REST requests ({CONCURRENCY} at a "
        f"time, 10 % writes) in {CYCLES} loaded segments of {SEGMENT_S:g} s, alternating with "
        f"unloaded ones as long (watchdog {WATCHDOG_S:g} s)",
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
        quiet: list[tuple[float, float]] = []
        loaded: list[tuple[float, float]] = []
        loads = []
        for i in range(CYCLES):
            t = time.monotonic() - offset
            quiet.append((t + trim, t + SEGMENT_S - trim))
            time.sleep(SEGMENT_S)
            n = REQUESTS // CYCLES + (1 if i < REQUESTS % CYCLES else 0)
            load = asyncio.run(_load(svc.url, SEGMENT_S, n))
            t = load.pop("t_start") - offset
            loaded.append((t + trim, t + SEGMENT_S - trim))
            loads.append(load)
            time.sleep(0.3)  # the clients close
        run = RunData.read(stop_run(svc, rid))
        codes: dict[str, int] = {}
        for ld in loads:
            for k, v in ld["rest_codes"].items():
                codes[str(k)] = codes.get(str(k), 0) + v
        lat = sorted(x for ld in loads for x in ld["rest_latencies"])
        summary = {
            "rest_codes": codes,
            "rest_burst_s": [ld["rest_burst_s"] for ld in loads],
            "rest_latency_p50_s": lat[len(lat) // 2],
            "rest_latency_p99_s": lat[int(0.99 * len(lat))],
            "ws_frames_min": min(ld["ws_frames_min"] for ld in loads),
            "ws_frames_median": sorted(ld["ws_frames_median"] for ld in loads)[CYCLES // 2],
        }
        windows = {"unloaded": _pooled(run, quiet), "loaded": _pooled(run, loaded)}
        segments = [
            {"unloaded_p99_s": _pooled(run, [q])["lateness_p99_s"],
             "loaded_p99_s": _pooled(run, [ld])["lateness_p99_s"]}
            for q, ld in zip(quiet, loaded, strict=True)
        ]  # fmt: skip
        return run, {"windows": windows, "segments": segments, "load": summary}

    run, extra = run_attempts(case, attempt)
    case.run_figures(run)
    windows, load = extra["windows"], extra["load"]
    case["windows"] = windows
    case["segments"] = extra["segments"]
    case["load"] = load
    case.check("ran_through_without_fault", not faulted(run), run.states())
    codes = load["rest_codes"]
    case.check(
        "every_rest_request_answered_2xx",
        set(codes) == {"200"} and codes["200"] == REQUESTS,
        codes,
    )
    expected = SEGMENT_S / (7 * 0.003)  # every 7th tick at 3 ms
    # At least half the nominal frames for the slowest client: the 50 clients are decoded by
    # this one test process, on the same 2 cores as the service and the emulator, so the
    # slowest of them lags by itself (CI saw 79 % once). A starved or dropped client is what
    # this check is for.
    case.check(
        "every_websocket_client_kept_up",
        load["ws_frames_min"] >= 0.5 * expected,
        [load["ws_frames_min"], round(expected)],
    )
    p99_u = windows["unloaded"]["lateness_p99_s"]
    p99_l = windows["loaded"]["lateness_p99_s"]
    case["p99_ratio"] = p99_l / p99_u if p99_u and p99_l is not None else None
    # Reported, not asserted: on this shared VM the unloaded p99 alone swings from 0.2 to
    # 16 ms between windows, so a timed assertion would flake (docs/reliability.md, "Load").
    # tests/bench/bench_service.py measures it as a benchmark.
    case["p99_within_20_percent_of_unloaded"] = (
        p99_u is not None and p99_l is not None and p99_l <= 1.2 * p99_u
    )
    case.finish()
