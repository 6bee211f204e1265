"""RHONN identifier (docs/method.md §2, eq. 4-8, 13): terms by hand, delay, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hd2ctl.identification.ekf import DecoupledEkf, EkfParams
from hd2ctl.identification.rhonn import (
    Coupling,
    NeuronSpec,
    RhonnIdentifier,
    RhonnStructure,
    Term,
    default_structure,
    sigmoid,
)
from hd2ctl.types import N_STATES, Geometry

GEOMETRY = Geometry(r=0.065, R=0.25)


def _s(x: float, beta: float = 1.0) -> float:
    """The sigmoid of eq. 6 in its textbook form, for the hand computations."""
    return 1.0 / (1.0 + math.exp(-beta * x))


def _linear_structure(*couplings: tuple[int, Coupling]) -> RhonnStructure:
    """Neuron i has the single term z_i = x_i (so H_i is the regressor state itself)."""
    extra: dict[int, list[Coupling]] = {}
    for i, c in couplings:
        extra.setdefault(i, []).append(c)
    return RhonnStructure(
        tuple(NeuronSpec(i, (Term(linear=i),), tuple(extra.get(i, ()))) for i in range(N_STATES))
    )


def _trajectory(n: int, T: float = 1e-3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth, plant-like state sequence and inputs (no plant import: this is the laptop side)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] * T
    phase = rng.uniform(0, 2 * np.pi, N_STATES)
    scale = np.array([2.0, 1.0, 0.5, 10.0, 10.0, 5.0, 5.0])
    x = scale * np.sin(2 * np.pi * 0.7 * t + phase) + 0.1 * scale
    u = 8.0 + 6.0 * np.sin(2 * np.pi * np.array([0.5, 0.35]) * t)
    return x, u


def _default_identifier(T: float = 1e-3, **kw: int) -> RhonnIdentifier:
    return RhonnIdentifier(default_structure(GEOMETRY, T), EkfParams(), **kw)


# --- eq. 6: the sigmoid ---------------------------------------------------------------------
def test_sigmoid_is_one_half_at_zero() -> None:
    assert sigmoid(0.0) == 0.5
    assert sigmoid(0.0, beta=7.0) == 0.5


def test_sigmoid_is_antisymmetric_about_one_half() -> None:
    x = np.linspace(-40.0, 40.0, 801)
    for beta in (0.3, 1.0, 4.0):
        np.testing.assert_allclose(sigmoid(-x, beta), 1.0 - sigmoid(x, beta), rtol=0, atol=1e-15)
        # the overflow-free tanh form is exact to ~1e-16 absolute (not relative far out in
        # the negative tail, where S is below 1e-16 anyway)
        np.testing.assert_allclose(sigmoid(x, beta), [_s(v, beta) for v in x], rtol=0, atol=1e-15)


def test_sigmoid_does_not_overflow_at_large_arguments() -> None:
    with np.errstate(all="raise"):
        s = sigmoid(np.array([-1e4, -1e300, 1e4, 1e300]))
    np.testing.assert_array_equal(s, [0.0, 0.0, 1.0, 1.0])


def test_identified_model_does_not_overflow_at_large_states() -> None:
    ident = RhonnIdentifier(_hand_structure())
    ident.observe(np.array([1e4, -1e4, 1e4, -1e4, 1e4, -1e4, 1e4]))
    f = ident.model().f
    assert np.isfinite(f).all()
    W = ident.weights
    assert f[0] == pytest.approx(W[0, 0] * 0.0 * 1.0)  # S(-1e4) S(1e4) = 0
    assert f[1] == pytest.approx(W[1, 0] * 0.0)  # S(-1e4)^2


# --- eq. 7-8 and 13 on a tiny structure, by hand -------------------------------------------
def _hand_structure() -> RhonnStructure:
    """Default sigmoid slope (beta = 1); sigmoid() itself is tested with other slopes."""
    return RhonnStructure(
        (
            NeuronSpec(0, (Term((1, 2)),), (Coupling("state", 3, 0.5, "cos"),)),  # S(y) S(theta)
            NeuronSpec(1, (Term((3, 3)),), (Coupling("state", 4, -0.25, "sin"),)),  # S(v1)^2
            NeuronSpec(2, (Term((4,), linear=5), Term((0, 0, 0)))),  # i1 S(v2), S(x)^3
            NeuronSpec(3, (Term(),)),  # the bias
            NeuronSpec(4, (Term(linear=6),)),  # i2 itself
            NeuronSpec(5, (Term((5,)), Term()), (Coupling("input", 0, 2.0),)),
            NeuronSpec(
                6,
                (Term((6,)),),
                (
                    Coupling("input", 1, 3.0),
                    Coupling("state", 6, 1.0),
                    Coupling("state", 6, 0.5),  # couplings on one column add up
                ),
            ),
        )
    )


def test_product_and_power_terms_evaluate_as_computed_by_hand() -> None:
    ident = RhonnIdentifier(_hand_structure())
    W = np.zeros((N_STATES, 2))
    W[:, 0] = [1.5, -2.0, 0.75, 0.3, -1.1, 0.4, 2.5]
    W[2, 1] = -0.6
    W[5, 1] = 0.9
    ident.ekf.W[:] = W
    x = np.array([0.4, -1.3, 0.8, 2.1, -0.5, 3.0, -2.2])
    ident.observe(x)
    m = ident.model()
    S = [_s(v) for v in x]
    expected_f = [
        1.5 * S[1] * S[2],  # product term
        -2.0 * S[3] ** 2,  # powered term
        0.75 * x[5] * S[4] - 0.6 * S[0] ** 3,  # state times sigmoid, and a cube
        0.3,
        -1.1 * x[6],
        0.4 * S[5] + 0.9,
        2.5 * S[6],
    ]
    np.testing.assert_allclose(m.f, expected_f, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(m.x, x)


def test_fixed_couplings_form_g_x_and_g_u_and_the_affine_prediction() -> None:
    ident = RhonnIdentifier(_hand_structure())
    x = np.array([0.4, -1.3, 0.8, 2.1, -0.5, 3.0, -2.2])
    ident.observe(x)
    m = ident.model()
    G_x = np.zeros((7, 7))
    G_x[0, 3] = 0.5 * math.cos(x[2])
    G_x[1, 4] = -0.25 * math.sin(x[2])
    G_x[6, 6] = 1.5
    G_u = np.zeros((7, 2))
    G_u[5, 0], G_u[6, 1] = 2.0, 3.0
    np.testing.assert_allclose(m.G_x, G_x, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(m.G_u, G_u)
    np.testing.assert_allclose(m.drift, m.f + G_x @ x, rtol=1e-14)
    u = np.array([1.7, -0.4])
    xhat = ident.predict(u)
    np.testing.assert_allclose(xhat, m.f + G_x @ x + G_u @ u, rtol=1e-14)  # eq. 13
    np.testing.assert_array_equal(xhat, m.predict(u))
    np.testing.assert_array_equal(ident.prediction, xhat)


def test_term_and_structure_validation() -> None:
    with pytest.raises(ValueError, match="at most 3"):
        Term((0, 1, 2), linear=3)
    with pytest.raises(ValueError, match="out of range"):
        Term((7,))
    with pytest.raises(ValueError, match="out of range"):
        Term(linear=-1)
    neurons = _hand_structure().neurons
    with pytest.raises(ValueError, match="one neuron per state"):
        RhonnStructure(neurons[:6])
    with pytest.raises(ValueError, match="one neuron per state"):
        RhonnStructure((neurons[1], neurons[0], *neurons[2:]))
    assert Term().label() == "1"
    assert Term((3, 4), linear=5).label() == "i1 S(v1) S(v2)"


def _expected_couplings(structure: RhonnStructure, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """G_x, G_u written out from the declared couplings (eq. 8)."""
    G_x, G_u = np.zeros((7, 7)), np.zeros((7, 2))
    for nr in structure.neurons:
        for c in nr.couplings:
            trig = {"": 1.0, "cos": math.cos(theta), "sin": math.sin(theta)}[c.trig]
            target = G_x if c.source == "state" else G_u
            target[nr.state, c.index] += c.weight * trig
    return G_x, G_u


def test_default_structure_couplings_are_the_declared_ones_and_scale_with_t() -> None:
    x = np.array([0.0, 0.0, 0.3, 1.0, 2.0, 3.0, 4.0])
    models = {}
    for T in (1e-3, 3e-3):
        structure = default_structure(GEOMETRY, T)
        ident = RhonnIdentifier(structure)
        ident.observe(x)
        m = models[T] = ident.model()
        G_x, G_u = _expected_couplings(structure, 0.3)
        np.testing.assert_allclose(m.G_x, G_x, rtol=1e-14, atol=1e-18)
        np.testing.assert_allclose(m.G_u, G_u, rtol=1e-14, atol=1e-18)
        # the pose block is the Euler step of the known kinematics (geometry only)
        a, b = T * GEOMETRY.r / 2, T * GEOMETRY.r / (2 * GEOMETRY.R)
        np.testing.assert_allclose(m.G_x[0, 3:5], [a * math.cos(0.3)] * 2, rtol=1e-14)
        np.testing.assert_allclose(m.G_x[1, 3:5], [a * math.sin(0.3)] * 2, rtol=1e-14)
        np.testing.assert_allclose(m.G_x[2, 3:5], [b, -b], rtol=1e-14)
        np.testing.assert_array_equal(np.diag(m.G_x)[:3], [1.0, 1.0, 1.0])
        # sign structure: u_j drives only i_j, positively; i_j drives only v_j, positively
        assert m.G_u[5, 0] > 0 and m.G_u[6, 1] > 0 and np.count_nonzero(m.G_u) == 2
        assert m.G_x[3, 5] > 0 and m.G_x[4, 6] > 0
        assert m.G_x[3, 6] == 0 and m.G_x[4, 5] == 0 and not m.G_x[5:, :5].any()
    # the input couplings scale with the sample time (they are gains per sample)
    np.testing.assert_allclose(models[3e-3].G_u, 3 * models[1e-3].G_u, rtol=1e-14)
    np.testing.assert_allclose(models[3e-3].G_x[3:5, 5:], 3 * models[1e-3].G_x[3:5, 5:], rtol=1e-14)
    with pytest.raises(ValueError, match="sample time"):
        default_structure(GEOMETRY, 0.0)
    with pytest.raises(ValueError, match="sample time"):
        default_structure(GEOMETRY, float("nan"))


METHOD_MD = Path(__file__).resolve().parents[2] / "docs" / "method.md"


def _documented_structure(T_label: str) -> str:
    """The describe() block docs/method.md §2.2 pastes for ``T_label`` ("1 ms", "3 ms")."""
    text = METHOD_MD.read_text(encoding="utf-8")
    section = text.split("### 2.2 Structure (table 1)", 1)[1]
    block = section.split(f"T = {T_label}:\n```\n", 1)[1].split("```", 1)[0]
    return block.rstrip("\n")


@pytest.mark.parametrize(("T", "label"), [(1e-3, "1 ms"), (3e-3, "3 ms")])
def test_default_structure_is_the_documented_table_1(T: float, label: str) -> None:
    """Every neuron's terms and fixed weights as docs/method.md §2.2 lists them: the v1 neuron's
    S(v1) S(v2) term, the speed neurons' 50 T on their current, the current neurons' 1000 T
    on their voltage (§2.3), not derived from the structure under test."""
    assert default_structure(GEOMETRY, T).describe() == _documented_structure(label)


@pytest.mark.parametrize("T", [1e-3, 3e-3])
def test_fixed_input_weights_are_50_T_and_1000_T(T: float) -> None:
    """docs/method.md §2.3: i_j -> v_j is 50 T, u_j -> i_j is 1000 T (a class bound, not the
    plant's gain)."""
    ident = RhonnIdentifier(default_structure(GEOMETRY, T))
    ident.observe(np.array([0.0, 0.0, 0.3, 1.0, 2.0, 3.0, 4.0]))
    m = ident.model()
    assert (m.G_x[3, 5], m.G_x[4, 6]) == (50.0 * T, 50.0 * T)
    assert (m.G_u[5, 0], m.G_u[6, 1]) == (1000.0 * T, 1000.0 * T)
    assert (m.G_x[3, 3], m.G_x[4, 4]) == (1.0, 1.0)  # the speed persists


def test_default_structure_describe_lists_every_neuron() -> None:
    lines = default_structure(GEOMETRY, 1e-3).describe().splitlines()
    assert [ln.split(":")[0].strip() for ln in lines] == ["x", "y", "theta", "v1", "v2", "i1", "i2"]
    assert "i1" in lines[3].split("fixed:")[1] and "u1" in lines[5].split("fixed:")[1]
    assert "i2" in lines[4].split("fixed:")[1] and "u2" in lines[6].split("fixed:")[1]


# --- the per-tick order and the delay (eq. 5) ----------------------------------------------
def test_model_before_observe_is_an_error() -> None:
    ident = _default_identifier()
    with pytest.raises(RuntimeError, match="observe"):
        ident.model()


def test_first_tick_has_nothing_to_train_on() -> None:
    ident = _default_identifier()
    obs = ident.observe(np.ones(N_STATES))
    assert not obs.trained and obs.measured and np.isnan(obs.error).all()
    assert ident.prediction is None
    ident.predict(np.zeros(2))
    obs = ident.observe(np.ones(N_STATES))
    assert obs.trained and np.isfinite(obs.error).all()
    assert ident.counters.trained == 1 and ident.counters.steps == 2


def test_observe_and_predict_reject_malformed_input() -> None:
    ident = _default_identifier()
    with pytest.raises(ValueError, match="shape"):
        ident.observe(np.ones(6))
    ident.observe(np.ones(N_STATES))
    with pytest.raises(ValueError, match="finite"):
        ident.predict(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="delay"):
        RhonnIdentifier(default_structure(GEOMETRY, 1e-3), delay=-1)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_delay_regresses_on_x_k_minus_l_and_trains_on_aligned_pairs(delay: int) -> None:
    structure = _linear_structure((0, Coupling("input", 0, 1.0)))
    seed = 5
    ident = RhonnIdentifier(structure, EkfParams(), delay=delay, seed=seed)
    # a replica of the identifier's EKF, fed by hand: H(k) = x(k - 1 - l), e(k) = x(k) - xhat(k)
    replica = DecoupledEkf(
        np.ones((N_STATES, 1), dtype=bool), EkfParams(), np.random.default_rng(seed)
    )
    np.testing.assert_array_equal(ident.weights, replica.W)
    xs, us = _trajectory(40)
    xhat = None
    for k, (x, u) in enumerate(zip(xs, us, strict=True)):
        obs = ident.observe(x)
        if xhat is not None and k - 1 - delay >= 0:
            replica.update(xs[k - 1 - delay][:, None], x - xhat)
            assert obs.trained
        else:
            assert not obs.trained
        np.testing.assert_allclose(ident.weights, replica.W, rtol=1e-13, atol=1e-15)
        m = ident.model()
        x_reg = xs[max(0, k - delay)]  # x(k - l); the oldest sample until l have arrived
        np.testing.assert_array_equal(m.x, x_reg)
        W = ident.weights[:, 0]
        np.testing.assert_allclose(m.f, W * x_reg, rtol=1e-14)
        xhat = ident.predict(u)
        expected = W * x_reg
        expected[0] += u[0]  # the input enters at u(k), not delayed
        np.testing.assert_allclose(xhat, expected, rtol=1e-14)
    assert ident.counters.trained == len(xs) - 1 - delay
    assert ident.delay == delay


def test_delay_can_be_changed_between_ticks() -> None:
    ident = RhonnIdentifier(_linear_structure(), delay=0)
    xs, us = _trajectory(10)
    for x, u in zip(xs[:5], us[:5], strict=True):
        ident.observe(x)
        ident.predict(u)
    ident.delay = 2  # l was 0, so only x(4) is kept: the oldest sample stands in for x(k - 2)
    regressors, trained = [], []
    for x, u in zip(xs[5:], us[5:], strict=True):
        trained.append(ident.observe(x).trained)
        regressors.append(ident.model().x)
        ident.predict(u)
    np.testing.assert_array_equal(regressors, xs[[4, 4, 5, 6, 7]])
    # tick 5 trains on the pair made before the change; tick 6 on one whose regressor was a
    # stand-in (not x(k - 1 - l)): skipped; from tick 7 on the pairs are aligned again
    assert trained == [True, False, True, True, True]
    ident.delay = 0
    ident.observe(xs[0])
    np.testing.assert_array_equal(ident.model().x, xs[0])
    with pytest.raises(ValueError, match="delay"):
        ident.delay = -1


# --- bad input: lost and non-finite samples ------------------------------------------------
def _warm_identifier(n: int = 300) -> tuple[RhonnIdentifier, np.ndarray, np.ndarray]:
    ident = _default_identifier()
    xs, us = _trajectory(n + 50)
    for x, u in zip(xs[:n], us[:n], strict=True):
        ident.observe(x)
        ident.predict(u)
    return ident, xs[n:], us[n:]


@pytest.mark.parametrize(
    ("bad", "counter"),
    [
        (np.nan, "non_finite"),
        (np.inf, "non_finite"),
        (-np.inf, "non_finite"),
        (None, "missing"),
    ],
    ids=["nan", "inf", "-inf", "missing"],
)
def test_bad_sample_is_counted_skipped_and_runs_on_the_prediction(
    bad: float | None, counter: str
) -> None:
    ident, xs, us = _warm_identifier()
    c = ident.counters
    trained0 = c.trained
    xhat = ident.prediction
    assert xhat is not None
    W0 = ident.weights
    if bad is None:
        sample = None
    else:
        sample = xs[0].copy()
        sample[5] = bad  # one bad entry spoils the whole sample
    obs = ident.observe(sample)
    assert getattr(c, counter) == 1
    assert c.non_finite + c.missing == 1
    assert not obs.trained and not obs.measured
    assert np.isnan(obs.error).all()
    np.testing.assert_array_equal(obs.x_used, xhat)  # continues on its own prediction
    np.testing.assert_array_equal(ident.weights, W0)  # not trained on
    np.testing.assert_array_equal(ident.model().x, xhat)
    ident.predict(us[0])
    # the next measured sample pairs with a prediction made from a prediction: not trained on
    obs = ident.observe(xs[1])
    assert obs.measured and not obs.trained
    assert c.untrained_after_gap == 1
    np.testing.assert_array_equal(ident.weights, W0)
    ident.predict(us[1])
    obs = ident.observe(xs[2])  # aligned again: trains
    assert obs.trained and c.trained == trained0 + 1
    assert np.isfinite(ident.weights).all()
    assert c.resets == [0] * N_STATES


def test_a_long_gap_runs_on_predictions_and_keeps_weights_finite() -> None:
    ident, _, us = _warm_identifier()
    W0 = ident.weights
    for k in range(40):
        obs = ident.observe(None if k % 2 else np.full(N_STATES, np.nan))
        assert np.isfinite(obs.x_used).all()
        ident.predict(us[k])
    assert ident.counters.missing == 20 and ident.counters.non_finite == 20
    np.testing.assert_array_equal(ident.weights, W0)
    xhat = ident.prediction
    assert xhat is not None and np.isfinite(xhat).all()


def test_missing_sample_before_any_measurement_starts_from_zero() -> None:
    ident = _default_identifier()
    obs = ident.observe(None)
    np.testing.assert_array_equal(obs.x_used, np.zeros(N_STATES))
    assert ident.counters.missing == 1


def test_delayed_regressor_from_a_prediction_is_not_trained_on() -> None:
    # with l = 2, a gap at tick g taints the pairs whose regressor x(k - 1 - l) is x(g)
    ident = RhonnIdentifier(_linear_structure(), delay=2)
    xs, us = _trajectory(30)
    trained = []
    for k, (x, u) in enumerate(zip(xs, us, strict=True)):
        obs = ident.observe(None if k == 10 else x)
        trained.append(obs.trained)
        ident.predict(u)
    untrained = [k for k, t in enumerate(trained) if not t]
    assert untrained == [0, 1, 2, 10, 13]  # start-up (l + 1 ticks), the gap, x(10) as regressor
    assert ident.counters.untrained_after_gap == 3 and ident.counters.missing == 1


def test_reset_forgets_history_and_redraws_weights() -> None:
    ident, xs, _ = _warm_identifier()
    trained = ident.counters.trained
    ident.reset()
    assert ident.prediction is None
    assert ident.counters.trained == trained
    obs = ident.observe(xs[0])
    assert not obs.trained
    np.testing.assert_array_equal(ident.covariance[0], np.diag([100.0] * 4 + [0.0]))


# --- random finite input in physical ranges ------------------------------------------------
_SCALE = np.array([50.0, 50.0, 20.0, 40.0, 40.0, 40.0, 40.0])  # m, m, rad, rad/s, rad/s, A, A


@settings(max_examples=25, deadline=None)
@given(
    states=hnp.arrays(np.float64, (200, N_STATES), elements=st.floats(-1.0, 1.0)),
    inputs=hnp.arrays(np.float64, (200, 2), elements=st.floats(-24.0, 24.0)),
    smooth=st.booleans(),
    T=st.sampled_from([1e-3, 3e-3]),
    delay=st.integers(0, 3),
)
def test_random_finite_states_never_make_weights_or_predictions_non_finite(
    states: np.ndarray, inputs: np.ndarray, smooth: bool, T: float, delay: int
) -> None:
    xs = _SCALE * (np.cumsum(states, axis=0) / 20.0 if smooth else states)
    xs = np.clip(xs, -_SCALE, _SCALE)
    ident = RhonnIdentifier(default_structure(GEOMETRY, T), delay=delay, seed=3)
    for x, u in zip(xs, inputs, strict=True):
        ident.observe(x)
        xhat = ident.predict(u)
        assert np.isfinite(xhat).all()
        assert np.isfinite(ident.weights).all()
    assert np.isfinite(ident.covariance).all()
