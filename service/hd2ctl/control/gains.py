"""Controller gains as validated, frozen data (docs/method.md §5.4).

Each field is declared once with its bounds (hd2ctl/bounds.py): the same declaration
validates it (raising :class:`GainError`, a ValueError naming the field and the bound, which
the API turns into HTTP 422) and gives the API's, the configuration's and the dashboard's
schemas.
"""

from __future__ import annotations

from dataclasses import dataclass

from hd2ctl.bounds import GainError, matrix, scalar, spd_matrix, validate
from hd2ctl.types import FloatArray

__all__ = [
    "GainError",
    "InverseOptimalGains",
    "KinematicGains",
    "PiSpeedGains",
    "SuperTwistingGains",
    "SuperTwistingKinematicGains",
    "spd_matrix",
]


@dataclass(frozen=True, slots=True)
class KinematicGains:
    """Kanayama-style tracking gains (eq. 16): k_x in 1/s, k_y in 1/m^2, k_theta in 1/m.

    The defaults of all the gain classes are the tuned settings of docs/results.md
    ("Tuning"), so the service and ``hd2ctl reproduce`` start from the same place.
    """

    k_x: float = scalar(5.0, 1e3, unit="1/s")
    k_y: float = scalar(40.0, 1e3, unit="1/m^2")
    k_theta: float = scalar(8.0, 1e3, unit="1/m")

    def __post_init__(self) -> None:
        validate(self, "kinematic")


@dataclass(frozen=True, slots=True)
class InverseOptimalGains:
    """The inverse optimal law's weights on each block (eq. 18-19).

    P_v, R_v: CLF and control weights of the velocity block (virtual control: currents);
    P_i, R_i: of the current block (control: voltages). Each is a scalar (times I) or a 2x2
    SPD matrix. i_max bounds the desired currents, A.
    """

    P_v: FloatArray = matrix(1e7, doc="CLF weight of the velocity block")
    R_v: FloatArray = matrix(1.0, doc="control weight of the velocity block")
    P_i: FloatArray = matrix(1e6, doc="CLF weight of the current block")
    R_i: FloatArray = matrix(1.0, doc="control weight of the current block")
    i_max: float = scalar(
        30.0, 200.0, unit="A", doc="bound on the desired currents", defaulted=True
    )

    def __post_init__(self) -> None:
        validate(self, "inverse_optimal")


@dataclass(frozen=True, slots=True)
class SuperTwistingGains:
    """Discrete super-twisting on the sprocket-speed error (eq. 20-21).

    k1 in V/(rad/s)^(1/2), k2 in V/s.
    """

    k1: float = scalar(2.0, 1e3, unit="V/(rad/s)^(1/2)")
    k2: float = scalar(50.0, 1e5, unit="V/s")

    def __post_init__(self) -> None:
        validate(self, "super_twisting")


@dataclass(frozen=True, slots=True)
class SuperTwistingKinematicGains:
    """Kinematic-level super-twisting (eq. 28-29): along the track k1_v in (m/s)/m^(1/2),
    k2_v in m/s^2 per m; across, k1_w in (rad/s)/rad^(1/2), k2_w in rad/s^2 per rad, and the
    lateral weight k_lat in rad/m."""

    k1_v: float = scalar(0.5, 1e2, unit="(m/s)/m^(1/2)")
    k2_v: float = scalar(5.0, 1e4, unit="m/s^2 per m")
    k1_w: float = scalar(2.0, 1e2, unit="(rad/s)/rad^(1/2)")
    k2_w: float = scalar(20.0, 1e4, unit="rad/s^2 per rad")
    k_lat: float = scalar(20.0, 1e3, unit="rad/m")

    def __post_init__(self) -> None:
        validate(self, "super_twisting_kinematic")


@dataclass(frozen=True, slots=True)
class PiSpeedGains:
    """Discrete PI on the sprocket-speed error with back-calculation anti-windup (eq. 30-31):
    kp in V/(rad/s), ki in V/rad (V/(rad/s) per s), k_aw in 1/s (how fast the integral
    unwinds the clipped part of the command; 0: no anti-windup but the clamp).

    The defaults are the real-time regime's grid best (docs/results.md, "Tuning"), not the
    noise-free one's as for the other classes: the noise-free best (kp 16, ki 1280, TUNED)
    chatters at 3 ms with the HD2's sensor noise (95 % of the ticks in the real-time grid),
    and the service runs in that regime."""

    kp: float = scalar(4.0, 1e3, unit="V/(rad/s)")
    ki: float = scalar(320.0, 1e5, low_closed=True, unit="V/rad")
    k_aw: float = scalar(50.0, 1e4, low_closed=True, unit="1/s", doc="anti-windup", defaulted=True)

    def __post_init__(self) -> None:
        validate(self, "pi_speed")
