"""Kinematic-level discrete super-twisting, the paper's kind of baseline (docs/method.md §5.5).

The paper compares against the discrete-time super-twisting of Lopez-Franco et al. for
nonholonomic wheeled robots: a law on the three-state kinematic model, "adapted to our
seven-state model". Our reconstruction (the reference's equations are not available here):
super-twisting replaces the kinematic tracker itself. With the pose error in the robot's frame
(e_x, e_y, e_theta) (eq. 15), two sliding variables, one per velocity it commands:

    s_v = e_x                        (along the track: v acts on it directly)
    s_w = e_theta + k_lat e_y        (across: omega acts on e_theta, and e_theta on e_y)  (eq. 28)

For v_r > 0 the error dynamics give d e_x/dt = omega e_y - v + v_r cos(e_theta) and
d e_y/dt ~ v_r e_theta, so on s_w = 0 the lateral error decays as exp(-k_lat v_r t).
Each gets the discrete super-twisting of eq. 20-21, around the reference's feedforward:

    v_c = v_r cos(e_theta) + k1_v |s_v|^(1/2) sign(s_v) + nu_v
    w_c = omega_r          + k1_w |s_w|^(1/2) sign(s_w) + nu_w                  (eq. 29)
    nu_v(k+1) = nu_v(k) + T k2_v sign(s_v),   nu_w(k+1) = nu_w(k) + T k2_w sign(s_w)

then the sprocket references (eq. 17), and the seven-state adaptation: the speed loops of
:class:`~hd2ctl.control.super_twisting.SuperTwistingController` turn them into voltages. Like
that controller it uses no model at all, only the geometry (r, R) and T.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from hd2ctl.control.gains import KinematicGains, SuperTwistingGains, SuperTwistingKinematicGains
from hd2ctl.control.kinematic import KinematicTracker, pose_error
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.types import Command, FloatArray, Geometry, Measurement, Reference


def _twist(s: float, k1: float) -> float:
    return k1 * math.sqrt(abs(s)) * (1.0 if s > 0 else -1.0 if s < 0 else 0.0)


class _SuperTwistingTracker(KinematicTracker):
    """A kinematic tracker whose law is eq. 28-29 (stateful: it holds nu_v, nu_w)."""

    def __init__(self, geometry: Geometry, T: float, gains: SuperTwistingKinematicGains) -> None:
        super().__init__(geometry, KinematicGains())
        self.st = gains
        self.T = T
        self.nu_v = 0.0
        self.nu_w = 0.0
        self.v_limit = 2.0  # m/s: the integrators stop here (anti-windup)
        self.w_limit = 8.0  # rad/s

    def reset(self) -> None:
        self.nu_v = self.nu_w = 0.0

    def velocities(self, x: FloatArray, ref: Reference) -> tuple[float, float]:
        g = self.st
        e_x, e_y, e_th = pose_error(x, ref)
        s_v = e_x  # eq. 28
        s_w = e_th + g.k_lat * e_y
        v_c = ref.v_r * math.cos(e_th) + _twist(s_v, g.k1_v) + self.nu_v  # eq. 29
        w_c = ref.omega_r + _twist(s_w, g.k1_w) + self.nu_w
        sgn_v = 1.0 if s_v > 0 else -1.0 if s_v < 0 else 0.0
        sgn_w = 1.0 if s_w > 0 else -1.0 if s_w < 0 else 0.0
        self.nu_v = min(self.v_limit, max(-self.v_limit, self.nu_v + self.T * g.k2_v * sgn_v))
        self.nu_w = min(self.w_limit, max(-self.w_limit, self.nu_w + self.T * g.k2_w * sgn_w))
        return v_c, w_c


class SuperTwistingKinematicController:
    """Super-twisting on the pose error (eq. 28-29), then super-twisting speed loops."""

    name = "super_twisting_kinematic"

    def __init__(
        self,
        geometry: Geometry,
        T: float,
        *,
        gains: SuperTwistingKinematicGains | None = None,
        inner: SuperTwistingGains | None = None,
        u_limit: float = 24.0,
    ) -> None:
        self.outer = _SuperTwistingTracker(geometry, T, gains or SuperTwistingKinematicGains())
        self.inner = SuperTwistingController(geometry, T, gains=inner, u_limit=u_limit)
        self.inner.tracker = self.outer  # the speed loops follow the super-twisting tracker
        self.chi2_ref = np.zeros(2)

    @property
    def gains(self) -> SuperTwistingKinematicGains:
        return self.outer.st

    @gains.setter
    def gains(self, value: SuperTwistingKinematicGains) -> None:
        self.outer.st = value

    def reset(self, u_last: FloatArray | None = None) -> None:
        self.outer.reset()
        self.inner.reset(u_last)

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The speed loops' super-twisting gains and the kinematic law's, from their blocks."""
        self.inner.gains = block_of(gains, "super_twisting", SuperTwistingGains)
        self.gains = block_of(gains, "super_twisting_kinematic", SuperTwistingKinematicGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        command = self.inner.update(measurement, reference)
        self.chi2_ref = self.inner.chi2_ref
        return command


def build(context: BuildContext) -> SuperTwistingKinematicController:
    """The registry's builder (control/registry.py)."""
    return SuperTwistingKinematicController(
        context.geometry,
        context.T,
        gains=context.block("super_twisting_kinematic", SuperTwistingKinematicGains),
        inner=context.block("super_twisting", SuperTwistingGains),
        u_limit=context.u_limit,
    )
