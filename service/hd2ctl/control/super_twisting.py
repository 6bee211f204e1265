"""Discrete super-twisting baseline (docs/method.md §5.3, eq. 20-21).

The same kinematic tracker gives the desired sprocket speeds; the sliding variable is the
speed error s = chi2 - chi2_ref, and the voltages come straight from the super-twisting law

    u(k)    = -k1 |s(k)|^(1/2) sign(s(k)) + nu(k)          (eq. 20)
    nu(k+1) = nu(k) - T k2 sign(s(k))                      (eq. 21)

It needs no model at all. Anti-windup: nu is clamped to +-u_limit, and it stops integrating
in the direction that would push a saturated command further (conditional integration).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hd2ctl.control.gains import KinematicGains, SuperTwistingGains
from hd2ctl.control.inverse_optimal import saturate
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.types import SPEEDS, Command, FloatArray, Geometry, Measurement, Reference


class SuperTwistingController:
    name = "super_twisting"

    def __init__(
        self,
        geometry: Geometry,
        T: float,
        *,
        kinematic: KinematicGains | None = None,
        gains: SuperTwistingGains | None = None,
        u_limit: float = 24.0,
    ) -> None:
        self.tracker = KinematicTracker(geometry, kinematic or KinematicGains())
        self.gains = gains or SuperTwistingGains()
        self.T = T
        self.u_limit = u_limit
        self.nu = np.zeros(2)
        self.chi2_ref = np.zeros(2)
        self._switch_in: FloatArray | None = None

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Clear the integrator; with ``u_last`` the next command starts from it (bumpless)."""
        self.nu = np.zeros(2)
        self._switch_in = None if u_last is None else np.asarray(u_last, dtype=np.float64)

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "super_twisting", SuperTwistingGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        k1, k2 = self.gains.k1, self.gains.k2
        chi2_ref = self.tracker.sprocket_reference(measurement.x, reference)
        s = measurement.x[SPEEDS] - chi2_ref  # sliding variable
        sgn = np.sign(s)
        proportional = -k1 * np.sqrt(np.abs(s)) * sgn
        if self._switch_in is not None:  # bumpless: choose nu so that u(k) = u_last
            self.nu = np.clip(self._switch_in - proportional, -self.u_limit, self.u_limit)
            self._switch_in = None
        u_raw = proportional + self.nu  # eq. 20
        u, sat = saturate(u_raw, self.u_limit)
        step = -self.T * k2 * sgn  # eq. 21
        # conditional integration: no integrating further into saturation
        pushing = (u_raw > self.u_limit) & (step > 0) | (u_raw < -self.u_limit) & (step < 0)
        self.nu = np.clip(self.nu + np.where(pushing, 0.0, step), -self.u_limit, self.u_limit)
        self.chi2_ref = chi2_ref
        return Command(u, saturated=sat)


def build(context: BuildContext) -> SuperTwistingController:
    """The registry's builder (control/registry.py)."""
    return SuperTwistingController(
        context.geometry,
        context.T,
        kinematic=context.block("kinematic", KinematicGains),
        gains=context.block("super_twisting", SuperTwistingGains),
        u_limit=context.u_limit,
    )
