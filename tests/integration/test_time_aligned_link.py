"""Time-consistent control over the real UDP link (docs/method.md §6.6, docs/link.md §1.1):
the service and the emulator as processes on loopback, an asymmetric delayed lossy link, the
tracking error measured against the emulator's true pose (ground truth no packet carries)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
import websockets

from support import emulator, emulator_truth, service, start_running, true_tracking_rmse

pytestmark = pytest.mark.integration

DOWN_MS, UP_MS, LOSS = 20.0, 6.0, 0.05
RUN_S, SCORE_FROM_S = 20.0, 3.0


def _frames(url: str, seconds: float) -> list[dict[str, Any]]:
    """Frames at 100 Hz (every third tick): the reference between them is interpolated (its
    chord sag over 9 ms is micrometres), and a client at every tick loads the 2-core VM."""

    async def run() -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        async with websockets.connect(url.replace("http", "ws") + "/ws/telemetry?rate=100") as ws:
            await ws.recv()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                out.extend(json.loads(await asyncio.wait_for(ws.recv(), 2))["frames"])
        return out

    return asyncio.run(run())


def test_figure_eight_over_an_asymmetric_lossy_link_tracks_the_true_pose_within_1_mm(
    tmp_path: Path,
) -> None:
    # a 0.5 s watchdog on both sides, as the other rigs on real processes: a stall of the
    # shared 2-core VM over 0.1 s would make the link LOST (and FAULT the run)
    with (
        emulator(
            "--down-delay-ms", str(DOWN_MS), "--up-delay-ms", str(UP_MS),
            "--down-loss", str(LOSS), "--up-loss", str(LOSS), "--watchdog", "0.5",
        ) as emu,
        service(
            tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--no-record",
            env={"HD2CTL_ROBOT_WATCHDOG": "0.5"},
        ) as svc,
        svc.client() as c,
    ):  # fmt: skip
        start_running(c)
        r = c.put("/api/reference", json={"mode": "profile", "profile": "figure_eight"})
        assert r.status_code == 200, r.text
        status = c.get("/api/status").json()
        t_start = status["uptime_s"]
        frames = _frames(svc.url, RUN_S)
        link = c.get("/api/link").json()
        after = c.get("/api/status").json()
        c.post("/api/run", json={"action": "stop"})
        truth, emu_origin = emulator_truth(emu)
    assert status["scheme"] == "action_time"
    running = [f for f in frames if f["state"] == "RUNNING"]
    left = next((f for f in frames if f["state"] != "RUNNING"), None)
    assert left is None, f"left RUNNING at t = {left['t']} s: {after['state']}, {after['reason']}"
    svc_origin = status["clock_origin_s"]
    # robot time sigma is monotonic - emu_origin: theta (robot - laptop) = -emu_origin
    theta_true = -emu_origin
    theta_est = link["clock"]["offset_s"]
    # the estimate assumes a symmetric link: off by (d_up - d_down) / 2 = -7 ms here, which
    # no exchange of timestamps can observe (docs/link.md §1.1)
    bias = (UP_MS - DOWN_MS) / 2 * 1e-3
    assert abs(theta_est - theta_true - bias) < 0.5e-3, (theta_est - theta_true, bias)
    d_up, d_down = link["delay_s"]["up"], link["delay_s"]["down"]
    assert abs((d_up + d_down) - (UP_MS + DOWN_MS) * 1e-3) < 4e-3, (d_up, d_down)
    scored = truth[truth[:, 0] + emu_origin - svc_origin >= t_start + SCORE_FROM_S]
    # ground truth on the laptop's clock: the true pose at real time tau against the
    # reference of tau
    on_laptop = true_tracking_rmse(scored, scored[:, 0] + emu_origin - svc_origin, running)
    # and in the service's own time frame: the robot's time mapped by the clock estimate,
    # which is what the controller can align to (the unobservable asymmetry left out)
    on_robot = true_tracking_rmse(scored, scored[:, 0] - theta_est - svc_origin, running)
    print(
        f"true-pose tracking RMSE: laptop clock x {on_laptop[0] * 1e3:.3f} mm, "
        f"y {on_laptop[1] * 1e3:.3f} mm, theta {on_laptop[2] * 1e3:.2f} mrad; "
        f"in the service's time frame x {on_robot[0] * 1e3:.3f} mm, "
        f"y {on_robot[1] * 1e3:.3f} mm, theta {on_robot[2] * 1e3:.2f} mrad; "
        f"clock offset error {(theta_est - theta_true) * 1e3:.2f} ms (bias {bias * 1e3:.1f}), "
        f"delays up {d_up * 1e3:.1f} down {d_down * 1e3:.1f} ms"
    )
    assert (on_robot[:2] < 1e-3).all(), on_robot
