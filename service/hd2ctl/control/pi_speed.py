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

from hd2ctl.control import laws
from hd2ctl.control.gains import KinematicGains, PiSpeedGains
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.types import V1, V2, Command, FloatArray, Geometry, Measurement, Reference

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
        self._out = np.zeros(3)  # u, saturated

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Clear the integral; with ``u_last`` the next command starts from it (bumpless)."""
        self.xi[:] = 0.0
        self._switch_in = None if u_last is None else np.asarray(u_last, dtype=np.float64)

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the PI law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "pi_speed", PiSpeedGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        x = measurement.x
        c0, c1 = self.tracker.sprocket_speeds(x, reference)
        switch_in = self._switch_in is not None
        u_last = self._switch_in if self._switch_in is not None else self.xi
        g = self.gains
        out = self._out
        laws.pi_speed(
            float(x[V1]), float(x[V2]), c0, c1, g.kp, g.ki, g.k_aw, self.T, self.u_limit,
            switch_in, float(u_last[0]), float(u_last[1]), self.xi, out,
        )  # eq. 30-31, one compiled call (control/laws.py)  # fmt: skip
        self._switch_in = None
        self.chi2_ref = np.array((c0, c1))
        return Command.trusted(out[0], out[1], out[2] > 0.0)


def build(context: BuildContext) -> PiSpeedController:
    """The registry's builder (control/registry.py)."""
    return PiSpeedController(
        context.geometry,
        context.T,
        kinematic=context.block("kinematic", KinematicGains),
        gains=context.block("pi_speed", PiSpeedGains),
        u_limit=context.u_limit,
    )
