"""The gains' validating models (pydantic), generated from the registry (control/registry.py)
and the bounds declared on each gains dataclass (hd2ctl/bounds.py): the configuration's
``[gains.*]`` tables (config.py) and the API's ``PUT /api/gains`` body (api/schemas.py).

For each block ``name`` of :func:`~hd2ctl.control.registry.gain_blocks`:

* ``FULL[name]`` takes every key (a configuration table, a merged PUT): a key declared
  ``defaulted`` may be left out and takes the dataclass default; :meth:`to_gains` builds the
  gains dataclass (GainError, a ValueError naming the field, for what JSON Schema cannot
  say, e.g. a matrix that is not positive definite);
* ``PATCH[name]`` takes any subset (each key None or absent keeps its value).

Every float rejects NaN and infinity; a value out of its bound is a ValidationError naming
the field and the bound, which the API answers with HTTP 422.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any, ClassVar, Final

from pydantic import BaseModel, ConfigDict, Field, create_model

from hd2ctl.bounds import Bound, block_bounds, block_values, from_block
from hd2ctl.control.registry import gain_blocks

__all__ = ["FULL", "PATCH", "BlockModel", "Matrix2", "camel"]


class BlockModel(BaseModel):
    """One gains block: strict (a boolean or a string is not a number), frozen, no extras."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)
    gains_class: ClassVar[type | None] = None  # the gains dataclass of a generated model

    def to_gains(self) -> Any:
        """The gains dataclass of this block (validated by it)."""
        cls = type(self).gains_class
        if cls is None:
            raise TypeError(f"{type(self).__name__} is not a gains block model")
        return from_block(cls, self.model_dump())


Matrix2 = Annotated[
    Annotated[float, Field(gt=0.0, le=1e9)]
    | Annotated[
        list[
            Annotated[
                list[Annotated[float, Field(ge=-1e9, le=1e9)]], Field(min_length=2, max_length=2)
            ]
        ],
        Field(min_length=2, max_length=2),
    ],
    Field(
        description="a positive number s (s times I) or a 2x2 symmetric positive definite matrix"
    ),
]


def camel(name: str) -> str:
    """``super_twisting`` -> ``SuperTwisting``."""
    return "".join(part.capitalize() for part in name.split("_"))


def _field_type(bound: Bound) -> Any:
    if bound.matrix:
        return Matrix2
    desc = ", ".join(p for p in (bound.doc, bound.unit) if p) or None
    if bound.low_closed:
        return Annotated[float, Field(ge=bound.low, le=bound.high, description=desc)]
    return Annotated[float, Field(gt=bound.low, le=bound.high, description=desc)]


def _full(name: str, cls: type) -> type[BlockModel]:
    defaults = block_values(cls())
    fields: dict[str, Any] = {}
    for key, bound in block_bounds(cls).items():
        default = defaults[key] if bound.defaulted else ...
        if isinstance(default, tuple):  # a matrix default: its scalar when it is s I
            default = default[0][0]
        fields[key] = (_field_type(bound), default)
    model = create_model(
        f"{camel(name)}In",
        __base__=BlockModel,
        __doc__=f"The {name} gains, every key (a configuration table; a merged PUT).",
        **fields,
    )
    model.gains_class = cls
    out: type[BlockModel] = model
    return out


def _patch(name: str, cls: type) -> type[BaseModel]:
    fields = {key: (_field_type(bound) | None, None) for key, bound in block_bounds(cls).items()}
    model: type[BaseModel] = create_model(  # type: ignore[call-overload]
        f"{camel(name)}Patch",
        __base__=BlockModel,
        __doc__=f"PUT /api/gains: any of the {name} gains; what is left out keeps its value.",
        **fields,
    )
    return model


FULL: Final[Mapping[str, type[BlockModel]]] = MappingProxyType(
    {name: _full(name, cls) for name, cls in gain_blocks().items()}
)
PATCH: Final[Mapping[str, type[BaseModel]]] = MappingProxyType(
    {name: _patch(name, cls) for name, cls in gain_blocks().items()}
)
