"""schemathesis hooks (SCHEMATHESIS_HOOKS=schemathesis_hooks): the three rules of the request
bodies that JSON Schema cannot state, and that docs/api.md documents beside the schema.

schemathesis's positive cases are the bodies the OpenAPI schema accepts; the service refuses
(422, naming the field) those that break one of these rules, which the positive_data_acceptance
check would count as a rejected valid body. ``map_case`` brings a *positive* case within the
rules before it is sent, and touches nothing else (negative cases are sent as generated):

1. piecewise_linear points: times non-decreasing -> the points sorted by time;
2. a gain matrix given as a 2x2 list: symmetric positive definite, largest eigenvalue <= 1e9 ->
   the diagonal matrix of its diagonal's magnitudes (each in [1e-6, 1e9]);
3. the EKF block, merged onto the gains in force: p0 <= p_max -> a block that gives p0 or p_max
   gives both, p_max at least p0 (the in-force value of the other one is not known here);
4. a path's points at least 0.01 m apart (the last and the first too in a loop) -> the points
   put 5 cm apart on the x axis, their number and headings kept (that a loop has two points
   or more the schema states itself, with if/then).
"""

from __future__ import annotations

from typing import Any

import schemathesis

_MATRICES = ("P_v", "R_v", "P_i", "R_i")


def _diagonal(m: list[list[float]]) -> list[list[float]]:
    a, d = (min(1e9, max(1e-6, abs(float(m[i][i])))) for i in (0, 1))
    return [[a, 0.0], [0.0, d]]


def _within_rules(path: str, body: dict[str, Any]) -> dict[str, Any]:
    body = dict(body)
    if path == "/api/reference" and body.get("mode") == "path":
        return _spaced_path(body)
    if path == "/api/reference" and isinstance(body.get("points"), list):
        body["points"] = sorted(body["points"], key=lambda p: p[0])
    if path == "/api/gains":
        io = body.get("inverse_optimal")
        if isinstance(io, dict):
            body["inverse_optimal"] = {
                k: _diagonal(v) if k in _MATRICES and isinstance(v, list) else v
                for k, v in io.items()
            }
        ekf = body.get("ekf")
        if isinstance(ekf, dict) and (ekf.get("p0") is not None or ekf.get("p_max") is not None):
            p0 = ekf.get("p0") if ekf.get("p0") is not None else 100.0
            p_max = ekf.get("p_max") if ekf.get("p_max") is not None else 1e4
            body["ekf"] = {**ekf, "p0": p0, "p_max": max(p0, p_max)}
    return body


def _spaced_path(body: dict[str, Any]) -> dict[str, Any]:
    points = body.get("points")
    if not isinstance(points, list):
        return body
    spaced = [
        [0.05 * i, 0.0, *(p[2:3] if isinstance(p, list) else [])] for i, p in enumerate(points)
    ]
    return {**body, "points": spaced}


@schemathesis.hook
def map_case(context: Any, case: Any) -> Any:
    meta = case.meta
    positive = meta is not None and meta.generation.mode.is_positive
    if positive and isinstance(case.body, dict):
        case.body = _within_rules(case.operation.path, case.body)
    return case
