"""The controllers take their gains from the named blocks, a reset without a last command
starts clean, a gains error names its block, and the reference profiles at their edges (the
mutation campaign, docs/testing.md §5, found these unpinned)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hd2ctl.bounds import GainError
from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    PiSpeedGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.control.inverse_optimal import InverseOptimalController
from hd2ctl.control.pi_speed import PiSpeedController
from hd2ctl.control.reference import PiecewiseLinear, Steps
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.types import Geometry, Measurement, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)
T = 0.003


def _controllers() -> list[tuple[Any, str, object]]:
    return [
        (InverseOptimalController(GEOMETRY, T, None), "inverse_optimal",  # type: ignore[arg-type]
         InverseOptimalGains()),
        (SuperTwistingController(GEOMETRY, T), "super_twisting", SuperTwistingGains(k1=3.0)),
        (PiSpeedController(GEOMETRY, T), "pi_speed", PiSpeedGains(kp=3.0)),
    ]  # fmt: skip


@pytest.mark.parametrize("index", range(3))
def test_set_gains_takes_the_kinematic_block_and_the_controllers_own(index: int) -> None:
    controller, name, own = _controllers()[index]
    kinematic = KinematicGains(k_x=1.5)
    controller.set_gains({"kinematic": kinematic, name: own, "other": object()})
    assert controller.tracker.gains is kinematic and controller.gains is own
    with pytest.raises(TypeError, match=rf"gains block '{name}' must be a {type(own).__name__}"):
        controller.set_gains({"kinematic": kinematic, name: kinematic})
    with pytest.raises(TypeError, match="gains block 'kinematic' must be a KinematicGains"):
        controller.set_gains({"kinematic": own, name: own})
    with pytest.raises(KeyError):
        controller.set_gains({name: own})


@pytest.mark.parametrize("cls", [SuperTwistingController, PiSpeedController])
def test_a_reset_without_a_last_command_starts_as_a_new_controller(cls: type) -> None:
    m = Measurement(t=0.0, x=np.array([0.0, 0.0, 0.0, 1.0, 1.2, 0.3, 0.2]))
    ref = Reference(0.0, 0.0, 0.0, 0.2, 0.1)
    used = cls(GEOMETRY, T)
    used.update(m, ref)
    used.reset()
    fresh = cls(GEOMETRY, T)
    assert used.update(m, ref).u.tolist() == fresh.update(m, ref).u.tolist()
    assert np.isfinite(fresh.update(m, ref).u).all()


def test_a_kinematic_super_twisting_gain_out_of_bounds_names_its_block_and_field() -> None:
    with pytest.raises(GainError, match=r"super_twisting_kinematic\.k1_v"):
        SuperTwistingKinematicGains(k1_v=-1.0)


def test_profiles_name_what_is_unsorted() -> None:
    with pytest.raises(ValueError, match=r"^points: times must be non-decreasing"):
        PiecewiseLinear(((1.0, 0.0, 0.0), (0.5, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"^steps: times must be non-decreasing"):
        Steps(((1.0, 0.0, 0.0), (0.5, 0.0, 0.0)))


def test_a_piecewise_linear_profile_interpolates_in_time_and_holds_its_ends() -> None:
    p = PiecewiseLinear(((1.0, 5.0, 0.0), (2.0, 6.0, 1.0), (3.0, 6.0, 3.0)))
    assert p(0.0) == (5.0, 0.0) and p(1.0) == (5.0, 0.0)  # held before the first point
    assert p(1.5) == (5.5, 0.5)  # the time axis, not the speed, decides the segment
    assert p(2.5) == (6.0, 2.0)
    assert p(4.0) == (6.0, 3.0)  # held after the last point: its speed and its turn rate
