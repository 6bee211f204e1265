"""The paper's scenarios as we rebuild them (docs/results.md describes each).

Every scenario runs on the plant given (the default HD2-like one unless ``--plant``); the
laptop side is configured from :data:`TUNED` only, the same for every plant.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hd2ctl.control.gains import (
    InverseOptimalGains,
    KinematicGains,
    PiSpeedGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.control.reference import FigureEight, PiecewiseLinear, Sinusoid, Steps
from hd2ctl.experiments.closed_loop import ControllerSettings, Scenario
from hd2ctl.robot.plant import ParameterChange, PlantParams, SensorModel

# The grid bests of tests/bench/tune_comparison.py (docs/results.md, "Tuning"), per regime:
# each controller's own gains tuned on their own, on the tuning seeds; one kinematic set
# serves the inverse optimal and the super-twisting controllers. TUNED is the noise-free
# regime's (T = 1 ms), TUNED_REALTIME the real-time regime's. The service's defaults
# (ControllerSettings()) are TUNED but for the super-twisting gains: they keep k1 = 2, k2 = 50,
# as the grid best 1 / 12.5 wins only after its start: from rest on the simulation profile it
# is 7.8 mm / 4.1 mm / 15 mrad off over 1-10 s against 3.2 um / 3.7 um / 10 urad, and it
# settles after about 5 s (the objective is scored from 3 s; docs/results.md, "Tuning").
TUNED = ControllerSettings.of(
    kinematic=KinematicGains(k_x=5.0, k_y=40.0, k_theta=8.0),
    inverse_optimal=InverseOptimalGains(
        P_v=1e7 * np.eye(2), R_v=np.eye(2), P_i=1e6 * np.eye(2), R_i=np.eye(2)
    ),
    super_twisting=SuperTwistingGains(k1=1.0, k2=12.5),
    # a = 0.25, b = 1/16 of the grid (k1 = a (0.1, 0.5), k2 = b (0.1, 0.5))
    super_twisting_kinematic=SuperTwistingKinematicGains(
        k1_v=0.025, k2_v=0.00625, k1_w=0.125, k2_w=0.03125, k_lat=10.0
    ),
    pi_speed=PiSpeedGains(kp=16.0, ki=1280.0),
)
TUNED_REALTIME = TUNED.with_gains(
    inverse_optimal=InverseOptimalGains(
        P_v=1e6 * np.eye(2), R_v=np.eye(2), P_i=1e3 * np.eye(2), R_i=np.eye(2)
    ),
    # a = 1, b = 1/16
    super_twisting_kinematic=SuperTwistingKinematicGains(
        k1_v=0.1, k2_v=0.00625, k1_w=0.5, k2_w=0.03125, k_lat=10.0
    ),
    pi_speed=PiSpeedGains(kp=4.0, ki=320.0),
)

SIMULATION_PROFILE = Sinusoid()  # v = 0.4 + 0.1 sin(0.3 t), omega = 0.3 sin(0.5 t)
COMPARISON_PROFILE = PiecewiseLinear(
    (
        (0.0, 0.0, 0.0),
        (1.0, 0.3, 0.0),
        (5.0, 0.3, 0.4),
        (8.0, 0.4, -0.4),
        (12.0, 0.2, 0.0),
        (16.0, 0.4, 0.3),
        (20.0, 0.3, 0.0),
    ),
    name="comparison",
)
REALTIME_1_PROFILE = Steps(
    ((0.0, 0.25, 0.0), (4.0, 0.25, 0.3), (8.0, 0.35, 0.0), (12.0, 0.35, -0.3), (16.0, 0.2, 0.0)),
    name="realtime_1",
)
REALTIME_2_PROFILE = FigureEight(a=1.0, period=20.0, name="realtime_2")


def paper_scenarios(plant: PlantParams, seed: int) -> list[Scenario]:
    """simulation, comparison x2, realtime_1, realtime_2 (the paper's five runs), and the
    comparison again under the real-time impairments (ours)."""
    realtime = dict(
        T=3e-3,
        duration=20.0,
        plant=plant,
        settings=TUNED_REALTIME,
        sensor=SensorModel.hd2_like(),
        delay_up=1,
        delay_down=1,
        loss_down=0.05,
        parameter_change=ParameterChange(10.0, replace(plant, m=plant.m * 1.4, d=plant.d * 1.5)),
        seed=seed,
    )
    return [
        Scenario(
            "simulation",
            "inverse_optimal",
            T=1e-3,
            duration=20.0,
            profile=SIMULATION_PROFILE,
            plant=plant,
            settings=TUNED,
            seed=seed,
            description="T = 1 ms, noise-free, the prototype's sinusoidal references",
        ),
        *(
            Scenario(
                f"comparison_{name}",
                name,
                T=1e-3,
                duration=20.0,
                profile=COMPARISON_PROFILE,
                plant=plant,
                settings=TUNED,
                seed=seed,
                description="T = 1 ms, noise-free, piecewise-linear references, "
                f"{name.replace('_', ' ')}",
            )
            for name in ("inverse_optimal", "super_twisting")
        ),
        Scenario(
            "realtime_1",
            "inverse_optimal",
            profile=REALTIME_1_PROFILE,
            description="T = 3 ms, HD2 sensor noise and quantisation, 24 V saturation, "
            "2-tick (6 ms) delay, 5% random loss, +40% mass and +50% friction at 10 s; "
            "step references",
            **realtime,  # type: ignore[arg-type]
        ),
        Scenario(
            "realtime_2",
            "inverse_optimal",
            profile=REALTIME_2_PROFILE,
            description="as realtime_1 with figure-eight references",
            **realtime,  # type: ignore[arg-type]
        ),
        *(
            Scenario(
                f"comparison_realtime_{name}",
                name,
                profile=COMPARISON_PROFILE,
                description="the comparison's references under realtime_1's impairments, "
                f"{name.replace('_', ' ')}",
                **realtime,  # type: ignore[arg-type]
            )
            for name in ("inverse_optimal", "super_twisting")
        ),
    ]
