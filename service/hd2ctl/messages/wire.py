"""The one codec of the message set: compact JSON through msgspec, for the process boundary
(runtime/ipc.py), the browser (api/app.py) and the recordings (recordings/writer.py).

The NaN rule, written once: **a non-finite float (NaN, +inf, -inf) is ``null`` on the wire**
(JSON has neither), and every field that can carry one is typed ``float | None``, so it
decodes as None. msgspec's encoder applies the rule itself, at any depth, in structs, lists
and plain dicts alike; nothing walks a message to replace NaN by hand.

Schemas: :func:`json_schema` gives the JSON Schema (draft 2020-12) of a message type with its
``$ref`` references inlined (Foxglove and the MCAP channels get one self-contained object);
:func:`schema_components` the same for an OpenAPI document.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Final, TypeVar

import msgspec

from hd2ctl.messages.gains import GainsState

T = TypeVar("T")

__all__ = [
    "DecodeError",
    "decode",
    "decoder",
    "encode",
    "inline_refs",
    "json_schema",
    "schema_components",
    "to_builtins",
    "union_decoder",
]

DecodeError = msgspec.DecodeError


def _enc_hook(obj: object) -> object:
    """What msgspec does not know: the gains (flat, docs/api.md) and numpy values."""
    if isinstance(obj, GainsState):
        return obj.wire()
    tolist = getattr(obj, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _dec_hook(kind: type, obj: object) -> object:
    if kind is GainsState:
        return GainsState.from_wire(obj)
    raise NotImplementedError(f"cannot decode {kind!r}")


def _schema_hook(kind: type) -> dict[str, object]:
    if kind is GainsState:
        return GainsState.json_schema()
    raise NotImplementedError(f"no schema for {kind!r}")


_ENCODER: Final = msgspec.json.Encoder(enc_hook=_enc_hook)


def encode(message: object) -> bytes:
    """Compact JSON of a message (or of any JSON-able value); non-finite floats as null."""
    return _ENCODER.encode(message)


def decoder(kind: type[T]) -> Callable[[bytes | str], T]:
    """A decoder of ``kind`` (reuse it: building one costs more than decoding a frame).
    Raises :class:`DecodeError` (a ValueError) for bytes that are not such a message."""
    dec: msgspec.json.Decoder[T] = msgspec.json.Decoder(kind, dec_hook=_dec_hook)
    return dec.decode


def union_decoder(kinds: object) -> Callable[[bytes | str], object]:
    """A decoder of a union of message types (tagged): narrow what it gives with isinstance."""
    dec: msgspec.json.Decoder[object] = msgspec.json.Decoder(kinds, dec_hook=_dec_hook)
    return dec.decode


def decode(data: bytes, kind: type[T]) -> T:
    """One message of ``kind`` (for the hot paths, build a :func:`decoder` once)."""
    return msgspec.json.decode(data, type=kind, dec_hook=_dec_hook)


def to_builtins(message: object) -> Any:
    """The message as JSON-able Python values (dicts, lists, numbers; NaN kept as NaN)."""
    return msgspec.to_builtins(message, enc_hook=_enc_hook)


def _inline(node: Any, defs: Mapping[str, Any]) -> Any:
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            target = _inline(copy.deepcopy(defs[ref.removeprefix("#/$defs/")]), defs)
            rest = {k: _inline(v, defs) for k, v in node.items() if k != "$ref"}
            return {**target, **rest}
        return {k: _inline(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def inline_refs(schema: Mapping[str, Any]) -> dict[str, Any]:
    """``schema`` with every ``#/$defs/...`` reference replaced by its definition."""
    body = dict(schema)
    defs = body.pop("$defs", {})
    out: dict[str, Any] = _inline(body, defs)
    return out


def json_schema(kind: object, *, title: str | None = None) -> dict[str, Any]:
    """The JSON Schema of a message type, every ``$ref`` inlined (no type is recursive)."""
    raw = msgspec.json.schema(kind, schema_hook=_schema_hook)
    defs = raw.pop("$defs", {})
    schema: dict[str, Any] = _inline(raw, defs)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    if title is not None:
        schema["title"] = title
    return schema


def schema_components(
    kinds: Iterable[object], ref_template: str = "#/components/schemas/{name}"
) -> tuple[tuple[dict[str, Any], ...], dict[str, Any]]:
    """The schemas of ``kinds`` as references into ``components`` (an OpenAPI document's)."""
    schemas, components = msgspec.json.schema_components(
        tuple(kinds), schema_hook=_schema_hook, ref_template=ref_template
    )
    return tuple(schemas), components
