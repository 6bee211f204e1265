"""The EKF's training parameters as validated, frozen data (docs/method.md §3): light to
import (no compiled kernels), so the API process can validate them without the identifier."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hd2ctl.bounds import GainError, scalar

__all__ = ["EkfParams"]


@dataclass(frozen=True, slots=True)
class EkfParams:
    """Training parameters of one neuron (or of all, when one is given).

    p0: initial covariance diagonal P_i(0); q: process noise diagonal Q_i; r: measurement
    noise R_i; eta: learning rate eta_i. p_max bounds the diagonal of P (guard, eq. 12b);
    w_max bounds |w| (a neuron beyond it is diverging and is reset).

    The bounds declared on the fields are what the API and the configuration accept; the
    class itself only refuses what the filter cannot run with (the offline experiments may
    go beyond the API's ranges).
    """

    p0: float = scalar(100.0, 1e4, doc="initial covariance diagonal, <= p_max", defaulted=True)
    q: float = scalar(1.0, 1e3, low_closed=True, defaulted=True)
    r: float = scalar(1.0, 1e8, defaulted=True)
    eta: float = scalar(1.0, 10.0, defaulted=True)
    p_max: float = scalar(1e4, 1e8, doc="bound on diag P (guard), >= p0", defaulted=True)
    w_max: float = scalar(1e6, 1e9, doc="|w| beyond it: reset", defaulted=True)

    def __post_init__(self) -> None:
        for name in ("p0", "r", "eta", "p_max", "w_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"EKF {name} must be positive and finite, got {value}")
        if not (math.isfinite(self.q) and self.q >= 0):
            raise ValueError(f"EKF q must be non-negative and finite, got {self.q}")
        if self.p0 > self.p_max:
            raise GainError("ekf.p0", f"must be <= p_max = {self.p_max:g}, got {self.p0:g}")
