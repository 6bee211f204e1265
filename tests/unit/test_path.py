"""Waypoint paths (control/path.py) through the reference generator, rate limits and all: where
the reference robot goes, how far it cuts corners, where it stops, and what it refuses."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest

from hd2ctl.control.path import (
    MIN_SPACING,
    PathFollower,
    PathLimits,
    PathSpec,
    Waypoint,
    waypoint,
)
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceLimits, ReferenceSetting

T = 0.003
LIMITS = ReferenceLimits()  # v_max 0.8, omega_max 2, a_max 1, alpha_max 4
SQUARE = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]


def spec(points: list[list[float]], speed: float = 0.3, **kw: Any) -> PathSpec:
    return PathSpec(tuple(waypoint(p) for p in points), speed, **kw)


def drive(
    path: PathSpec, seconds: float = 80.0, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> tuple[np.ndarray, ReferenceGenerator]:
    """Rows (x, y, theta, v, omega) of every tick until the path is done and the reference at
    rest (or ``seconds``), and the generator."""
    gen = ReferenceGenerator(T, LIMITS)
    gen.restart_at(np.array(pose))
    gen.apply(ReferenceSetting(mode="path", path=path))
    rows = []
    for _ in range(round(seconds / T)):
        r = gen.next()
        rows.append((r.x_r, r.y_r, r.theta_r, r.v_r, r.omega_r))
        assert gen.path is not None
        if gen.path.done and r.v_r == 0.0 and r.omega_r == 0.0:
            break
    return np.array(rows), gen


def distance_to_polyline(xy: np.ndarray, vertices: list[list[float]]) -> np.ndarray:
    """Each point's distance to the nearest segment of the polyline."""
    best = np.full(len(xy), np.inf)
    for a, b in itertools.pairwise(vertices):
        a_, u = np.array(a[:2]), np.array(b[:2]) - np.array(a[:2])
        f = np.clip(((xy - a_) @ u) / (u @ u), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(a_ + f[:, None] * u - xy, axis=1))
    return best


def assert_within_limits(rows: np.ndarray) -> None:
    v, w = rows[:, 3], rows[:, 4]
    assert np.abs(v).max() <= LIMITS.v_max + 1e-12
    assert np.abs(w).max() <= LIMITS.omega_max + 1e-12
    assert np.abs(np.diff(v)).max() <= LIMITS.a_max * T * (1 + 1e-9)
    assert np.abs(np.diff(w)).max() <= LIMITS.alpha_max * T * (1 + 1e-9)


# measured (0.21 L_eff where L_eff >= 0.15 m; 0.247 L_eff at L = 0.1 m, 0.3 m/s): the bound
# docs/api.md gives is 0.25 L_eff, L_eff = max(L, 0.3 s x speed)
@pytest.mark.parametrize("speed", [0.1, 0.3, 0.5, 0.8])
@pytest.mark.parametrize("lookahead", [0.1, 0.2, 0.5])
def test_a_square_is_cut_by_at_most_a_quarter_of_the_lookahead_and_ends_on_its_last_point(
    speed: float, lookahead: float
) -> None:
    rows, gen = drive(spec(SQUARE, speed, lookahead=lookahead))
    assert gen.path is not None and gen.path.done
    l_eff = max(lookahead, 0.3 * speed)
    cut = distance_to_polyline(rows[:, :2], [[0.0, 0.0], *SQUARE]).max()
    print(
        f"speed {speed} L {lookahead}: largest distance {cut * 100:.2f} cm, {cut / l_eff:.3f} L_eff"
    )
    assert cut <= 0.25 * l_eff
    end = math.hypot(rows[-1, 0], rows[-1, 1])
    assert end < 1e-3  # measured 0.22-0.25 mm
    assert_within_limits(rows)


def test_the_default_square_at_0_3_m_s_takes_little_longer_than_its_length_over_its_speed() -> None:
    rows, _ = drive(spec(SQUARE, 0.3))
    seconds = len(rows) * T
    # 4 m at 0.3 m/s is 13.3 s; the ramps and the corners' slowing add 0.4 s (13.70 s measured)
    assert 13.3 < seconds < 14.5
    assert rows[:, 3].max() == pytest.approx(0.3)  # the speed asked is reached on the sides


def test_a_point_with_a_heading_is_a_stop_where_the_reference_turns_to_that_heading() -> None:
    path = spec([[1.0, 0.0, math.pi / 2], [1.0, 1.0, math.pi]])
    rows, gen = drive(path)
    assert gen.path is not None and gen.path.stops_reached == 2
    at_rest = np.flatnonzero((rows[:, 3] == 0) & (np.hypot(rows[:, 0] - 1.0, rows[:, 1]) < 1e-3))
    assert len(at_rest), "the reference never rests on the first point"
    turning = rows[at_rest]
    # it turns on the spot, to pi/2, before it leaves for the second point
    assert np.abs(np.diff(turning[:, 2])).max() > 0
    leaves = at_rest[-1]
    assert abs(rows[leaves, 2] - math.pi / 2) < 2e-3
    # the side from (1, 0) to (1, 1) is then straight: it started on it, pointing along it
    second = rows[leaves:]
    assert np.abs(second[:, 0] - 1.0).max() < 1e-3
    end = rows[-1]
    assert math.hypot(end[0] - 1.0, end[1] - 1.0) < 1e-3
    assert abs(((end[2] - math.pi + math.pi) % (2 * math.pi)) - math.pi) < 2e-3


def test_a_loop_goes_round_for_ever_and_stays_near_its_polyline() -> None:
    loop = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]
    rows, gen = drive(spec(loop, 0.3, loop=True), seconds=45.0)
    assert gen.path is not None and not gen.path.done
    assert len(rows) * T == pytest.approx(45.0)
    travelled = np.hypot(np.diff(rows[:, 0]), np.diff(rows[:, 1])).sum()
    assert travelled > 3 * 3.9  # three laps of a little under 4 m (the corners cut)
    cut = distance_to_polyline(rows[:, :2], [*loop, loop[0]]).max()
    assert cut <= 0.25 * 0.2
    assert_within_limits(rows)


def test_a_first_point_behind_is_reached_by_turning_in_place_first() -> None:
    rows, gen = drive(spec([[-1.0, 0.0]]))
    assert gen.path is not None and gen.path.done
    # it does not drive off forward: its x never goes past the start by more than the ramp
    # down of a turn begun at rest (nothing: it is at rest)
    assert rows[:, 0].max() < 1e-3
    behind = np.abs(((rows[:, 2] + math.pi) % (2 * math.pi)) - math.pi) < math.pi / 2
    assert np.abs(rows[behind, 3]).max() < 1e-9  # no speed while the point is behind
    assert math.hypot(rows[-1, 0] + 1.0, rows[-1, 1]) < 1e-3


def test_a_restart_runs_the_path_again_from_the_new_pose() -> None:
    _, gen = drive(spec([[1.0, 0.0]]))
    assert gen.path is not None and gen.path.done
    gen.restart_at(np.array([0.0, -0.5, 0.0]))
    assert not gen.path.done and gen.path.s == 0.0
    for _ in range(round(10 / T)):
        r = gen.next()
    assert math.hypot(r.x_r - 1.0, r.y_r) < 1e-3


def test_the_path_follower_never_reads_anything_but_its_path_and_the_limits() -> None:
    follower = PathFollower(spec(SQUARE), PathLimits(0.8, 2.0, 1.0, 4.0), T)
    v, w = follower.steer(0.0, 0.0, 0.0, 0.0)
    assert (v, w) == (0.3, 0.0)  # straight ahead to the first corner, at the path's speed


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"points": ()}, "1 to 1000 points"),
        ({"points": (Waypoint(0, 0),) * 1001}, "1 to 1000 points"),
        ({"points": (Waypoint(1, 0),), "loop": True}, "a loop needs at least 2 points"),
        ({"points": (Waypoint(1, 0), Waypoint(1, 0.005))}, "point 1: 0.005 m"),
        ({"points": (Waypoint(1, 0), Waypoint(0, 0), Waypoint(1, 0.001)), "loop": True}, "point 0"),
        ({"points": (Waypoint(math.nan, 0),)}, "point 0: not finite"),
        ({"points": (Waypoint(0, 0, math.inf),)}, "point 0: not finite"),
        ({"points": (Waypoint(2000, 0),)}, "<= 1000 m"),
        ({"speed": 0.0}, "speed must be a positive"),
        ({"speed": math.nan}, "speed must be a positive"),
        ({"lookahead": 0.05}, "lookahead must be in [0.1, 5] m"),
    ],
)
def test_an_invalid_path_is_refused_naming_what_is_wrong(
    kwargs: dict[str, Any], message: str
) -> None:
    args: dict[str, Any] = {"points": (Waypoint(1, 0),), "speed": 0.3, **kwargs}
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        PathSpec(**args)
    assert MIN_SPACING == 0.01


def test_a_path_goes_through_json_unchanged() -> None:
    original = spec([[1.0, 0.0], [1.0, 1.0, 1.5]], 0.25, loop=True, lookahead=0.3)
    assert PathSpec.from_json(original.to_json()) == original
