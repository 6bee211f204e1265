"""Model-free identification (docs/method.md, "Identification bounds").

ONE identifier configuration -- default_structure(geometry, T), default EkfParams, seed 0 --
told only the geometry (r, R) and the sample time T, identifies three plants with very
different dynamics under a fixed open-loop voltage excitation. The bound: the one-step
identification RMSE of every state (e = x(k) - xhat(k), Observation.error) over the last three
quarters of a 20 s run is under 2% of that state's range (max - min) in the run.

This file imports the plant: it plays the far side of the link (the robot), and hands the
identifier nothing but the measured state, the applied voltages and the geometry.
tests/bench/bench_core.py --accuracy reuses :func:`identification_run` for the figures quoted
in docs/method.md.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from hd2ctl.identification.ekf import EkfParams
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.robot.plant import ParameterChange, PlantParams, SensorModel, TrackedRobotPlant
from hd2ctl.types import CURRENTS, N_STATES, STATE_NAMES

PLANTS = {
    "default": PlantParams(),
    "heavy": PlantParams(m=40.0, I=2.56, I_w=0.016),  # 60% heavier
    "motor": PlantParams(
        R_a=1.2, L_a=2.5e-3, k_t=1.1, k_b=1.1, d=2.4
    ),  # another motor, 3x friction
}
SAMPLE_TIMES = {"1ms": 1e-3, "3ms": 3e-3}
DURATION_S = 20.0
BOUND = 0.02  # of each state's range
SEED = 0


def excitation(t: float) -> tuple[float, float]:
    """The fixed open-loop voltages, V: a multisine on each motor, never saturating."""
    return (
        8.0 + 6.0 * math.sin(2 * math.pi * 0.5 * t) + 3.0 * math.sin(2 * math.pi * 1.7 * t),
        8.0 + 6.0 * math.sin(2 * math.pi * 0.35 * t + 1.0) + 3.0 * math.sin(2 * math.pi * 2.3 * t),
    )


def identification_run(
    params: PlantParams,
    T: float,
    *,
    seconds: float = DURATION_S,
    ekf: EkfParams | None = None,
    sensor: SensorModel | None = None,
    change: ParameterChange | None = None,
    seed: int = SEED,
) -> tuple[np.ndarray, np.ndarray, RhonnIdentifier]:
    """Drive the plant with :func:`excitation`; return the true states x(k), the errors e(k)."""
    plant = TrackedRobotPlant(params, parameter_change=change)
    # the identifier's whole knowledge of the robot: geometry, T, the default structure
    ident = RhonnIdentifier(default_structure(params.geometry, T), ekf or EkfParams(), seed=seed)
    rng = np.random.default_rng(seed + 1)
    n = round(seconds / T)
    xs = np.empty((n, N_STATES))
    errors = np.empty((n, N_STATES))
    x = plant.x
    for k in range(n):
        y = x if sensor is None else sensor.measure(x, rng)
        obs = ident.observe(y)
        u = excitation(k * T)
        ident.predict(u)
        xs[k], errors[k] = x, obs.error
        x = plant.step(u, T)
    return xs, errors, ident


def rmse_over_range(xs: np.ndarray, errors: np.ndarray, start: int) -> np.ndarray:
    """Per state: RMSE of e over samples start.. divided by the state's range in the run."""
    span = xs.max(axis=0) - xs.min(axis=0)
    return np.asarray(np.sqrt(np.mean(errors[start:] ** 2, axis=0)) / span)


def sliding_window_ratio(
    xs: np.ndarray, errors: np.ndarray, T: float, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """RMSE over each window of ``window`` samples / (BOUND x the state's range), worst state.

    The range is the one of the bound (the state's range in the run). Returns the time of
    each window's last sample and the ratio (under 1: under the bound).
    """
    span = xs.max(axis=0) - xs.min(axis=0)
    sq = np.vstack([np.zeros(N_STATES), np.cumsum(np.nan_to_num(errors) ** 2, axis=0)])
    window_rmse = np.sqrt((sq[window:] - sq[:-window]) / window)  # row j: samples j..j+w-1
    t_end = (np.arange(len(window_rmse)) + window - 1) * T
    return t_end, (window_rmse / (BOUND * span)).max(axis=1)


RECOVERY_WINDOW = 200  # samples per sliding window: 0.2 s at 1 ms, 0.6 s at 3 ms
T_CHANGE = 10.0


@cache
def _cached_run(
    plant: str, T: float, r: float = 1.0
) -> tuple[np.ndarray, np.ndarray, RhonnIdentifier]:
    return identification_run(PLANTS[plant], T, ekf=EkfParams(r=r))


def _report(ratio: np.ndarray) -> str:
    return ", ".join(f"{name} {100 * v:.3f}%" for name, v in zip(STATE_NAMES, ratio, strict=True))


@pytest.mark.parametrize("T", SAMPLE_TIMES.values(), ids=SAMPLE_TIMES.keys())
@pytest.mark.parametrize("plant", PLANTS)
def test_one_configuration_identifies_every_plant_within_the_bound(plant: str, T: float) -> None:
    xs, errors, ident = _cached_run(plant, T)
    n = len(xs)
    assert not np.isnan(errors[1:]).any()
    ratio = rmse_over_range(xs, errors, n // 4)
    assert (ratio < BOUND).all(), f"{plant} at T = {T * 1e3:g} ms: {_report(ratio)}"
    assert ident.counters.trained == n - 1
    assert ident.counters.resets == [0] * N_STATES
    assert np.isfinite(ident.weights).all()


@pytest.mark.parametrize("T", SAMPLE_TIMES.values(), ids=SAMPLE_TIMES.keys())
def test_identifier_recovers_within_one_second_after_a_parameter_change(T: float) -> None:
    xs, errors, ident = identification_run(
        PLANTS["default"], T, change=ParameterChange(T_CHANGE, PLANTS["heavy"])
    )
    t_end, ratio = sliding_window_ratio(xs, errors, T, RECOVERY_WINDOW)
    over = ratio >= 1.0
    pre = (t_end >= 5.0) & (t_end < T_CHANGE)
    assert not over[pre].any(), "not identified before the change"
    late = np.flatnonzero(over & (t_end >= T_CHANGE))
    recovered_at = t_end[late[-1]] + T if late.size else T_CHANGE
    assert recovered_at <= T_CHANGE + 1.0, f"back under the bound only at {recovered_at:.3f} s"
    # the change really happened, and the identifier followed it without a guard reset
    assert ident.counters.resets == [0] * N_STATES
    heavy_x, _, _ = _cached_run("heavy", T)
    k = round(15.0 / T)
    assert abs(xs[k, 3] - heavy_x[k, 3]) < abs(xs[k, 3] - _cached_run("default", T)[0][k, 3])


def test_ekf_r_one_identifies_currents_far_better_than_r_1e4() -> None:
    # docs/method.md §3.1: why R = 1 rather than the prototype's 1e4 (measured there: 17-20x)
    T = 3e-3
    xs, e1, _ = _cached_run("default", T, 1.0)
    _, e4, _ = _cached_run("default", T, 1e4)
    start = len(xs) // 4
    rmse1 = np.sqrt(np.mean(e1[start:, CURRENTS] ** 2, axis=0))
    rmse4 = np.sqrt(np.mean(e4[start:, CURRENTS] ** 2, axis=0))
    assert (rmse4 > 5.0 * rmse1).all(), (rmse1, rmse4)
