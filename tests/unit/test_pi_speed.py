"""The discrete PI speed controller (control/pi_speed.py, docs/method.md §5.6, eq. 30-31):
the law, its back-calculation anti-windup, the bumpless switch-in, its gains' validation,
its registration (the registry is the only place it is named), and a closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.config import ServiceConfig
from hd2ctl.control.gains import GainError, KinematicGains, PiSpeedGains
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.control.pi_speed import PiSpeedController
from hd2ctl.control.registry import CONTROLLERS, gain_blocks
from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.scenarios import SIMULATION_PROFILE, TUNED
from hd2ctl.gain_models import FULL, PATCH
from hd2ctl.messages.registry import controllers
from hd2ctl.runtime.factory import build_engine
from hd2ctl.types import Geometry, Measurement, Reference

GEOMETRY = Geometry(0.065, 0.25)
T = 1e-3


def _meas(speeds: tuple[float, float]) -> Measurement:
    return Measurement(0.0, np.array([0.0, 0.0, 0.0, *speeds, 0.0, 0.0]))


REF = Reference(0.1, 0.0, 0.0, 0.3, 0.0)  # ahead of the robot, moving straight


def test_the_command_is_kp_e_plus_the_integral_and_the_integral_steps_by_t_ki_e() -> None:
    g = PiSpeedGains(kp=2.0, ki=30.0, k_aw=50.0)
    c = PiSpeedController(GEOMETRY, T, kinematic=KinematicGains(), gains=g, u_limit=24.0)
    m = _meas((1.0, 0.5))
    chi2_ref = KinematicTracker(GEOMETRY, KinematicGains()).sprocket_reference(m.x, REF)
    e = chi2_ref - m.x[3:5]
    u0 = c.update(m, REF).u  # xi(0) = 0: u = kp e (eq. 30)
    np.testing.assert_allclose(u0, g.kp * e, rtol=1e-12)
    np.testing.assert_allclose(c.xi, T * g.ki * e, rtol=1e-12)  # eq. 31, not clipped
    u1 = c.update(m, REF).u  # the same error: u grows by the integral's step
    np.testing.assert_allclose(u1, g.kp * e + T * g.ki * e, rtol=1e-12)


def test_back_calculation_keeps_the_integral_from_winding_up_while_saturated() -> None:
    """A speed error of 8 rad/s that kp alone turns into more than the 6 V limit, held for
    2 s: with k_aw the integral settles at eq. 31's fixed point, xi = u_limit - kp e +
    ki e / k_aw, and once the error is gone the command is that, off the limit; without
    (k_aw = 0) the integral runs to its clamp and the command stays at the limit."""
    chi2_ref = KinematicTracker(GEOMETRY, KinematicGains()).sprocket_reference(
        _meas((0.0, 0.0)).x, REF
    )
    kp, ki, k_aw, limit, e = 1.0, 20.0, 50.0, 6.0, 8.0

    def run(aw: float) -> tuple[np.ndarray, np.ndarray]:
        c = PiSpeedController(GEOMETRY, T, gains=PiSpeedGains(kp=kp, ki=ki, k_aw=aw), u_limit=limit)
        behind = _meas(tuple(chi2_ref - e))
        for _ in range(2000):
            assert c.update(behind, REF).saturated
        xi = c.xi.copy()
        return xi, c.update(_meas(tuple(chi2_ref)), REF).u  # no error any more

    xi_aw, u_aw = run(k_aw)
    xi_free, u_free = run(0.0)
    np.testing.assert_allclose(xi_aw, limit - kp * e + ki * e / k_aw, rtol=1e-6)  # 1.2 V
    np.testing.assert_allclose(xi_free, [limit, limit])  # wound up to the clamp
    np.testing.assert_allclose(u_aw, xi_aw, rtol=1e-6)
    np.testing.assert_allclose(u_free, [limit, limit])


def test_a_switch_in_starts_from_the_last_command() -> None:
    c = PiSpeedController(GEOMETRY, T, gains=PiSpeedGains(kp=3.0, ki=100.0))
    chi2_ref = KinematicTracker(GEOMETRY, KinematicGains()).sprocket_reference(
        _meas((0.0, 0.0)).x, REF
    )
    c.reset(np.array([4.5, -2.0]))  # the clamp does not bind: |u_last - kp e| < u_limit
    u = c.update(_meas(tuple(chi2_ref - [1.0, -0.5])), REF).u
    np.testing.assert_allclose(u, [4.5, -2.0], atol=1e-12)
    c.reset()
    np.testing.assert_allclose(c.xi, [0.0, 0.0])


@pytest.mark.parametrize(
    ("name", "value"),
    [("kp", 0.0), ("kp", 1001.0), ("ki", -1.0), ("ki", math.nan), ("k_aw", -0.1), ("k_aw", 2e4)],
)
def test_pi_gains_out_of_bounds_are_refused_naming_the_field(name: str, value: float) -> None:
    with pytest.raises(GainError) as info:
        PiSpeedGains(**{name: value})
    assert info.value.field == f"pi_speed.{name}"


def test_registering_it_is_what_makes_it_a_controller_of_the_service_api_and_config() -> None:
    entry = CONTROLLERS["pi_speed"]
    assert entry.blocks == ("kinematic", "pi_speed") and gain_blocks()["pi_speed"] is PiSpeedGains
    engine = build_engine(GEOMETRY, T, TUNED, "pi_speed", seed=0)
    assert isinstance(engine.controllers["pi_speed"], PiSpeedController)
    assert set(FULL["pi_speed"].model_fields) == {"kp", "ki", "k_aw"}
    assert set(PATCH["pi_speed"].model_fields) == {"kp", "ki", "k_aw"}
    cfg = ServiceConfig.model_validate(
        {"control": {"controller": "pi_speed"}, "gains": {"pi_speed": {"kp": 3.0, "ki": 90.0}}}
    )
    assert cfg.gains.block("pi_speed").to_gains() == PiSpeedGains(kp=3.0, ki=90.0)
    info = controllers()
    assert "pi_speed" in [c.name for c in info.controllers]
    (block,) = [b for b in info.blocks if b.name == "pi_speed"]
    assert [(f.name, f.unit) for f in block.fields] == [
        ("kp", "V/(rad/s)"),
        ("ki", "V/rad"),
        ("k_aw", "1/s"),
    ]


def test_pi_speed_tracks_the_simulation_scenario_within_the_measured_bounds() -> None:
    tr = simulate(Scenario("short_pi", "pi_speed", T, 3.0, SIMULATION_PROFILE, settings=TUNED))
    assert np.isfinite(tr.u).all() and np.abs(tr.u).max() <= TUNED.u_limit
    track = tracking_rmse(tr, 2.0)
    print({k: f"{v:.3g}" for k, v in track.items()})
    # measured with TUNED's pi_speed (kp 16, ki 1280): x 2.81 um, y 5.07 um, theta 6.12 urad;
    # bounds at 3x (deterministic: the run is the same on every machine)
    assert track["x"] < 8.5e-6 and track["y"] < 1.5e-5 and track["theta"] < 1.9e-5, track
