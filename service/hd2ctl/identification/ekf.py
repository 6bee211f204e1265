"""Decoupled extended Kalman filter training of the RHONN weights (docs/method.md §3, eq. 9-12).

Each neuron i has its own weight vector w_i, covariance P_i, and scalars R_i, eta_i; Q_i is
diagonal. The output of a neuron is scalar, so the innovation covariance is a scalar and
M_i is a division, not a matrix inverse.

Shapes (n neurons, L weights each, padded to a common L):
    W (n, L), P (n, L, L), H (n, L), e (n,), Q (n, L), R (n,), eta (n,), mask (n, L)

Padded entries have H = 0, Q = 0 and P0 = 0, so they never move.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hd2ctl._jit import kernel
from hd2ctl.identification.params import EkfParams
from hd2ctl.types import FloatArray

__all__ = ["DecoupledEkf", "EkfParams", "ekf_update"]

BoolArray = npt.NDArray[np.bool_]


def ekf_update_py(
    W: FloatArray,
    P: FloatArray,
    H: FloatArray,
    e: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    eta: FloatArray,
    p_max: FloatArray,
    w_max: FloatArray,
    w_lo: FloatArray,
    w_hi: FloatArray,
    bad: BoolArray,
) -> None:
    """One decoupled EKF step of every neuron, in place on W and P, with the guards.

    Each weight is then projected onto [w_lo, w_hi] (eq. 11b; -inf, inf for the free ones).
    bad[i] is set when neuron i must be reset (non-finite, |w| > w_max, or P lost its
    positive diagonal); its W, P are then left for the caller to re-initialise.
    """
    n, L = W.shape
    PH = np.empty(L)
    for i in range(n):
        for a in range(L):  # PH = P_i H_i
            acc = 0.0
            for b in range(L):
                acc += P[i, a, b] * H[i, b]
            PH[a] = acc
        hph = 0.0
        for a in range(L):
            hph += H[i, a] * PH[a]
        M = 1.0 / (R[i] + hph)  # eq. 9:  M_i = [R_i + H_i^T P_i H_i]^-1
        ok = np.isfinite(M)
        wmax = 0.0
        for a in range(L):
            K = PH[a] * M  # eq. 10: K_i = P_i H_i M_i
            W[i, a] += eta[i] * K * e[i]  # eq. 11: w_i(k+1) = w_i(k) + eta_i K_i e_i(k)
            W[i, a] = min(max(W[i, a], w_lo[i, a]), w_hi[i, a])  # eq. 11b: the projection
            wmax = max(wmax, abs(W[i, a]))
            ok = ok and np.isfinite(W[i, a])
        dmax = 0.0
        for a in range(L):
            for b in range(a, L):  # eq. 12: P_i(k+1) = P_i - K_i H_i^T P_i + Q_i, symmetric
                pab = 0.5 * (P[i, a, b] + P[i, b, a]) - M * PH[a] * PH[b]  # eq. 12a
                P[i, a, b] = pab
                P[i, b, a] = pab
            P[i, a, a] += Q[i, a]
            dmax = max(dmax, P[i, a, a])
            ok = ok and np.isfinite(P[i, a, a]) and P[i, a, a] >= 0.0
            ok = ok and not (Q[i, a] > 0.0 and P[i, a, a] <= 0.0)
        if dmax > p_max[i]:  # eq. 12b: bound P (a scaling keeps it positive definite)
            s = p_max[i] / dmax
            for a in range(L):
                for b in range(L):
                    P[i, a, b] *= s
        bad[i] = not (ok and np.isfinite(dmax) and wmax <= w_max[i])


ekf_update = kernel(ekf_update_py)  # compiled by assignment: mutmut mutates ekf_update_py


def ekf_train_py(
    W: FloatArray,
    P: FloatArray,
    H: FloatArray,
    e: FloatArray,
    Q: FloatArray,
    scalars: FloatArray,
    bounds: FloatArray,
    bad: BoolArray,
) -> bool:
    """:func:`ekf_update` on the trainer's packed parameters (one compiled call a tick):
    scalars (4, n) = (R, eta, p_max, w_max), bounds (2, n, L) = (w_lo, w_hi). Returns
    whether any neuron must be reset."""
    ekf_update(
        W, P, H, e, Q, scalars[0], scalars[1], scalars[2], scalars[3], bounds[0], bounds[1], bad
    )
    for i in range(bad.shape[0]):  # noqa: SIM110 - numba compiles loops, not generators
        if bad[i]:
            return True
    return False


ekf_train = kernel(ekf_train_py)  # compiled by assignment: mutmut mutates ekf_train_py


class DecoupledEkf:
    """The stateful trainer: weights, covariances, numeric guards, and their counters.

    Guards (docs/method.md §3.2), applied at every step:
      * P is kept exactly symmetric (eq. 12a);
      * a neuron whose largest diagonal entry of P exceeds p_max has its P scaled to it (12b);
      * a neuron with a non-finite weight or covariance, a non-positive diagonal of P, or a
        weight beyond w_max is reset (fresh random weights, P = P0) and counted.

    ``bounds`` (w_lo, w_hi), each (n, L), confine weights to an interval after every step
    (eq. 11b, the projection); a weight with a finite upper bound starts at it, and at every
    reset, instead of at a random draw (the RHONN's learned input gains, docs/method.md §2.3).
    """

    def __init__(
        self,
        mask: BoolArray,
        params: EkfParams | list[EkfParams],
        rng: np.random.Generator,
        *,
        w_init_scale: float = 0.1,
        bounds: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        n, L = mask.shape
        per = params if isinstance(params, list) else [params] * n
        if len(per) != n:
            raise ValueError(f"need {n} EkfParams, got {len(per)}")
        self._mask = mask.copy()
        self._rng = rng
        self._w_init_scale = w_init_scale
        # packed, so that a training step is one compiled call with few arguments; the
        # attributes below are views into these
        self._bounds = np.empty((2, n, L))
        self._scalars = np.empty((4, n))  # R, eta, p_max, w_max
        self.w_lo, self.w_hi = self._bounds[0], self._bounds[1]
        self.R, self.eta = self._scalars[0], self._scalars[1]
        self._p_max, self._w_max = self._scalars[2], self._scalars[3]
        if bounds is None:
            self.w_lo[:], self.w_hi[:] = -np.inf, np.inf
        else:
            lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
            if lo.shape != (n, L) or hi.shape != (n, L):
                raise ValueError(f"bounds must have shape {(n, L)}")
            if not (lo <= hi).all():
                raise ValueError("each lower bound must not exceed its upper bound")
            self.w_lo[:], self.w_hi[:] = lo, hi
        self._bounded = np.isfinite(self.w_hi)
        self.set_params(per)
        self.W = np.zeros((n, L))
        self.P = np.zeros((n, L, L))
        self._bad = np.zeros(n, dtype=np.bool_)
        self.resets = np.zeros(n, dtype=np.int64)  # guard resets per neuron
        for i in range(n):
            self._init_neuron(i)

    def set_params(self, params: EkfParams | list[EkfParams]) -> None:
        """New Q, R, eta, bounds (and P0 for later resets); weights and P are kept."""
        n = self._mask.shape[0]
        per = params if isinstance(params, list) else [params] * n
        if len(per) != n:
            raise ValueError(f"need {n} EkfParams, got {len(per)}")
        self.params = tuple(per)
        self.Q = np.array([p.q for p in per])[:, None] * self._mask
        self._scalars[0] = [p.r for p in per]  # R (in place: R, eta, ... are views)
        self._scalars[1] = [p.eta for p in per]
        self._scalars[2] = [p.p_max for p in per]
        self._scalars[3] = [p.w_max for p in per]
        self._p0 = np.array([p.p0 for p in per])

    @property
    def n_neurons(self) -> int:
        return int(self._mask.shape[0])

    def _init_neuron(self, i: int) -> None:
        m = self._mask[i]
        draw = self._rng.uniform(-1.0, 1.0, m.shape) * self._w_init_scale
        w = np.where(self._bounded[i], self.w_hi[i], draw)
        self.W[i] = np.where(m, w, 0.0)
        self.P[i] = np.diag(np.where(m, self._p0[i], 0.0))

    def reset(self) -> None:
        """Start training afresh (random weights, P0) without touching the counters."""
        for i in range(self.n_neurons):
            self._init_neuron(i)

    def update(self, H: FloatArray, e: FloatArray) -> BoolArray:
        """Train every neuron on regressors H (n, L) and errors e (n,); returns those reset."""
        self.train(H, e)
        return self._bad.copy()

    def train(self, H: FloatArray, e: FloatArray) -> bool:
        """:meth:`update` without the copy: whether a neuron was reset (``reset_mask``
        says which, until the next step)."""
        any_bad = bool(
            ekf_train(self.W, self.P, H, e, self.Q, self._scalars, self._bounds, self._bad)
        )
        if any_bad:
            for i in np.flatnonzero(self._bad):
                self._init_neuron(int(i))
            self.resets += self._bad
        return any_bad

    @property
    def reset_mask(self) -> BoolArray:
        """The neurons the last step reset."""
        return self._bad
