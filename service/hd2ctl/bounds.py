"""Bounds of tunable parameters, declared once on the field of their frozen dataclass.

A gains (or parameters) dataclass declares each field with :func:`scalar` or :func:`matrix`:
its default, its bounds and its unit. The same declaration validates the value
(:func:`validate`, from ``__post_init__``: :class:`GainError`, a ValueError naming the field
and the bound), gives the block's values for the wire (:func:`block_values`) and drives the
schemas of the API, the configuration (hd2ctl/gain_models.py) and the messages
(messages/gains.py), and the dashboard's gain editor (``GET /api/controllers``).

Light to import (numpy only): the API process validates with it without the numerics.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

__all__ = [
    "Bound",
    "GainBlock",
    "GainError",
    "GainValue",
    "block_bounds",
    "block_values",
    "matrix",
    "scalar",
    "spd_matrix",
    "validate",
]

#: One gain on the wire: a number, or a 2x2 matrix as rows.
GainValue = float | tuple[tuple[float, ...], ...]
#: A block of gains on the wire (GET /api/gains: ``{"k_x": 5.0, ...}``).
GainBlock = dict[str, GainValue]

_BOUND: Final = "hd2ctl.bound"


class GainError(ValueError):
    """A gain is out of its bounds; ``field`` names it (``block.key``)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@dataclass(frozen=True, slots=True)
class Bound:
    """The accepted values of one field: ``low`` < value <= ``high`` (``low`` <= value when
    ``low_closed``). A ``matrix`` is a 2x2 symmetric positive definite matrix or a positive
    number s (s I); ``high`` bounds its largest eigenvalue (a scalar's value)."""

    low: float
    high: float
    low_closed: bool = False
    unit: str = ""
    doc: str = ""
    matrix: bool = False
    defaulted: bool = False  # a configuration table that leaves it out gets the default

    def describe(self) -> str:
        """The interval, e.g. ``(0, 1e+03]``."""
        return f"{'[' if self.low_closed else '('}{self.low:g}, {self.high:g}]"


def scalar(
    default: float,
    high: float,
    *,
    low: float = 0.0,
    low_closed: bool = False,
    unit: str = "",
    doc: str = "",
    defaulted: bool = False,
) -> Any:
    """A bounded number field (a dataclasses.field with its Bound)."""
    bound = Bound(low, high, low_closed, unit, doc, defaulted=defaulted)
    return dataclasses.field(default=default, metadata={_BOUND: bound})


def matrix(default_scale: float, high: float = 1e9, *, doc: str = "") -> Any:
    """A 2x2 SPD matrix field, ``default_scale`` times the identity by default."""
    bound = Bound(0.0, high, unit="", doc=doc, matrix=True)
    return dataclasses.field(
        default_factory=_identity_times(default_scale), metadata={_BOUND: bound}
    )


def _identity_times(s: float) -> Callable[[], npt.NDArray[np.float64]]:
    return lambda: s * np.eye(2)


def block_bounds(cls: type) -> dict[str, Bound]:
    """The bounded fields of a gains dataclass, in declaration order."""
    return {f.name: f.metadata[_BOUND] for f in dataclasses.fields(cls) if _BOUND in f.metadata}


def block_defaults(cls: type) -> GainBlock:
    """The defaults of a gains dataclass, as wire values."""
    return block_values(cls())


def _number(name: str, value: object, bound: Bound) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GainError(name, f"must be a number, got {value!r}")
    low_ok = value >= bound.low if bound.low_closed else value > bound.low
    if not (math.isfinite(value) and low_ok and value <= bound.high):
        raise GainError(name, f"must be in {bound.describe()}, got {value!r}")
    return float(value)


def spd_matrix(name: str, value: npt.ArrayLike, upper: float = 1e9) -> npt.NDArray[np.float64]:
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


def validate(instance: object, block: str) -> None:
    """Check (and normalise: floats, read-only matrices) every bounded field of a frozen
    dataclass instance, in place; GainError names ``block.field`` and the bound."""
    for name, bound in block_bounds(type(instance)).items():
        value = getattr(instance, name)
        where = f"{block}.{name}"
        checked: object = (
            spd_matrix(where, value, bound.high) if bound.matrix else _number(where, value, bound)
        )
        object.__setattr__(instance, name, checked)


def block_values(instance: object) -> GainBlock:
    """The bounded fields of a gains instance as wire values (matrices as rows)."""
    out: GainBlock = {}
    for name in block_bounds(type(instance)):
        value = getattr(instance, name)
        if isinstance(value, np.ndarray):
            out[name] = tuple(tuple(float(v) for v in row) for row in value.tolist())
        else:
            out[name] = float(value)
    return out


def from_block(cls: type[Any], values: Mapping[str, object]) -> Any:
    """An instance of the gains dataclass ``cls`` from wire values (validated by it)."""
    known = block_bounds(cls)
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"unknown gains {', '.join(unknown)} for {cls.__name__}")
    return cls(**values)
