"""The tracked-robot plant (docs/method.md §1, eq. 1-3) on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.robot.plant import (
    DisturbanceTorque,
    ParameterChange,
    PlantParams,
    SensorModel,
    TrackedRobotPlant,
)
from hd2ctl.types import I1, I2, THETA, V1, V2, X, Y

DEFAULT = PlantParams()
HEAVY = PlantParams(m=40.0, I=2.56, I_w=0.016)


def _run(
    plant: TrackedRobotPlant, u: tuple[float, float], seconds: float, T: float = 1e-3
) -> np.ndarray:
    for _ in range(round(seconds / T)):
        x = plant.step(u, T)
    return x


def _rhs_reference(p: PlantParams, s: np.ndarray, u: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Eq. 1-3 written out independently, with a linear solve for M chi2' (eq. 2)."""
    th, chi2, chi3 = s[THETA], s[V1 : V2 + 1], s[I1 : I2 + 1]
    lin = p.r / 2 * (chi2[0] + chi2[1])
    chi2_dot = np.linalg.solve(p.inertia_matrix, -p.d * chi2 - tau + p.k_t * chi3)
    chi3_dot = (u - p.R_a * chi3 - p.k_b * chi2) / p.L_a
    return np.array(
        [
            lin * math.cos(th),
            lin * math.sin(th),
            p.r / (2 * p.R) * (chi2[0] - chi2[1]),
            *chi2_dot,
            *chi3_dot,
        ]
    )


def test_inertia_matrix_matches_the_hand_computed_default() -> None:
    # r^2 = 0.004225, m R^2 = 1.5625, so (eq. 2)
    #   m11 = 0.004225 * (1.5625 + 1.6) / 0.25 + 0.01 = 0.06344625
    #   m12 = 0.004225 * (1.5625 - 1.6) / 0.25        = -0.00063375
    np.testing.assert_allclose(
        DEFAULT.inertia_matrix, [[0.06344625, -0.00063375], [-0.00063375, 0.06344625]], rtol=1e-12
    )
    assert DEFAULT.geometry.r == 0.065 and DEFAULT.geometry.R == 0.25


def test_plant_derivative_matches_equations_1_to_3() -> None:
    rng = np.random.default_rng(4)
    dist = DisturbanceTorque(constant=(0.3, -0.2))

    def slope(s: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        plant = TrackedRobotPlant(HEAVY, x0=s, fine_step=h, disturbance=dist)
        return np.asarray((plant.step(u, h) - s) / h)

    for _ in range(5):
        s = rng.uniform(-1, 1, 7) * [1, 1, 3, 10, 10, 5, 5]
        u = rng.uniform(-24, 24, 2)
        h = 1e-6
        derivative = 2 * slope(s, u, h / 2) - slope(s, u, h)  # Richardson: f + O(h^2)
        expected = _rhs_reference(HEAVY, s, u, np.array([0.3, -0.2]))
        np.testing.assert_allclose(derivative, expected, rtol=1e-6, atol=1e-6)


def test_straight_line_at_steady_state_speed() -> None:
    u = 12.0
    plant = TrackedRobotPlant()
    x1 = _run(plant, (u, u), 1.0)  # mechanical and electrical transients are over (tau < 20 ms)
    v = DEFAULT.steady_speed(u)
    assert v == pytest.approx(1.5 * 12.0 / (0.6 * 0.8 + 1.5 * 1.5), rel=1e-15)
    np.testing.assert_allclose(x1[[V1, V2]], [v, v], rtol=1e-10)
    np.testing.assert_allclose(x1[[I1, I2]], [DEFAULT.d * v / DEFAULT.k_t] * 2, rtol=1e-10)
    x2 = _run(plant, (u, u), 1.0)
    assert x2[X] - x1[X] == pytest.approx(DEFAULT.r * v * 1.0, rel=1e-10)  # x = r v t
    assert x2[Y] == 0.0 and x2[THETA] == 0.0
    assert plant.t == pytest.approx(2.0, abs=1e-9)


def test_pure_rotation_stays_put_and_turns_at_r_v_over_big_r() -> None:
    plant = TrackedRobotPlant(x0=[1.0, -2.0, 0.4, 0, 0, 0, 0])
    x1 = _run(plant, (10.0, -10.0), 1.0)
    v = DEFAULT.steady_speed(10.0)
    np.testing.assert_allclose(x1[[V1, V2]], [v, -v], rtol=1e-10)
    x2 = _run(plant, (10.0, -10.0), 1.0)
    assert (x2[X], x2[Y]) == (1.0, -2.0)  # v1 + v2 = 0 exactly, so the centre never moves
    assert x2[THETA] - x1[THETA] == pytest.approx(DEFAULT.r * v / DEFAULT.R * 1.0, rel=1e-10)


def test_rk4_error_falls_sixteenfold_when_the_fine_step_halves() -> None:
    def run(h: float) -> np.ndarray:
        plant = TrackedRobotPlant(x0=[0, 0, 0.3, 1, 2, 0, 0], fine_step=h)
        for _ in range(5):
            plant.step((20.0, -8.0), 0.02)
        return plant.x

    ref = run(1e-5)
    e_h = np.linalg.norm(run(1e-3) - ref)
    e_h2 = np.linalg.norm(run(5e-4) - ref)
    assert e_h > 1e-9  # truncation, well above rounding
    assert 14.0 < e_h / e_h2 < 19.0  # fourth order: 2^4 = 16


def test_step_splits_into_equal_substeps_independent_of_the_sample_time() -> None:
    a, b = TrackedRobotPlant(), TrackedRobotPlant()
    xa = _run(a, (15.0, 9.0), 0.3, T=3e-3)
    xb = _run(b, (15.0, 9.0), 0.3, T=1e-3)
    np.testing.assert_allclose(xa, xb, rtol=1e-11, atol=1e-12)
    assert a.t == pytest.approx(b.t, abs=1e-12)


def test_saturation_clips_voltages_to_u_max() -> None:
    clipped, direct, free = (
        TrackedRobotPlant(),
        TrackedRobotPlant(),
        TrackedRobotPlant(saturate=False),
    )
    for _ in range(50):
        xc = clipped.step((100.0, -30.0), 1e-3)
        xd = direct.step((24.0, -24.0), 1e-3)
        free.step((100.0, -30.0), 1e-3)
    assert clipped.u_applied.tolist() == [24.0, -24.0]
    np.testing.assert_array_equal(xc, xd)
    assert free.u_applied.tolist() == [100.0, -30.0]
    assert free.x[V1] > xc[V1]
    assert clipped.saturate([np.nan, np.inf]).tolist() == [0.0, 0.0]  # non-finite: 0 V


def test_parameter_change_takes_effect_at_its_time() -> None:
    t_c = 0.2505  # inside a 1 ms step, on a fine-step boundary
    changed = TrackedRobotPlant(parameter_change=ParameterChange(t_c, HEAVY))
    u = (14.0, 6.0)
    for _ in range(250):
        changed.step(u, 1e-3)
    assert changed.params == DEFAULT
    changed.step(u, 1e-3)
    assert changed.params == HEAVY
    # by hand: the default plant up to t_c, then a heavy plant from that state
    before = TrackedRobotPlant()
    _run(before, u, 0.25)
    before.step(u, 0.5e-3)
    after = TrackedRobotPlant(HEAVY, x0=before.x)
    after.step(u, 0.5e-3)
    np.testing.assert_allclose(changed.x, after.x, rtol=1e-13, atol=1e-14)
    xc, xa = _run(changed, u, 0.5), _run(after, u, 0.5)
    np.testing.assert_allclose(xc, xa, rtol=1e-12, atol=1e-13)
    # and it matters: the heavy robot accelerates less after a change of input
    ref = TrackedRobotPlant(x0=before.x)
    ref.step(u, 0.5e-3)
    _run(ref, u, 0.5)
    xr = _run(ref, (24.0, 24.0), 0.02)
    xc = _run(changed, (24.0, 24.0), 0.02)
    assert xc[V1] < xr[V1] - 0.1


def test_parameter_change_at_time_zero_applies_from_the_start() -> None:
    plant = TrackedRobotPlant(parameter_change=ParameterChange(0.0, HEAVY))
    x = _run(plant, (10.0, 10.0), 0.1)
    ref = _run(TrackedRobotPlant(HEAVY), (10.0, 10.0), 0.1)
    np.testing.assert_array_equal(x, ref)


def test_constant_disturbance_torque_slows_the_robot_to_its_closed_form_speed() -> None:
    tau, u = 0.5, 12.0
    plant = TrackedRobotPlant(disturbance=DisturbanceTorque(constant=(tau, tau)))
    x = _run(plant, (u, u), 1.0)
    p = DEFAULT
    # steady state: d v + tau = k_t i and u = R_a i + k_b v
    v = (p.k_t * u - p.R_a * tau) / (p.R_a * p.d + p.k_t * p.k_b)
    np.testing.assert_allclose(x[[V1, V2]], [v, v], rtol=1e-9)
    assert v < p.steady_speed(u) - 0.1


def test_disturbance_is_zero_before_its_start_and_sinusoidal_after() -> None:
    dist = DisturbanceTorque(
        constant=(0.2, 0.0), amplitude=(0.0, 0.4), frequency_hz=2.0, start_s=0.5
    )
    assert dist.at(0.499) == (0.0, 0.0)
    assert dist.at(0.5) == pytest.approx((0.2, 0.0))
    assert dist.at(0.625) == pytest.approx((0.2, 0.4))  # a quarter period after the start
    disturbed, clean = TrackedRobotPlant(disturbance=dist), TrackedRobotPlant()
    np.testing.assert_array_equal(_run(disturbed, (12, 12), 0.5), _run(clean, (12, 12), 0.5))
    xd, xc = _run(disturbed, (12, 12), 0.5), _run(clean, (12, 12), 0.5)
    assert xd[V1] < xc[V1]  # the right sprocket is loaded...
    assert xd[THETA] < 0  # ...so the robot turns towards it


def test_plant_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="fine_step"):
        TrackedRobotPlant(fine_step=0.0)
    with pytest.raises(ValueError, match="x0"):
        TrackedRobotPlant(x0=[0.0] * 6)
    with pytest.raises(ValueError, match="x0"):
        TrackedRobotPlant(x0=[0.0] * 6 + [np.nan])
    plant = TrackedRobotPlant()
    with pytest.raises(ValueError, match="dt"):
        plant.step((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="dt"):
        plant.step((0.0, 0.0), math.inf)


def test_plant_state_is_a_copy() -> None:
    plant = TrackedRobotPlant()
    x = plant.step((10.0, 10.0), 1e-3)
    x[:] = 99.0
    plant.x[:] = 99.0
    assert plant.x[X] < 1.0


def test_sensor_model_adds_noise_of_the_given_std_and_quantises() -> None:
    rng = np.random.default_rng(0)
    x = np.array([1.0, 2.0, 0.5, 3.004, -2.996, 1.013, -0.987])
    assert np.array_equal(SensorModel().measure(x, rng), x)
    q = SensorModel(quantum=(0, 0, 0, 0.01, 0.01, 0.02, 0.02)).measure(x, rng)
    np.testing.assert_allclose(q, [1.0, 2.0, 0.5, 3.0, -3.0, 1.02, -0.98], rtol=0, atol=1e-15)
    noisy = SensorModel(noise_std=(0.1,) * 7)
    samples = np.array([noisy.measure(x, rng) for _ in range(4000)])
    np.testing.assert_allclose(samples.std(axis=0), 0.1, rtol=0.05)
    np.testing.assert_allclose(samples.mean(axis=0), x, atol=0.01)
    hd2 = SensorModel.hd2_like()
    y = hd2.measure(x, rng)
    assert np.allclose(np.round(y[V1 : V2 + 1] / 0.01) * 0.01, y[V1 : V2 + 1], atol=1e-12)
    with pytest.raises(ValueError, match="noise_std"):
        SensorModel(noise_std=(0.1,) * 6)
    with pytest.raises(ValueError, match="quantum"):
        SensorModel(quantum=(-0.1,) * 7)
