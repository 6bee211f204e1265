"""Discrete super-twisting (control/super_twisting.py, eq. 20-21): steps by hand,
anti-windup, bumpless switch-in."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from hd2ctl.control.gains import KinematicGains, SuperTwistingGains
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.types import Geometry, Measurement, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)
T = 1e-3
# the robot sits on the reference robot, which drives straight at 0.13 m/s: the kinematic
# tracker then asks for chi2_ref = 0.13 / 0.065 = 2 rad/s on both sprockets
REF = Reference(0.0, 0.0, 0.0, 0.13, 0.0)


def _meas(v1: float, v2: float) -> Measurement:
    return Measurement(t=0.0, x=np.array([0.0, 0.0, 0.0, v1, v2, 0.0, 0.0]))


def _controller(
    k1: float = 4.0, k2: float = 100.0, u_limit: float = 24.0
) -> SuperTwistingController:
    return SuperTwistingController(
        GEOMETRY, T, kinematic=KinematicGains(), gains=SuperTwistingGains(k1, k2), u_limit=u_limit
    )


def test_super_twisting_sliding_variable_is_the_speed_error() -> None:
    c = _controller()
    c.update(_meas(2.0, 2.0), REF)
    np.testing.assert_allclose(c.chi2_ref, [2.0, 2.0], rtol=1e-14)


def test_super_twisting_two_steps_by_hand() -> None:
    c = _controller(k1=4.0, k2=100.0)
    # s = chi2 - chi2_ref = (6 - 2, 1 - 2) = (4, -1)
    # u(0) = -k1 sqrt|s| sign(s) + nu(0) = (-4 * 2, +4 * 1) + 0 = (-8, 4)
    u0 = c.update(_meas(6.0, 1.0), REF).u
    np.testing.assert_allclose(u0, [-8.0, 4.0], rtol=1e-14)
    # nu(1) = nu(0) - T k2 sign(s) = (-0.1, +0.1)
    np.testing.assert_allclose(c.nu, [-0.1, 0.1], rtol=1e-14)
    # the same s again: u(1) = (-8, 4) + nu(1)
    u1 = c.update(_meas(6.0, 1.0), REF).u
    np.testing.assert_allclose(u1, [-8.1, 4.1], rtol=1e-14)
    np.testing.assert_allclose(c.nu, [-0.2, 0.2], rtol=1e-14)


def test_super_twisting_zero_error_gives_the_integral_only_and_stops_integrating() -> None:
    c = _controller()
    c.update(_meas(3.0, 3.0), REF)  # s = (1, 1): nu = (-0.1, -0.1)
    u = c.update(_meas(2.0, 2.0), REF).u  # s = 0: u = nu, sign(0) = 0
    np.testing.assert_allclose(u, [-0.1, -0.1], rtol=1e-14)
    np.testing.assert_allclose(c.nu, [-0.1, -0.1], rtol=1e-14)


def test_super_twisting_saturates_at_the_limit_and_says_so() -> None:
    c = _controller(k1=10.0, u_limit=12.0)
    cmd = c.update(_meas(11.0, 2.0), REF)  # s = (9, 0): -10 * 3 = -30 V
    np.testing.assert_allclose(cmd.u, [-12.0, 0.0])
    assert cmd.saturated


def test_super_twisting_anti_windup_stops_integrating_into_saturation() -> None:
    # the proportional term alone saturates (-10 sqrt(9) = -30 V < -24 V): nu must not
    # integrate further negative, however long it lasts
    c = _controller(k1=10.0, k2=1000.0)
    for _ in range(1000):
        cmd = c.update(_meas(11.0, 2.0), REF)
        assert cmd.u[0] == -24.0
    assert c.nu[0] == 0.0
    # so when the error reverses, the command leaves saturation at once: u = k1 sqrt|s| + nu
    cmd = c.update(_meas(1.0, 2.0), REF)  # s = (-1, 0)
    assert cmd.u[0] == pytest.approx(10.0)
    assert not cmd.saturated


def test_super_twisting_integral_is_clamped_to_the_voltage_limit() -> None:
    # a small k1 and a large k2: nu alone would run away, the clamp holds it at +-u_limit
    c = _controller(k1=0.1, k2=1e5, u_limit=24.0)
    for _ in range(100):
        c.update(_meas(2.0 - 1e-6, 2.0 + 1e-6), REF)  # s = (-1e-6, +1e-6)
        assert np.all(np.abs(c.nu) <= 24.0)
    np.testing.assert_allclose(c.nu, [24.0, -24.0])


def test_super_twisting_reset_clears_the_integral() -> None:
    c = _controller()
    for _ in range(5):
        c.update(_meas(6.0, 1.0), REF)
    c.reset()
    np.testing.assert_array_equal(c.nu, [0.0, 0.0])
    np.testing.assert_allclose(c.update(_meas(6.0, 1.0), REF).u, [-8.0, 4.0])


@given(
    u_last=st.tuples(st.floats(-23.9, 23.9), st.floats(-23.9, 23.9)),
    v=st.tuples(st.floats(-5.0, 9.0), st.floats(-5.0, 9.0)),
    k1=st.floats(0.5, 20.0),
)
def test_super_twisting_switch_in_is_bumpless(
    u_last: tuple[float, float], v: tuple[float, float], k1: float
) -> None:
    """After reset(u_last) the next command equals u_last, whatever the error, as long as
    the integral that takes (u_last minus the proportional term) is within its clamp."""
    c = _controller(k1=k1)
    s = np.array(v) - 2.0
    proportional = -k1 * np.sqrt(np.abs(s)) * np.sign(s)
    assume(bool(np.all(np.abs(np.array(u_last) - proportional) <= 24.0)))
    c.reset(np.array(u_last))
    cmd = c.update(_meas(*v), REF)
    np.testing.assert_allclose(cmd.u, u_last, atol=1e-12)
    # and the switch-in is a one-off: the next tick follows the law again
    nu = c.nu.copy()
    u_next = c.update(_meas(*v), REF).u
    expected = np.clip(-k1 * np.sqrt(np.abs(s)) * np.sign(s) + nu, -24.0, 24.0)
    np.testing.assert_allclose(u_next, expected, atol=1e-12)


def test_super_twisting_switch_in_beyond_the_clamp_is_the_nearest_command() -> None:
    # u_last = 20 V but the proportional term is -k1 sqrt(9) = -30 V: nu would need 50 V and
    # is clamped at 24 V, so the first command is -6 V, not 20 V (no integral windup)
    c = _controller(k1=10.0)
    c.reset(np.array([20.0, 0.0]))
    u = c.update(_meas(11.0, 2.0), REF).u
    np.testing.assert_allclose(u, [-6.0, 0.0], atol=1e-12)


def test_super_twisting_needs_no_model() -> None:
    """The baseline is model-free: built from the geometry and T alone (no model argument),
    its command is eq. 20 on the measured speeds, with the default gains."""
    params = inspect.signature(SuperTwistingController).parameters
    assert not any("model" in name for name in params), list(params)
    c = SuperTwistingController(GEOMETRY, T)
    assert c.name == "super_twisting"
    k1, k2 = SuperTwistingGains().k1, SuperTwistingGains().k2
    # at rest under a reference asking 2 rad/s: s = (-2, -2), u = -k1 sqrt(2) sign(-2) + 0
    u = c.update(_meas(0.0, 0.0), REF).u
    np.testing.assert_allclose(u, [k1 * math.sqrt(2.0)] * 2, rtol=1e-14)
    np.testing.assert_allclose(c.nu, [T * k2] * 2, rtol=1e-14)  # eq. 21: nu - T k2 sign(s)
