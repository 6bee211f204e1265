"""The controller registry (control/registry.py): the names, the gains blocks and their
titles, the defaults, the block check and the lazy builders."""

from __future__ import annotations

import pytest

from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    PiSpeedGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.control.registry import (
    CONTROLLERS,
    SHARED_BLOCKS,
    BuildContext,
    block_of,
    block_title,
    controller_names,
    default_gains,
    gain_blocks,
)
from hd2ctl.identification.params import EkfParams
from hd2ctl.types import Geometry

NAMES = ("inverse_optimal", "super_twisting", "super_twisting_kinematic", "pi_speed")


def test_the_controllers_are_named_in_registration_order() -> None:
    assert controller_names() == NAMES
    assert tuple(CONTROLLERS) == NAMES


def test_the_gain_blocks_are_the_shared_ones_then_each_controllers_own() -> None:
    assert gain_blocks() == {
        "kinematic": KinematicGains,
        "ekf": EkfParams,
        "inverse_optimal": InverseOptimalGains,
        "super_twisting": SuperTwistingGains,
        "super_twisting_kinematic": SuperTwistingKinematicGains,
        "pi_speed": PiSpeedGains,
    }
    assert list(gain_blocks()) == ["kinematic", "ekf", *NAMES]
    assert dict(SHARED_BLOCKS) == {"kinematic": KinematicGains, "ekf": EkfParams}


def test_a_blocks_title_is_the_shared_ones_or_its_controllers() -> None:
    assert block_title("kinematic") == "kinematic tracker"
    assert block_title("ekf") == "EKF (identifier)"
    assert [block_title(n) for n in NAMES] == [
        "inverse optimal",
        "super-twisting",
        "kinematic super-twisting",
        "PI speed",
    ]
    with pytest.raises(KeyError):
        block_title("pid")


def test_the_default_gains_are_every_block_at_its_defaults() -> None:
    d = default_gains()
    assert list(d) == list(gain_blocks())
    assert d["kinematic"] == KinematicGains() and d["ekf"] == EkfParams()
    assert d["super_twisting"] == SuperTwistingGains()
    assert d["pi_speed"] == PiSpeedGains()
    assert d["super_twisting_kinematic"] == SuperTwistingKinematicGains()
    assert isinstance(d["inverse_optimal"], InverseOptimalGains)


def test_block_of_returns_the_block_or_names_the_wrong_one() -> None:
    gains = {"kinematic": KinematicGains(), "pi_speed": SuperTwistingGains()}
    assert block_of(gains, "kinematic", KinematicGains) is gains["kinematic"]
    with pytest.raises(TypeError) as info:
        block_of(gains, "pi_speed", PiSpeedGains)
    assert str(info.value) == (
        f"gains block 'pi_speed' must be a PiSpeedGains, got {SuperTwistingGains()!r}"
    )
    ctx = BuildContext(Geometry(0.065, 0.25), 1e-3, None, 24.0, gains)
    assert ctx.block("kinematic", KinematicGains) is gains["kinematic"]
    with pytest.raises(TypeError, match="'pi_speed' must be a PiSpeedGains"):
        ctx.block("pi_speed", PiSpeedGains)


@pytest.mark.parametrize("name", NAMES)
def test_each_entry_builds_its_controller_from_its_module(name: str) -> None:
    entry = CONTROLLERS[name]
    assert entry.builder == f"hd2ctl.control.{name}:build"
    assert entry.blocks[-1] == name and entry.gains is gain_blocks()[name]
    ctx = BuildContext(Geometry(0.065, 0.25), 1e-3, None, 12.0, default_gains())
    controller = entry.build(ctx)
    assert controller.name == name
    assert type(controller).__module__ == f"hd2ctl.control.{name}"
