"""The OpenAPI document's PUT /api/reference body states what the service accepts: a body the
schema accepts is accepted (issue 18), down to the path rule JSON Schema can state, a loop of
two points or more. Checked with jsonschema (Draft 2020-12, OpenAPI 3.1's dialect) on the
document FastAPI serves, against the validator the service runs."""

from __future__ import annotations

from typing import Any

import jsonschema
import pytest
from pydantic import ValidationError

from hd2ctl.api.app import create_app
from hd2ctl.api.schemas import REFERENCE
from hd2ctl.config import ServiceConfig


def _body_schema() -> dict[str, Any]:
    app = create_app(service=None, config=ServiceConfig())  # type: ignore[arg-type]
    doc = app.openapi()  # what GET /openapi.json serves
    body = doc["paths"]["/api/reference"]["put"]["requestBody"]["content"]["application/json"]
    return {**body["schema"], "components": doc["components"]}


@pytest.mark.parametrize(
    ("body", "accepted"),
    [
        ({"mode": "path", "points": [[0.0, 0.0]], "speed": 0.3}, True),
        ({"mode": "path", "points": [[0.0, 0.0]], "speed": 0.3, "loop": False}, True),
        ({"mode": "path", "points": [[0.0, 0.0], [1.0, 0.0]], "speed": 0.3, "loop": True}, True),
        ({"mode": "path", "points": [[0.0, 0.0]], "speed": 0.3, "loop": True}, False),
    ],
)
def test_a_loop_of_one_point_is_refused_by_the_schema_as_by_the_service(
    body: dict[str, Any], accepted: bool
) -> None:
    schema_ok = jsonschema.Draft202012Validator(_body_schema()).is_valid(body)
    try:
        REFERENCE.validate_python(body, context={"v_max": 0.8, "omega_max": 2.0})
        service_ok = True
    except ValidationError:
        service_ok = False
    assert (schema_ok, service_ok) == (accepted, accepted)
