"""Response bodies that are messages of the set (hd2ctl/messages), and their OpenAPI entry."""

from __future__ import annotations

from typing import Any

from fastapi.responses import JSONResponse

from hd2ctl.messages import encode

__all__ = ["MessageResponse", "json_response"]


class MessageResponse(JSONResponse):
    """A message of the set as the response body, through its codec (the NaN rule)."""

    def render(self, content: object) -> bytes:
        return encode(content)


def json_response(name: str) -> dict[int | str, dict[str, Any]]:
    """The 200 answer's schema: the component ``name`` (api/app.py puts the message set's
    schemas there)."""
    ref = {"$ref": f"#/components/schemas/{name}"}
    return {200: {"content": {"application/json": {"schema": ref}}}}
