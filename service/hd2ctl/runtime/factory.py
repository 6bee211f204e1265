"""Building the laptop side (identifier, controllers, engine) from its settings.

The settings hold gains and options only; the robot enters as its geometry (r, R) and the
sample time T, nothing else. The service and the offline experiments both build through here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any, TypeVar

import numpy as np

from hd2ctl.config import ServiceConfig
from hd2ctl.control.gains import KinematicGains
from hd2ctl.control.inverse_optimal import ModelSource
from hd2ctl.control.registry import (
    CONTROLLERS,
    BuildContext,
    block_of,
    default_gains,
    gain_blocks,
)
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

G = TypeVar("G")


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Everything the laptop side is configured with (no plant parameter in here): every
    gains block of the registry by name (control/registry.py; a block not given takes its
    defaults), the voltage limit, the RHONN delay, the delay scheme and the start phase."""

    gains: Mapping[str, object] = field(default_factory=default_gains)
    u_limit: float = 24.0
    identifier_delay: int = 0
    scheme: str = DEFAULT_SCHEME.value  # how a tick meets the link's delay (engine docstring)
    start_ramp_s: float = 0.5  # the start phase: the voltage limit ramps up over this long
    start_floor_v: float = 2.0  # from this limit (docs/method.md §6.7)

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        blocks = gain_blocks()
        unknown = sorted(set(self.gains) - set(blocks))
        if unknown:
            raise ValueError(f"unknown gains blocks {', '.join(unknown)}")
        merged = {**default_gains(), **self.gains}
        for name in merged:
            block_of(merged, name, blocks[name])  # TypeError for a wrong dataclass
        object.__setattr__(self, "gains", MappingProxyType(merged))

    def __reduce__(self) -> tuple[Any, ...]:
        """Picklable (the offline runs go to worker processes): the gains as a plain dict."""
        return (
            type(self),
            (
                dict(self.gains),
                self.u_limit,
                self.identifier_delay,
                self.scheme,
                self.start_ramp_s,
                self.start_floor_v,
            ),
        )

    @classmethod
    def of(cls, **values: Any) -> ControllerSettings:
        """Settings from keywords: gains blocks by name (``kinematic=KinematicGains(...)``)
        and the options (``u_limit=12.0``)."""
        blocks = gain_blocks()
        gains = {k: v for k, v in values.items() if k in blocks}
        options = {k: v for k, v in values.items() if k not in blocks}
        return cls(gains=gains, **options)

    def with_gains(self, **blocks: object) -> ControllerSettings:
        """A copy with these blocks replaced."""
        return replace(self, gains={**self.gains, **blocks})

    def block(self, name: str, kind: type[G]) -> G:
        """One gains block, checked to be a ``kind``."""
        return block_of(self.gains, name, kind)

    @property
    def kinematic(self) -> KinematicGains:
        """The kinematic tracker's gains (shared by the controllers that use the tracker)."""
        return self.block("kinematic", KinematicGains)

    @property
    def ekf(self) -> EkfParams:
        """The identifier's training parameters (shared)."""
        return self.block("ekf", EkfParams)


def build_controllers(
    geometry: Geometry, T: float, settings: ControllerSettings, model: ModelSource
) -> dict[str, Controller]:
    """Every registered controller with the settings; only geometry and T describe the
    robot."""
    context = BuildContext(geometry, T, model, settings.u_limit, settings.gains)
    return {name: entry.build(context) for name, entry in CONTROLLERS.items()}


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
