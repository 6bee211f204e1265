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
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.identification.params import EkfParams

__all__ = [
    "CONTROLLERS",
    "SHARED_BLOCKS",
    "ControllerEntry",
    "controller_names",
    "gain_blocks",
]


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

    def load_builder(self) -> object:
        module, _, attribute = self.builder.partition(":")
        return getattr(importlib.import_module(module), attribute)


#: Blocks every controller shares: the kinematic tracker's gains and the identifier's EKF.
SHARED_BLOCKS: Final[Mapping[str, type]] = MappingProxyType(
    {"kinematic": KinematicGains, "ekf": EkfParams}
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
        )
    }
)


def controller_names() -> tuple[str, ...]:
    return tuple(CONTROLLERS)


def gain_blocks() -> dict[str, type]:
    """Every gains block by name: the shared ones, then each controller's own."""
    return {**SHARED_BLOCKS, **{name: e.gains for name, e in CONTROLLERS.items()}}
