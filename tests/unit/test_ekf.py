"""Decoupled EKF (docs/method.md §3, eq. 9-12b): one step by hand, the guards, decoupling."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from hd2ctl.identification.ekf import DecoupledEkf, EkfParams, ekf_update

# A 2-weight neuron with round numbers (every intermediate is exact in binary):
#   P = [[2, 0.5], [0.5, 1]], H = [1, -2], R = 4, Q = 0.25 I, eta = 2, e = 0.5, w = [0.3, -0.4]
#   P H            = [2 - 1, 0.5 - 2]              = [1, -1.5]
#   H^T P H        = 1 * 1 + (-2) * (-1.5)          = 4
#   M  (eq. 9)     = 1 / (R + H^T P H) = 1 / 8      = 0.125
#   K  (eq. 10)    = P H M                          = [0.125, -0.1875]
#   w' (eq. 11)    = w + eta K e = w + K            = [0.425, -0.5875]
#   P' (eq. 12)    = P - M (P H)(P H)^T + Q
#                  = [[2 - 0.125 + 0.25, 0.5 + 0.1875], [0.6875, 1 - 0.28125 + 0.25]]
#                  = [[2.125, 0.6875], [0.6875, 0.96875]]
P_HAND = np.array([[2.0, 0.5], [0.5, 1.0]])
H_HAND = np.array([1.0, -2.0])
W_HAND = np.array([0.3, -0.4])
R_HAND, Q_HAND, ETA_HAND, E_HAND = 4.0, 0.25, 2.0, 0.5
W_NEXT = np.array([0.425, -0.5875])
P_NEXT = np.array([[2.125, 0.6875], [0.6875, 0.96875]])


def _ekf(n: int = 1, L: int = 2, **kw: float) -> DecoupledEkf:
    return DecoupledEkf(np.ones((n, L), dtype=bool), EkfParams(**kw), np.random.default_rng(0))


def _call_kernel(
    fn: Callable[..., None],
    W: np.ndarray,
    P: np.ndarray,
    H: np.ndarray,
    e: np.ndarray,
    q: float,
    r: float,
    eta: float,
    p_max: float = 1e4,
    w_max: float = 1e6,
    w_lo: float = -np.inf,
    w_hi: float = np.inf,
) -> np.ndarray:
    """Call an ekf_update implementation with scalar parameters broadcast to every neuron."""
    n, L = W.shape
    bad = np.zeros(n, dtype=np.bool_)
    fn(
        W,
        P,
        H,
        e,
        np.full((n, L), q),
        np.full(n, r),
        np.full(n, eta),
        np.full(n, p_max),
        np.full(n, w_max),
        np.full((n, L), w_lo),
        np.full((n, L), w_hi),
        bad,
    )
    return bad


def test_ekf_update_matches_the_step_computed_by_hand() -> None:
    ekf = _ekf(r=R_HAND, q=Q_HAND, eta=ETA_HAND)
    ekf.W[0] = W_HAND
    ekf.P[0] = P_HAND
    bad = ekf.update(H_HAND[None, :], np.array([E_HAND]))
    assert not bad.any()
    np.testing.assert_allclose(ekf.W[0], W_NEXT, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ekf.P[0], P_NEXT, rtol=0, atol=1e-15)


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "python"])
def test_ekf_kernel_matches_the_step_computed_by_hand(compiled: bool) -> None:
    fn = ekf_update if compiled else getattr(ekf_update, "py_func", ekf_update)
    W, P = W_HAND[None, :].copy(), P_HAND[None, :, :].copy()
    bad = _call_kernel(fn, W, P, H_HAND[None, :], np.array([E_HAND]), Q_HAND, R_HAND, ETA_HAND)
    assert not bad.any()
    np.testing.assert_allclose(W[0], W_NEXT, rtol=0, atol=1e-15)
    np.testing.assert_allclose(P[0], P_NEXT, rtol=0, atol=1e-15)


def test_ekf_gain_shrinks_as_measurement_noise_grows() -> None:
    # eq. 9-11: with R -> infinity the step vanishes; R enters only through M
    steps = []
    for r in (1.0, 1e2, 1e4):
        ekf = _ekf(r=r, q=0.0)
        ekf.W[0] = 0.0
        ekf.update(np.array([[1.0, 0.5]]), np.array([1.0]))
        steps.append(float(np.abs(ekf.W[0]).max()))
    assert steps[0] > steps[1] > steps[2] > 0
    # closed form for P = p0 I: dw = p0 H e / (R + p0 |H|^2)
    np.testing.assert_allclose(steps[2], 100.0 * 1.0 / (1e4 + 100.0 * 1.25), rtol=1e-12)


def test_ekf_neurons_are_decoupled_and_padding_never_moves() -> None:
    mask = np.array([[True, True, False], [True, True, True]])
    ekf = DecoupledEkf(mask, EkfParams(), np.random.default_rng(1))
    assert ekf.W[0, 2] == 0.0 and ekf.P[0, 2, 2] == 0.0 and ekf.Q[0, 2] == 0.0
    W1_before, P1_before = ekf.W[1].copy(), ekf.P[1].copy()
    H = np.array([[0.3, -0.7, 0.0], [0.0, 0.0, 0.0]])
    for _ in range(50):
        ekf.update(H, np.array([0.2, 5.0]))  # neuron 1: H = 0, so only Q moves its P
    assert ekf.W[0, 2] == 0.0 and ekf.P[0, 2, :].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_array_equal(ekf.W[1], W1_before)
    np.testing.assert_allclose(ekf.P[1], P1_before + 50 * np.eye(3) * ekf.Q[1], rtol=1e-12)


def test_ekf_keeps_p_exactly_symmetric() -> None:
    rng = np.random.default_rng(7)
    ekf = _ekf(n=3, L=5, q=0.01, r=0.5)
    A = rng.standard_normal((5, 5))
    ekf.P[0] = A @ A.T + 5 * np.eye(5) + 1e-3 * rng.standard_normal((5, 5))  # slightly asymmetric
    for _ in range(500):
        ekf.update(rng.standard_normal((3, 5)), rng.standard_normal(3))
        for i in range(3):
            assert np.array_equal(ekf.P[i], ekf.P[i].T)  # eq. 12a: exact, not approximate
    assert (np.linalg.eigvalsh(ekf.P) > 0).all()


def test_ekf_bounds_p_by_p_max() -> None:
    ekf = _ekf(n=2, L=3, p0=1.0, q=10.0, p_max=50.0)
    H = np.zeros((2, 3))
    H[1] = [1.0, 1.0, 1.0]
    for _ in range(200):  # without information (neuron 0: H = 0) P would grow by q per step
        ekf.update(H, np.zeros(2))
        assert np.diagonal(ekf.P, axis1=1, axis2=2).max() <= 50.0 * (1 + 1e-12)
    np.testing.assert_allclose(np.diag(ekf.P[0]).max(), 50.0, rtol=1e-12)  # eq. 12b reached
    assert (np.linalg.eigvalsh(ekf.P) > 0).all()
    assert ekf.resets.tolist() == [0, 0]


def test_ekf_nan_error_resets_only_that_neuron_and_counts_it() -> None:
    ekf = _ekf(n=3, L=2)
    ref = _ekf(n=3, L=2)  # same seed: same initial weights
    H = np.array([[1.0, 0.5], [0.2, -1.0], [0.7, 0.1]])
    ekf.update(H, np.array([0.1, -0.2, 0.3]))
    ref.update(H, np.array([0.1, -0.2, 0.3]))
    bad = ekf.update(H, np.array([0.1, np.nan, 0.3]))
    ref.update(H, np.array([0.1, 0.0, 0.3]))
    assert bad.tolist() == [False, True, False]
    assert ekf.resets.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(ekf.W[[0, 2]], ref.W[[0, 2]])
    np.testing.assert_array_equal(ekf.P[[0, 2]], ref.P[[0, 2]])
    assert np.isfinite(ekf.W).all() and np.abs(ekf.W[1]).max() <= 0.1  # fresh draw
    np.testing.assert_array_equal(ekf.P[1], 100.0 * np.eye(2))  # back to P0


def test_ekf_exploding_weight_resets_only_that_neuron_and_counts_it() -> None:
    ekf = _ekf(n=2, L=2, w_max=1e3)
    H = np.array([[1.0, 0.0], [1.0, 0.0]])
    bad = ekf.update(H, np.array([0.5, 1e9]))  # neuron 1 would jump to ~1e9 > w_max
    assert bad.tolist() == [False, True]
    assert ekf.resets.tolist() == [0, 1]
    assert np.abs(ekf.W).max() < 1e3
    bad = ekf.update(H, np.array([0.5, 0.5]))
    assert not bad.any() and ekf.resets.tolist() == [0, 1]


def test_ekf_non_finite_regressor_resets_that_neuron() -> None:
    ekf = _ekf(n=2, L=2)
    bad = ekf.update(np.array([[np.inf, 1.0], [1.0, 1.0]]), np.array([0.1, 0.1]))
    assert bad.tolist() == [True, False]
    assert np.isfinite(ekf.W).all() and np.isfinite(ekf.P).all()


def test_ekf_reset_restores_p0_and_keeps_counters() -> None:
    ekf = _ekf(n=2, L=2)
    ekf.update(np.ones((2, 2)), np.array([np.nan, 0.0]))
    ekf.update(np.ones((2, 2)), np.array([0.3, 0.3]))
    ekf.reset()
    np.testing.assert_array_equal(ekf.P, np.broadcast_to(100.0 * np.eye(2), (2, 2, 2)))
    assert ekf.resets.tolist() == [1, 0]


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"p0": 0.0}, "p0"),
        ({"r": -1.0}, "r"),
        ({"eta": float("nan")}, "eta"),
        ({"q": -0.1}, "q"),
        ({"p0": 10.0, "p_max": 1.0}, "p_max"),
        ({"w_max": float("inf")}, "w_max"),
    ],
)
def test_ekf_params_reject_invalid_values(kwargs: dict[str, float], word: str) -> None:
    with pytest.raises(ValueError, match=word):
        EkfParams(**kwargs)


def test_ekf_params_defaults_are_the_documented_ones() -> None:
    p = EkfParams()
    assert (p.p0, p.q, p.r, p.eta) == (100.0, 1.0, 1.0, 1.0)


def test_ekf_needs_one_params_per_neuron_when_given_a_list() -> None:
    mask = np.ones((3, 2), dtype=bool)
    with pytest.raises(ValueError, match="need 3"):
        DecoupledEkf(mask, [EkfParams()] * 2, np.random.default_rng(0))
    ekf = DecoupledEkf(
        mask, [EkfParams(r=1.0), EkfParams(r=2.0), EkfParams(r=3.0)], np.random.default_rng(0)
    )
    assert ekf.R.tolist() == [1.0, 2.0, 3.0]


def test_an_initial_covariance_equal_to_its_bound_is_accepted_and_above_it_refused() -> None:
    assert EkfParams(p0=1e4, p_max=1e4).p0 == 1e4  # "p0 <= p_max": the edge is allowed
    with pytest.raises(ValueError, match=r"^ekf\.p0: must be <= p_max = 9999, got 10000"):
        EkfParams(p0=1e4, p_max=9999.0)
