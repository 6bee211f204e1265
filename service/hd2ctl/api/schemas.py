"""Request bodies of the REST API, validated with bounds (docs/api.md).

Every float rejects NaN and infinity; every field has a bound, and a value out of it is an
HTTP 422 whose ``detail`` names the field (``loc``) and the bound (``msg``), in FastAPI's
standard error shape. The OpenAPI schema says as much as JSON Schema can: the reference is a
union discriminated by ``mode`` and carries the configured speed limits
(:func:`reference_json_schema`). What JSON Schema cannot say (a matrix positive definite, the
points' times in order, ``p0 <= p_max`` after merging) is checked here too and raises
:class:`FieldError`, turned into the same 422 shape.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from itertools import pairwise
from typing import Annotated, Any, Final, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
    create_model,
    model_validator,
)

from hd2ctl.control import path_spec as _path
from hd2ctl.control.registry import controller_names
from hd2ctl.gain_models import FULL, PATCH, BlockModel
from hd2ctl.messages import GainsState, PathSetting


class FieldError(ValueError):
    """A value out of a bound that the schema alone cannot express; ``loc`` names it
    (relative to where it is raised: a validator's model, or the body)."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


class _Model(BaseModel):
    # strict: a boolean or a string is not a number (an integer is); a JSON array is a tuple
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


# the absolute bounds; the configured reference.v_max and omega_max narrow the first two
Speed = Annotated[float, Field(ge=-3.0, le=3.0, description="m/s")]
TurnRate = Annotated[float, Field(ge=-10.0, le=10.0, description="rad/s")]
Time = Annotated[float, Field(ge=0.0, le=1e6, description="s")]
ProfileName = Literal["circle", "figure_eight", "sinusoid", "square_steps"]  # control.PROFILES


def _limits(info: ValidationInfo) -> tuple[float, float]:
    ctx = info.context or {}
    return float(ctx.get("v_max", 3.0)), float(ctx.get("omega_max", 10.0))


class ConstantReference(_Model):
    """A constant (v, omega)."""

    mode: Literal["constant"]
    v: Speed = 0.0
    omega: TurnRate = 0.0

    @model_validator(mode="after")
    def _within_limits(self, info: ValidationInfo) -> ConstantReference:
        v_max, omega_max = _limits(info)
        _check_speed(("v",), self.v, v_max)
        _check_turn(("omega",), self.omega, omega_max)
        return self


class ProfileReference(_Model):
    """One of the named profiles (docs/method.md §5.1)."""

    mode: Literal["profile"]
    profile: ProfileName


# at most 1,000: the control process echoes the points in its 10 Hz snapshots, and 10,000
# stalled it past the API's 2 s request timeout (503; 4,096 cost 38 missed deadlines)
MAX_REFERENCE_POINTS: Final = 1_000


class PiecewiseLinearReference(_Model):
    """(t, v, omega) points, times non-decreasing, linear in between, the last one held."""

    mode: Literal["piecewise_linear"]
    points: list[tuple[Time, Speed, TurnRate]] = Field(
        min_length=1,
        max_length=MAX_REFERENCE_POINTS,
        description="(t s, v m/s, omega rad/s), t non-decreasing",
    )

    @model_validator(mode="after")
    def _ordered_within_limits(self, info: ValidationInfo) -> PiecewiseLinearReference:
        v_max, omega_max = _limits(info)
        for i, ((t0, _, _), (t1, _, _)) in enumerate(pairwise(self.points), start=1):
            if t1 < t0:
                raise FieldError(
                    ("points", i, 0), f"times must not decrease: {t1:g} s after {t0:g} s"
                )
        for i, (_, v, w) in enumerate(self.points):
            _check_speed(("points", i, 1), v, v_max)
            _check_turn(("points", i, 2), w, omega_max)
        return self


def _check_speed(loc: tuple[str | int, ...], v: float, v_max: float) -> None:
    if abs(v) > v_max:
        raise FieldError(loc, f"|v| must be <= {v_max:g} m/s (reference.v_max), got {v:g}")


def _check_turn(loc: tuple[str | int, ...], w: float, omega_max: float) -> None:
    if abs(w) > omega_max:
        raise FieldError(
            loc, f"|omega| must be <= {omega_max:g} rad/s (reference.omega_max), got {w:g}"
        )


_HEADING_MAX = 2 * math.pi
_POINT_SCHEMA = {
    "type": "array",
    "description": "[x m, y m] or [x m, y m, heading rad]: a heading makes the point a stop "
    "where the robot turns in place to it",
    "prefixItems": [
        {"type": "number", "minimum": -_path.MAX_COORDINATE, "maximum": _path.MAX_COORDINATE},
        {"type": "number", "minimum": -_path.MAX_COORDINATE, "maximum": _path.MAX_COORDINATE},
        {"type": "number", "minimum": -_HEADING_MAX, "maximum": _HEADING_MAX},
    ],
    "minItems": 2,
    "maxItems": 3,
}
PathPoint = Annotated[list[float], WithJsonSchema(_POINT_SCHEMA)]


class PathReference(_Model):
    """Waypoints followed by pure pursuit at ``speed`` (docs/api.md, "Paths")."""

    # the path rule JSON Schema can state, stated in the OpenAPI document (if/then): a loop
    # has at least 2 points (a client generated from the schema knows it; schemathesis too)
    model_config = ConfigDict(
        json_schema_extra={
            "if": {"properties": {"loop": {"const": True}}, "required": ["loop"]},
            "then": {"properties": {"points": {"minItems": 2}}},
        }
    )

    mode: Literal["path"]
    points: list[PathPoint] = Field(min_length=1, max_length=_path.MAX_POINTS)
    speed: float = Field(gt=0.0, le=3.0, description="m/s, within reference.v_max")
    loop: bool = False
    lookahead: float = Field(
        _path.DEFAULT_LOOKAHEAD,
        ge=_path.MIN_LOOKAHEAD,
        le=_path.MAX_LOOKAHEAD,
        description="pure pursuit's look-ahead distance L, m: the corners are cut by about 0.21 L",
    )

    @model_validator(mode="after")
    def _valid_path(self, info: ValidationInfo) -> PathReference:
        v_max, _ = _limits(info)
        for i, p in enumerate(self.points):
            if len(p) not in (2, 3):
                raise FieldError(("points", i), f"a point is [x, y] or [x, y, heading], got {p}")
            for j, value in enumerate(p):
                bound = _path.MAX_COORDINATE if j < 2 else _HEADING_MAX
                unit = "m" if j < 2 else "rad"
                if abs(value) > bound:
                    raise FieldError(
                        ("points", i, j), f"must be within ±{bound:g} {unit}, got {value:g}"
                    )
        if self.loop and len(self.points) < 2:
            raise FieldError(("points",), "a loop needs at least 2 points")
        waypoints = [_path.waypoint(p) for p in self.points]
        for i, gap in _path.spacing_violations(waypoints, self.loop):
            before = i - 1 if i > 0 else len(self.points) - 1
            raise FieldError(
                ("points", i),
                f"must be at least {_path.MIN_SPACING:g} m from point {before}, got {gap:.3g} m",
            )
        if self.speed > v_max:
            raise FieldError(
                ("speed",), f"must be <= {v_max:g} m/s (reference.v_max), got {self.speed:g}"
            )
        return self

    def to_setting(self) -> PathSetting:
        return PathSetting(
            points=tuple(tuple(float(v) for v in p) for p in self.points),
            speed=self.speed,
            loop=self.loop,
            lookahead=self.lookahead,
        )


class TeleopReference(_Model):
    """The driver's (v, omega) over the WebSocket /ws/teleop, through the dead-man."""

    mode: Literal["teleop"]


_References = (
    ConstantReference
    | ProfileReference
    | PiecewiseLinearReference
    | PathReference
    | TeleopReference
)
ReferenceIn = Annotated[_References, Field(discriminator="mode")]
REFERENCE = TypeAdapter[_References](ReferenceIn)


# --- teleop messages (WebSocket /ws/teleop, docs/api.md "Teleop") --------------------------
class TeleopClaim(_Model):
    """Take the teleop: when another page holds it, only with ``takeover``."""

    type: Literal["claim"]
    token: str | None = Field(None, max_length=1024)
    takeover: bool = False


class TeleopDrive(_Model):
    """One command, numbered: ``seq`` grows with every message of the socket."""

    type: Literal["drive"]
    seq: int = Field(ge=0, le=2**53 - 1)
    v: Speed = 0.0
    omega: TurnRate = 0.0
    t: float | None = Field(
        None, ge=0.0, le=1e9, description="when it was sent on the sender's clock, s (optional)"
    )

    @model_validator(mode="after")
    def _within_limits(self, info: ValidationInfo) -> TeleopDrive:
        v_max, omega_max = _limits(info)
        _check_speed(("v",), self.v, v_max)
        _check_turn(("omega",), self.omega, omega_max)
        return self


class TeleopStop(_Model):
    """Zero now: the page was hidden, or the driver gives the teleop up (``released``)."""

    type: Literal["stop"]
    reason: Literal["hidden", "released"]


_TeleopMessages = TeleopClaim | TeleopDrive | TeleopStop
TELEOP_MESSAGE = TypeAdapter[_TeleopMessages](
    Annotated[_TeleopMessages, Field(discriminator="type")]
)


def reference_json_schema(
    v_max: float, omega_max: float, ref_template: str = "#/$defs/{model}"
) -> dict[str, Any]:
    """The reference union's JSON Schema with the configured speed limits as its bounds, so
    that every body the schema accepts is accepted (``$defs`` for the variants)."""
    schema = copy.deepcopy(REFERENCE.json_schema(ref_template=ref_template))
    defs = schema["$defs"]

    def bound(prop: dict[str, Any], limit: float) -> None:
        prop["minimum"], prop["maximum"] = -limit, limit

    bound(defs["ConstantReference"]["properties"]["v"], v_max)
    bound(defs["ConstantReference"]["properties"]["omega"], omega_max)
    point = defs["PiecewiseLinearReference"]["properties"]["points"]["items"]["prefixItems"]
    bound(point[1], v_max)
    bound(point[2], omega_max)
    defs["PathReference"]["properties"]["speed"]["maximum"] = v_max
    return schema


# --- gains ---------------------------------------------------------------------------------
def _integral(value: Any) -> Any:
    """46.0 is the integer 46, as JSON Schema's "integer" has it (strict mode refuses it)."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


Ticks = Annotated[
    int, Field(ge=0, le=50, description="RHONN delay l, ticks"), BeforeValidator(_integral)
]


class _GainsInBase(_Model):
    """PUT /api/gains: any subset; what is left out (or null) keeps its value. One optional
    block per gains block of the registry (control/registry.py), generated below."""

    controller: str | None = None
    delay: Ticks | None = None

    def merged(self, current: GainsState) -> dict[str, BlockModel]:
        """Each block given, merged onto ``current`` (GET /api/gains) and validated whole
        (the block's FULL model). Raises FieldError naming the field (body.<block>.<key>)
        when the merged block is out of bounds."""
        out: dict[str, BlockModel] = {}
        for block, full in FULL.items():
            patch = getattr(self, block, None)
            if patch is None:
                continue
            values = {**current.block(block), **patch.model_dump(exclude_none=True)}
            values = {k: _rows(v) for k, v in values.items()}
            try:
                out[block] = full(**values)
            except ValidationError as exc:
                loc, msg = error_loc_msg(exc.errors()[0])
                raise FieldError(("body", block, *loc), msg) from None
        return out


def _rows(value: object) -> object:
    """A matrix read back from GET /api/gains (rows as tuples) as the lists JSON has."""
    if isinstance(value, tuple):
        return [list(row) if isinstance(row, tuple) else row for row in value]
    return value


_CONTROLLER: Any = Literal.__getitem__(controller_names())

GainsIn: type[_GainsInBase] = create_model(  # type: ignore[call-overload]
    "GainsIn",
    __base__=_GainsInBase,
    __doc__=_GainsInBase.__doc__,
    controller=(_CONTROLLER | None, None),
    **{name: (patch | None, None) for name, patch in PATCH.items()},
    delay=(Ticks | None, None),
)


def error_loc_msg(error: Mapping[str, Any]) -> tuple[tuple[str | int, ...], str]:
    """A pydantic error's field and message, a validator's FieldError resolved (its loc
    appended, its message without pydantic's "Value error, " prefix)."""
    loc = tuple(error.get("loc", ()))
    inner = (error.get("ctx") or {}).get("error")
    if isinstance(inner, FieldError):
        return (*loc, *inner.loc), inner.message
    return loc, str(error.get("msg", ""))


class RunIn(_Model):
    action: Literal["start", "stop", "reset_identifier"]


def error_detail(loc: tuple[str | int, ...], msg: str) -> list[dict[str, Any]]:
    """One entry of FastAPI's 422 ``detail`` list."""
    return [{"loc": list(loc), "msg": msg, "type": "value_error"}]
