"""Closed-loop simulation of one scenario: plant + sensors + link faults + the ControlEngine.

This is one of the two places where both sides of the link live in one process (the other is
the embedded emulator in cli.py). The wall is kept all the same: the laptop side (engine,
identifier, controllers) is built from the geometry and the sample time only, and sees the
plant only through :class:`~hd2ctl.types.Measurement`.

The simulated link (docs/results.md): the measurement reaches the laptop ``delay_ticks``
ticks after the robot sampled it, and each one is lost with probability ``loss``; a lost
sample makes the tick run on the identifier's prediction.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    SuperTwistingGains,
)
from hd2ctl.control.inverse_optimal import InverseOptimalController
from hd2ctl.control.reference import ReferenceRobot, VelocityProfile
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.identification.ekf import EkfParams
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.robot.plant import (
    DisturbanceTorque,
    ParameterChange,
    PlantParams,
    SensorModel,
    TrackedRobotPlant,
)
from hd2ctl.runtime.engine import ControlEngine
from hd2ctl.types import N_STATES, Controller, FloatArray, Geometry, Measurement


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Everything the laptop side is configured with (no plant parameter in here)."""

    kinematic: KinematicGains = field(default_factory=KinematicGains)
    inverse_optimal: InverseOptimalGains = field(default_factory=InverseOptimalGains)
    super_twisting: SuperTwistingGains = field(default_factory=SuperTwistingGains)
    ekf: EkfParams = field(default_factory=EkfParams)
    u_limit: float = 24.0
    identifier_delay: int = 0


@dataclass(frozen=True, slots=True)
class Scenario:
    """One closed-loop run. ``plant`` and the impairments are the far side of the link."""

    name: str
    controller: str
    T: float
    duration: float
    profile: VelocityProfile
    plant: PlantParams = field(default_factory=PlantParams)
    settings: ControllerSettings = field(default_factory=ControllerSettings)
    sensor: SensorModel | None = None
    delay_ticks: int = 0
    loss: float = 0.0
    parameter_change: ParameterChange | None = None
    disturbance: DisturbanceTorque | None = None
    x0: tuple[float, ...] = (0.0,) * N_STATES
    transient: float = 2.0
    seed: int = 0
    description: str = ""


@dataclass(frozen=True, slots=True)
class Trace:
    """Per-tick arrays of a run, shapes (n,) or (n, 7) / (n, 2)."""

    t: FloatArray
    x: FloatArray  # the plant's true state at tick k
    x_meas: FloatArray  # the sample the laptop received at tick k (NaN when lost)
    xhat: FloatArray  # the identifier's prediction of that sample, made at tick k-1
    ref: FloatArray  # (x_r, y_r, theta_r, v_r, omega_r)
    u: FloatArray  # the commands sent
    lost: FloatArray  # 1 when the tick ran on the prediction
    chi2_ref: FloatArray  # desired sprocket speeds


def build_controllers(
    geometry: Geometry, T: float, settings: ControllerSettings, identifier: RhonnIdentifier
) -> dict[str, Controller]:
    """The two controllers with the settings; only geometry and T describe the robot."""
    return {
        "inverse_optimal": InverseOptimalController(
            geometry,
            T,
            identifier,
            kinematic=settings.kinematic,
            gains=settings.inverse_optimal,
            u_limit=settings.u_limit,
        ),
        "super_twisting": SuperTwistingController(
            geometry,
            T,
            kinematic=settings.kinematic,
            gains=settings.super_twisting,
            u_limit=settings.u_limit,
        ),
    }


def simulate(sc: Scenario, progress: Callable[[int], None] | None = None) -> Trace:
    """Run the scenario; ``progress(ticks)`` is called every 500 ticks."""
    rng = np.random.default_rng(sc.seed)
    plant = TrackedRobotPlant(
        sc.plant,
        x0=np.array(sc.x0),
        disturbance=sc.disturbance,
        parameter_change=sc.parameter_change,
    )
    geometry = sc.plant.geometry  # the one thing the laptop side is told about the robot
    identifier = RhonnIdentifier(
        default_structure(geometry, sc.T),
        sc.settings.ekf,
        delay=sc.settings.identifier_delay,
        seed=sc.seed,
    )
    engine = ControlEngine(
        identifier, build_controllers(geometry, sc.T, sc.settings, identifier), sc.controller
    )
    ref_robot = ReferenceRobot(x0=sc.x0[0], y0=sc.x0[1], theta0=sc.x0[2])

    n = round(sc.duration / sc.T)
    out_x = np.empty((n, N_STATES))
    out_meas = np.full((n, N_STATES), np.nan)
    out_xhat = np.full((n, N_STATES), np.nan)
    out_ref = np.empty((n, 5))
    out_u = np.empty((n, 2))
    out_lost = np.zeros(n)
    out_chi2 = np.zeros((n, 2))
    in_flight: deque[FloatArray] = deque()
    xhat_prev = np.full(N_STATES, np.nan)
    for k in range(n):
        t = k * sc.T
        x_true = plant.x
        y = sc.sensor.measure(x_true, rng) if sc.sensor is not None else x_true
        in_flight.append(y)
        sample = in_flight.popleft() if len(in_flight) > sc.delay_ticks else None
        if sample is not None and sc.loss > 0 and rng.random() < sc.loss:
            sample = None
        ref_robot.set_velocity(*sc.profile(t))
        reference = ref_robot.reference()
        meas = None if sample is None else Measurement(t=t, x=sample, seq=k)
        out = engine.tick(meas, reference)

        out_x[k] = x_true
        if sample is not None:
            out_meas[k] = sample
        out_xhat[k] = xhat_prev
        xhat_prev = out.xhat_next
        out_ref[k] = (
            reference.x_r,
            reference.y_r,
            reference.theta_r,
            reference.v_r,
            reference.omega_r,
        )
        out_u[k] = out.command.u
        out_lost[k] = 0.0 if out.measured else 1.0
        ctrl = engine.controllers[engine.active]
        out_chi2[k] = getattr(ctrl, "chi2_ref", np.zeros(2))

        plant.step(out.command.u, sc.T)
        ref_robot.advance(sc.T)
        if progress is not None and (k + 1) % 500 == 0:
            progress(500)
    if progress is not None:
        progress(n % 500)
    return Trace(
        t=np.arange(n, dtype=np.float64) * sc.T,
        x=out_x,
        x_meas=out_meas,
        xhat=out_xhat,
        ref=out_ref,
        u=out_u,
        lost=out_lost,
        chi2_ref=out_chi2,
    )
