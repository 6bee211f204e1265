"""Kinematic tracking (control/kinematic.py, eq. 15-17) on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import bounds
from hd2ctl.control.gains import KinematicGains
from hd2ctl.control.kinematic import KinematicTracker, pose_error, wrap_angle
from hd2ctl.control.reference import ReferenceRobot, unicycle_step
from hd2ctl.types import Geometry, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)


def _state(x: float, y: float, th: float) -> np.ndarray:
    return np.array([x, y, th, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("robot", "ref", "expected"),
    [
        # robot at the origin facing +x: the robot frame is the world frame
        ((0.0, 0.0, 0.0), (1.0, 2.0, 0.5), (1.0, 2.0, 0.5)),
        # robot at (1, 1) facing +y (north): a reference 1 m north is 1 m ahead ...
        ((1.0, 1.0, math.pi / 2), (1.0, 2.0, math.pi / 2), (1.0, 0.0, 0.0)),
        # ... one 1 m west is 1 m to its left, one 1 m east 1 m to its right
        ((1.0, 1.0, math.pi / 2), (0.0, 1.0, math.pi / 2), (0.0, 1.0, 0.0)),
        ((1.0, 1.0, math.pi / 2), (2.0, 1.0, math.pi / 2), (0.0, -1.0, 0.0)),
        # robot facing -x: a reference behind it has e_x < 0
        ((0.0, 0.0, math.pi), (1.0, 0.0, math.pi), (-1.0, 0.0, 0.0)),
        # 45 degrees: (1, 1) ahead is sqrt(2) ahead, (-1, 1) is sqrt(2) to the left
        ((0.0, 0.0, math.pi / 4), (1.0, 1.0, math.pi / 4), (math.sqrt(2), 0.0, 0.0)),
        ((0.0, 0.0, math.pi / 4), (-1.0, 1.0, 0.0), (0.0, math.sqrt(2), -math.pi / 4)),
    ],
)
def test_kinematic_pose_error_is_the_reference_in_the_robot_frame(
    robot: tuple[float, float, float],
    ref: tuple[float, float, float],
    expected: tuple[float, float, float],
) -> None:
    e = pose_error(_state(*robot), Reference(*ref, 0.0, 0.0))
    np.testing.assert_allclose(e, expected, atol=1e-12)


def test_kinematic_pose_error_wraps_the_heading_error() -> None:
    # reference at +3 rad, robot at -3 rad: the short way round is 6 - 2 pi = -0.283 rad
    e = pose_error(_state(0, 0, -3.0), Reference(0, 0, 3.0, 0, 0))
    assert e[2] == pytest.approx(6.0 - 2 * math.pi, abs=1e-12)
    # several turns of an unwrapped heading do not count
    e = pose_error(_state(0, 0, 4 * math.pi + 0.1), Reference(0, 0, 0.2, 0, 0))
    assert e[2] == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize(
    ("a", "wrapped"),
    [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2)],
)
def test_kinematic_wrap_angle_maps_to_minus_pi_to_pi(a: float, wrapped: float) -> None:
    assert wrap_angle(a) == pytest.approx(wrapped, abs=1e-12)


@given(st.floats(-100.0, 100.0))
def test_kinematic_wrap_angle_keeps_the_angle_mod_two_pi(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_kinematic_law_on_zero_error_passes_the_reference_velocities_through() -> None:
    tracker = KinematicTracker(GEOMETRY, KinematicGains())
    v_c, w_c = tracker.velocities(_state(1.0, 2.0, 0.3), Reference(1.0, 2.0, 0.3, 0.4, -0.2))
    assert (v_c, w_c) == pytest.approx((0.4, -0.2), abs=1e-15)


def test_kinematic_law_outputs_by_hand() -> None:
    # robot at the origin facing +x, so (e_x, e_y, e_theta) = (0.01, 0.02, 0.1)
    tracker = KinematicTracker(GEOMETRY, KinematicGains(k_x=3.0, k_y=20.0, k_theta=5.0))
    ref = Reference(0.01, 0.02, 0.1, 0.4, 0.1)
    v_c, w_c = tracker.velocities(_state(0, 0, 0), ref)
    # v_c = v_r cos(e_theta) + k_x e_x;  omega_c = omega_r + v_r (k_y e_y + k_theta sin e_theta)
    assert v_c == pytest.approx(0.4 * math.cos(0.1) + 3.0 * 0.01, rel=1e-14)
    assert w_c == pytest.approx(0.1 + 0.4 * (20.0 * 0.02 + 5.0 * math.sin(0.1)), rel=1e-14)
    # the numbers: 0.428001 m/s and 0.459667 rad/s
    assert v_c == pytest.approx(0.428001, abs=1e-6)
    assert w_c == pytest.approx(0.459667, abs=1e-6)


def test_kinematic_sprocket_reference_by_hand() -> None:
    # straight ahead at 0.4 m/s, turning at 0.2 rad/s: v +- R omega = 0.45 / 0.35 m/s
    tracker = KinematicTracker(GEOMETRY, KinematicGains())
    chi2 = tracker.sprocket_reference(_state(0, 0, 0), Reference(0, 0, 0, 0.4, 0.2))
    np.testing.assert_allclose(chi2, [0.45 / 0.065, 0.35 / 0.065], rtol=1e-14)
    # and back: v = r (v1 + v2) / 2, omega = r (v1 - v2) / (2 R)
    assert GEOMETRY.r * chi2.sum() / 2 == pytest.approx(0.4)
    assert GEOMETRY.r * (chi2[0] - chi2[1]) / (2 * GEOMETRY.R) == pytest.approx(0.2)


def test_kinematic_lateral_error_to_the_left_turns_the_robot_left() -> None:
    tracker = KinematicTracker(GEOMETRY, KinematicGains())
    # reference 1 cm to the left of a robot driving straight: omega_c > 0, right track faster
    v1, v2 = tracker.sprocket_reference(_state(0, 0, 0), Reference(0.0, 0.01, 0.0, 0.3, 0.0))
    assert v1 > v2


def test_kinematic_law_on_an_ideal_unicycle_converges_to_the_reference() -> None:
    """With the velocities applied exactly, the Kanayama law drives the error to zero."""
    T, n = 1e-3, 20_000
    tracker = KinematicTracker(GEOMETRY, KinematicGains())
    rr = ReferenceRobot()
    x = _state(-0.05, 0.08, 0.3)  # 5 cm behind, 8 cm left, 17 degrees off
    for k in range(n):
        t = k * T
        rr.set_velocity(0.3, 0.2 * math.sin(0.5 * t))
        ref = rr.reference()
        v_c, w_c = tracker.velocities(x, ref)
        x[0], x[1], x[2] = unicycle_step(x[0], x[1], x[2], v_c, w_c, T)
        rr.advance(T)
    e = pose_error(x, rr.reference())
    bounds.check("kinematic_unicycle", {"e_xy": max(abs(e[0]), abs(e[1])), "e_theta": abs(e[2])})
