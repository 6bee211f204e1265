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

from hd2ctl.control.gains import InverseOptimalGains, KinematicGains
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.reference import unicycle_step
from hd2ctl.control.registry import BuildContext, block_of
from hd2ctl.identification.rhonn import IdentifiedModel
from hd2ctl.types import (
    CURRENTS,
    N_INPUTS,
    SPEEDS,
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
        self._model = model
        self.chi2_ref = np.zeros(2)  # last desired sprocket speeds, rad/s
        self.chi3_ref = np.zeros(2)  # last desired currents, A

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Stateless across ticks (no integrator): switching in is bumpless by design."""

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """The kinematic tracker's and the law's gains, from their blocks."""
        self.tracker.gains = block_of(gains, "kinematic", KinematicGains)
        self.gains = block_of(gains, "inverse_optimal", InverseOptimalGains)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        gains = self.gains
        m = self._model.model()  # identified at x(k - l)

        # One step ahead: the pose and speeds at k+1 do not depend on u(k), so the model
        # gives them (eq. 19a), and at x(k+1) it gives the velocity block that i(k+1) drives:
        # v(k+2) = f_v(x(k+1)) + g_v i(k+1).
        ahead = self._model.model_at(m.drift)
        # Its target is chi2_ref(k+2): the kinematic law at the predicted pose and the
        # reference two ticks on, previewed with the reference velocities held (eq. 19b).
        ref2 = preview(reference, 2.0 * self.T)
        chi2_ref = self.tracker.sprocket_reference(ahead.drift, ref2)
        f_v = ahead.f[SPEEDS] + ahead.G_x[SPEEDS, : CURRENTS.start] @ ahead.x[: CURRENTS.start]
        g_v = ahead.G_x[SPEEDS, CURRENTS]
        i_ref = inverse_optimal_law(f_v, g_v, chi2_ref, gains.P_v, gains.R_v)  # eq. 19c
        i_ref = np.clip(i_ref, -gains.i_max, gains.i_max)

        # Current block: i(k+1) = f_i + g_i u(k)
        f_i = m.drift[CURRENTS]
        g_i = m.G_u[CURRENTS, :N_INPUTS]
        u = inverse_optimal_law(f_i, g_i, i_ref, gains.P_i, gains.R_i)  # eq. 19d
        if not np.isfinite(u).all():
            raise FloatingPointError("the inverse optimal law produced a non-finite command")
        u, sat = saturate(u, self.u_limit)
        self.chi2_ref, self.chi3_ref = chi2_ref, i_ref
        return Command(u, saturated=sat)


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
