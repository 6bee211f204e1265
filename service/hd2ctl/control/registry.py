"""The controllers, registered in one place (docs/architecture.md, "Adding a controller").

Each :class:`ControllerEntry` names a controller, the gains blocks it is tuned with and how
to build it. Everything else is driven from here: the laptop side's factory
(runtime/factory.py), the requests' and the configuration's schemas (hd2ctl/gain_models.py),
the message set's gains schema (messages/gains.py), ``GET /api/controllers`` and with it the
dashboard's gain editor.

Light to import: the gains dataclasses only. A controller's class is imported when it is
built (``build`` names it as ``module:attribute``), so the API process, which validates
gains, never loads the numerics.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Protocol, TypeVar

from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    PiSpeedGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.identification.params import EkfParams

__all__ = [
    "CONTROLLERS",
    "SHARED_BLOCKS",
    "SHARED_TITLES",
    "BuildContext",
    "ControllerEntry",
    "TunableController",
    "block_of",
    "block_title",
    "controller_names",
    "default_gains",
    "gain_blocks",
]

G = TypeVar("G")


@dataclass(frozen=True, slots=True)
class BuildContext:
    """What a controller is built from: the robot's geometry and the sample time (nothing
    else of the robot), the identified model (for the model-based ones), the voltage limit,
    and every gains block by name (the registry's, defaults filled in)."""

    geometry: Any  # hd2ctl.types.Geometry
    T: float
    model: Any  # control/inverse_optimal.py ModelSource: the identifier at the tick's state
    u_limit: float
    gains: Mapping[str, object]

    def block(self, name: str, kind: type[G]) -> G:
        return block_of(self.gains, name, kind)


class TunableController(Protocol):
    """A registered controller: hd2ctl.types.Controller, carrying its gains."""

    name: str

    def update(self, measurement: Any, reference: Any) -> Any: ...

    def reset(self, u_last: Any = None) -> None: ...

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """Take the blocks it is built with (its entry's ``blocks``) from ``gains``; each is
        already a validated gains dataclass (a TypeError names a wrong one)."""
        ...


def block_of(gains: Mapping[str, object], name: str, kind: type[G]) -> G:
    """``gains[name]``, checked to be a ``kind``."""
    value = gains[name]
    if not isinstance(value, kind):
        raise TypeError(f"gains block {name!r} must be a {kind.__name__}, got {value!r}")
    return value


@dataclass(frozen=True, slots=True)
class ControllerEntry:
    """One controller.

    name: its key (the API's ``controller``, the configuration's ``control.controller``);
    title: how the dashboard shows it; gains: its own gains block (named ``name``), a frozen
    dataclass with bounded fields (hd2ctl/bounds.py); blocks: every block it is built with,
    its own last (``kinematic``: the shared tracker's gains); builder: ``module:function``,
    a function ``(geometry, T, settings, model, u_limit) -> Controller`` (runtime/factory.py
    calls it); doc: one line for the dashboard and docs/api.md.
    """

    name: str
    title: str
    gains: type
    blocks: tuple[str, ...]
    builder: str
    doc: str = ""

    def build(self, context: BuildContext) -> TunableController:
        """The controller, built by its module's builder (imported now, not at the
        registry's import)."""
        module, _, attribute = self.builder.partition(":")
        builder: Callable[[BuildContext], TunableController] = getattr(
            importlib.import_module(module), attribute
        )
        return builder(context)


#: Blocks every controller shares: the kinematic tracker's gains and the identifier's EKF.
SHARED_BLOCKS: Final[Mapping[str, type]] = MappingProxyType(
    {"kinematic": KinematicGains, "ekf": EkfParams}
)
#: How the dashboard names the shared blocks (a controller's own block takes its title).
SHARED_TITLES: Final[Mapping[str, str]] = MappingProxyType(
    {"kinematic": "kinematic tracker", "ekf": "EKF (identifier)"}
)

CONTROLLERS: Final[Mapping[str, ControllerEntry]] = MappingProxyType(
    {
        e.name: e
        for e in (
            ControllerEntry(
                "inverse_optimal",
                "inverse optimal",
                InverseOptimalGains,
                ("kinematic", "inverse_optimal"),
                "hd2ctl.control.inverse_optimal:build",
                "inverse optimal control on the identified model (eq. 17-19)",
            ),
            ControllerEntry(
                "super_twisting",
                "super-twisting",
                SuperTwistingGains,
                ("kinematic", "super_twisting"),
                "hd2ctl.control.super_twisting:build",
                "super-twisting sliding mode on the sprocket speeds (eq. 20-21)",
            ),
            ControllerEntry(
                "super_twisting_kinematic",
                "kinematic super-twisting",
                SuperTwistingKinematicGains,
                ("super_twisting", "super_twisting_kinematic"),
                "hd2ctl.control.super_twisting_kinematic:build",
                "super-twisting at the kinematic level over the speed loop (eq. 28-29)",
            ),
            ControllerEntry(
                "pi_speed",
                "PI speed",
                PiSpeedGains,
                ("kinematic", "pi_speed"),
                "hd2ctl.control.pi_speed:build",
                "discrete PI on the sprocket speeds, back-calculation anti-windup (eq. 30-31)",
            ),
        )
    }
)


def controller_names() -> tuple[str, ...]:
    return tuple(CONTROLLERS)


def gain_blocks() -> dict[str, type]:
    """Every gains block by name: the shared ones, then each controller's own."""
    return {**SHARED_BLOCKS, **{name: e.gains for name, e in CONTROLLERS.items()}}


def block_title(name: str) -> str:
    """A gains block's title: a shared block's, or its controller's."""
    if name in SHARED_TITLES:
        return SHARED_TITLES[name]
    return CONTROLLERS[name].title


def default_gains() -> dict[str, object]:
    """Every gains block with its defaults (the gains dataclasses')."""
    return {name: cls() for name, cls in gain_blocks().items()}
