"""The gains in force as a message: ``{"controller": ..., <block>: {...}, ..., "delay": l}``
(GET /api/gains, docs/api.md). The blocks are the registry's (control/registry.py), so the
type is not a fixed struct: the codec (messages/wire.py) encodes it flat through
:meth:`GainsState.wire` and generates its schema from the blocks' bounds."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import msgspec

from hd2ctl.bounds import Bound, GainBlock, GainValue, block_bounds
from hd2ctl.control.registry import controller_names, gain_blocks

__all__ = ["GainBlock", "GainValue", "GainsState", "block_schema"]


class GainsState:
    """The active controller, every gains block (key -> number or 2x2 rows) and the RHONN
    delay l in ticks. Immutable: its blocks are read-only mappings."""

    __slots__ = ("blocks", "controller", "delay")

    controller: str
    delay: int
    blocks: Mapping[str, Mapping[str, GainValue]]

    def __init__(self, controller: str, delay: int, blocks: Mapping[str, GainBlock]) -> None:
        object.__setattr__(self, "controller", controller)
        object.__setattr__(self, "delay", delay)
        frozen = {k: MappingProxyType(dict(v)) for k, v in blocks.items()}
        object.__setattr__(self, "blocks", MappingProxyType(frozen))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("GainsState is immutable")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GainsState) and self.wire() == other.wire()

    def __hash__(self) -> int:
        return hash((self.controller, self.delay, tuple(self.blocks)))

    def __repr__(self) -> str:
        return f"GainsState({self.wire()!r})"

    def block(self, name: str) -> GainBlock:
        """One block's values (a fresh dict: merge a patch onto it)."""
        return dict(self.blocks.get(name, {}))

    def wire(self) -> dict[str, object]:
        """The flat JSON object: controller, the blocks in registry order, delay."""
        out: dict[str, object] = {"controller": self.controller}
        out.update({name: dict(values) for name, values in self.blocks.items()})
        out["delay"] = self.delay
        return out

    @classmethod
    def from_wire(cls, obj: object) -> GainsState:
        if not isinstance(obj, dict):
            raise TypeError(f"expected an object, got {type(obj).__name__}")
        controller, delay = obj.get("controller"), obj.get("delay")
        if not isinstance(controller, str) or not isinstance(delay, int):
            raise TypeError("gains need a string 'controller' and an integer 'delay'")
        blocks = {
            k: msgspec.convert(v, GainBlock)
            for k, v in obj.items()
            if k not in ("controller", "delay")
        }
        return cls(controller, delay, blocks)

    @staticmethod
    def json_schema() -> dict[str, Any]:
        props: dict[str, Any] = {
            "controller": {"enum": list(controller_names()), "description": "the active one"}
        }
        for name, cls in gain_blocks().items():
            props[name] = block_schema(cls)
        props["delay"] = {
            "type": "integer",
            "minimum": 0,
            "maximum": 50,
            "description": "RHONN delay l, ticks",
        }
        return {
            "title": "Gains",
            "type": "object",
            "properties": props,
            "required": list(props),
            "additionalProperties": False,
        }


def bound_schema(bound: Bound, *, matrix_as_rows: bool = True) -> dict[str, Any]:
    """The JSON Schema of one bounded value."""
    number: dict[str, Any] = {"type": "number", "maximum": bound.high}
    number["minimum" if bound.low_closed else "exclusiveMinimum"] = bound.low
    if bound.unit:
        number["description"] = bound.unit
    if not bound.matrix:
        if bound.doc:
            number["description"] = f"{bound.doc} ({bound.unit})" if bound.unit else bound.doc
        return number
    row = {
        "type": "array",
        "items": {"type": "number"},
        "minItems": 2,
        "maxItems": 2,
    }
    rows = {"type": "array", "items": row, "minItems": 2, "maxItems": 2}
    desc = "a positive number s (s times I) or a 2x2 symmetric positive definite matrix"
    out: dict[str, Any] = {
        "anyOf": [number, rows] if not matrix_as_rows else [rows, number],
        "description": f"{bound.doc}: {desc}" if bound.doc else desc,
    }
    return out


def block_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema of one gains block (every key required)."""
    bounds = block_bounds(cls)
    return {
        "title": cls.__name__,
        "type": "object",
        "properties": {k: bound_schema(b) for k, b in bounds.items()},
        "required": list(bounds),
        "additionalProperties": False,
    }
