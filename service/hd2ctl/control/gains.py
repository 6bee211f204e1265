"""Controller gains as validated, frozen data (docs/method.md §5.4).

Validation raises :class:`GainError` (a ValueError) naming the field and the bound; the API
turns it into HTTP 422.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from hd2ctl.types import FloatArray


class GainError(ValueError):
    """A gain is out of its bounds; ``field`` names it."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _positive(name: str, value: float, upper: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GainError(name, f"must be a number, got {value!r}")
    if not (math.isfinite(value) and 0 < value <= upper):
        raise GainError(name, f"must be in (0, {upper:g}], got {value!r}")
    return float(value)


def spd_matrix(name: str, value: npt.ArrayLike, upper: float = 1e9) -> FloatArray:
    """A 2x2 symmetric positive definite matrix (a scalar s means s I); raises GainError."""
    arr = np.array(value, dtype=np.float64)  # a private copy: never the caller's array
    if arr.ndim == 0:
        arr = float(arr) * np.eye(2)
    if arr.shape != (2, 2):
        raise GainError(name, f"must be a number or a 2x2 matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise GainError(name, "must be finite")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=0.0):
        raise GainError(name, "must be symmetric")
    eig = np.linalg.eigvalsh(arr)
    if eig[0] <= 0:
        raise GainError(name, f"must be positive definite (smallest eigenvalue {eig[0]:.3g})")
    if eig[-1] > upper:
        raise GainError(name, f"largest eigenvalue must be <= {upper:g}, got {eig[-1]:.3g}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True)
class KinematicGains:
    """Kanayama-style tracking gains (eq. 16): k_x in 1/s, k_y in 1/m^2, k_theta in 1/m.

    The defaults of all the gain classes are the tuned settings of docs/results.md
    ("Tuning"), so the service and ``hd2ctl reproduce`` start from the same place.
    """

    k_x: float = 5.0
    k_y: float = 40.0
    k_theta: float = 8.0

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta"):
            object.__setattr__(self, name, _positive(f"kinematic.{name}", getattr(self, name), 1e3))


@dataclass(frozen=True, slots=True)
class InverseOptimalGains:
    """The inverse optimal law's weights on each block (eq. 18-19).

    P_v, R_v: CLF and control weights of the velocity block (virtual control: currents);
    P_i, R_i: of the current block (control: voltages). Each is a scalar (times I) or a 2x2
    SPD matrix. i_max bounds the desired currents, A.
    """

    P_v: FloatArray = field(default_factory=lambda: 1e7 * np.eye(2))
    R_v: FloatArray = field(default_factory=lambda: np.eye(2))
    P_i: FloatArray = field(default_factory=lambda: 1e6 * np.eye(2))
    R_i: FloatArray = field(default_factory=lambda: np.eye(2))
    i_max: float = 30.0

    def __post_init__(self) -> None:
        for name in ("P_v", "R_v", "P_i", "R_i"):
            object.__setattr__(
                self, name, spd_matrix(f"inverse_optimal.{name}", getattr(self, name))
            )
        object.__setattr__(self, "i_max", _positive("inverse_optimal.i_max", self.i_max, 200.0))


@dataclass(frozen=True, slots=True)
class SuperTwistingGains:
    """Discrete super-twisting on the sprocket-speed error (eq. 20-21).

    k1 in V/(rad/s)^(1/2), k2 in V/s.
    """

    k1: float = 2.0
    k2: float = 50.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", _positive("super_twisting.k1", self.k1, 1e3))
        object.__setattr__(self, "k2", _positive("super_twisting.k2", self.k2, 1e5))


@dataclass(frozen=True, slots=True)
class SuperTwistingKinematicGains:
    """Kinematic-level super-twisting (eq. 28-29): along the track k1_v in (m/s)/m^(1/2),
    k2_v in m/s^2 per m; across, k1_w in (rad/s)/rad^(1/2), k2_w in rad/s^2 per rad, and the
    lateral weight k_lat in rad/m."""

    k1_v: float = 0.5
    k2_v: float = 5.0
    k1_w: float = 2.0
    k2_w: float = 20.0
    k_lat: float = 20.0

    def __post_init__(self) -> None:
        for name, upper in (
            ("k1_v", 1e2),
            ("k2_v", 1e4),
            ("k1_w", 1e2),
            ("k2_w", 1e4),
            ("k_lat", 1e3),
        ):
            object.__setattr__(
                self,
                name,
                _positive(f"super_twisting_kinematic.{name}", getattr(self, name), upper),
            )
