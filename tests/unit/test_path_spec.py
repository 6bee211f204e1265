"""A path as it is given (control/path_spec.py): its bounds at their edges, the points'
spacing, and its JSON form."""

from __future__ import annotations

import math

import pytest

from hd2ctl.control.path_spec import (
    DEFAULT_LOOKAHEAD,
    MAX_COORDINATE,
    MAX_LOOKAHEAD,
    MAX_POINTS,
    MIN_LOOKAHEAD,
    MIN_SPACING,
    NO_PATH,
    PathSpec,
    Waypoint,
    spacing_violations,
    waypoint,
)


def test_the_bounds_are_the_documented_ones() -> None:
    assert (MIN_SPACING, MAX_POINTS, MAX_COORDINATE) == (0.01, 1000, 1000.0)
    assert (DEFAULT_LOOKAHEAD, MIN_LOOKAHEAD, MAX_LOOKAHEAD) == (0.2, 0.1, 5.0)


def test_every_bound_is_inclusive_at_its_edge() -> None:
    one = (Waypoint(1.0, 0.0),)
    PathSpec(tuple(Waypoint(0.02 * i, 0.0) for i in range(MAX_POINTS)), 0.3)
    PathSpec((Waypoint(MAX_COORDINATE, -MAX_COORDINATE),), 0.3)
    PathSpec(one, 0.3, lookahead=MIN_LOOKAHEAD)
    PathSpec(one, 0.3, lookahead=MAX_LOOKAHEAD)
    PathSpec((Waypoint(0.0, 0.0), Waypoint(1.0, 0.0)), 0.3, loop=True)  # the least loop
    PathSpec((Waypoint(0.0, 0.0), Waypoint(0.0, 0.0 + 2 * MIN_SPACING)), 1e-9)
    with pytest.raises(ValueError, match=r"lookahead must be in \[0.1, 5\] m, got 5.01"):
        PathSpec(one, 0.3, lookahead=5.01)
    with pytest.raises(ValueError, match=r"point 0: \|x\| and \|y\| must be <= 1000 m"):
        PathSpec((Waypoint(0.0, -1000.5),), 0.3)
    with pytest.raises(ValueError, match=r"speed must be a positive number of m/s, got -0\.1"):
        PathSpec(one, -0.1)
    with pytest.raises(ValueError, match="got inf"):
        PathSpec(one, math.inf)


def test_a_non_finite_point_is_named_by_its_index() -> None:
    pts = (Waypoint(0.0, 0.0), Waypoint(1.0, math.inf))
    with pytest.raises(ValueError, match=r"^point 1: not finite$"):
        PathSpec(pts, 0.3)
    # a point without a heading is checked on x and y only; with one, on all three
    PathSpec((Waypoint(0.0, 1.0, None),), 0.3)
    with pytest.raises(ValueError, match=r"^point 0: not finite$"):
        PathSpec((Waypoint(0.0, 1.0, math.nan),), 0.3)


def test_spacing_violations_lists_each_close_point_once_in_index_order() -> None:
    pts = [
        Waypoint(0.0, 0.0),
        Waypoint(0.005, 0.0),  # 1: 5 mm after 0
        Waypoint(1.0, 0.0),
        Waypoint(1.0, 0.003),  # 3: 3 mm after 2
        Waypoint(0.0, 0.004),  # 4, and a loop's 0 is 4 mm after it
    ]
    open_ = spacing_violations(pts, loop=False)
    assert [i for i, _ in open_] == [1, 3]
    assert [g for _, g in open_] == pytest.approx([0.005, 0.003])
    closed = spacing_violations(pts, loop=True)
    assert [i for i, _ in closed] == [0, 1, 3]
    assert closed[0][1] == pytest.approx(0.004)
    # exactly the least spacing is allowed
    assert spacing_violations([Waypoint(0.0, 0.0), Waypoint(0.0, MIN_SPACING)], loop=True) == []
    assert spacing_violations([Waypoint(0.0, 0.0)], loop=True) == []


def test_the_first_close_point_is_the_one_refused() -> None:
    pts = (Waypoint(0.0, 0.0), Waypoint(0.002, 0.0), Waypoint(1.0, 0.0), Waypoint(1.0, 0.001))
    with pytest.raises(ValueError) as info:
        PathSpec(pts, 0.3)
    assert str(info.value) == (
        "point 1: 0.002 m from the point before it; the least spacing is 0.01 m"
    )


def test_a_waypoint_is_two_or_three_numbers() -> None:
    assert waypoint([1, 2]) == Waypoint(1.0, 2.0, None)
    assert waypoint((1, 2, 3)) == Waypoint(1.0, 2.0, 3.0)
    assert isinstance(waypoint([1, 2]).x, float) and isinstance(waypoint([1, 2, 3]).heading, float)
    for bad in ([1.0], [1.0, 2.0, 3.0, 4.0]):
        with pytest.raises(ValueError, match=r"a point is \[x, y\] or \[x, y, heading\], got"):
            waypoint(bad)


def test_the_json_form_and_its_defaults() -> None:
    p = PathSpec((Waypoint(1.0, 0.0), Waypoint(1.0, 1.0, 1.5)), 0.25, loop=True, lookahead=0.3)
    assert p.to_json() == {
        "points": [[1.0, 0.0], [1.0, 1.0, 1.5]],
        "speed": 0.25,
        "loop": True,
        "lookahead": 0.3,
    }
    q = PathSpec.from_json({"points": [[1, 0]], "speed": 1})
    assert q == PathSpec((Waypoint(1.0, 0.0),), 1.0, loop=False, lookahead=DEFAULT_LOOKAHEAD)
    assert isinstance(q.speed, float) and q.loop is False
    assert PathSpec.from_json({"points": [[1, 0], [0, 1]], "speed": 1, "loop": 1}).loop is True


def test_no_path_has_the_progress_keys_at_rest() -> None:
    assert NO_PATH == {
        "active": False,
        "s_m": None,
        "point": None,
        "stops_reached": 0,
        "turning": False,
        "done": False,
    }
