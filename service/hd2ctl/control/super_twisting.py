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

from hd2ctl.control import laws
from hd2ctl.control.gains import KinematicGains, SuperTwistingGains
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.types import V1, V2, Command, FloatArray, Geometry, Measurement, Reference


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
        self._out = np.zeros(3)  # u, saturated

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Clear the integrator; with ``u_last`` the next command starts from it (bumpless)."""
        self.nu[:] = 0.0
        self._switch_in = None if u_last is None else np.asarray(u_last, dtype=np.float64)

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "super_twisting", SuperTwistingGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        x = measurement.x
        c0, c1 = self.tracker.sprocket_speeds(x, reference)
        switch_in = self._switch_in is not None
        u_last = self._switch_in if self._switch_in is not None else self.nu
        g = self.gains
        out = self._out
        laws.super_twisting(
            float(x[V1]), float(x[V2]), c0, c1, g.k1, g.k2, self.T, self.u_limit, switch_in,
            float(u_last[0]), float(u_last[1]), self.nu, out,
        )  # eq. 20-21, one compiled call (control/laws.py)  # fmt: skip
        self._switch_in = None
        self.chi2_ref = np.array((c0, c1))
        return Command.trusted(out[0], out[1], out[2] > 0.0)


def build(context: BuildContext) -> SuperTwistingController:
    """The registry's builder (control/registry.py)."""
    return SuperTwistingController(
        context.geometry,
        context.T,
        kinematic=context.block("kinematic", KinematicGains),
        gains=context.block("super_twisting", SuperTwistingGains),
        u_limit=context.u_limit,
    )
