"""The reference robot and velocity reference profiles (docs/method.md §4.1, eq. 14).

The reference robot is a unicycle driven by (v_r, omega_r):

    x_r' = v_r cos(theta_r),  y_r' = v_r sin(theta_r),  theta_r' = omega_r        (eq. 14)

It is integrated exactly for inputs held constant over a sample (an arc of a circle), so a
constant (v, omega) traces the closed-form circle to machine precision.

A profile maps time to (v_r, omega_r). All profiles are frozen dataclasses with a ``name``
and a ``__call__(t) -> (v, omega)``; :data:`PROFILES` builds the named ones.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from hd2ctl.types import Reference


class VelocityProfile(Protocol):
    """v_r(t) in m/s and omega_r(t) in rad/s."""

    @property
    def name(self) -> str: ...

    def __call__(self, t: float) -> tuple[float, float]: ...


def unicycle_step(
    x: float, y: float, th: float, v: float, w: float, T: float
) -> tuple[float, float, float]:
    """Exact solution of eq. 14 over T with (v, w) constant.

    The arc's chord has length v T sin(w T / 2) / (w T / 2) and points along the mid heading
    th + w T / 2; this form equals (v/w)(sin th1 - sin th, cos th - cos th1) without its
    cancellation when v/w is large (slow turns), and tends to the straight line as w -> 0.
    """
    half = 0.5 * w * T
    mid = th + half
    chord = v * T * (math.sin(half) / half if half != 0.0 else 1.0)
    return x + chord * math.cos(mid), y + chord * math.sin(mid), th + w * T


class ReferenceRobot:
    """Integrates a velocity profile into the reference pose, one sample at a time."""

    def __init__(self, x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0) -> None:
        self.x, self.y, self.theta = float(x0), float(y0), float(theta0)
        self.v, self.omega = 0.0, 0.0

    def reference(self) -> Reference:
        return Reference(self.x, self.y, self.theta, self.v, self.omega)

    def set_velocity(self, v: float, omega: float) -> None:
        """The velocities that apply from now on (reported in :meth:`reference`)."""
        self.v, self.omega = float(v), float(omega)

    def advance(self, T: float) -> Reference:
        """Integrate the current velocities over T seconds and return the new reference."""
        self.x, self.y, self.theta = unicycle_step(
            self.x, self.y, self.theta, self.v, self.omega, T
        )
        return self.reference()

    def reset(self, x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0) -> None:
        self.__init__(x0, y0, theta0)  # type: ignore[misc]


# --- profiles -------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Constant:
    v: float = 0.0
    omega: float = 0.0
    name: str = "constant"

    def __call__(self, t: float) -> tuple[float, float]:
        return self.v, self.omega


@dataclass(frozen=True, slots=True)
class Steps:
    """Piecewise-constant: ``steps`` are (t_start, v, omega), sorted; before the first, 0."""

    steps: tuple[tuple[float, float, float], ...]
    name: str = "steps"

    def __post_init__(self) -> None:
        _check_sorted(self.steps, "steps")

    def __call__(self, t: float) -> tuple[float, float]:
        v = w = 0.0
        for t0, vi, wi in self.steps:
            if t < t0:
                break
            v, w = vi, wi
        return v, w


@dataclass(frozen=True, slots=True)
class Sinusoid:
    """v = v0 + v_amp sin(2 pi v_freq t); omega = omega0 + omega_amp sin(2 pi omega_freq t)."""

    v0: float = 0.4
    v_amp: float = 0.1
    v_freq: float = 0.3 / (2 * math.pi)
    omega0: float = 0.0
    omega_amp: float = 0.3
    omega_freq: float = 0.5 / (2 * math.pi)
    name: str = "sinusoid"

    def __call__(self, t: float) -> tuple[float, float]:
        return (
            self.v0 + self.v_amp * math.sin(2 * math.pi * self.v_freq * t),
            self.omega0 + self.omega_amp * math.sin(2 * math.pi * self.omega_freq * t),
        )


@dataclass(frozen=True, slots=True)
class FigureEight:
    """The speeds that trace a lemniscate of Gerono, x = a sin(phi), y = (a/2) sin(2 phi),
    phi = 2 pi t / period. A reference robot started at heading 0 traces it turned by -45
    degrees (the curve starts at 45 degrees); one period closes the figure.
    """

    a: float = 1.0
    period: float = 30.0
    name: str = "figure_eight"

    def __call__(self, t: float) -> tuple[float, float]:
        dphi = 2 * math.pi / self.period
        phi = dphi * t
        xd = self.a * dphi * math.cos(phi)
        yd = self.a * dphi * math.cos(2 * phi)
        xdd = -self.a * dphi * dphi * math.sin(phi)
        ydd = -2 * self.a * dphi * dphi * math.sin(2 * phi)
        v2 = xd * xd + yd * yd
        return math.sqrt(v2), (xd * ydd - yd * xdd) / v2


@dataclass(frozen=True, slots=True)
class PiecewiseLinear:
    """Linear interpolation through (t, v, omega) points; held constant outside them."""

    points: tuple[tuple[float, float, float], ...]
    name: str = "piecewise_linear"

    def __post_init__(self) -> None:
        if len(self.points) < 1:
            raise ValueError("a piecewise-linear profile needs at least one point")
        _check_sorted(self.points, "points")

    def __call__(self, t: float) -> tuple[float, float]:
        pts = self.points
        if t <= pts[0][0]:
            return pts[0][1], pts[0][2]
        for (t0, v0, w0), (t1, v1, w1) in itertools.pairwise(pts):
            if t <= t1:
                a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
                return v0 + a * (v1 - v0), w0 + a * (w1 - w0)
        return pts[-1][1], pts[-1][2]


def _check_sorted(rows: Sequence[tuple[float, float, float]], what: str) -> None:
    for row in rows:
        if len(row) != 3 or not all(math.isfinite(v) for v in row):
            raise ValueError(f"{what}: each entry is three finite numbers (t, v, omega)")
    times = [row[0] for row in rows]
    if any(b < a for a, b in itertools.pairwise(times)):
        raise ValueError(f"{what}: times must be non-decreasing")


PROFILES: dict[str, Callable[[], VelocityProfile]] = {
    "sinusoid": Sinusoid,
    "figure_eight": FigureEight,
    "square_steps": lambda: Steps(
        ((0.0, 0.3, 0.0), (5.0, 0.3, 0.5), (8.0, 0.3, 0.0), (13.0, 0.3, 0.5), (16.0, 0.3, 0.0)),
        name="square_steps",
    ),
    "circle": lambda: Constant(0.3, 0.3, name="circle"),
}
"""Named profiles that the API and the dashboard offer."""
