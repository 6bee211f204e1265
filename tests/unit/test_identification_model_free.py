"""Model-free identification (docs/method.md, "Identification bounds").

ONE identifier configuration -- default_structure(geometry, T), default EkfParams, seed 0 --
told only the geometry (r, R) and the sample time T, identifies three plants with very
different dynamics under a fixed open-loop voltage excitation. The bounds: the one-step
identification RMSE of every state (e = x(k) - xhat(k), Observation.error) over the last three
quarters of a 20 s run, over that state's range (max - min) in the run, within 1.5x of the
figure measured for that plant, T and state (tests/bounds.toml), and under 2% everywhere.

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

import bounds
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


def window_rmse(xs: np.ndarray, errors: np.ndarray, window: int) -> np.ndarray:
    """Per state, the RMSE of e over each window of ``window`` samples / the state's range in
    the run; row j is the window of samples j..j+window-1."""
    span = xs.max(axis=0) - xs.min(axis=0)
    sq = np.vstack([np.zeros(N_STATES), np.cumsum(np.nan_to_num(errors) ** 2, axis=0)])
    return np.asarray(np.sqrt((sq[window:] - sq[:-window]) / window) / span)


RECOVERY_WINDOW = 50  # samples per sliding window: 50 ms at 1 ms, 150 ms at 3 ms
T_CHANGE = 10.0
RECOVERED = 1.2  # back within 1.2x the steady level of every state: recovered


def recovery_figures(T: float) -> dict[str, float]:
    """The default plant turned into the heavy one at T_CHANGE (ParameterChange), identified on.

    Each state's steady level is the worst window the identifier reaches when it is settled
    on either plant: the change run's windows ending in 5 s .. T_CHANGE (default plant) and a
    run on the heavy plant alone, windows ending from 5 s on. Returned: ``peak``, the worst
    window after the change over that level (worst state), and ``recovered_after_s``, the
    time from the change to the end of the last window over RECOVERED x the level (0 when
    none is)."""
    xs, errors, ident = identification_run(
        PLANTS["default"], T, change=ParameterChange(T_CHANGE, PLANTS["heavy"])
    )
    assert ident.counters.resets == [0] * N_STATES  # followed without a guard reset
    heavy_x, heavy_e, _ = _cached_run("heavy", T)
    # the change really happened: at 15 s the speed is the heavy plant's, not the default's
    k = round(15.0 / T)
    assert abs(xs[k, 3] - heavy_x[k, 3]) < abs(xs[k, 3] - _cached_run("default", T)[0][k, 3])
    w = RECOVERY_WINDOW
    changed, heavy = window_rmse(xs, errors, w), window_rmse(heavy_x, heavy_e, w)
    t_end = (np.arange(len(changed)) + w - 1) * T
    steady = np.maximum(
        changed[(t_end >= 5.0) & (t_end < T_CHANGE)].max(axis=0), heavy[t_end >= 5.0].max(axis=0)
    )
    after = t_end >= T_CHANGE
    worst = (changed / steady).max(axis=1)
    over = np.flatnonzero(after & (worst > RECOVERED))
    return {
        "peak": float(worst[after].max()),
        "recovered_after_s": float(t_end[over[-1]] + T - T_CHANGE) if over.size else 0.0,
    }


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
    """Every state within its measured bound (tests/bounds.toml: noise-free and seeded, so a
    margin of 1.5), and all within the documented 2 % of their range."""
    xs, errors, ident = _cached_run(plant, T)
    n = len(xs)
    assert not np.isnan(errors[1:]).any()
    ratio = rmse_over_range(xs, errors, n // 4)
    tag = f"{plant}.{T * 1e3:g}ms"
    bounds.check(
        "identification_model_free",
        {f"{tag}.{name}": float(v) for name, v in zip(STATE_NAMES, ratio, strict=True)},
    )
    assert (ratio < BOUND).all(), f"{plant} at T = {T * 1e3:g} ms: {_report(ratio)}"
    assert ident.counters.trained == n - 1
    assert ident.counters.resets == [0] * N_STATES
    assert np.isfinite(ident.weights).all()


@pytest.mark.parametrize("T", SAMPLE_TIMES.values(), ids=SAMPLE_TIMES.keys())
def test_identifier_recovers_from_a_parameter_change_within_the_measured_time(T: float) -> None:
    figures = recovery_figures(T)
    bounds.check("identification_recovery", {f"{T * 1e3:g}ms.{k}": v for k, v in figures.items()})


def test_ekf_r_one_identifies_currents_far_better_than_r_1e4() -> None:
    # docs/method.md §3.1: why R = 1 rather than the prototype's 1e4 (measured there: 17-20x)
    T = 3e-3
    xs, e1, _ = _cached_run("default", T, 1.0)
    _, e4, _ = _cached_run("default", T, 1e4)
    start = len(xs) // 4
    rmse1 = np.sqrt(np.mean(e1[start:, CURRENTS] ** 2, axis=0))
    rmse4 = np.sqrt(np.mean(e4[start:, CURRENTS] ** 2, axis=0))
    ratio = rmse4 / rmse1
    bounds.check(
        "ekf_measurement_noise", {"i1.r1e4_over_r1": ratio[0], "i2.r1e4_over_r1": ratio[1]}
    )
