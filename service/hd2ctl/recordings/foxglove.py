"""The telemetry as Foxglove's well-known messages (docs/foxglove.md), for the recordings'
Foxglove channels and the live bridge (api/foxglove_bridge.py): the real, identified and
reference poses as ``foxglove.FrameTransform`` (on /tf) and ``foxglove.PoseInFrame``, a
``foxglove.SceneUpdate`` with the robot's body and tracks, the identified ghost, the
reference robot and the paths, and the events as ``foxglove.Log``.

The messages are JSON, each checked against the JSON Schema Foxglove publishes for it
(``foxglove_schemas.json``, copied from the npm package @foxglove/schemas by
web/scripts/foxglove-schemas.mjs). Frames: ``world`` (the plane the robot drives on, z up),
``base_link`` (the real pose: ``x`` when the tick had a sample, else ``x_used``, as the 3D
viewer draws it), ``identified`` (``xhat``) and ``reference`` (``ref``).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import resources
from typing import Any, Final

from hd2ctl.messages import Frame

__all__ = [
    "CHANNELS",
    "LOG_TOPIC",
    "POSE_TOPICS",
    "SCENE_TOPIC",
    "TF_TOPIC",
    "FoxgloveFeed",
    "Scene",
    "log_message",
    "pose_messages",
    "schema",
]

TF_TOPIC: Final = "/tf"
POSE_TOPICS: Final = {
    "base_link": "/pose/real",
    "identified": "/pose/identified",
    "reference": "/pose/reference",
}
SCENE_TOPIC: Final = "/scene"
LOG_TOPIC: Final = "/log"
WORLD: Final = "world"

#: (topic, schema name) of each Foxglove channel, in the order they are registered.
CHANNELS: Final[tuple[tuple[str, str], ...]] = (
    (TF_TOPIC, "foxglove.FrameTransform"),
    *((topic, "foxglove.PoseInFrame") for topic in POSE_TOPICS.values()),
    (SCENE_TOPIC, "foxglove.SceneUpdate"),
    (LOG_TOPIC, "foxglove.Log"),
)

# the dashboard's colours (web/src/palette.js), as the 3D viewer uses them
_REAL = (31 / 255, 119 / 255, 180 / 255)
_IDENT = (1.0, 127 / 255, 14 / 255)
_REF = (44 / 255, 160 / 255, 44 / 255)

# foxglove.Log levels
_INFO, _WARNING, _ERROR = 2, 3, 4

Message = tuple[str, dict[str, Any]]


@cache
def _schemas() -> dict[str, Any]:
    text = resources.files("hd2ctl.recordings").joinpath("foxglove_schemas.json").read_text()
    loaded: dict[str, Any] = json.loads(text)["schemas"]
    return loaded


def schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON Schema of the message ``name`` (``"foxglove.PoseInFrame"``, ...)."""
    found: dict[str, Any] = json.loads(json.dumps(_schemas()[name]))
    return found


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _yaw(theta: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}


def _pose2d(v: Sequence[float | None] | None) -> tuple[float, float, float] | None:
    if v is None or len(v) < 3:
        return None
    x, y, theta = v[0], v[1], v[2]
    if x is None or y is None or theta is None:
        return None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
        return None  # Foxglove's schemas want numbers: a non-finite pose is left out
    return (x, y, theta)


def frame_poses(frame: Frame) -> dict[str, tuple[float, float, float]]:
    """The frame's poses by frame id (a pose with a null part is left out)."""
    poses = {
        "base_link": _pose2d(frame.x) or _pose2d(frame.x_used),
        "identified": _pose2d(frame.xhat),
        "reference": _pose2d(frame.ref),
    }
    return {k: v for k, v in poses.items() if v is not None}


def pose_messages(frame: Frame, t_ns: int) -> list[Message]:
    """One ``foxglove.FrameTransform`` (on /tf) and one ``foxglove.PoseInFrame`` (on its
    own topic) per pose of the frame, all in ``world``."""
    stamp = _time(t_ns)
    out: list[Message] = []
    for child, (x, y, theta) in frame_poses(frame).items():
        position = {"x": x, "y": y, "z": 0.0}
        orientation = _yaw(theta)
        out.append(
            (
                TF_TOPIC,
                {
                    "timestamp": stamp,
                    "parent_frame_id": WORLD,
                    "child_frame_id": child,
                    "translation": position,
                    "rotation": orientation,
                },
            )
        )
        out.append(
            (
                POSE_TOPICS[child],
                {
                    "timestamp": stamp,
                    "frame_id": WORLD,
                    "pose": {"position": position, "orientation": orientation},
                },
            )
        )
    return out


def _color(rgb: tuple[float, float, float], a: float) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _cube(x: float, y: float, z: float, size: tuple[float, float, float], color: Any) -> Any:
    return {
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": _IDENTITY},
        "size": {"x": size[0], "y": size[1], "z": size[2]},
        "color": color,
    }


def _entity(t_ns: int, frame_id: str, entity_id: str, **parts: list[Any]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "timestamp": _time(t_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},  # until replaced
        "frame_locked": True,  # follows its frame as the transforms move it
        "metadata": [],
    }
    for kind in (
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ):
        out[kind] = parts.get(kind, [])
    return out


def _tank(half_track: float, rgb: tuple[float, float, float], alpha: float) -> list[Any]:
    """The 3D viewer's robot (viewer/scene.py): a body, two tracks, a nose at the front."""
    track_w, track_h, length = 0.09, 0.13, 0.62
    color = _color(rgb, alpha)
    return [
        _cube(0.0, 0.0, track_h, (0.5, 2 * half_track - track_w - 0.02, 0.1), color),
        _cube(0.0, half_track, track_h / 2, (length, track_w, track_h), color),  # left
        _cube(0.0, -half_track, track_h / 2, (length, track_w, track_h), color),  # right
        _cube(0.24, 0.0, track_h + 0.07, (0.06, 0.12, 0.04), _color((0.1, 0.1, 0.1), alpha)),
    ]


class Scene:
    """The 3D scene: the robots in their frames and the paths in ``world`` (the last
    ``trail_points`` positions of each, one every ``trail_step_m``)."""

    def __init__(
        self, half_track: float, *, trail_points: int = 300, trail_step_m: float = 0.05
    ) -> None:
        self.half_track = half_track
        self._step2 = trail_step_m * trail_step_m
        self.trails: dict[str, deque[tuple[float, float]]] = {
            k: deque(maxlen=trail_points) for k in ("base_link", "reference")
        }

    def add(self, frame: Frame) -> None:
        """Extend the paths with the frame's poses."""
        for name, (x, y, _) in frame_poses(frame).items():
            trail = self.trails.get(name)
            if trail is None:
                continue
            if trail:
                px, py = trail[-1]
                if (x - px) ** 2 + (y - py) ** 2 < self._step2:
                    continue
            trail.append((round(x, 4), round(y, 4)))

    def update(self, t_ns: int) -> dict[str, Any]:
        """A ``foxglove.SceneUpdate`` replacing every entity (they persist until the next)."""
        r = self.half_track
        entities = [
            _entity(t_ns, "base_link", "robot", cubes=_tank(r, _REAL, 1.0)),
            _entity(t_ns, "identified", "identified_ghost", cubes=_tank(r, _IDENT, 0.35)),
            _entity(t_ns, "reference", "reference_robot", cubes=_tank(r, _REF, 0.25)),
        ]
        for name, entity_id, rgb in (
            ("reference", "reference_path", _REF),
            ("base_link", "real_path", _REAL),
        ):
            points = [{"x": x, "y": y, "z": 0.0} for x, y in self.trails[name]]
            line = {
                "type": 0,  # LINE_STRIP
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY},
                "thickness": 0.02,
                "scale_invariant": False,
                "points": points,
                "color": _color(rgb, 0.9),
                "colors": [],
                "indices": [],
            }
            entities.append(_entity(t_ns, WORLD, entity_id, lines=[line] if points else []))
        return {"deletions": [], "entities": entities}


def _log_line(record: Mapping[str, Any]) -> tuple[int, str]:
    kind = record.get("kind", "")
    if kind == "state":
        to = record.get("to", "")
        level = _ERROR if to == "FAULT" else _WARNING if to == "STOPPED_BY_ESTOP" else _INFO
        return level, f"state {record.get('from', '')} -> {to}: {record.get('reason', '')}"
    if kind == "recording":
        action = record.get("action", "")
        level = {"failed": _ERROR, "refused": _ERROR, "removed": _WARNING}.get(action, _INFO)
        if action == "stopped" and record.get("reason") != "run ended":
            level = _WARNING
        return level, f"recording {action} {record.get('id', '')}: {record.get('reason', '')}"
    detail = {k: v for k, v in record.items() if k not in ("t", "kind")}
    return _INFO, f"{kind} {json.dumps(detail, separators=(',', ':'))}" if detail else kind


def log_message(record: Mapping[str, Any], t_ns: int) -> Message:
    """An event's flat record (messages/events.py) as a ``foxglove.Log`` on /log: a fault,
    a failed or refused recording ERROR, an e-stop, a deleted or cut-short recording
    WARNING, the rest INFO."""
    level, text = _log_line(record)
    return (
        LOG_TOPIC,
        {
            "timestamp": _time(t_ns),
            "level": level,
            "message": text,
            "name": f"hd2ctl.{record.get('kind', 'event')}",
            "file": "",
            "line": 0,
        },
    )


class FoxgloveFeed:
    """Frames and events to Foxglove messages at the rates a recording keeps: the poses at
    most every ``pose_period_s`` (50 Hz; /tick keeps every tick), the scene every
    ``scene_period_s`` (1 Hz; its entities persist), every event."""

    def __init__(
        self, half_track: float, *, pose_period_s: float = 0.02, scene_period_s: float = 1.0
    ) -> None:
        self.scene = Scene(half_track)
        self._pose_period = pose_period_s
        self._scene_period = scene_period_s
        self._next_pose = -math.inf
        self._next_scene = -math.inf

    def frame(self, frame: Frame, t_ns: int) -> list[Message]:
        """What this frame adds (nothing on most ticks)."""
        t = frame.t
        if t < self._next_pose:
            return []
        self._next_pose = t + self._pose_period
        self.scene.add(frame)
        out = pose_messages(frame, t_ns)
        if t >= self._next_scene:
            self._next_scene = t + self._scene_period
            out.append((SCENE_TOPIC, self.scene.update(t_ns)))
        return out

    def reset(self) -> None:
        """A new recording: the next frame gives poses and a scene at once."""
        self._next_pose = self._next_scene = -math.inf
