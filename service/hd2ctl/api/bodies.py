"""Request bodies on their way in: a size limit enforced before anything is parsed, JSON
only, and validation errors as FastAPI's 422 ``detail`` list naming the field (docs/api.md).

The API reads its bodies itself (:func:`read_json`) instead of letting FastAPI do it, so that
the answer to a body that is not JSON, or not of the documented media type, is the documented
one, and so that the reference's bounds can be the configured ones (api/schemas.py).
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping
from typing import Any, TypeVar

from fastapi import HTTPException, Request
from pydantic import BaseModel, TypeAdapter, ValidationError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hd2ctl.api.schemas import error_loc_msg

MAX_BODY_BYTES = 1 << 20  # 1 MiB: a 10 000-point piecewise reference is about 0.3 MB

T = TypeVar("T")


class BodyInvalidError(Exception):
    """A body that failed validation: ``detail`` is the 422's list."""

    def __init__(self, detail: list[dict[str, Any]]) -> None:
        super().__init__(detail)
        self.detail = detail


class BodySizeLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes, before the app reads it (a
    declared Content-Length is refused at once; a chunked body as soon as it goes over)."""

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send)
            return
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _TooLargeError
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLargeError:
            if not started:
                await self._refuse(send)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"detail": f"the request body is over {self.limit} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class _TooLargeError(Exception):
    pass


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


async def read_json(
    request: Request,
    adapter: TypeAdapter[T],
    *,
    context: Mapping[str, Any] | None = None,
    tags: Collection[str] = (),
) -> T:
    """The body validated by ``adapter``: 415 unless it is declared JSON (no Content-Type is
    taken as JSON), BodyInvalidError (422) when it is not JSON or not valid. ``tags`` are the
    discriminator values of a tagged union, left out of ``loc``."""
    content_type = request.headers.get("content-type")
    if content_type is not None and not _is_json(content_type):
        raise HTTPException(
            415, f"the body must be JSON (Content-Type: application/json), not {content_type}"
        )
    raw = await request.body()
    try:
        return adapter.validate_json(raw, context=dict(context or {}))
    except ValidationError as exc:
        raise BodyInvalidError(validation_detail(exc, tags=tags)) from None


def validation_detail(exc: ValidationError, *, tags: Collection[str] = ()) -> list[dict[str, Any]]:
    """pydantic's errors as the 422 ``detail``: loc from "body", the field named."""
    out = []
    for e in exc.errors():
        loc, msg = error_loc_msg(e)
        kind = e.get("type", "value_error")
        if loc and loc[0] in tags:
            loc = loc[1:]
        if kind == "json_invalid":
            msg = f"the body is not valid JSON: {msg.removeprefix('Invalid JSON: ')}"
        elif kind == "union_tag_invalid":
            expected = (e.get("ctx") or {}).get("expected_tags", "")
            loc, msg = ("mode",), f"must be one of {expected}, got {e['input'].get('mode')!r}"
        elif kind == "union_tag_not_found":
            loc, msg = ("mode",), "Field required"
        out.append({"loc": ["body", *loc], "msg": msg, "type": kind})
    return out


def body_schema(model: type[BaseModel] | TypeAdapter[Any]) -> dict[str, Any]:
    """The JSON Schema of a body, its ``$defs`` referenced as OpenAPI components."""
    ref = "#/components/schemas/{model}"
    if isinstance(model, TypeAdapter):
        return model.json_schema(ref_template=ref)
    return model.model_json_schema(ref_template=ref)
