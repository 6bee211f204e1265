"""Inverse optimal control (control/inverse_optimal.py, eq. 18-19): the law by hand, its
limits and optimality, the block controller on a known model, and the paper's simulation
scenario on the default plant and on two quite different ones."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bounds
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains
from hd2ctl.control.inverse_optimal import (
    InverseOptimalController,
    inverse_optimal_law,
    preview,
    saturate,
)
from hd2ctl.control.kinematic import KinematicTracker
from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.metrics import identification_rmse, tracking_rmse
from hd2ctl.experiments.scenarios import paper_scenarios
from hd2ctl.identification.rhonn import IdentifiedModel
from hd2ctl.robot.plant import PlantParams
from hd2ctl.types import CURRENTS, N_STATES, SPEEDS, FloatArray, Geometry, Measurement, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)
I2 = np.eye(2)


# --- the law ---------------------------------------------------------------------------
def test_inverse_optimal_law_diagonal_case_by_hand() -> None:
    # g = 0.5 I, P = 1000 I, R = I, f - x_ref = (1, -2):
    #   g^T P g = 250 I, R + 1/2 g^T P g = 126 I, g^T P (f - x_ref) = (500, -1000)
    #   w = -1/2 (500, -1000) / 126 = (-250/126, 500/126)
    w = inverse_optimal_law(np.array([1.0, -2.0]), 0.5 * I2, np.zeros(2), 1000.0 * I2, I2)
    np.testing.assert_allclose(w, [-250.0 / 126.0, 500.0 / 126.0], rtol=1e-14)
    assert w == pytest.approx([-1.984127, 3.968254], abs=1e-6)


def test_inverse_optimal_law_depends_on_f_minus_x_ref_only() -> None:
    a = inverse_optimal_law(np.array([4.0, 1.0]), 0.5 * I2, np.array([3.0, 3.0]), 1e3 * I2, I2)
    b = inverse_optimal_law(np.array([1.0, -2.0]), 0.5 * I2, np.zeros(2), 1e3 * I2, I2)
    np.testing.assert_allclose(a, b, rtol=1e-14)


def test_inverse_optimal_law_coupled_case_by_hand() -> None:
    # g = diag(1, 2), P = [[2, 1], [1, 2]], R = I, f - x_ref = (1, 0):
    #   g^T P = [[2, 1], [2, 4]], g^T P g = [[2, 2], [2, 8]], A = I + 1/2 g^T P g = [[2, 1], [1, 5]]
    #   b = g^T P (f - x_ref) = (2, 2), A^-1 b = (1/9) [[5, -1], [-1, 2]] (2, 2) = (8/9, 2/9)
    #   w = -1/2 A^-1 b = (-4/9, -1/9)
    g = np.array([[1.0, 0.0], [0.0, 2.0]])
    P = np.array([[2.0, 1.0], [1.0, 2.0]])
    w = inverse_optimal_law(np.array([1.0, 0.0]), g, np.zeros(2), P, I2)
    np.testing.assert_allclose(w, [-4.0 / 9.0, -1.0 / 9.0], rtol=1e-14)


def test_inverse_optimal_law_large_P_is_deadbeat() -> None:
    """As P grows against R, w -> -g^-1 (f - x_ref): the block lands on x_ref in one step."""
    f, x_ref = np.array([3.0, -1.0]), np.array([1.0, 1.0])
    g = np.array([[0.5, 0.1], [0.0, 0.4]])
    misses = []
    for p in (1e2, 1e4, 1e6, 1e9):
        w = inverse_optimal_law(f, g, x_ref, p * I2, I2)
        misses.append(float(np.abs(f + g @ w - x_ref).max()))
    assert misses[-1] < 1e-7  # x(k+1) = x_ref
    assert all(b < a for a, b in itertools.pairwise(misses))  # monotone in P
    assert misses[0] > 1e-3  # and with a small P it is not deadbeat (a real trade-off)


def test_inverse_optimal_law_large_R_gives_small_effort() -> None:
    f, g = np.array([1.0, -2.0]), 0.5 * I2
    small = inverse_optimal_law(f, g, np.zeros(2), 1e3 * I2, 1e6 * I2)
    assert np.abs(small).max() < 1e-3


def _spd(a: float, b: float, c: float) -> FloatArray:
    L = np.array([[a, 0.0], [b, c]])
    return L @ L.T + 1e-3 * I2


floats = st.floats(-3.0, 3.0, allow_nan=False)
positive = st.floats(0.1, 3.0)


@given(
    e=st.tuples(floats, floats),
    g=st.tuples(floats, floats, floats, floats),
    p=st.tuples(positive, floats, positive),
    r=st.tuples(positive, floats, positive),
    scale=st.sampled_from([1.0, 1e3, 1e6]),
)
def test_inverse_optimal_law_minimises_the_one_step_cost(
    e: tuple[float, float],
    g: tuple[float, float, float, float],
    p: tuple[float, float, float],
    r: tuple[float, float, float],
    scale: float,
) -> None:
    """w* = argmin_w V(f + g w) + w^T R w, with V(x) = 1/2 (x - x_ref)^T P (x - x_ref)."""
    ev, G = np.array(e), np.array(g).reshape(2, 2)
    P, R = scale * _spd(*p), _spd(*r)
    w = inverse_optimal_law(ev, G, np.zeros(2), P, R)

    def cost(u: npt.NDArray[np.float64]) -> float:
        x1 = ev + G @ u
        return float(0.5 * x1 @ P @ x1 + u @ R @ u)

    # the closed form agrees with a general solver, to the precision the conditioning allows
    A = R + 0.5 * G.T @ P @ G
    expected = -0.5 * np.linalg.solve(A, G.T @ P @ ev)
    tol = 1e-13 * np.linalg.cond(A) * max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(w, expected, rtol=0.0, atol=tol)
    # ... and no perturbation lowers the cost
    J = cost(w)
    for d in ([1, 0], [0, 1], [1, 1], [1, -1]):
        for h in (1e-3, -1e-3):
            assert cost(w + h * np.array(d)) >= J - 1e-9 * max(1.0, abs(J))


def test_inverse_optimal_saturate_clips_and_reports() -> None:
    u, sat = saturate(np.array([30.0, -5.0]), 24.0)
    np.testing.assert_array_equal(u, [24.0, -5.0])
    assert sat
    u, sat = saturate(np.array([24.0, -24.0]), 24.0)
    assert not sat


def test_inverse_optimal_preview_moves_the_reference_robot_on() -> None:
    ref = Reference(1.0, 2.0, 0.0, 0.5, 0.0)
    ahead = preview(ref, 0.002)
    assert (ahead.x_r, ahead.y_r, ahead.theta_r) == pytest.approx((1.001, 2.0, 0.0))
    assert (ahead.v_r, ahead.omega_r) == (0.5, 0.0)


# --- the block controller on a known model ----------------------------------------------
class LinearModel:
    """A ModelSource for x(k+1) = A x + B u (f = 0): the controller's view of a known plant."""

    def __init__(self, A: FloatArray, B: FloatArray, x: FloatArray) -> None:
        self.A, self.B, self.x = A, B, x

    def model_at(self, x: npt.ArrayLike) -> IdentifiedModel:
        xv = np.asarray(x, dtype=np.float64)
        return IdentifiedModel(np.zeros(N_STATES), self.A, self.B, xv, self.A @ xv)

    def model(self) -> IdentifiedModel:
        return self.model_at(self.x)


def _known_model(x: FloatArray) -> LinearModel:
    """Pose held, v(k+1) = v + 0.05 i, i(k+1) = 0.9 i + 0.5 u."""
    A = np.eye(N_STATES)
    A[SPEEDS, CURRENTS] = 0.05 * I2
    A[CURRENTS, CURRENTS] = 0.9 * I2
    B = np.zeros((N_STATES, 2))
    B[CURRENTS, :] = 0.5 * I2
    return LinearModel(A, B, x)


def test_inverse_optimal_controller_with_large_weights_is_deadbeat_on_each_block() -> None:
    x = np.array([0.0, 0.0, 0.0, 1.0, 1.5, 0.4, -0.2])
    model = _known_model(x)
    gains = InverseOptimalGains(P_v=1e9, P_i=1e9, i_max=200.0)
    c = InverseOptimalController(GEOMETRY, 1e-3, model, gains=gains, u_limit=1e3)
    ref = Reference(0.0, 0.0, 0.0, 0.2, 0.1)
    cmd = c.update(Measurement(0.0, x), ref)
    # current block: i(k+1) = 0.9 i + 0.5 u lands on the desired currents
    i_next = 0.9 * x[CURRENTS] + 0.5 * cmd.u
    np.testing.assert_allclose(i_next, c.chi3_ref, rtol=1e-6)
    # velocity block, one tick on: v(k+2) = v(k+1) + 0.05 i(k+1) lands on chi2_ref(k+2)
    v_next = x[SPEEDS] + 0.05 * x[CURRENTS]
    np.testing.assert_allclose(v_next + 0.05 * c.chi3_ref, c.chi2_ref, rtol=1e-6)
    # and chi2_ref is the kinematic law at the predicted pose and the reference 2 T on
    tracker = KinematicTracker(GEOMETRY, KinematicGains())
    np.testing.assert_allclose(
        c.chi2_ref, tracker.sprocket_reference(x, preview(ref, 2e-3)), rtol=1e-12
    )


def test_inverse_optimal_controller_clips_currents_and_voltages() -> None:
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    model = _known_model(x)
    gains = InverseOptimalGains(P_v=1e9, P_i=1e9, i_max=5.0)
    c = InverseOptimalController(GEOMETRY, 1e-3, model, gains=gains, u_limit=6.0)
    cmd = c.update(Measurement(0.0, x), Reference(0.0, 0.0, 0.0, 0.5, 0.0))  # a big step
    np.testing.assert_allclose(c.chi3_ref, [5.0, 5.0])  # i_max
    np.testing.assert_allclose(cmd.u, [6.0, 6.0])  # u_limit: 0.5 u = 5 would need 10 V
    assert cmd.saturated


def test_inverse_optimal_controller_raises_on_a_non_finite_model() -> None:
    x = np.zeros(N_STATES)
    model = _known_model(x)
    model.A = model.A.copy()
    model.A[5, 5] = math.nan
    c = InverseOptimalController(GEOMETRY, 1e-3, model)
    with pytest.raises(FloatingPointError):
        c.update(Measurement(0.0, x), Reference(0.0, 0.0, 0.0, 0.3, 0.0))


def test_inverse_optimal_controller_is_stateless_so_reset_changes_nothing() -> None:
    x = np.array([0.0, 0.01, 0.02, 2.0, 2.5, 1.0, 1.0])
    c = InverseOptimalController(GEOMETRY, 1e-3, _known_model(x))
    ref = Reference(0.0, 0.0, 0.0, 0.3, 0.2)
    u1 = c.update(Measurement(0.0, x), ref).u
    c.reset(np.array([10.0, -10.0]))
    np.testing.assert_array_equal(c.update(Measurement(0.0, x), ref).u, u1)


# --- the paper's simulation scenario -----------------------------------------------------
HEAVY = replace(PlantParams(), m=40.0, I=2.56, I_w=0.016)
MOTOR = replace(PlantParams(), R_a=1.2, L_a=2.5e-3, k_t=1.3, k_b=1.3, d=1.6)
PLANTS = {"default": PlantParams(), "heavy": HEAVY, "motor": MOTOR}


def _simulation(plant: PlantParams) -> Scenario:
    (sc,) = [s for s in paper_scenarios(plant, seed=0) if s.name == "simulation"]
    return sc


def _check_simulation(plant_name: str) -> None:
    """Tracking per axis and identification per state within tests/bounds.toml's bounds (the
    figures measured on this scenario, noise-free and deterministic: a margin of 1.5)."""
    plant = PLANTS[plant_name]
    sc = _simulation(plant)
    assert sc.plant == plant and sc.T == 1e-3 and sc.duration == 20.0 and sc.transient == 2.0
    tr = simulate(sc)
    assert np.isfinite(tr.u).all() and np.abs(tr.u).max() <= sc.settings.u_limit
    track = tracking_rmse(tr, sc.transient)
    ident = identification_rmse(tr, sc.transient)
    bounds.check(
        "inverse_optimal_simulation",
        {
            **{f"{plant_name}.track.{axis}": track[axis] for axis in ("x", "y", "theta")},
            **{f"{plant_name}.ident.{name}": rmse for name, rmse in ident.items()},
        },
    )


@pytest.mark.slow
def test_inverse_optimal_simulation_scenario_tracks_and_identifies_within_the_measured_bounds() -> (
    None
):
    _check_simulation("default")


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["heavy", "motor"])
def test_inverse_optimal_simulation_on_a_different_plant_tracks_within_the_measured_bounds(
    plant: str,
) -> None:
    """The same TUNED settings, told only (r, R) and T, on a plant they were not tuned on."""
    _check_simulation(plant)


@settings(max_examples=25, deadline=None)
@given(
    scale=st.floats(1e-3, 1e9),
    x=st.lists(st.floats(-10.0, 10.0), min_size=N_STATES, max_size=N_STATES),
)
def test_inverse_optimal_controller_command_is_finite_and_bounded(
    scale: float, x: list[float]
) -> None:
    xv = np.array(x)
    c = InverseOptimalController(
        GEOMETRY,
        1e-3,
        _known_model(xv),
        gains=InverseOptimalGains(P_v=scale, P_i=scale),
    )
    cmd = c.update(Measurement(0.0, xv), Reference(0.0, 0.0, 0.0, 0.4, 0.3))
    assert np.isfinite(cmd.u).all() and np.abs(cmd.u).max() <= 24.0


def test_a_singular_law_gives_non_finite_voltages_instead_of_raising() -> None:
    """A = R + 1/2 g^T P g singular (here g = 0 and R = 0: det = 0): the compiled law answers
    inf or nan, as numpy's arithmetic does, for the tick's finiteness check to fault; a
    ZeroDivisionError would stop the control thread (schemathesis found one through PUT
    /api/gains once the law was compiled with numba's default error model)."""
    from hd2ctl.control import laws

    g = np.zeros((7, 12))
    zero = np.zeros((2, 2))
    w = laws.inverse_optimal_law_k(1.0, -1.0, g, 3, 0, 0.0, 0.0, np.eye(2), zero)
    assert not all(math.isfinite(c) for c in w)
