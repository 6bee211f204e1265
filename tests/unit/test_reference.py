"""Reference robot (eq. 14) against closed forms, and every velocity profile."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
import pytest

from hd2ctl.control.reference import (
    PROFILES,
    Constant,
    FigureEight,
    PiecewiseLinear,
    ReferenceRobot,
    Sinusoid,
    Steps,
    unicycle_step,
)


@pytest.mark.parametrize(
    ("v", "w", "th0"),
    [
        (0.4, 0.3, 0.0),
        (0.25, -1.2, 0.0),
        (-0.3, 0.5, 0.0),
        (0.4, 0.3, 0.7),
        (0.4, 1e-4, 0.7),  # slow turns: the arc formula must not cancel (rho = v / w is huge)
        (0.4, -1e-6, 2.0),
        (0.4, 0.0, 0.7),
    ],
)
def test_reference_robot_traces_the_closed_form_circle(v: float, w: float, th0: float) -> None:
    T, n = 1e-3, 20_000  # 20 s: several full turns for the faster cases
    rr = ReferenceRobot(theta0=th0)
    rr.set_velocity(v, w)
    worst = 0.0
    for k in range(1, n + 1):
        ref = rr.advance(T)
        t = k * T
        # x = (v/w) sin(w t), y = (v/w)(1 - cos(w t)) for th0 = 0; in general, without the
        # cancellation of that form: chord 2 (v/w) sin(w t / 2) along the mid heading
        chord = v * t if w == 0 else 2.0 * (v / w) * math.sin(0.5 * w * t)
        mid = th0 + 0.5 * w * t
        worst = max(
            worst,
            abs(ref.x_r - chord * math.cos(mid)),
            abs(ref.y_r - chord * math.sin(mid)),
            abs(ref.theta_r - (th0 + w * t)),
        )
        if th0 == 0.0 and w != 0:
            worst = max(
                worst,
                abs(ref.x_r - (v / w) * math.sin(w * t)),
                abs(ref.y_r - (v / w) * (1.0 - math.cos(w * t))),
            )
    assert worst < 1e-9
    assert (ref.v_r, ref.omega_r) == (v, w)


def test_unicycle_step_is_continuous_as_the_turn_rate_vanishes() -> None:
    x, y, th = unicycle_step(1.0, 2.0, 0.3, 0.5, 0.0, 2.0)
    assert (x, y, th) == pytest.approx((1.0 + math.cos(0.3), 2.0 + math.sin(0.3), 0.3), abs=1e-15)
    straight = unicycle_step(0.0, 0.0, 0.7, 0.5, 0.0, 1.0)
    for w in (1e-12, 0.99e-9, 1.01e-9, 1e-7, 1e-5):
        x, y, th = unicycle_step(0.0, 0.0, 0.7, 0.5, w, 1.0)
        # the arc bends by (v T)(w T)/2 sideways of the straight line, nothing more
        assert math.hypot(x - straight[0], y - straight[1]) == pytest.approx(
            0.5 * 0.5 * w, rel=1e-6, abs=1e-15
        )
        assert th == 0.7 + w
    exact = (
        (0.5 / 1e-3) * (math.sin(0.7 + 1e-3) - math.sin(0.7)),
        -(0.5 / 1e-3) * (math.cos(0.7 + 1e-3) - math.cos(0.7)),
    )
    assert unicycle_step(0.0, 0.0, 0.7, 0.5, 1e-3, 1.0)[:2] == pytest.approx(exact, abs=1e-13)


def test_reference_robot_starts_where_told_and_resets() -> None:
    rr = ReferenceRobot(1.0, -2.0, 0.5)
    assert rr.reference().pose.tolist() == [1.0, -2.0, 0.5]
    rr.set_velocity(1.0, 1.0)
    rr.advance(0.1)
    rr.reset(0.0, 0.0, 1.0)
    ref = rr.reference()
    assert (ref.x_r, ref.y_r, ref.theta_r, ref.v_r, ref.omega_r) == (0.0, 0.0, 1.0, 0.0, 0.0)


def test_constant_profile_is_constant() -> None:
    p = Constant(0.3, -0.2)
    assert {p(t) for t in (0.0, 1.0, 1e6)} == {(0.3, -0.2)}
    assert p.name == "constant"


def test_steps_profile_switches_at_the_step_times_and_is_zero_before() -> None:
    p = Steps(((1.0, 0.2, 0.0), (2.0, 0.3, 0.5), (2.0, 0.4, -0.5)))
    assert p(0.999) == (0.0, 0.0)
    assert p(1.0) == (0.2, 0.0)
    assert p(1.999) == (0.2, 0.0)
    assert p(2.0) == (0.4, -0.5)  # of two steps at one time, the later wins
    assert p(100.0) == (0.4, -0.5)


def test_sinusoid_profile_matches_its_formula() -> None:
    p = Sinusoid(v0=0.4, v_amp=0.1, v_freq=0.25, omega0=0.05, omega_amp=0.3, omega_freq=0.5)
    assert p(0.0) == pytest.approx((0.4, 0.05))
    assert p(1.0) == pytest.approx((0.5, 0.05))  # quarter period of v; half period of omega
    assert p(0.5) == pytest.approx((0.4 + 0.1 * math.sin(math.pi / 4), 0.35))
    default = Sinusoid()  # the method notes' v_r = 0.4 + 0.1 sin(0.3 t), omega_r = 0.3 sin(0.5 t)
    t = 2.7
    assert default(t) == pytest.approx((0.4 + 0.1 * math.sin(0.3 * t), 0.3 * math.sin(0.5 * t)))


def _integrate(profile: FigureEight, T: float) -> np.ndarray:
    rr = ReferenceRobot()  # heading 0
    n = round(profile.period / T)
    out = np.empty((n + 1, 3))
    out[0] = rr.reference().pose
    for k in range(n):
        rr.set_velocity(*profile(k * T))  # held over the sample, as the control loop does
        out[k + 1] = rr.advance(T).pose
    return out


def test_figure_eight_closes_after_one_period_and_is_a_figure_eight() -> None:
    p = FigureEight(a=1.5, period=40.0)
    T = 1e-3
    path = _integrate(p, T)
    # the curve starts at 45 degrees; a robot started at heading 0 traces it turned by -45
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    x = c * path[:, 0] - s * path[:, 1]  # back in the lemniscate's own frame
    y = s * path[:, 0] + c * path[:, 1]
    th = path[:, 2]
    # closes: back at the origin with the starting heading (a figure eight turns by 0 net)
    assert math.hypot(x[-1], y[-1]) < 1e-6
    assert th[-1] == pytest.approx(0.0, abs=1e-9)
    # it is the lemniscate of Gerono x = a sin(phi), y = (a/2) sin(2 phi), to the hold error
    phi = 2 * np.pi * np.arange(len(x)) * T / p.period
    assert np.hypot(x - p.a * np.sin(phi), y - p.a / 2 * np.sin(2 * phi)).max() < 1e-3
    # two lobes, one each side of the crossing at the origin, passed at half the period
    half = len(x) // 2
    assert math.hypot(x[half], y[half]) < 1e-3
    assert x.max() == pytest.approx(p.a, abs=1e-3) and x.min() == pytest.approx(-p.a, abs=1e-3)
    assert y.max() == pytest.approx(p.a / 2, abs=1e-3)
    assert y.min() == pytest.approx(-p.a / 2, abs=1e-3)
    # it turns left on one lobe and right on the other, always driving forwards
    samples = np.array([p(t) for t in np.linspace(0, p.period, 401)])
    assert samples[:, 1].max() > 0.1 and samples[:, 1].min() < -0.1
    assert samples[:, 0].min() > 0


def test_piecewise_linear_interpolates_and_holds_outside() -> None:
    p = PiecewiseLinear(((1.0, 0.0, 0.0), (3.0, 0.4, -0.2), (3.0, 0.1, 0.1), (5.0, 0.3, 0.1)))
    assert p(0.0) == (0.0, 0.0)
    assert p(2.0) == pytest.approx((0.2, -0.1))
    assert p(2.5) == pytest.approx((0.3, -0.15))
    assert p(3.0) == pytest.approx((0.4, -0.2))  # the first of two points at one time, at it
    assert p(4.0) == pytest.approx((0.2, 0.1))  # a jump at t = 3, then the second segment
    assert p(9.0) == (0.3, 0.1)
    assert PiecewiseLinear(((2.0, 0.5, 0.1),))(0.0) == (0.5, 0.1)


@pytest.mark.parametrize("cls", [Steps, PiecewiseLinear])
@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (((1.0, 0.0, 0.0), (0.5, 0.1, 0.0)), "non-decreasing"),
        (((0.0, float("nan"), 0.0),), "finite"),
        (((0.0, 0.1),), "three"),
    ],
)
def test_profiles_reject_invalid_tables(
    cls: type[Steps] | type[PiecewiseLinear], rows: tuple[tuple[float, ...], ...], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        cls(cast(Any, rows))  # deliberately malformed


def test_piecewise_linear_needs_a_point() -> None:
    with pytest.raises(ValueError, match="at least one"):
        PiecewiseLinear(())


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_named_profile_builds_and_is_finite(name: str) -> None:
    p = PROFILES[name]()
    assert p.name == name
    values = np.array([p(t) for t in np.linspace(0.0, 60.0, 601)])
    assert np.isfinite(values).all()
    assert np.abs(values[:, 0]).max() < 1.0  # m/s: within what the HD2-like plant can do
