"""Discrete PI speed control under the kinematic tracker (docs/method.md §5.6, eq. 30-31).

The same kinematic tracker as the other controllers gives the desired sprocket speeds
chi2_ref; each track's voltage comes from a PI law on the speed error e = chi2_ref - chi2,
with back-calculation anti-windup (Astrom and Hagglund):

    u(k)     = sat( kp e(k) + xi(k) )                                   (eq. 30)
    xi(k+1)  = xi(k) + T [ ki e(k) + k_aw (u(k) - kp e(k) - xi(k)) ]    (eq. 31)

so while the command is clipped the integral is pulled back by k_aw times the clipped part
instead of winding up, and it is clamped to +-u_limit besides. It needs no model. A switch-in
is bumpless: the first command continues from the last one sent (xi chosen to give it).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hd2ctl.control.gains import KinematicGains, PiSpeedGains
from hd2ctl.control.inverse_optimal import saturate
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.types import SPEEDS, Command, FloatArray, Geometry, Measurement, Reference

__all__ = ["PiSpeedController", "build"]


class PiSpeedController:
    name = "pi_speed"

    def __init__(
        self,
        geometry: Geometry,
        T: float,
        *,
        kinematic: KinematicGains | None = None,
        gains: PiSpeedGains | None = None,
        u_limit: float = 24.0,
    ) -> None:
        self.tracker = KinematicTracker(geometry, kinematic or KinematicGains())
        self.gains = gains or PiSpeedGains()
        self.T = T
        self.u_limit = u_limit
        self.xi = np.zeros(2)  # the integral term, V
        self.chi2_ref = np.zeros(2)
        self._switch_in: FloatArray | None = None

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Clear the integral; with ``u_last`` the next command starts from it (bumpless)."""
        self.xi = np.zeros(2)
        self._switch_in = None if u_last is None else np.asarray(u_last, dtype=np.float64)

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the PI law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "pi_speed", PiSpeedGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        g = self.gains
        chi2_ref = self.tracker.sprocket_reference(measurement.x, reference)
        e = chi2_ref - measurement.x[SPEEDS]
        proportional = g.kp * e
        if self._switch_in is not None:  # bumpless: the integral that gives u(k) = u_last
            self.xi = np.clip(self._switch_in - proportional, -self.u_limit, self.u_limit)
            self._switch_in = None
        u_raw = proportional + self.xi  # eq. 30
        u, sat = saturate(u_raw, self.u_limit)
        step = self.T * (g.ki * e + g.k_aw * (u - u_raw))  # eq. 31: back-calculation
        self.xi = np.clip(self.xi + step, -self.u_limit, self.u_limit)
        self.chi2_ref = chi2_ref
        return Command(u, saturated=sat)


def build(context: BuildContext) -> PiSpeedController:
    """The registry's builder (control/registry.py)."""
    return PiSpeedController(
        context.geometry,
        context.T,
        kinematic=context.block("kinematic", KinematicGains),
        gains=context.block("pi_speed", PiSpeedGains),
        u_limit=context.u_limit,
    )
