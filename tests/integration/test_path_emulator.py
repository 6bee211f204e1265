"""A waypoint path driven for real: the service and the emulator as processes on loopback,
T = 3 ms, a square of 1 m sides at 0.3 m/s, scored against the emulator's true pose (ground
truth no packet carries): how well the robot tracks the reference robot, how far it strays
from the polyline (the corner-cutting of pure pursuit, docs/api.md "Paths"), where it stops."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websockets

import retries
from support import emulator, emulator_truth, service, start_running, true_tracking_rmse

pytestmark = pytest.mark.integration

SIDE, SPEED, LOOKAHEAD = 1.0, 0.3, 0.2
# the reference alone cuts the square's corners by 4.16 cm (tests/unit/test_path.py); the
# documented bound is 0.25 L_eff, L_eff = max(L, 0.3 s x speed) = 0.2 m here
CUT_BOUND = 0.25 * max(LOOKAHEAD, 0.3 * SPEED)
PATH_S = 17.0  # 13.7 s of path (unit test), the rest to come to rest and settle


def _frames(url: str, seconds: float) -> list[dict[str, Any]]:
    """Frames at 100 Hz (every third tick), as test_time_aligned_link.py reads them."""

    async def run() -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        async with websockets.connect(url.replace("http", "ws") + "/ws/telemetry?rate=100") as ws:
            await ws.recv()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                out.extend(json.loads(await asyncio.wait_for(ws.recv(), 2))["frames"])
        return out

    return asyncio.run(run())


def _polyline_distance(xy: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    best = np.full(len(xy), np.inf)
    for a, b in itertools.pairwise(vertices):
        u = b - a
        f = np.clip(((xy - a) @ u) / (u @ u), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(a + f[:, None] * u - xy, axis=1))
    return best


def _run(tmp_path: Path) -> dict[str, Any]:
    tmp_path.mkdir()
    with (
        emulator("--watchdog", "0.5") as emu,
        service(
            tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--no-record",
            env={"HD2CTL_ROBOT_WATCHDOG": "0.5"},
        ) as svc,
        svc.client() as c,
    ):  # fmt: skip
        start_running(c)
        x0, y0, th0 = _frames(svc.url, 0.2)[-1]["ref"][:3]
        rot = np.array([[math.cos(th0), -math.sin(th0)], [math.sin(th0), math.cos(th0)]])
        corners = [(SIDE, 0.0), (SIDE, SIDE), (0.0, SIDE), (0.0, 0.0)]
        points = [(np.array([x0, y0]) + rot @ np.array(p)).tolist() for p in corners]
        status = c.get("/api/status").json()
        r = c.put(
            "/api/reference",
            json={"mode": "path", "points": points, "speed": SPEED, "lookahead": LOOKAHEAD},
        )
        assert r.status_code == 200, r.text
        t_path = c.get("/api/status").json()["uptime_s"]
        frames = _frames(svc.url, PATH_S)
        after = c.get("/api/status").json()
        c.post("/api/run", json={"action": "stop"})
        truth, emu_origin = emulator_truth(emu)
    truth[:, 0] += emu_origin - status["clock_origin_s"]  # robot time -> service time
    return {
        "frames": frames,
        "truth": truth,
        "t_path": t_path,
        "start": (x0, y0),
        "points": points,
        "after": after,
    }


def test_a_square_path_is_tracked_within_1_mm_of_the_reference_robot_and_ends_on_its_last_point(
    tmp_path: Path,
) -> None:
    run = _run(tmp_path / "1")
    bad = next((f for f in run["frames"] if f["state"] != "RUNNING"), None)
    stall = None if bad is None else retries.stall_before([f["t"] for f in run["frames"]], bad["t"])
    if bad is not None and stall is not None:  # a VM stall faulted it: once more, counted
        retries.allow_one(
            f"{bad['state']} at t = {bad['t']:.2f} s after a {stall * 1e3:.0f} ms stall"
        )
        run = _run(tmp_path / "2")
    frames, truth, after = run["frames"], run["truth"], run["after"]
    assert all(f["state"] == "RUNNING" for f in frames), (after["state"], after["reason"])
    assert after["path"]["done"], after["path"]
    on_path = truth[(truth[:, 0] >= run["t_path"]) & (truth[:, 0] <= frames[-1]["t"])]
    rmse = true_tracking_rmse(on_path, on_path[:, 0], frames)
    vertices = np.array([run["start"], *run["points"]])
    cut = _polyline_distance(on_path[:, 1:3], vertices)
    end = np.linalg.norm(on_path[-1, 1:3] - np.array(run["points"][-1]))
    corner = int(np.argmax(cut))
    print(
        f"square path, T = 3 ms: true tracking RMSE x {rmse[0] * 1e3:.3f} mm, "
        f"y {rmse[1] * 1e3:.3f} mm, theta {rmse[2] * 1e3:.2f} mrad; largest distance from the "
        f"polyline {cut.max() * 100:.2f} cm (at t = {on_path[corner, 0] - run['t_path']:.2f} s "
        f"into the path; bound {CUT_BOUND * 100:.1f} cm); stopped {end * 1e3:.2f} mm from the "
        f"last point; path {after['path']}"
    )
    assert (rmse[:2] < 1e-3).all(), rmse
    assert cut.max() < CUT_BOUND
    assert end < 0.02
