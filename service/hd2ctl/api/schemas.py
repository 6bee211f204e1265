"""Request bodies of the REST API, validated with bounds (docs/api.md).

Every float rejects NaN and infinity; every field has a bound, and a value out of it is an
HTTP 422 whose ``detail`` names the field (``loc``) and the bound (``msg``), in FastAPI's
standard error shape. Validation that needs the service's configured limits (speeds) or the
gains' own rules (positive definiteness) raises :class:`FieldError`, turned into the same
422 shape.
"""

from __future__ import annotations

from itertools import pairwise
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains
from hd2ctl.control.reference import PROFILES
from hd2ctl.identification.ekf import EkfParams


class FieldError(ValueError):
    """A value out of a bound that the schema alone cannot express; ``loc`` names it."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


Speed = Annotated[float, Field(ge=-3.0, le=3.0, description="m/s")]
TurnRate = Annotated[float, Field(ge=-10.0, le=10.0, description="rad/s")]
Gain = Annotated[float, Field(gt=0.0, le=1e9)]
Matrix2 = Annotated[
    float
    | list[
        Annotated[list[Annotated[float, Field(ge=-1e9, le=1e9)]], Field(min_length=2, max_length=2)]
    ],
    Field(description="a positive number (times the identity) or a 2x2 SPD matrix"),
]


class ReferenceIn(_Model):
    """PUT /api/reference. ``mode`` decides which other fields are used."""

    mode: Literal["constant", "profile", "piecewise_linear"]
    v: Speed = 0.0
    omega: TurnRate = 0.0
    profile: str | None = Field(None, description=f"one of {sorted(PROFILES)}")
    points: list[tuple[float, Speed, TurnRate]] = Field(
        default_factory=list, max_length=10_000, description="(t s, v m/s, omega rad/s)"
    )

    @model_validator(mode="after")
    def _mode_fields(self) -> ReferenceIn:
        if self.mode == "profile" and self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {sorted(PROFILES)} in mode 'profile'")
        if self.mode == "piecewise_linear":
            if not self.points:
                raise ValueError(
                    "points must hold at least one (t, v, omega) in mode 'piecewise_linear'"
                )
            times = [p[0] for p in self.points]
            if any(t < 0 for t in times) or any(b < a for a, b in pairwise(times)):
                raise ValueError("points: times must be >= 0 and non-decreasing")
        return self

    def check_limits(self, v_max: float, omega_max: float) -> None:
        """The configured speed limits (config [reference]); raises FieldError."""
        if abs(self.v) > v_max:
            raise FieldError(("body", "v"), f"|v| must be <= v_max = {v_max:g} m/s")
        if abs(self.omega) > omega_max:
            raise FieldError(
                ("body", "omega"), f"|omega| must be <= omega_max = {omega_max:g} rad/s"
            )
        for i, (_, v, w) in enumerate(self.points):
            if abs(v) > v_max:
                raise FieldError(("body", "points", i, 1), f"|v| must be <= {v_max:g} m/s")
            if abs(w) > omega_max:
                raise FieldError(
                    ("body", "points", i, 2), f"|omega| must be <= {omega_max:g} rad/s"
                )


class KinematicIn(_Model):
    k_x: Annotated[float, Field(gt=0, le=1e3)]
    k_y: Annotated[float, Field(gt=0, le=1e3)]
    k_theta: Annotated[float, Field(gt=0, le=1e3)]

    def to_gains(self) -> KinematicGains:
        return KinematicGains(**self.model_dump())


class InverseOptimalIn(_Model):
    P_v: Matrix2
    R_v: Matrix2
    P_i: Matrix2
    R_i: Matrix2
    i_max: Annotated[float, Field(gt=0, le=200.0, description="A")] = 30.0

    def to_gains(self) -> InverseOptimalGains:
        """The gains; GainError (a ValueError naming the matrix) when one is not SPD."""
        return InverseOptimalGains(**self.model_dump())


class SuperTwistingIn(_Model):
    k1: Annotated[float, Field(gt=0, le=1e3)]
    k2: Annotated[float, Field(gt=0, le=1e5)]

    def to_gains(self) -> SuperTwistingGains:
        return SuperTwistingGains(**self.model_dump())


_EKF = EkfParams()  # the defaults, in one place


class EkfIn(_Model):
    """The EKF block is replaced whole: a field left out takes EkfParams' default."""

    p0: Annotated[float, Field(gt=0, le=1e4)] = _EKF.p0
    q: Annotated[float, Field(ge=0, le=1e3)] = _EKF.q
    r: Annotated[float, Field(gt=0, le=1e8)] = _EKF.r
    eta: Annotated[float, Field(gt=0, le=10.0)] = _EKF.eta
    p_max: Annotated[float, Field(gt=0, le=1e8, description="bound on diag P (guard)")] = _EKF.p_max
    w_max: Annotated[float, Field(gt=0, le=1e9, description="|w| beyond it: reset")] = _EKF.w_max

    @model_validator(mode="after")
    def _p0_within_p_max(self) -> EkfIn:
        if self.p0 > self.p_max:
            raise ValueError(f"p0 ({self.p0:g}) must not exceed p_max ({self.p_max:g})")
        return self

    def to_params(self) -> EkfParams:
        return EkfParams(**self.model_dump())


class GainsIn(_Model):
    """PUT /api/gains: any subset; what is left out keeps its value."""

    controller: Literal["inverse_optimal", "super_twisting"] | None = None
    kinematic: KinematicIn | None = None
    inverse_optimal: InverseOptimalIn | None = None
    super_twisting: SuperTwistingIn | None = None
    ekf: EkfIn | None = None
    delay: Annotated[int, Field(ge=0, le=50, description="RHONN delay l, ticks")] | None = None


class RunIn(_Model):
    action: Literal["start", "stop", "reset_identifier"]


def error_detail(loc: tuple[str | int, ...], msg: str) -> list[dict[str, Any]]:
    """One entry of FastAPI's 422 ``detail`` list."""
    return [{"loc": list(loc), "msg": msg, "type": "value_error"}]
