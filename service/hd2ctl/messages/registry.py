"""The controller registry as a message (GET /api/controllers): what the dashboard builds
its gain editor from, and what a script can read to know the controllers and the bounds of
every gain (control/registry.py, hd2ctl/bounds.py)."""

from __future__ import annotations

from msgspec import Struct

from hd2ctl.bounds import block_bounds, block_defaults
from hd2ctl.control.registry import CONTROLLERS, SHARED_BLOCKS, block_title, gain_blocks
from hd2ctl.messages.gains import GainValue

__all__ = ["ControllerInfo", "Controllers", "GainBlockInfo", "GainField", "controllers"]


class GainField(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One gain: low < value <= high (low <= value when ``low_closed``); a ``matrix`` is a
    2x2 symmetric positive definite matrix or a positive number s (s I), ``high`` bounding
    its largest eigenvalue."""

    name: str
    unit: str
    doc: str
    low: float
    high: float
    low_closed: bool
    matrix: bool
    default: GainValue


class GainBlockInfo(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    name: str
    title: str
    shared: bool
    fields: tuple[GainField, ...]


class ControllerInfo(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    name: str
    title: str
    doc: str
    blocks: tuple[str, ...]


class Controllers(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Every registered controller and every gains block, in registry order."""

    controllers: tuple[ControllerInfo, ...]
    blocks: tuple[GainBlockInfo, ...]


def controllers() -> Controllers:
    """The registry, described."""
    blocks = []
    for name, cls in gain_blocks().items():
        defaults = block_defaults(cls)
        fields = tuple(
            GainField(
                name=key,
                unit=b.unit,
                doc=b.doc,
                low=b.low,
                high=b.high,
                low_closed=b.low_closed,
                matrix=b.matrix,
                default=defaults[key],
            )
            for key, b in block_bounds(cls).items()
        )
        blocks.append(
            GainBlockInfo(
                name=name, title=block_title(name), shared=name in SHARED_BLOCKS, fields=fields
            )
        )
    return Controllers(
        controllers=tuple(
            ControllerInfo(name=e.name, title=e.title, doc=e.doc, blocks=e.blocks)
            for e in CONTROLLERS.values()
        ),
        blocks=tuple(blocks),
    )
