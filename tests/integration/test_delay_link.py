"""Delay- and loss-aware identification and control over the real UDP link: the service and
the emulator as processes on loopback, the emulator adding the delays (issue: delay)."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websockets

import bounds
import retries
from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.scenarios import COMPARISON_PROFILE, TUNED
from hd2ctl.robot.plant import SensorModel
from support import emulator, emulator_truth, service, start_running, true_tracking_rmse

pytestmark = pytest.mark.integration

T = 0.003


def stream(url: str, seconds: float, on_start: Any = None) -> list[dict[str, Any]]:
    async def run() -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        async with websockets.connect(url.replace("http", "ws") + "/ws/telemetry?rate=0") as ws:
            await ws.recv()
            if on_start is not None:
                on_start()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                out.extend(json.loads(await asyncio.wait_for(ws.recv(), 2))["frames"])
        return out

    return asyncio.run(run())


def rmse(frames: list[dict[str, Any]], t_from: float) -> np.ndarray:
    e = np.array([f["e_track"] for f in frames if f["t"] >= t_from and f["state"] == "RUNNING"])
    return np.sqrt((e**2).mean(axis=0))


def _first_run_or_one_retry(run: Callable[[Path], Any], tmp_path: Path) -> Any:
    """``run`` once; once more only if a VM stall faulted it (tests/retries.py: a gap of
    50 ms or more between two frames right before the first frame out of RUNNING), counted.
    A run that left RUNNING for any other reason is returned as it is (and fails its test)."""
    result = run(tmp_path / "1")
    frames = result[0]
    bad = next((f for f in frames if f["state"] != "RUNNING"), None)
    stall = None if bad is None else retries.stall_before([f["t"] for f in frames], bad["t"])
    if stall is None:
        return result
    retries.allow_one(f"{bad['state']} at t = {bad['t']:.2f} s after a {stall * 1e3:.0f} ms stall")
    return run(tmp_path / "2")


def test_21_ms_over_udp_tracks_within_the_measured_bounds_and_near_the_in_process_figure(
    tmp_path: Path,
) -> None:
    frames, link, t_start, truth = _first_run_or_one_retry(_run_21ms, tmp_path)
    _check_21ms(frames, link, t_start, truth)


def _run_21ms(tmp_path: Path) -> tuple[list[dict[str, Any]], dict[str, Any], float, Any]:
    # 10.5 ms each way: 21 ms of loop delay, as 3 + 4 ticks in the simulation
    tmp_path.mkdir()
    with (
        emulator("--down-delay-ms", "10.5", "--up-delay-ms", "10.5") as emu,
        service(tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--no-record") as svc,
        svc.client() as c,
    ):
        start_running(c)
        t_start = c.get("/api/status").json()["uptime_s"]
        points = [list(p) for p in COMPARISON_PROFILE.points]
        r = c.put("/api/reference", json={"mode": "piecewise_linear", "points": points})
        assert r.status_code == 200, r.text
        frames = stream(svc.url, 10.0)
        link = c.get("/api/link").json()
        svc_origin = c.get("/api/status").json()["clock_origin_s"]
        c.post("/api/run", json={"action": "stop"})
        truth, emu_origin = emulator_truth(emu)
    # the true pose on the service's clock (both processes read the machine's monotonic one)
    truth[:, 0] += emu_origin - svc_origin
    return frames, link, t_start, truth


def _check_21ms(
    frames: list[dict[str, Any]], link: dict[str, Any], t_start: float, truth: Any
) -> None:
    assert all(f["state"] == "RUNNING" for f in frames), "the run left RUNNING"
    # the tracking error proper: the emulator's true pose against the reference of the same
    # instant, from 3 s on in both runs
    scored = truth[truth[:, 0] >= t_start + 3.0]
    live = true_tracking_rmse(scored, scored[:, 0], frames)
    delays = [f["delay_ticks"] for f in frames[-500:]]
    sim = simulate(
        Scenario(
            "udp_twin",
            "inverse_optimal",
            T=T,
            duration=10.0,
            profile=COMPARISON_PROFILE,
            settings=TUNED,
            sensor=SensorModel.hd2_like(),
            delay_up=3,
            delay_down=4,
        )
    )
    twin = tracking_rmse(sim, 3.0)
    ratio = live / np.array([twin["x"], twin["y"], twin["theta"]])
    print(
        f"live {live}, in-process {twin}, ratio {ratio}, one-way {link['one_way_s']}, "
        f"delay ticks {np.median(delays)}"
    )
    axes = ("x", "y", "theta")
    bounds.check(
        "delay_link_21ms",
        {
            # the monitor's one-way delay against the emulator's 10.5 ms
            "one_way_error_s": abs(link["one_way_s"] - 0.0105),
            **{f"live.{a}": float(v) for a, v in zip(axes, live, strict=True)},
            **{f"live_over_in_process.{a}": float(v) for a, v in zip(axes, ratio, strict=True)},
        },
    )
    assert 7 <= np.median(delays) <= 10  # 21 ms / 3 ms, plus the hold to the sample and phase


def test_after_a_delay_step_to_30_ms_l_settles_and_tracking_holds_within_the_measured_bounds(
    tmp_path: Path,
) -> None:
    frames, t_step = _first_run_or_one_retry(_run_step, tmp_path)
    _check_step(frames, t_step)


def _run_step(tmp_path: Path) -> tuple[list[dict[str, Any]], float]:
    tmp_path.mkdir()
    with (
        emulator() as emu,
        service(tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--no-record") as svc,
        svc.client() as c,
    ):
        start_running(c)
        c.put("/api/reference", json={"mode": "constant", "v": 0.25, "omega": 0.2})
        time.sleep(2.0)
        stepped: dict[str, float] = {}

        def step() -> None:
            time.sleep(1.0)
            emu.control({"cmd": "impair", "direction": "both", "set": {"delay_s": 0.015}})
            stepped["t"] = c.get("/api/status").json()["uptime_s"]

        frames = stream(svc.url, 5.0, on_start=threading.Thread(target=step, daemon=True).start)
        c.post("/api/run", json={"action": "stop"})
    return frames, stepped["t"]


def _check_step(frames: list[dict[str, Any]], t_step: float) -> None:
    assert all(f["state"] == "RUNNING" for f in frames)
    before = [f["delay_ticks"] for f in frames if f["t"] < t_step - 0.1]
    after = [(f["t"] - t_step, f["delay_ticks"]) for f in frames if f["t"] >= t_step]
    settled = next(t for t, d in after if d >= 10)
    late = {d for t, d in after if t > settled + 0.2}
    # tracking stays bounded through the step, on the samples
    e = np.array([f["e_track"] for f in frames if f["t"] >= t_step])
    worst = np.abs(e).max(axis=0)
    print(  # the figures, for the record (pytest -s)
        f"l {max(before)} -> {sorted(late)} ticks, settled {settled:.3f} s after the step; "
        f"max |e| after it: x {worst[0] * 1e3:.1f} mm, y {worst[1] * 1e3:.1f} mm, "
        f"theta {worst[2] * 1e3:.1f} mrad"
    )
    bounds.check(
        "delay_link_step",
        {
            "settled_s": settled,
            **{f"max_e.{a}": float(v) for a, v in zip(("x", "y", "theta"), worst, strict=True)},
        },
    )
    assert max(before) <= 2
    assert late <= {10, 11, 12, 13}, late  # 30 ms / 3 ms, plus the hold and phase; no flapping
    assert len(late) <= 2
