"""A waypoint path as it is given (REST, config, the message set): its points, speed, loop and
look-ahead, their bounds and their validation (docs/api.md, "Paths"). Data only: the API process
validates paths with it without loading the follower (control/path.py, pure pursuit).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

MIN_SPACING: Final = 0.01  # m, between consecutive points (and last -> first in a loop)
MAX_POINTS: Final = 1000
MAX_COORDINATE: Final = 1000.0  # m
DEFAULT_LOOKAHEAD: Final = 0.2  # m
MIN_LOOKAHEAD: Final = 0.1  # m
MAX_LOOKAHEAD: Final = 5.0  # m


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A point of the path, m; ``heading`` (rad) makes it a stop where the robot turns to it."""

    x: float
    y: float
    heading: float | None = None


@dataclass(frozen=True, slots=True)
class PathSpec:
    """A path as the API takes it (validated again here: ValueError naming the point)."""

    points: tuple[Waypoint, ...]
    speed: float  # m/s
    loop: bool = False
    lookahead: float = DEFAULT_LOOKAHEAD  # m

    def __post_init__(self) -> None:
        n = len(self.points)
        if not 1 <= n <= MAX_POINTS:
            raise ValueError(f"a path has 1 to {MAX_POINTS} points, got {n}")
        if self.loop and n < 2:
            raise ValueError("a loop needs at least 2 points")
        for i, p in enumerate(self.points):
            values = (p.x, p.y) if p.heading is None else (p.x, p.y, p.heading)
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"point {i}: not finite")
            if max(abs(p.x), abs(p.y)) > MAX_COORDINATE:
                raise ValueError(f"point {i}: |x| and |y| must be <= {MAX_COORDINATE:g} m")
        for i, gap in spacing_violations(self.points, self.loop):
            raise ValueError(
                f"point {i}: {gap:.4g} m from the point before it; the least spacing is "
                f"{MIN_SPACING:g} m"
            )
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"speed must be a positive number of m/s, got {self.speed}")
        if not MIN_LOOKAHEAD <= self.lookahead <= MAX_LOOKAHEAD:
            raise ValueError(
                f"lookahead must be in [{MIN_LOOKAHEAD:g}, {MAX_LOOKAHEAD:g}] m, "
                f"got {self.lookahead}"
            )

    def to_json(self) -> dict[str, Any]:
        return {
            "points": [
                [p.x, p.y] if p.heading is None else [p.x, p.y, p.heading] for p in self.points
            ],
            "speed": self.speed,
            "loop": self.loop,
            "lookahead": self.lookahead,
        }

    @staticmethod
    def from_json(d: Mapping[str, Any]) -> PathSpec:
        return PathSpec(
            points=tuple(waypoint(p) for p in d["points"]),
            speed=float(d["speed"]),
            loop=bool(d.get("loop", False)),
            lookahead=float(d.get("lookahead", DEFAULT_LOOKAHEAD)),
        )


def waypoint(p: Sequence[float]) -> Waypoint:
    """[x, y] or [x, y, heading] as a Waypoint."""
    if len(p) not in (2, 3):
        raise ValueError(f"a point is [x, y] or [x, y, heading], got {list(p)}")
    return Waypoint(float(p[0]), float(p[1]), None if len(p) == 2 else float(p[2]))


def spacing_violations(points: Sequence[Waypoint], loop: bool) -> list[tuple[int, float]]:
    """(index, distance) of every point nearer than MIN_SPACING to the one before it (for a
    loop, point 0 to the last one too)."""
    out = []
    pairs = [(i, points[i - 1], points[i]) for i in range(1, len(points))]
    if loop and len(points) >= 2:
        pairs.append((0, points[-1], points[0]))
    for i, a, b in pairs:
        gap = math.hypot(b.x - a.x, b.y - a.y)
        if gap < MIN_SPACING:
            out.append((i, gap))
    return sorted(out)


NO_PATH: Final[dict[str, Any]] = {
    "active": False,
    "s_m": None,
    "point": None,
    "stops_reached": 0,
    "turning": False,
    "done": False,
}
"""The progress while no path is followed (the same keys as PathFollower.progress)."""
