"""The 3D viewer (viser): served on --viewer-port by the real service, and its scene follows the
telemetry. viser's wire format (viser/infra/_infra.py, viser 1.x): each WebSocket message is
[8 bytes msgpack length][8 bytes zstd length][zstd(msgpack {"messages": [...]})][buffers]."""

from __future__ import annotations

import math
import time
from typing import Any

import httpx
import msgspec
import pytest
import viser
import zstandard
from browser_helpers import (
    SCREENSHOTS,
    TOKEN,
    RunInterruptedError,
    reset_robot,
    run_until_moving,
    wait_frame,
)
from websockets.sync.client import connect

from hd2ctl.api.hub import FrameHub
from hd2ctl.messages import Frame, FrameLink, FrameLoop
from hd2ctl.viewer.scene import pose_of, start_viewer, yaw_quaternion
from support import Service

pytestmark = pytest.mark.browser

HEADERS = {"Authorization": f"Bearer {TOKEN}"}


def decode_viser(raw: bytes) -> list[dict[str, Any]]:
    """The scene messages in one viser WebSocket message."""
    inner_len = int.from_bytes(raw[0:8], "little")
    packed_len = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + packed_len], inner_len)
    messages: list[dict[str, Any]] = msgspec.msgpack.decode(inner)["messages"]
    return messages


def scene_positions(url: str, node: str, seconds: float) -> list[tuple[float, list[float]]]:
    """(arrival time, position) of every SetPositionMessage for ``node`` within ``seconds``."""
    out: list[tuple[float, list[float]]] = []
    ws_url = url.replace("http://", "ws://")
    with connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        t_end = time.monotonic() + seconds
        while (left := t_end - time.monotonic()) > 0:
            try:
                raw = ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(raw, str):
                continue
            for m in decode_viser(raw):
                if m.get("type") == "SetPositionMessage" and m.get("name") == node:
                    out.append((time.monotonic(), list(m["position"])))
    return out


def viewer_url(svc: Service) -> str:
    with svc.client() as c:
        url = c.get("/api/status").json()["viewer_url"]
    assert url, "the service reports no viewer_url"
    return str(url)


def test_viewer_port_serves_the_viser_client(secured_service: Service) -> None:
    r = httpx.get(viewer_url(secured_service) + "/", timeout=5)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in r.text


def test_viewer_scene_moves_the_robot_with_the_real_pose(secured_service: Service) -> None:
    url = viewer_url(secured_service)
    with secured_service.client() as c:
        reset_robot(c, HEADERS)
        c.put("/api/reference", json={"mode": "constant", "v": 0.3, "omega": 0.0}, headers=HEADERS)

        def measure() -> tuple[list[tuple[float, list[float]]], dict[str, Any]]:
            time.sleep(0.5)
            updates = scene_positions(url, "/robot", 2.0)
            frame = wait_frame(secured_service.url, lambda f: True)
            if c.get("/api/status").json()["state"] != "RUNNING":
                raise RunInterruptedError("FAULT while measuring")
            return updates, frame

        updates, frame = run_until_moving(c, secured_service.url, headers=HEADERS, measure=measure)
        reset_robot(c, HEADERS)
    # about 30 updates a second while the robot moves (the hub is polled at 30 Hz)
    assert len(updates) >= 20, f"{len(updates)} /robot position updates in 2 s"
    (t_a, first), (t_b, last) = updates[0], updates[-1]
    speed = math.dist(first[:2], last[:2]) / (t_b - t_a)
    assert speed == pytest.approx(0.3, rel=0.35), f"the scene's robot moves at {speed:.3f} m/s"
    # and it is where the telemetry says the robot is (to within its travel in ~0.3 s)
    assert math.dist(last[:2], frame["x_used"][:2]) < 0.15
    assert last[2] == 0.0


# --- the scene adapter in-process, on a hub fed by hand -------------------------------------
def _frame(
    k: int,
    x: tuple[float, ...] | None,
    x_used: tuple[float, ...],
    xhat: tuple[float | None, ...],
    ref: tuple[float, ...],
) -> Frame:
    """A frame as the control process writes it (the parts the viewer reads set)."""
    zeros = (0.0,) * 7
    return Frame(
        k=k,
        t=k * 0.003,
        state="RUNNING",
        controller="inverse_optimal",
        x=x,
        x_used=x_used,
        xhat=xhat,
        e_ident=zeros,
        ref=ref,
        e_track=(0.0, 0.0, 0.0),
        ref_used=ref,
        t_used=None,
        chi2_ref=(0.0, 0.0),
        u=(0.0, 0.0),
        saturated=False,
        lost=x is None,
        horizon=0,
        delay_ticks=0,
        action_lag_s=None,
        link=FrameLink("OK", None, None, None, None, None),
        loop=FrameLoop(0.0, 0),
    )


def test_scene_places_robot_ghost_and_reference_from_the_latest_frame() -> None:
    hub = FrameHub()
    viewer = start_viewer(hub, 0, rate_hz=60.0)
    try:
        hub.publish(
            _frame(
                1,
                x=(1.0, 2.0, 0.5, 0, 0, 0, 0),
                x_used=(1.0, 2.0, 0.5, 0, 0, 0, 0),
                xhat=(1.1, 2.1, 0.4, 0, 0, 0, 0),
                ref=(0.9, 1.9, 0.6, 0.3, 0.0),
            )
        )
        deadline = time.monotonic() + 2
        while viewer.snapshot()["k"] != 1:
            assert time.monotonic() < deadline, "the viewer never applied the frame"
            time.sleep(0.01)
        assert tuple(viewer._robot.position) == pytest.approx((1.0, 2.0, 0.0))
        assert tuple(viewer._robot.wxyz) == pytest.approx(yaw_quaternion(0.5))
        assert tuple(viewer._ghost.position) == pytest.approx((1.1, 2.1, 0.0))
        assert tuple(viewer._ref.position) == pytest.approx((0.9, 1.9, 0.0))
        # a tick without a sample (x null): the robot is drawn at x_used
        hub.publish(
            _frame(
                2,
                x=None,
                x_used=(1.5, 2.0, 0.5, 0, 0, 0, 0),
                xhat=(None, None, None, 0, 0, 0, 0),
                ref=(1.0, 1.9, 0.6, 0.3, 0.0),
            )
        )
        while viewer.snapshot()["k"] != 2:
            assert time.monotonic() < deadline, "the viewer never applied the frame"
            time.sleep(0.01)
        snap = viewer.snapshot()
        assert tuple(viewer._robot.position) == pytest.approx((1.5, 2.0, 0.0))
        assert tuple(viewer._ghost.position) == pytest.approx((1.1, 2.1, 0.0))  # kept
        assert snap["trail_points"] == {"real": 2, "ident": 1, "ref": 2}
        assert snap["errors"] == 0
        assert viewer.url("::1") == f"http://[::1]:{viewer.port}"
    finally:
        viewer.stop()


def test_pose_of_rejects_missing_and_non_finite_values() -> None:
    assert pose_of(None) is None
    assert pose_of([1.0, None, 0.0]) is None
    assert pose_of([1.0, float("nan"), 0.0]) is None
    assert pose_of([1.0, 2.0]) is None
    p = pose_of([1.0, 2.0, 3.0, 4.0])
    assert p is not None and (p.x, p.y, p.theta) == (1.0, 2.0, 3.0)


def test_viewer_client_renders_the_scene_in_chromium(
    browser: Any, secured_service: Service
) -> None:
    """viser's own client loads in Chromium (software WebGL) without page errors; screenshot."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        page.goto(viewer_url(secured_service) + "/")
        page.locator("canvas").first.wait_for(state="visible", timeout=15_000)
        page.wait_for_timeout(3000)  # the client fades the scene in
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENSHOTS / "viewer.png"))
    finally:
        page.close()
    assert not errors, errors
