"""Series-parallel RHONN identifier of the tracked robot (docs/method.md §2, eq. 4-8).

For each state i (n = 7 neurons), with the measured state x(k) and the input u(k):

    xhat_i(k+1) = w_i^T z_i(x(k-l)) + [G_x(x(k-l)) x(k-l) + G_u u(k)]_i          (eq. 4)

z_i holds the high-order terms (products of sigmoids, optionally times a measured state) and
is trained online by the decoupled EKF; the bracket is the FIXED part (weights wbar_i): it
couples each block to the next block's state or to the input, so the identified model keeps
the block-controllable form the controller needs. l >= 0 is the delay of the time-delay
variant (eq. 5); l = 0 is the plain series-parallel model.

The whole structure is declared once, in :func:`default_structure`. The identifier is told the
geometry (r, R), the sample time T and the sign structure of the inputs; it never reads any
other plant parameter (it cannot: this package does not import ``hd2ctl.robot``).

Shapes: n = 7 neurons, L = max terms per neuron (padded), F = max factors per term.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from hd2ctl._jit import kernel
from hd2ctl.identification.ekf import DecoupledEkf
from hd2ctl.identification.params import EkfParams
from hd2ctl.types import (
    I1,
    I2,
    N_INPUTS,
    N_STATES,
    STATE_NAMES,
    THETA,
    V1,
    V2,
    FloatArray,
    Geometry,
    X,
    Y,
)

IntArray = npt.NDArray[np.intp]
_F = 3  # factors per term at most (e.g. x_j S(x_a) S(x_b))
_ZERO, _ONE, _SIG, _LIN = 0, 1, 2, 2 + N_STATES  # layout of the factor table, see _factors()


def sigmoid(x: FloatArray | float, beta: float = 1.0) -> FloatArray:
    """S(x) = 1 / (1 + exp(-beta x))  (eq. 6), elementwise."""
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * beta * np.asarray(x))))  # overflow-free form


# The model buffer M (n, 12) of one evaluation: column 0 f = w^T z, columns 1-9 G = [G_x | G_u]
# (eq. 8), column 10 the drift f + G_x x, column 11 the state x it was evaluated at.
_M_F, _M_G, _M_GU, _M_DRIFT, _M_X = (
    0,
    1,
    1 + N_STATES,
    1 + N_STATES + N_INPUTS,
    2 + N_STATES + N_INPUTS,
)
_M_COLS = _M_X + 1
MODEL_COLUMNS = _M_COLS  # the model buffer's width (IdentifiedModel.over)


def _evaluate_py(
    xd: FloatArray,
    beta: FloatArray,
    idx: IntArray,
    W: FloatArray,
    Gtab: FloatArray,
    lrn: IntArray,
    fac: FloatArray,
    Z: FloatArray,
    M: FloatArray,
) -> None:
    """Fill Z (n, L) and the model buffer M (n, 12) at the delayed state xd (eq. 4, 6-8).

    idx (3, n, L): the factor table's indices of each term's three factors; Gtab (3, n, 9):
    G_const, G_cos, G_sin. lrn (m, 3) lists the learned couplings (neuron i, weight column
    t, G column): their weight W[i, t] is added to G[i, col] (eq. 8b); their Z column stays 0
    here (the regressor of a learned input gain is the input, filled in at predict time).
    xd may be a column of another model buffer (it is copied first).
    """
    n_x = xd.shape[0]
    fac[_ZERO] = 0.0
    fac[_ONE] = 1.0
    for j in range(n_x):
        fac[_LIN + j] = xd[j]
    for j in range(n_x):
        x_j = fac[_LIN + j]
        fac[_SIG + j] = 0.5 * (1.0 + np.tanh(0.5 * beta[j] * x_j))  # eq. 6: S(x_j)
        M[j, _M_X] = x_j
    n, L = Z.shape
    for i in range(n):
        acc = 0.0
        for t in range(L):
            z = fac[idx[0, i, t]] * fac[idx[1, i, t]] * fac[idx[2, i, t]]  # eq. 7: the term
            Z[i, t] = z
            acc += W[i, t] * z
        M[i, _M_F] = acc  # w_i^T z_i
    cth, sth = np.cos(fac[_LIN + THETA]), np.sin(fac[_LIN + THETA])
    n_g = Gtab.shape[2]
    for i in range(n):  # eq. 8: the fixed couplings, G = G_const + cos(theta) G_cos + ...
        for col in range(n_g):
            M[i, _M_G + col] = Gtab[0, i, col] + cth * Gtab[1, i, col] + sth * Gtab[2, i, col]
    for m in range(lrn.shape[0]):  # eq. 8b: the learned couplings' weights
        M[lrn[m, 0], _M_G + lrn[m, 2]] += W[lrn[m, 0], lrn[m, 1]]
    for i in range(n):  # eq. 13: the drift f + G_x x
        acc = M[i, _M_F]
        for col in range(n_x):
            acc += M[i, _M_G + col] * fac[_LIN + col]
        M[i, _M_DRIFT] = acc


_evaluate = kernel(_evaluate_py)  # compiled by assignment: mutmut mutates _evaluate_py


def _predict_py(
    evaluate: bool,
    xd: FloatArray,
    beta: FloatArray,
    idx: IntArray,
    W: FloatArray,
    Gtab: FloatArray,
    lrn: IntArray,
    fac: FloatArray,
    Z: FloatArray,
    M: FloatArray,
    u0: float,
    u1: float,
    xhat: FloatArray,
    H: FloatArray,
) -> None:
    """xhat(k+1) = drift + G_u u (eq. 4) from the model in M (evaluated at xd first when
    ``evaluate``), and the regressor H that produced it: Z, with each learned coupling's
    column set to its source (the state x_col or the input u, eq. 8b)."""
    if evaluate:
        _evaluate(xd, beta, idx, W, Gtab, lrn, fac, Z, M)
    n, L = Z.shape
    for i in range(n):
        xhat[i] = M[i, _M_DRIFT] + (M[i, _M_GU] * u0 + M[i, _M_GU + 1] * u1)
        for t in range(L):
            H[i, t] = Z[i, t]
    for m in range(lrn.shape[0]):
        col = lrn[m, 2]
        if col < N_STATES:
            H[lrn[m, 0], lrn[m, 1]] = M[col, _M_X]
        else:
            H[lrn[m, 0], lrn[m, 1]] = u0 if col == N_STATES else u1


_predict = kernel(_predict_py)  # compiled by assignment: mutmut mutates _predict_py


def _advance_py(
    x: FloatArray,
    volts: FloatArray,
    r: float,
    R: float,
    T: float,
    beta: FloatArray,
    idx: IntArray,
    W: FloatArray,
    Gtab: FloatArray,
    lrn: IntArray,
    fac: FloatArray,
    Z: FloatArray,
    M: FloatArray,
) -> None:
    """x (7,) advanced in place over one period per row of volts (n, 2) (eq. 25-27): the
    speeds and currents by the identified model (eq. 4 at x, the voltages as input), the
    pose by the geometry at the mean of each period's start and end sprocket speeds."""
    n_x = x.shape[0]
    for step in range(volts.shape[0]):
        _evaluate(x, beta, idx, W, Gtab, lrn, fac, Z, M)
        u0, u1 = volts[step, 0], volts[step, 1]
        v1_old, v2_old = x[3], x[4]
        for i in range(3, n_x):  # eq. 4: drift + G_u u, speeds and currents only
            x[i] = M[i, _M_DRIFT] + M[i, _M_GU] * u0 + M[i, _M_GU + 1] * u1
        v1, v2 = 0.5 * (v1_old + x[3]), 0.5 * (v2_old + x[4])
        v = 0.5 * r * (v1 + v2)  # eq. 25
        w = 0.5 * r * (v1 - v2) / R
        half = 0.5 * w * T  # eq. 14: the exact arc over T
        chord = v * T * (np.sin(half) / half if half != 0.0 else 1.0)
        mid = x[2] + half
        x[0] += chord * np.cos(mid)
        x[1] += chord * np.sin(mid)
        x[2] += w * T


_advance = kernel(_advance_py)  # compiled by assignment: mutmut mutates _advance_py


@dataclass(frozen=True, slots=True)
class Term:
    """One high-order term: x_linear * prod_j S(x_j) over ``sigmoids`` (eq. 7).

    A state index repeated in ``sigmoids`` raises that sigmoid to a power. ``Term()`` is the
    bias 1; ``Term(linear=j)`` is the measured state x_j itself.
    """

    sigmoids: tuple[int, ...] = ()
    linear: int | None = None

    def __post_init__(self) -> None:
        n_factors = len(self.sigmoids) + (self.linear is not None)
        if n_factors > _F:
            raise ValueError(f"a term has at most {_F} factors, got {n_factors}")
        for j in (*self.sigmoids, *(() if self.linear is None else (self.linear,))):
            if not 0 <= j < N_STATES:
                raise ValueError(f"state index {j} out of range")

    def label(self) -> str:
        parts = [f"S({STATE_NAMES[j]})" for j in self.sigmoids]
        if self.linear is not None:
            parts.insert(0, STATE_NAMES[self.linear])
        return " ".join(parts) if parts else "1"


@dataclass(frozen=True, slots=True)
class Coupling:
    """One coupling weight wbar: ``weight * [cos|sin](theta) * source[index]`` (eq. 8).

    source "state" multiplies the measured state x_index (the next block's state); source
    "input" multiplies u_index. ``trig`` multiplies by cos(theta) or sin(theta) for the
    kinematic block (the only place the geometry enters).

    ``learned`` = (lo, hi): the weight is not fixed but trained with the others, projected
    onto [lo * weight, hi * weight] after every step and started at hi * weight (eq. 8b, 11b;
    docs/method.md §2.3). None: fixed at ``weight``.
    """

    source: Literal["state", "input"]
    index: int
    weight: float
    trig: Literal["", "cos", "sin"] = ""
    learned: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.learned is not None:
            lo, hi = self.learned
            if not (0.0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(f"learned bounds must satisfy 0 < lo <= hi, got {self.learned}")
            if self.trig:
                raise ValueError("a learned coupling cannot carry a trig factor")
            if self.weight <= 0:
                raise ValueError("a learned coupling needs a positive nominal weight")

    @property
    def column(self) -> int:
        """Its column in Gbar: the state index, or 7 + the input index."""
        return self.index if self.source == "state" else N_STATES + self.index


@dataclass(frozen=True, slots=True)
class NeuronSpec:
    """Neuron i: the state it identifies, its trained terms z_i and its fixed couplings."""

    state: int
    terms: tuple[Term, ...]
    couplings: tuple[Coupling, ...] = ()


@dataclass(frozen=True, slots=True)
class RhonnStructure:
    """The identifier's structure: one neuron per state, and the sigmoid slope of each state.

    beta_j scales S(x_j) = 1 / (1 + exp(-beta_j x_j)) so that the sigmoid varies over the
    state's working range instead of saturating (which makes the terms collinear).
    """

    neurons: tuple[NeuronSpec, ...]
    beta: tuple[float, ...] = (1.0,) * N_STATES

    def __post_init__(self) -> None:
        if tuple(nr.state for nr in self.neurons) != tuple(range(N_STATES)):
            raise ValueError("the structure needs one neuron per state, in state order")
        if len(self.beta) != N_STATES or not all(b > 0 and math.isfinite(b) for b in self.beta):
            raise ValueError("beta needs one positive slope per state")

    def describe(self) -> str:
        """A human-readable table of the structure (used in docs/method.md)."""
        lines = []
        for nr in self.neurons:
            z = ", ".join(t.label() for t in nr.terms)
            fixed = " + ".join(
                f"{c.weight:.4g}{' ' + c.trig + '(theta)' if c.trig else ''} "
                f"{STATE_NAMES[c.index] if c.source == 'state' else 'u' + str(c.index + 1)}"
                + (
                    ""
                    if c.learned is None
                    else f" (learned in [{c.learned[0]:g}, {c.learned[1]:g}] of it)"
                )
                for c in nr.couplings
            )
            lines.append(f"{STATE_NAMES[nr.state]:>5}: z = [{z}]; fixed: {fixed or '-'}")
        return "\n".join(lines)


LEARNED_INPUT_GAINS: tuple[float, float] = (0.1, 1.0)
"""The interval the input weights are learned in, as fractions of their nominal values
50 T and 1000 T (docs/method.md §2.3)."""


def default_structure(
    geometry: Geometry,
    T: float,
    *,
    beta: tuple[float, ...] = (1.0,) * N_STATES,
    input_gains: tuple[float, float] | None = None,
) -> RhonnStructure:
    """The RHONN used everywhere in hd2ctl (docs/method.md §2.2, table 1).

    Pose neurons know the kinematics through the geometry (r, R) and T; the velocity neurons
    carry a fixed weight 50 T on their own motor current, the current neurons 1000 T on their
    own voltage: only the input *sign structure*, the sample time and an upper bound on the
    input gains of the robot class, no plant parameter (docs/method.md §2.3).
    """
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"sample time T must be positive, got {T}")
    r, R = geometry.r, geometry.R
    a = T * r / 2.0  # T r/2
    b = T * r / (2.0 * R)  # T r/(2R)
    w_v, w_i = 50.0 * T, 1000.0 * T  # input gains: deliberately larger than any HD2-class motor's

    def pose(j: int, couplings: tuple[Coupling, ...]) -> NeuronSpec:
        # x_j(k+1) = x_j(k) + (kinematics, known geometry) + w^T z: the trained part only
        # learns the residual of the Euler step (acceleration, slip)
        terms = (Term((j,)), Term((V1,)), Term((V2,)), Term())
        return NeuronSpec(j, terms, (Coupling("state", j, 1.0), *couplings))

    def speed(j: int, other: int, current: int) -> NeuronSpec:
        # v_j(k+1) = v_j(k) + w^T z + 50 T i_j: the speed persists (fixed weight 1) and the
        # trained terms learn its change; see docs/method.md §2.3 for why
        terms = (Term((j,)), Term((j, other)), Term((other,)), Term(), Term(linear=j))
        fixed = (Coupling("state", j, 1.0), Coupling("state", current, w_v, learned=input_gains))
        return NeuronSpec(j, terms, fixed)

    def current(j: int, speed_j: int, u: int) -> NeuronSpec:
        terms = (Term((j,)), Term((speed_j,)), Term((j, speed_j)), Term(), Term(linear=j))
        return NeuronSpec(j, terms, (Coupling("input", u, w_i, learned=input_gains),))

    return RhonnStructure(
        neurons=(
            pose(X, (Coupling("state", V1, a, "cos"), Coupling("state", V2, a, "cos"))),
            pose(Y, (Coupling("state", V1, a, "sin"), Coupling("state", V2, a, "sin"))),
            pose(THETA, (Coupling("state", V1, b), Coupling("state", V2, -b))),
            speed(V1, V2, I1),
            speed(V2, V1, I2),
            current(I1, V1, 0),
            current(I2, V2, 1),
        ),
        beta=beta,
    )


class IdentifiedModel:
    """The identified one-step model at tick k, affine in the input (eq. 13):

        xhat(k+1) = f + G_x x + G_u u

    f (7,) the trained part w_i^T z_i; G_x (7, 7) and G_u (7, 2) the fixed couplings, all
    evaluated at x = x(k - l), the (delayed) state the identifier regressed on; drift = f +
    G_x x, the part of xhat(k+1) that does not depend on u. All are views of one buffer
    (n, 12) that the kernels fill; a model the identifier keeps (:meth:`RhonnIdentifier.model`,
    :meth:`RhonnIdentifier.evaluate_into`) changes when it is evaluated again.
    """

    __slots__ = ("buffer",)

    def __init__(
        self, f: FloatArray, G_x: FloatArray, G_u: FloatArray, x: FloatArray, drift: FloatArray
    ) -> None:
        buf = np.empty((N_STATES, _M_COLS))
        buf[:, _M_F] = f
        buf[:, _M_G:_M_GU] = G_x
        buf[:, _M_GU:_M_DRIFT] = G_u
        buf[:, _M_DRIFT] = drift
        buf[:, _M_X] = x
        self.buffer = buf

    @classmethod
    def over(cls, buffer: FloatArray) -> IdentifiedModel:
        """A model whose arrays are views of ``buffer`` (n, 12), filled by the kernels."""
        model = cls.__new__(cls)
        model.buffer = buffer
        return model

    @property
    def f(self) -> FloatArray:
        return self.buffer[:, _M_F]

    @property
    def G_x(self) -> FloatArray:
        return self.buffer[:, _M_G:_M_GU]

    @property
    def G_u(self) -> FloatArray:
        return self.buffer[:, _M_GU:_M_DRIFT]

    @property
    def drift(self) -> FloatArray:
        return self.buffer[:, _M_DRIFT]

    @property
    def x(self) -> FloatArray:
        return self.buffer[:, _M_X]

    def predict(self, u: FloatArray) -> FloatArray:
        """xhat(k+1) = drift + G_u u  (eq. 4), (7,)."""
        return np.asarray(self.drift + self.G_u @ u)


class Observation(NamedTuple):
    """What :meth:`RhonnIdentifier.observe` did with one sample.

    x_used: the state the identifier continues from (the measurement, or its own prediction
    when the sample was missing or non-finite). error: e(k) = x(k) - xhat(k) (NaN when not
    trained). trained: whether the EKF step ran. reset: neurons reset by the guards.
    """

    x_used: FloatArray
    error: FloatArray
    trained: bool
    measured: bool
    reset: tuple[int, ...] = ()


@dataclass(slots=True)
class IdentifierCounters:
    steps: int = 0
    trained: int = 0
    missing: int = 0  # no sample this tick (lost telemetry): ran on the prediction
    non_finite: int = 0  # a sample with NaN/inf: counted, ran on the prediction
    untrained_after_gap: int = 0  # a measured sample whose regressor came from a prediction
    resets: list[int] = field(default_factory=lambda: [0] * N_STATES)


class RhonnIdentifier:
    """Online RHONN identifier with decoupled EKF training.

    Per tick k, in this order:
        obs = ident.observe(x_k)     # train on x(k) (eq. 9-12), None when the sample is lost
        model = ident.model()        # f, G at x(k - l): what the controller designs on
        xhat = ident.predict(u_k)    # xhat(k+1) (eq. 4), kept for the next training step

    Non-finite samples are counted and skipped (treated as missing), never trained on, and
    never propagated into the weights. Training runs only on pairs where both the regressor
    state and the target were measured.

    Every array a tick works on is allocated here once (the model buffer, the regressors,
    the prediction, the error); a tick is two compiled calls (predict: evaluate + eq. 4;
    observe: eq. 9-12) and no numpy call.
    """

    def __init__(
        self,
        structure: RhonnStructure,
        ekf: EkfParams | list[EkfParams] | None = None,
        *,
        delay: int = 0,
        seed: int = 0,
    ) -> None:
        if delay < 0:
            raise ValueError(f"delay l must be >= 0, got {delay}")
        self.structure = structure
        self._beta = np.array(structure.beta, dtype=np.float64)
        self._build_tables(structure)
        self._ekf = DecoupledEkf(
            self._mask, ekf or EkfParams(), np.random.default_rng(seed), bounds=self._bounds
        )
        self._delay = delay
        self.counters = IdentifierCounters()
        n, L = self._mask.shape
        self._Z = np.zeros((n, L))  # z(x(k - l)), eq. 7
        self._M = np.zeros((n, _M_COLS))  # the model at x(k - l)
        self._Z_at = np.zeros((n, L))  # scratch of evaluate_into / advance
        self._M_at = np.zeros((n, _M_COLS))
        self._xhat_buf = np.zeros(n)  # xhat(k+1), eq. 4
        self._H_buf = np.zeros((n, L))  # the regressor that produced it
        self._error = np.zeros(n)  # e(k), eq. 11
        self._clear_history()

    # --- structure -> index tables (done once) ---------------------------------------------
    def _build_tables(self, s: RhonnStructure) -> None:
        def n_learned(nr: NeuronSpec) -> int:
            return sum(c.learned is not None for c in nr.couplings)

        L = max(len(nr.terms) + n_learned(nr) for nr in s.neurons)
        idx = np.full((N_STATES, L, _F), _ONE, dtype=np.intp)
        idx[:, :, 0] = _ZERO  # padded terms evaluate to 0
        mask = np.zeros((N_STATES, L), dtype=bool)
        w_lo, w_hi = np.full((N_STATES, L), -np.inf), np.full((N_STATES, L), np.inf)
        g = {k: np.zeros((N_STATES, N_STATES + N_INPUTS)) for k in ("", "cos", "sin")}
        learned: list[tuple[int, int, int]] = []
        for nr in s.neurons:
            for t, term in enumerate(nr.terms):
                factors = [_SIG + j for j in term.sigmoids]
                if term.linear is not None:
                    factors.append(_LIN + term.linear)
                factors += [_ONE] * (_F - len(factors))
                idx[nr.state, t] = factors
                mask[nr.state, t] = True
            t = len(nr.terms)
            for c in nr.couplings:
                if c.learned is None:
                    g[c.trig][nr.state, c.column] += c.weight
                    continue
                # a trained weight in column t of the neuron (its Z column stays 0: the
                # regressor is filled in by predict(), eq. 8b), bounded (eq. 11b)
                mask[nr.state, t] = True
                w_lo[nr.state, t] = c.learned[0] * c.weight
                w_hi[nr.state, t] = c.learned[1] * c.weight
                learned.append((nr.state, t, c.column))
                t += 1
        self._idx = np.ascontiguousarray(np.moveaxis(idx, 2, 0))  # (3, n, L)
        self._mask = mask
        self._bounds = (w_lo, w_hi)
        self._learned = np.array(learned, dtype=np.intp).reshape(-1, 3)
        self._Gtab = np.stack([g[""], g["cos"], g["sin"]])  # (3, n, 9): eq. 8
        self._factors = np.zeros(_LIN + N_STATES)
        self._factors[_ONE] = 1.0

    @property
    def learned_gains(self) -> FloatArray:
        """The learned couplings' weights now, (m,) in the order of the structure."""
        W = self._ekf.W
        return np.array([W[i, t] for i, t, _ in self._learned])

    def _clear_history(self) -> None:
        self._history: deque[FloatArray] = deque(maxlen=self._delay + 1)  # x_used(k-l..k)
        self._measured: deque[bool] = deque(maxlen=self._delay + 1)  # was it measured?
        self._have_xhat = False  # xhat(k) predicted at k-1 is in _xhat_buf, H in _H_buf
        self._regressor_measured = False
        self._model_valid = False  # _M and _Z hold the model at x(k - l)
        self._snapshot: IdentifiedModel | None = None  # model()'s copy of it

    # --- public API -------------------------------------------------------------------------
    @property
    def delay(self) -> int:
        return self._delay

    @delay.setter
    def delay(self, l: int) -> None:  # noqa: E741 - the paper's symbol
        if l < 0:
            raise ValueError(f"delay l must be >= 0, got {l}")
        if l != self._delay:
            self._delay = l
            self._history = deque(self._history, maxlen=l + 1)
            self._measured = deque(self._measured, maxlen=l + 1)

    @property
    def weights(self) -> FloatArray:
        """Trained weights W, (7, L), padded with zeros."""
        return self._ekf.W.copy()

    @property
    def covariance(self) -> FloatArray:
        return self._ekf.P.copy()

    @property
    def ekf(self) -> DecoupledEkf:
        return self._ekf

    @property
    def prediction(self) -> FloatArray | None:
        """xhat(k+1) from the last :meth:`predict`, or None before the first."""
        return self._xhat_buf.copy() if self._have_xhat else None

    def reset(self) -> None:
        """Forget the weights (fresh random draw) and the history; counters are kept."""
        self._ekf.reset()
        self._clear_history()

    def observe(self, x: npt.ArrayLike | None) -> Observation:
        """Take the sample x(k) (or None), train on it when possible, and set the regressors."""
        c = self.counters
        c.steps += 1
        meas: FloatArray | None = None
        if x is not None:
            arr = (
                x
                if type(x) is np.ndarray and x.dtype == np.float64
                else np.asarray(x, dtype=np.float64)
            )
            if arr.shape != (N_STATES,):
                raise ValueError(f"a measurement has shape ({N_STATES},), got {arr.shape}")
            if all_finite(arr):
                meas = arr
            else:
                c.non_finite += 1
        else:
            c.missing += 1

        error = _NAN_STATE
        trained = False
        reset: tuple[int, ...] = ()
        if meas is not None and self._have_xhat:
            _innovation(meas, self._xhat_buf, self._error)  # e_i(k) = x_i(k) - xhat_i(k)
            if self._regressor_measured:
                trained = True
                c.trained += 1
                if self._ekf.train(self._H_buf, self._error):  # eq. 9-12
                    reset = tuple(int(i) for i in np.flatnonzero(self._ekf.reset_mask))
                    for i in reset:
                        c.resets[i] += 1
            else:
                c.untrained_after_gap += 1
            error = self._error.copy()

        if meas is not None:
            x_used = meas
        elif self._have_xhat:
            x_used = self._xhat_buf.copy()
        elif self._history:
            x_used = self._history[-1]
        else:
            x_used = np.zeros(N_STATES)
        self._history.append(x_used)
        self._measured.append(meas is not None)
        # the regressor is x(k - l): train on its prediction only if that state was measured
        self._regressor_measured = self._measured[0] and len(self._measured) == self._delay + 1
        self._model_valid = False
        self._snapshot = None
        return Observation(x_used, error, trained, meas is not None, reset)

    def evaluate_into(self, x: FloatArray, model: IdentifiedModel) -> IdentifiedModel:
        """``model``'s buffer filled with the identified model at x (the current weights;
        no side effects on the identifier). x may be a column of another model's buffer."""
        _evaluate(
            x, self._beta, self._idx, self._ekf.W, self._Gtab, self._learned, self._factors,
            self._Z_at, model.buffer,
        )  # fmt: skip
        return model

    def model(self) -> IdentifiedModel:
        """The identified affine model at this tick, at x(k - l) (needs :meth:`observe`): a
        copy of the identifier's own, the same object until the next :meth:`observe`."""
        if self._snapshot is None:
            self._snapshot = IdentifiedModel.over(self._evaluated().copy())
        return self._snapshot

    def _evaluated(self) -> FloatArray:
        """The model buffer at x(k - l), evaluated if it is not yet."""
        if not self._model_valid:
            if not self._history:
                raise RuntimeError("observe() must be called before model()")
            _evaluate(
                self._history[0], self._beta, self._idx, self._ekf.W, self._Gtab,
                self._learned, self._factors, self._Z, self._M,
            )  # fmt: skip
            self._model_valid = True
        return self._M

    def model_at(self, x: npt.ArrayLike) -> IdentifiedModel:
        """The identified model with the current weights at any state x, a model of its own;
        no side effects.

        Used to roll the model forward (the controller's next-block step, the predictor).
        """
        xd = np.array(x, dtype=np.float64).reshape(N_STATES)
        return self.evaluate_into(xd, IdentifiedModel.over(np.empty((N_STATES, _M_COLS))))

    def advance(
        self, x: npt.ArrayLike, volts: npt.ArrayLike, geometry: Geometry, T: float
    ) -> FloatArray:
        """x advanced over one period per row of ``volts`` (n, 2), in one compiled call: the
        speeds and currents by this model, the pose by the geometry (eq. 25-27); no side
        effects (the weights and the training state are untouched)."""
        out = np.array(x, dtype=np.float64).reshape(N_STATES)
        u = np.asarray(volts, dtype=np.float64).reshape(-1, N_INPUTS)
        _advance(
            out, u, geometry.r, geometry.R, T, self._beta, self._idx, self._ekf.W, self._Gtab,
            self._learned, self._factors, self._Z_at, self._M_at,
        )  # fmt: skip
        return out

    def predict_into(self, u0: float, u1: float) -> FloatArray:
        """xhat(k+1) for the input (u0, u1) being applied (eq. 4), kept for training: the
        identifier's own buffer (it changes at the next call). One compiled call."""
        if not (math.isfinite(u0) and math.isfinite(u1)):
            raise ValueError(f"the input u must be finite, got {[u0, u1]}")
        if not self._model_valid and not self._history:
            raise RuntimeError("observe() must be called before model()")
        _predict(
            not self._model_valid, self._history[0], self._beta, self._idx, self._ekf.W,
            self._Gtab, self._learned, self._factors, self._Z, self._M, u0, u1,
            self._xhat_buf, self._H_buf,
        )  # fmt: skip
        self._model_valid = True
        self._have_xhat = True
        return self._xhat_buf

    def predict(self, u: npt.ArrayLike) -> FloatArray:
        """xhat(k+1) for the input u(k) that is being applied (eq. 4); kept for training."""
        uu = np.asarray(u, dtype=np.float64).reshape(N_INPUTS)
        return self.predict_into(float(uu[0]), float(uu[1])).copy()

    def step(self, x: npt.ArrayLike | None, u: npt.ArrayLike) -> tuple[Observation, FloatArray]:
        """observe(x) then predict(u): one tick when the input does not depend on the model."""
        obs = self.observe(x)
        return obs, self.predict(u)


_NAN_STATE = np.full(N_STATES, np.nan)
_NAN_STATE.flags.writeable = False


def _all_finite_py(x: FloatArray) -> bool:
    """Every entry finite."""
    for j in range(x.shape[0]):  # noqa: SIM110 - numba compiles loops, not generators
        if not np.isfinite(x[j]):
            return False
    return True


all_finite = kernel(_all_finite_py)  # compiled by assignment: mutmut mutates _all_finite_py


def _innovation_py(meas: FloatArray, xhat: FloatArray, error: FloatArray) -> None:
    """error = meas - xhat: e_i(k) = x_i(k) - xhat_i(k), what eq. 11 trains on."""
    for i in range(meas.shape[0]):
        error[i] = meas[i] - xhat[i]


_innovation = kernel(_innovation_py)  # compiled by assignment: mutmut mutates _innovation_py
