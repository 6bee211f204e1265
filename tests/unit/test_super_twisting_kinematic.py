"""Kinematic-level super-twisting (control/super_twisting_kinematic.py, docs/method.md §5.5,
eq. 28-29): the outer law's steps by hand, its integrators' clamps, the speed loops it
feeds, the gains blocks and the registry's builder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.control.gains import SuperTwistingGains, SuperTwistingKinematicGains
from hd2ctl.control.registry import CONTROLLERS, BuildContext, default_gains
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.control.super_twisting_kinematic import (
    SuperTwistingKinematicController,
    _SuperTwistingTracker,
    build,
)
from hd2ctl.types import Geometry, Measurement, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)
T = 1e-3
GAINS = SuperTwistingKinematicGains(k1_v=0.5, k2_v=5.0, k1_w=2.0, k2_w=20.0, k_lat=20.0)
# the robot at the origin facing +x, so the pose error (eq. 15) is the reference's pose:
# (e_x, e_y, e_theta) = (0.04, 0.01, 0.1), s_v = 0.04, s_w = 0.1 + 20 * 0.01 = 0.3 (eq. 28)
AHEAD_LEFT = Reference(0.04, 0.01, 0.1, 0.3, 0.2)
BEHIND_RIGHT = Reference(-0.04, -0.01, -0.1, 0.3, 0.2)  # the mirror: s_v = -0.04, s_w = -0.3


def _x(v1: float = 0.0, v2: float = 0.0) -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, v1, v2, 0.0, 0.0])


def _tracker(gains: SuperTwistingKinematicGains = GAINS) -> _SuperTwistingTracker:
    return _SuperTwistingTracker(GEOMETRY, T, gains)


def test_the_outer_law_is_the_feedforward_plus_the_twist_of_each_sliding_variable() -> None:
    tr = _tracker()
    v_c, w_c = tr.velocities(_x(), AHEAD_LEFT)
    # v_c = v_r cos(e_theta) + k1_v sqrt|s_v| sign(s_v) + nu_v = 0.3 cos 0.1 + 0.5 * 0.2 + 0
    # w_c = omega_r + k1_w sqrt|s_w| sign(s_w) + nu_w = 0.2 + 2 sqrt(0.3) + 0     (eq. 29)
    assert v_c == pytest.approx(0.3 * math.cos(0.1) + 0.1, rel=1e-12)
    assert w_c == pytest.approx(0.2 + 2.0 * math.sqrt(0.3), rel=1e-12)
    assert (v_c, w_c) == pytest.approx((0.398501, 1.295445), abs=1e-6)
    # the integrators step by T k2 sign(s): 1e-3 * 5 and 1e-3 * 20
    assert (tr.nu_v, tr.nu_w) == pytest.approx((0.005, 0.02), rel=1e-12)
    # the same error again: the integrals add to the command, and step once more
    v_c, w_c = tr.velocities(_x(), AHEAD_LEFT)
    assert v_c == pytest.approx(0.3 * math.cos(0.1) + 0.1 + 0.005, rel=1e-12)
    assert w_c == pytest.approx(0.2 + 2.0 * math.sqrt(0.3) + 0.02, rel=1e-12)
    assert (tr.nu_v, tr.nu_w) == pytest.approx((0.010, 0.04), rel=1e-12)


def test_a_negative_error_twists_and_integrates_the_other_way() -> None:
    tr = _tracker()
    v_c, w_c = tr.velocities(_x(), BEHIND_RIGHT)
    assert v_c == pytest.approx(0.3 * math.cos(0.1) - 0.1, rel=1e-12)
    assert w_c == pytest.approx(0.2 - 2.0 * math.sqrt(0.3), rel=1e-12)
    assert (tr.nu_v, tr.nu_w) == pytest.approx((-0.005, -0.02), rel=1e-12)


def test_on_the_reference_the_law_passes_its_velocities_and_stops_integrating() -> None:
    tr = _tracker()
    tr.velocities(_x(), AHEAD_LEFT)  # nu = (0.005, 0.02)
    on = Reference(0.0, 0.0, 0.0, 0.3, 0.2)  # s_v = s_w = 0: sign 0, no twist, no step
    v_c, w_c = tr.velocities(_x(), on)
    assert (v_c, w_c) == pytest.approx((0.3 + 0.005, 0.2 + 0.02), rel=1e-12)
    assert (tr.nu_v, tr.nu_w) == pytest.approx((0.005, 0.02), rel=1e-12)


def test_each_sliding_variable_uses_its_own_gains() -> None:
    # only k1_w and k_lat differ from GAINS: v_c is unchanged, w_c = 0.2 + 3 sqrt(0.1 + 0.1)
    tr = _tracker(SuperTwistingKinematicGains(k1_v=0.5, k2_v=5.0, k1_w=3.0, k2_w=7.0, k_lat=10.0))
    v_c, w_c = tr.velocities(_x(), AHEAD_LEFT)
    assert v_c == pytest.approx(0.3 * math.cos(0.1) + 0.1, rel=1e-12)
    assert w_c == pytest.approx(0.2 + 3.0 * math.sqrt(0.2), rel=1e-12)
    assert (tr.nu_v, tr.nu_w) == pytest.approx((0.005, 0.007), rel=1e-12)


def test_the_integrators_stop_at_2_m_s_and_8_rad_s() -> None:
    # k2 at its bound (1e4): one step is 10 m/s and 10 rad/s, beyond either clamp
    big = SuperTwistingKinematicGains(k1_v=0.5, k2_v=1e4, k1_w=2.0, k2_w=1e4, k_lat=20.0)
    tr = _tracker(big)
    for _ in range(3):
        tr.velocities(_x(), AHEAD_LEFT)
    assert (tr.nu_v, tr.nu_w) == (2.0, 8.0)
    for _ in range(3):
        tr.velocities(_x(), BEHIND_RIGHT)
    assert (tr.nu_v, tr.nu_w) == (-2.0, -8.0)
    tr.reset()
    assert (tr.nu_v, tr.nu_w) == (0.0, 0.0)


def test_the_speed_loops_follow_the_super_twisting_tracker() -> None:
    c = SuperTwistingKinematicController(
        GEOMETRY, T, gains=GAINS, inner=SuperTwistingGains(k1=4.0, k2=100.0)
    )
    assert c.name == "super_twisting_kinematic"
    assert c.gains is GAINS and c.inner.tracker is c.outer
    cmd = c.update(Measurement(0.0, _x(10.0, 2.0)), AHEAD_LEFT)
    # chi2_ref = ((v_c + R w_c) / r, (v_c - R w_c) / r) of the outer law (eq. 17)
    v_c, w_c = 0.3 * math.cos(0.1) + 0.1, 0.2 + 2.0 * math.sqrt(0.3)
    chi2_ref = np.array([(v_c + 0.25 * w_c) / 0.065, (v_c - 0.25 * w_c) / 0.065])
    np.testing.assert_allclose(c.chi2_ref, chi2_ref, rtol=1e-12)
    np.testing.assert_allclose(c.chi2_ref, [11.113270, 1.148307], atol=1e-6)
    # then the speed loop's eq. 20: s = chi2 - chi2_ref, u = -k1 sqrt|s| sign(s) + 0
    s = np.array([10.0, 2.0]) - chi2_ref
    np.testing.assert_allclose(cmd.u, -4.0 * np.sqrt(np.abs(s)) * np.sign(s), rtol=1e-12)
    assert not cmd.saturated
    # one update steps the outer integrators once (the tracker is asked once a tick)
    assert (c.outer.nu_v, c.outer.nu_w) == pytest.approx((0.005, 0.02), rel=1e-12)


def test_reset_clears_both_levels_and_the_switch_in_is_bumpless() -> None:
    c = SuperTwistingKinematicController(GEOMETRY, T, gains=GAINS)
    for _ in range(5):
        c.update(Measurement(0.0, _x(10.0, 2.0)), AHEAD_LEFT)
    c.reset(np.array([1.5, -2.5]))
    assert (c.outer.nu_v, c.outer.nu_w) == (0.0, 0.0)
    cmd = c.update(Measurement(0.0, _x(10.0, 2.0)), AHEAD_LEFT)
    np.testing.assert_allclose(cmd.u, [1.5, -2.5], atol=1e-12)
    c.reset()
    np.testing.assert_array_equal(c.inner.nu, [0.0, 0.0])


def test_set_gains_takes_the_speed_loops_and_the_kinematic_blocks() -> None:
    c = SuperTwistingKinematicController(GEOMETRY, T)
    blocks = default_gains()
    blocks["super_twisting"] = SuperTwistingGains(k1=3.0, k2=30.0)
    blocks["super_twisting_kinematic"] = GAINS
    c.set_gains(blocks)
    assert c.inner.gains == SuperTwistingGains(k1=3.0, k2=30.0)
    assert c.gains is GAINS and c.outer.st is GAINS
    blocks["super_twisting_kinematic"] = SuperTwistingGains()
    with pytest.raises(TypeError, match="'super_twisting_kinematic' must be a Super"):
        c.set_gains(blocks)


def test_the_registry_builds_it_with_its_blocks_the_period_and_the_limit() -> None:
    blocks = default_gains()
    blocks["super_twisting"] = SuperTwistingGains(k1=3.0, k2=30.0)
    blocks["super_twisting_kinematic"] = GAINS
    ctx = BuildContext(geometry=GEOMETRY, T=3e-3, model=None, u_limit=12.0, gains=blocks)
    c = build(ctx)
    assert isinstance(c, SuperTwistingKinematicController)
    assert isinstance(c.inner, SuperTwistingController)
    assert c.gains is GAINS and c.inner.gains == SuperTwistingGains(k1=3.0, k2=30.0)
    assert (c.outer.T, c.inner.T, c.inner.u_limit) == (3e-3, 3e-3, 12.0)
    assert c.outer.geometry == GEOMETRY
    # the limit is the one the command is clipped to: a 100 rad/s speed error saturates it
    cmd = c.update(Measurement(0.0, _x(100.0, -100.0)), AHEAD_LEFT)
    np.testing.assert_array_equal(cmd.u, [-12.0, 12.0])
    assert cmd.saturated
    assert CONTROLLERS["super_twisting_kinematic"].build(ctx).gains is GAINS
