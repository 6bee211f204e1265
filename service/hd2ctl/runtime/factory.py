"""Building the laptop side (identifier, controllers, engine) from its settings.

The settings hold gains and options only; the robot enters as its geometry (r, R) and the
sample time T, nothing else. The service and the offline experiments both build through here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hd2ctl.config import ServiceConfig
from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.control.inverse_optimal import InverseOptimalController, ModelSource
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.control.super_twisting_kinematic import SuperTwistingKinematicController
from hd2ctl.identification.params import EkfParams
from hd2ctl.identification.rhonn import LEARNED_INPUT_GAINS, RhonnIdentifier, default_structure
from hd2ctl.link.monitor import MonitorConfig
from hd2ctl.link.udp import LinkConfig, RobotLink
from hd2ctl.runtime.engine import (
    DEFAULT_SCHEME,
    SCHEMES,
    ControlEngine,
    PresentModel,
    Scheme,
    StartPhase,
)
from hd2ctl.types import Controller, Geometry


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Everything the laptop side is configured with (no plant parameter in here)."""

    kinematic: KinematicGains = field(default_factory=KinematicGains)
    inverse_optimal: InverseOptimalGains = field(default_factory=InverseOptimalGains)
    super_twisting: SuperTwistingGains = field(default_factory=SuperTwistingGains)
    super_twisting_kinematic: SuperTwistingKinematicGains = field(
        default_factory=SuperTwistingKinematicGains
    )
    ekf: EkfParams = field(default_factory=EkfParams)
    u_limit: float = 24.0
    identifier_delay: int = 0
    scheme: str = DEFAULT_SCHEME.value  # how a tick meets the link's delay (engine docstring)
    start_ramp_s: float = 0.5  # the start phase: the voltage limit ramps up over this long
    start_floor_v: float = 2.0  # from this limit (docs/method.md §6.7)

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")


def build_controllers(
    geometry: Geometry, T: float, settings: ControllerSettings, model: ModelSource
) -> dict[str, Controller]:
    """The controllers with the settings; only geometry and T describe the robot."""
    return {
        "inverse_optimal": InverseOptimalController(
            geometry,
            T,
            model,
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
        "super_twisting_kinematic": SuperTwistingKinematicController(
            geometry,
            T,
            gains=settings.super_twisting_kinematic,
            inner=settings.super_twisting,
            u_limit=settings.u_limit,
        ),
    }


def build_identifier(
    geometry: Geometry, T: float, settings: ControllerSettings, *, seed: int
) -> RhonnIdentifier:
    """The RHONN the controllers design on: the paper's, with fixed input weights."""
    return RhonnIdentifier(
        default_structure(geometry, T), settings.ekf, delay=settings.identifier_delay, seed=seed
    )


def build_predictor(
    geometry: Geometry, T: float, settings: ControllerSettings, *, seed: int
) -> RhonnIdentifier:
    """The RHONN the action-time scheme advances the speeds and currents with: the same
    structure with its input weights learned in LEARNED_INPUT_GAINS of their nominal
    values (docs/method.md §2.3, §6.6)."""
    return RhonnIdentifier(
        default_structure(geometry, T, input_gains=LEARNED_INPUT_GAINS), settings.ekf, seed=seed
    )


def build_engine(
    geometry: Geometry, T: float, settings: ControllerSettings, controller: str, *, seed: int
) -> ControlEngine:
    """The laptop side, from the geometry, the sample time and the settings only."""
    identifier = build_identifier(geometry, T, settings, seed=seed)
    model = PresentModel(identifier)
    needs_predictor = settings.scheme == Scheme.ACTION_TIME.value
    return ControlEngine(
        identifier,
        build_controllers(geometry, T, settings, model),
        controller,
        model,
        scheme=settings.scheme,
        geometry=geometry,
        T=T,
        predictor=build_predictor(geometry, T, settings, seed=seed) if needs_predictor else None,
        start=StartPhase(
            settings.start_ramp_s, min(settings.start_floor_v, settings.u_limit), settings.u_limit
        ),
    )


def monitor_config(config: ServiceConfig) -> MonitorConfig:
    """LOST when the robot's watchdog stops its motors, whatever robot.watchdog is; the loss
    test's settings from [control] (the monitor's defaults while the loss guard is off)."""
    watchdog, ctl = config.robot.watchdog, config.control
    default = MonitorConfig()
    return MonitorConfig(
        lost_after_s=watchdog,
        gap_degraded_s=min(default.gap_degraded_s, watchdog),
        loss_tolerated=ctl.loss_tolerated if ctl.loss_fault else default.loss_tolerated,
        loss_fault=ctl.loss_fault or default.loss_fault,
        loss_evidence=ctl.loss_evidence,
    )


def link_config(config: ServiceConfig, robot: tuple[str, int]) -> LinkConfig:
    """The link's settings for the robot at ``robot`` (HOST, PORT)."""
    key = bytes.fromhex(config.robot.key) if config.robot.key else None
    return LinkConfig(
        robot=robot,
        local=("0.0.0.0", config.robot.local_port),
        key=key,
        sample_period_s=config.service.period,
        watchdog_s=config.robot.watchdog,
        monitor=monitor_config(config),
    )


def build_link(config: ServiceConfig, robot: tuple[str, int]) -> RobotLink:
    """The link to the robot (or the emulator) at ``robot``: what the service is given."""
    return RobotLink(link_config(config, robot))


def warm_up(geometry: Geometry, T: float, settings: ControllerSettings) -> None:
    """Run a throwaway engine for a few ticks so the compiled kernels are loaded (numba
    compiles on first use, or loads its cache: ~0.1-2 s) before the real loop starts."""
    from hd2ctl.types import Measurement, Reference

    engine = build_engine(geometry, T, settings, "inverse_optimal", seed=0)
    ref = Reference(0.0, 0.0, 0.0, 0.1, 0.0)
    for k in range(3):
        sample = Measurement(t=k * T, x=np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.5, 0.5]), seq=k)
        engine.tick([sample], ref)
