"""The service's reference source: a velocity setpoint or profile, rate-limited, integrated
by the reference robot (docs/api.md, "Reference").

Modes: ``constant`` (v, omega held), ``profile`` (a named profile of
:data:`hd2ctl.control.reference.PROFILES`, started when it is set), ``piecewise_linear``
(uploaded (t, v, omega) points, started when set), ``path`` (waypoints followed by pure
pursuit, :mod:`hd2ctl.control.path`, from where the reference robot is when it begins) and
``teleop`` (the driver's commands through the dead-man, :mod:`hd2ctl.runtime.teleop`).
Whatever the mode, the velocities that reach the reference robot are limited in speed and in
acceleration (a_max in m/s^2, alpha_max in rad/s^2), so a step in the setpoint becomes a
ramp and the robot is never asked to jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hd2ctl.control.path import NO_PATH, PathFollower, PathLimits, PathSpec
from hd2ctl.control.reference import (
    PROFILES,
    Constant,
    PiecewiseLinear,
    ReferenceRobot,
    VelocityProfile,
)
from hd2ctl.messages.state import PathProgress
from hd2ctl.runtime.teleop import DEFAULT_TIMEOUT, DeadMan
from hd2ctl.types import FloatArray, Reference


@dataclass(frozen=True, slots=True)
class ReferenceLimits:
    """Bounds on what the reference may ask: speeds and accelerations (SI)."""

    v_max: float = 0.8  # m/s
    omega_max: float = 2.0  # rad/s
    a_max: float = 1.0  # m/s^2
    alpha_max: float = 4.0  # rad/s^2


@dataclass(frozen=True, slots=True)
class ReferenceSetting:
    """What the API asked for: the mode and its parameters (validated by the API schema)."""

    mode: str = "constant"
    v: float = 0.0
    omega: float = 0.0
    profile: str | None = None
    points: tuple[tuple[float, float, float], ...] = ()
    path: PathSpec | None = None  # mode "path"

    def build(self) -> VelocityProfile:
        """The velocity profile of a time-driven mode (path and teleop have none: zero)."""
        if self.mode == "constant":
            return Constant(self.v, self.omega)
        if self.mode == "teleop":
            return Constant(0.0, 0.0, name="teleop")
        if self.mode == "profile":
            if self.profile not in PROFILES:
                raise ValueError(f"unknown profile {self.profile!r}")
            return PROFILES[self.profile]()
        if self.mode == "piecewise_linear":
            return PiecewiseLinear(self.points)
        if self.mode == "path":
            if self.path is None:
                raise ValueError("mode path needs a path")
            return Constant(0.0, 0.0, name="path")
        raise ValueError(f"unknown reference mode {self.mode!r}")


def _toward(value: float, target: float, step: float) -> float:
    return value + max(-step, min(step, target - value))


class ReferenceGenerator:
    """Owned by the loop: one :meth:`next` per tick gives the reference for that tick."""

    def __init__(
        self,
        T: float,
        limits: ReferenceLimits | None = None,
        teleop_timeout: float = DEFAULT_TIMEOUT,
    ) -> None:
        self.T = T
        self.limits = limits or ReferenceLimits()
        self.setting = ReferenceSetting()
        self._profile: VelocityProfile = self.setting.build()
        self.teleop = DeadMan(teleop_timeout)  # fed by the API's teleop commands
        self.path: PathFollower | None = None  # mode "path"
        self._t = 0.0  # time since the setting was applied, s
        self.robot = ReferenceRobot()
        self.v = 0.0
        self.omega = 0.0
        self.rate_limited = False

    def apply(self, setting: ReferenceSetting) -> None:
        """Take a new setting at a tick boundary; a profile starts from its t = 0, a path
        from where the reference robot is at its first running tick."""
        self.apply_profile(setting.build())
        if setting.mode == "path":
            assert setting.path is not None  # build() checked
            self.path = self._follower(setting.path)
        self.setting = setting

    def apply_profile(self, profile: VelocityProfile) -> None:
        """Follow ``profile`` from its t = 0 (the offline experiments use this directly)."""
        self._profile = profile
        self._t = 0.0
        self.path = None

    def _follower(self, spec: PathSpec) -> PathFollower:
        lim = self.limits
        return PathFollower(
            spec, PathLimits(lim.v_max, lim.omega_max, lim.a_max, lim.alpha_max), self.T
        )

    def restart_at(self, pose: FloatArray) -> None:
        """Put the reference robot at the robot's pose, at rest (on start); a path begins
        again, from there."""
        self.robot.reset(float(pose[0]), float(pose[1]), float(pose[2]))
        self.v = self.omega = 0.0
        if self.path is not None:
            self.path = self._follower(self.path.spec)

    def path_progress(self) -> PathProgress:
        """Where the reference is along its path (inactive when there is none)."""
        return PathProgress(**(NO_PATH if self.path is None else self.path.progress()))

    def hold(self) -> Reference:
        """The reference while not running: where the robot is told to stay."""
        self.teleop.update()  # commands and the dead-man go on (what the page is told)
        self.v = self.omega = 0.0
        self.robot.set_velocity(0.0, 0.0)
        return self.robot.reference()

    def next(self, skipped: int = 0) -> Reference:
        """The reference of this tick (velocities rate-limited), then advance the robot.

        ``skipped``: periods the loop skipped before this tick; the reference robot moves on
        over them too, so it keeps to real time when deadlines are missed.
        """
        lim = self.limits
        if skipped:
            self.robot.advance(skipped * self.T)
            self._t += skipped * self.T
        dt = (1 + skipped) * self.T
        v_tele, w_tele = self.teleop.update()
        robot = self.robot
        if self.path is not None:
            v_t, w_t = self.path.steer(robot.x, robot.y, robot.theta, self.v)
        elif self.setting.mode == "teleop":
            v_t, w_t = v_tele, w_tele
        else:
            v_t, w_t = self._profile(self._t)
        v_t = max(-lim.v_max, min(lim.v_max, v_t))
        w_t = max(-lim.omega_max, min(lim.omega_max, w_t))
        v = _toward(self.v, v_t, lim.a_max * dt)
        w = _toward(self.omega, w_t, lim.alpha_max * dt)
        self.rate_limited = not (math.isclose(v, v_t) and math.isclose(w, w_t))
        self.v, self.omega = v, w
        self.robot.set_velocity(v, w)
        ref = self.robot.reference()
        self.robot.advance(self.T)
        self._t += self.T
        return ref
