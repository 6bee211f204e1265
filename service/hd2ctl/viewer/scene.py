"""The 3D viewer: a viser scene fed from the telemetry hub, read-only (docs/dashboard.md).

viser runs its own web server and event loop on its own thread. One more daemon thread here
polls :meth:`FrameHub.latest` at ``rate_hz`` (30 Hz by default) and moves the scene: the
robot (a body and two tracks) at the real pose (``x`` when the tick had a sample, else
``x_used``), a translucent ghost at the identified pose (``xhat``), the reference robot
(``ref``) as a green wireframe, and a trail of each of the three paths. The viewer holds no
control state and never waits on the hub beyond its lock: a slow browser slows only viser's
own queue, never the control loop.

Scene tree (names a test or a script can look for in viser's messages)::

    /grid                     ground grid, 1 m sections, in the plane z = 0
    /robot                    real pose (body, track_left, track_right, nose)
    /ghost                    identified pose, translucent
    /reference                reference pose, wireframe
    /trails/{real,ident,ref}  the last ``trail_points`` poses, one point per ``trail_step_m``
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import viser

from hd2ctl.messages import Frame

log = logging.getLogger(__name__)

REAL_RGB = (31, 119, 180)  # the dashboard's colours: real blue, identified orange,
IDENT_RGB = (255, 127, 14)  # reference green (web/src/palette.js)
REF_RGB = (44, 160, 44)


class FrameSource(Protocol):
    """What the viewer needs from the telemetry hub."""

    def latest(self) -> Frame | None: ...


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar pose: x, y in m, theta in rad."""

    x: float
    y: float
    theta: float


def pose_of(values: Sequence[float | None] | None) -> Pose | None:
    """The pose in the first three entries of a frame's state vector; None if missing."""
    if values is None or len(values) < 3:
        return None
    x, y, th = values[0], values[1], values[2]
    if x is None or y is None or th is None:
        return None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        return None
    return Pose(float(x), float(y), float(th))


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by ``theta`` about +z."""
    return (math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0))


class Trail:
    """The last ``capacity`` points of a path, one kept per ``step_m`` travelled."""

    def __init__(self, capacity: int, step_m: float) -> None:
        self._points: deque[tuple[float, float]] = deque(maxlen=capacity)
        self._step2 = step_m * step_m
        self.changed = False

    def __len__(self) -> int:
        return len(self._points)

    def add(self, pose: Pose) -> None:
        if self._points:
            px, py = self._points[-1]
            if (pose.x - px) ** 2 + (pose.y - py) ** 2 < self._step2:
                return
        self._points.append((pose.x, pose.y))
        self.changed = True

    def clear(self) -> None:
        self._points.clear()
        self.changed = True

    def segments(self, z: float) -> npt.NDArray[np.float32]:
        """(N, 2, 3) line segments joining consecutive points (one degenerate if < 2)."""
        pts = np.array(self._points, dtype=np.float32).reshape(-1, 2)
        if len(pts) < 2:
            p = pts[0] if len(pts) else np.zeros(2, dtype=np.float32)
            pts = np.stack([p, p])
        seg = np.empty((len(pts) - 1, 2, 3), dtype=np.float32)
        seg[:, 0, :2] = pts[:-1]
        seg[:, 1, :2] = pts[1:]
        seg[:, :, 2] = z
        return seg


def _add_tank(
    server: viser.ViserServer,
    name: str,
    rgb: tuple[int, int, int],
    half_track: float,
    *,
    opacity: float | None = None,
    wireframe: bool = False,
) -> Any:
    """A frame node with a tracked-robot shape under it; returns the frame's handle."""
    frame = server.scene.add_frame(name, show_axes=False)
    scene = server.scene
    track_w, track_h, length = 0.09, 0.13, 0.62
    common: dict[str, Any] = {"opacity": opacity, "wireframe": wireframe}
    if opacity is not None:
        common["cast_shadow"] = False
    scene.add_box(
        f"{name}/body",
        color=rgb,
        dimensions=(0.5, 2 * half_track - track_w - 0.02, 0.1),
        position=(0.0, 0.0, track_h),
        **common,
    )
    dark = (rgb[0] // 2, rgb[1] // 2, rgb[2] // 2)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        scene.add_box(
            f"{name}/track_{side}",
            color=dark,
            dimensions=(length, track_w, track_h),
            position=(0.0, sign * half_track, track_h / 2),
            **common,
        )
    scene.add_box(  # the front, so the heading reads at a glance
        f"{name}/nose",
        color=(240, 240, 240),
        dimensions=(0.06, 0.12, 0.04),
        position=(0.24, 0.0, track_h + 0.07),
        **common,
    )
    return frame


class Viewer:
    """The running viewer; :func:`start_viewer` makes one."""

    def __init__(
        self,
        hub: FrameSource,
        port: int,
        *,
        host: str = "127.0.0.1",
        rate_hz: float = 30.0,
        trail_points: int = 1500,
        trail_step_m: float = 0.01,
        half_track: float = 0.25,
    ) -> None:
        if not 0 < rate_hz <= 240:
            raise ValueError(f"rate_hz must be in (0, 240], got {rate_hz!r}")
        self._hub = hub
        self._period = 1.0 / rate_hz
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner regardless
            self.server = viser.ViserServer(host=host, port=port, label="hd2ctl", verbose=False)
        self.host = host
        self.port: int = int(self.server.get_port())
        if port and self.port != port:
            log.warning("viewer: port %d was busy, viser took %d", port, self.port)
        self._trails = {key: Trail(trail_points, trail_step_m) for key in ("real", "ident", "ref")}
        self._build_scene(half_track)
        self._lock = threading.Lock()  # guards the fields below (read by tests, the GUI)
        self.updates = 0  # frames applied to the scene
        self.errors = 0
        self.last_k: int | None = None
        self.poses: dict[str, Pose | None] = {"real": None, "ident": None, "ref": None}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hd2ctl-viewer", daemon=True)
        self._thread.start()
        log.info("3D viewer (viser %s) on http://%s:%d", viser.__version__, host, self.port)

    # --- scene --------------------------------------------------------------------------
    def _build_scene(self, half_track: float) -> None:
        s = self.server
        s.scene.set_up_direction("+z")
        s.initial_camera.position = (-1.6, -2.4, 1.8)
        s.initial_camera.look_at = (0.0, 0.0, 0.0)
        s.scene.add_grid(
            "/grid",
            width=20.0,
            height=20.0,
            plane="xy",
            cell_size=0.25,
            section_size=1.0,
            cell_color=(215, 215, 215),
            section_color=(140, 140, 140),
        )
        self._robot = _add_tank(s, "/robot", REAL_RGB, half_track)
        self._ghost = _add_tank(s, "/ghost", IDENT_RGB, half_track, opacity=0.35)
        self._ref = _add_tank(s, "/reference", REF_RGB, half_track, wireframe=True)
        self._nodes = {"real": self._robot, "ident": self._ghost, "ref": self._ref}
        self._trail_nodes = {
            key: s.scene.add_line_segments(
                f"/trails/{key}",
                points=self._trails[key].segments(z),
                colors=rgb,
                thickness=0.015,
            )
            for key, rgb, z in (
                ("real", REAL_RGB, 0.004),
                ("ident", IDENT_RGB, 0.008),
                ("ref", REF_RGB, 0.002),
            )
        }
        self._trail_z = {"real": 0.004, "ident": 0.008, "ref": 0.002}
        s.gui.add_markdown(
            "**hd2ctl**: <span style='color:#1f77b4'>real</span>, "
            "<span style='color:#ff7f0e'>identified</span> (ghost), "
            "<span style='color:#2ca02c'>reference</span> (wireframe). Grid: 1 m."
        )
        clear = s.gui.add_button("Clear trails")
        clear.on_click(lambda _: self.clear_trails())
        self._trail_due = 0.0

    def clear_trails(self) -> None:
        with self._lock:
            for trail in self._trails.values():
                trail.clear()

    # --- the update thread ----------------------------------------------------------------
    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self._period
            try:
                self._update()
            except Exception:  # the viewer must not die on one bad frame; count and go on
                self.errors += 1
                if self.errors <= 5:
                    log.exception("viewer update failed")
            delay = next_t - time.monotonic()
            if delay < 0:  # fell behind: skip, do not run late
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def _update(self) -> None:
        frame = self._hub.latest()
        if frame is None or frame.k == self.last_k:
            return
        real = pose_of(frame.x) or pose_of(frame.x_used)
        poses = {"real": real, "ident": pose_of(frame.xhat), "ref": pose_of(frame.ref)}
        now = time.monotonic()
        with self._lock, self.server.atomic():
            for key, pose in poses.items():
                if pose is None:
                    continue
                node = self._nodes[key]
                node.position = (pose.x, pose.y, 0.0)
                node.wxyz = yaw_quaternion(pose.theta)
                self._trails[key].add(pose)
            if now >= self._trail_due:  # trails at 10 Hz: they are the heavy messages
                self._trail_due = now + 0.1
                for key, trail in self._trails.items():
                    if trail.changed:
                        trail.changed = False
                        self._trail_nodes[key].points = trail.segments(self._trail_z[key])
            self.poses = poses
            self.last_k = frame.k
            self.updates += 1

    # --- handle ---------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """What the scene shows now: the poses, the frame index, counters."""
        with self._lock:
            return {
                "k": self.last_k,
                "updates": self.updates,
                "errors": self.errors,
                "poses": dict(self.poses),
                "trail_points": {k: len(t) for k, t in self._trails.items()},
            }

    def url(self, host: str | None = None) -> str:
        """``http://host:port`` of viser's client (IPv6 addresses in brackets)."""
        h = host or self.host
        if ":" in h and not h.startswith("["):
            h = f"[{h}]"
        return f"http://{h}:{self.port}"

    def stop(self) -> None:
        """Stop the update thread, then viser's server; idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()
        log.info("3D viewer stopped")


def start_viewer(
    hub: FrameSource,
    port: int,
    *,
    host: str = "127.0.0.1",
    rate_hz: float = 30.0,
    trail_points: int = 1500,
    trail_step_m: float = 0.01,
    half_track: float = 0.25,
) -> Viewer:
    """Start viser on ``port`` (0 = any free port) fed from ``hub``; see :class:`Viewer`.

    ``host`` defaults to loopback, like the HTTP API; pass the service's host to share the
    viewer on the network.
    """
    return Viewer(
        hub,
        port,
        host=host,
        rate_hz=rate_hz,
        trail_points=trail_points,
        trail_step_m=trail_step_m,
        half_track=half_track,
    )
