"""The measured loop delay l and the prediction across it."""

from __future__ import annotations

import numpy as np
import pytest

from hd2ctl.identification.ekf import EkfParams
from hd2ctl.identification.rhonn import (
    Coupling,
    NeuronSpec,
    RhonnIdentifier,
    RhonnStructure,
    Term,
)
from hd2ctl.runtime.delay import DelayEstimator
from hd2ctl.runtime.engine import roll_forward
from hd2ctl.types import N_INPUTS, N_STATES


def test_delay_estimate_follows_a_step_after_the_hold_and_not_before() -> None:
    est = DelayEstimator(window=33, hold=33)
    for _ in range(200):
        est.update(0)
    assert est.l == 0
    changed_at = None
    for k in range(200):
        if est.update(10) == 10 and changed_at is None:
            changed_at = k
    assert est.l == 10
    # the median of 33 crosses after 17 new values, then the hold of 33: the estimate moves at
    # update index 48 (deterministic; it was bounded by 30..60 before issue 20)
    assert changed_at == 48
    assert est.changes == 1


def test_delay_estimate_does_not_flap_under_one_tick_of_jitter() -> None:
    est = DelayEstimator()
    rng = np.random.default_rng(1)
    for _ in range(100):
        est.update(7)
    for _ in range(2000):
        est.update(7 + int(rng.integers(-1, 2)))  # 6, 7 or 8
    assert est.l == 7 and est.changes == 1


def test_delay_estimate_is_bounded() -> None:
    est = DelayEstimator(max_ticks=50, hold=1, window=1)
    est.update(10_000)
    est.update(10_000)
    assert est.l == 50


def _linear_identifier(A: np.ndarray, B: np.ndarray) -> RhonnIdentifier:
    """A 'RHONN' whose neurons are linear: x_i(k+1) = sum_j A_ij x_j + sum_m B_im u_m."""
    neurons = tuple(
        NeuronSpec(
            i,
            tuple(Term(linear=j) for j in range(N_STATES)),
            tuple(Coupling("input", m, float(B[i, m])) for m in range(N_INPUTS)),
        )
        for i in range(N_STATES)
    )
    ident = RhonnIdentifier(RhonnStructure(neurons), EkfParams(q=0.0), seed=0)
    ident.ekf.W[:] = A  # trained weights set by hand: the model is exactly (A, B)
    return ident


def test_roll_forward_on_a_linear_plant_matches_the_closed_form() -> None:
    rng = np.random.default_rng(3)
    A = 0.3 * rng.standard_normal((N_STATES, N_STATES)) + 0.5 * np.eye(N_STATES)
    B = rng.standard_normal((N_STATES, N_INPUTS))
    ident = _linear_identifier(A, B)
    x0 = rng.standard_normal(N_STATES)
    us = [rng.standard_normal(N_INPUTS) for _ in range(6)]
    got = roll_forward(ident, x0, us)
    # x(h) = A^h x0 + sum_m A^(h-1-m) B u_m
    h = len(us)
    want = np.linalg.matrix_power(A, h) @ x0 + sum(
        np.linalg.matrix_power(A, h - 1 - m) @ B @ u for m, u in enumerate(us)
    )
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_roll_forward_over_no_command_is_the_sample_itself() -> None:
    ident = _linear_identifier(np.eye(N_STATES), np.zeros((N_STATES, N_INPUTS)))
    x0 = np.arange(N_STATES, dtype=float)
    np.testing.assert_array_equal(roll_forward(ident, x0, []), x0)


@pytest.mark.parametrize("h", [1, 3, 7])
def test_roll_forward_leaves_the_identifier_untouched(h: int) -> None:
    rng = np.random.default_rng(h)
    ident = _linear_identifier(np.eye(N_STATES) * 0.9, rng.standard_normal((N_STATES, 2)))
    before = ident.weights
    roll_forward(ident, rng.standard_normal(N_STATES), [np.ones(2)] * h)
    np.testing.assert_array_equal(ident.weights, before)
    assert ident.counters.steps == 0
