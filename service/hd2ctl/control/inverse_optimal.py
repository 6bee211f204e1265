"""Neural inverse optimal tracking control on the identified model (docs/method.md §5.2).

For a block of the identified model that is affine in its control w,

    x_b(k+1) = f_b + g_b w(k),

and the control Lyapunov function V = 1/2 (x_b - x_ref)^T P (x_b - x_ref), the inverse
optimal law is (Sanchez and Ornelas-Tellez; eq. 18)

    w*(k) = -1/2 [R + 1/2 g_b^T P g_b]^-1 g_b^T P (f_b - x_ref(k+1)).

It is applied twice, block by block (eq. 19): the velocity block gives the desired currents
i_ref (its control is the current block's state), the current block gives the voltages u.
Both f and g come from the RHONN (g from its fixed weights), never from the plant.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np
import numpy.typing as npt

from hd2ctl.control import laws
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.reference import unicycle_step
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.identification.rhonn import IdentifiedModel
from hd2ctl.types import (
    Command,
    FloatArray,
    Geometry,
    Measurement,
    Reference,
)


class ModelSource(Protocol):
    """Where the controller gets the identified model (the RhonnIdentifier)."""

    def model(self) -> IdentifiedModel: ...

    def model_at(self, x: npt.ArrayLike) -> IdentifiedModel: ...


def inverse_optimal_law(
    f: FloatArray, g: FloatArray, x_ref: FloatArray, P: FloatArray, R: FloatArray
) -> FloatArray:
    """w* = -1/2 [R + 1/2 g^T P g]^-1 g^T P (f - x_ref)  (eq. 18); f, x_ref (2,), g (2, 2).

    The 2x2 system is solved in closed form (Cramer's rule): numpy's general solver costs
    ten times more for a block this small.
    """
    gTP = g.T @ P
    A = R + 0.5 * (gTP @ g)
    b = gTP @ (f - x_ref)
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]  # > 0: A is SPD (R > 0, P > 0)
    return np.array(
        [
            -0.5 * (A[1, 1] * b[0] - A[0, 1] * b[1]) / det,
            -0.5 * (A[0, 0] * b[1] - A[1, 0] * b[0]) / det,
        ]
    )


def preview(reference: Reference, dt: float) -> Reference:
    """The reference robot dt seconds on, its velocities held (zero-order hold)."""
    x, y, th = unicycle_step(
        reference.x_r, reference.y_r, reference.theta_r, reference.v_r, reference.omega_r, dt
    )
    return Reference(x, y, th, reference.v_r, reference.omega_r)


def saturate(u: FloatArray, limit: float) -> tuple[FloatArray, bool]:
    """u clipped to +-limit, and whether it was clipped."""
    clipped = np.clip(u, -limit, limit)
    return clipped, bool((clipped != u).any())


class InverseOptimalController:
    """Kinematic tracker -> velocity block (desired currents) -> current block (voltages).

    Args:
        geometry: r and R, the only robot data the controller is told.
        T: the sample time, s.
        model: the identifier; read once per tick, never modified.
        kinematic, gains: the gains (validated data).
        u_limit: the voltage limit the commands are clipped to, V (an operating limit set by
            the user, e.g. the battery voltage; not read from the plant).
    """

    name = "inverse_optimal"

    def __init__(
        self,
        geometry: Geometry,
        T: float,
        model: ModelSource,
        *,
        kinematic: KinematicGains | None = None,
        gains: InverseOptimalGains | None = None,
        u_limit: float = 24.0,
    ) -> None:
        self.tracker = KinematicTracker(geometry, kinematic or KinematicGains())
        self.gains = gains or InverseOptimalGains()
        self.u_limit = u_limit
        self.T = T
        self._r, self._R = geometry.r, geometry.R
        self._model = model
        self._ref = np.zeros(5)  # the reference of now, for the kernel
        self._kin = np.zeros(3)  # the kinematic gains, for the kernel
        self._out = np.zeros(7)  # u, chi2_ref, i_ref, saturated
        self.chi2_ref = np.zeros(2)  # last desired sprocket speeds, rad/s
        self.chi3_ref = np.zeros(2)  # last desired currents, A

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Stateless across ticks (no integrator): switching in is bumpless by design."""

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "inverse_optimal", InverseOptimalGains)

    @property
    def gains(self) -> InverseOptimalGains:
        return self._gains

    @gains.setter
    def gains(self, value: InverseOptimalGains) -> None:
        self._gains = value
        self._weights = np.ascontiguousarray(np.stack([value.P_v, value.R_v, value.P_i, value.R_i]))

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        m = self._model.model()  # identified at x(k - l)
        # One step ahead: the pose and speeds at k+1 do not depend on u(k), so the model
        # gives them (eq. 19a), and at x(k+1) it gives the velocity block that i(k+1) drives:
        # v(k+2) = f_v(x(k+1)) + g_v i(k+1). Its target is chi2_ref(k+2): the kinematic law at
        # the predicted pose and the reference two ticks on (eq. 19b); then eq. 19c-d, one
        # compiled call (control/laws.py).
        ahead = self._model.model_at(m.drift)
        ref = self._ref
        ref[0], ref[1], ref[2] = reference.x_r, reference.y_r, reference.theta_r
        ref[3], ref[4] = reference.v_r, reference.omega_r
        g = self.tracker.gains
        kin = self._kin
        kin[0], kin[1], kin[2] = g.k_x, g.k_y, g.k_theta
        out = self._out
        laws.inverse_optimal(
            m.buffer, ahead.buffer, ref, self.T, self._r, self._R, kin, self._weights,
            self._gains.i_max, self.u_limit, out,
        )  # fmt: skip
        if out[6] < 0.0:
            raise FloatingPointError("the inverse optimal law produced a non-finite command")
        self.chi2_ref = out[2:4].copy()
        self.chi3_ref = out[4:6].copy()
        return Command.trusted(out[0], out[1], out[6] > 0.0)


def build(context: BuildContext) -> InverseOptimalController:
    """The registry's builder (control/registry.py)."""
    return InverseOptimalController(
        context.geometry,
        context.T,
        context.model,
        kinematic=context.block("kinematic", KinematicGains),
        gains=context.block("inverse_optimal", InverseOptimalGains),
        u_limit=context.u_limit,
    )
