"""The accuracy bounds of the tests, read from tests/bounds.toml (one place for all of them).

Every accuracy figure a test asserts (tracking per axis, identification per state, the fault
suite's and the integration tests' tracking, delay) is checked here against a bound that
sits beside the figure it was set from::

    bounds.check("engine_closed_loop", {"inverse_optimal.x": rmse_x, ...})

``check`` records every figure first (to the JSON-lines file named by ``HD2TEST_BOUNDS_OUT``,
when set) and then fails the test, naming each figure, its bound and the measured figure the
bound was set from. With ``HD2TEST_BOUNDS_MEASURE=1`` it records and never fails: that is how
tests/bench/measure_bounds.py re-measures every figure (the figure is the one the test
itself computes, not a copy of its code) and re-sets the bounds with ``--write``.

A group of bounds in bounds.toml (a table) names the test that asserts it (``test``), how a
figure compares with its bound (``kind``: "max", the figure must stay below; "min", above),
and the ``margin`` the script sets the bound with (bound = margin x measured for "max",
measured / margin for "min"; ``margin = 0`` marks a claim fixed by the docs that the script
reports but does not move). Each figure is an inline table ``{ bound = ..., measured = ... }``.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

PATH = Path(__file__).resolve().parent / "bounds.toml"
OUT_ENV = "HD2TEST_BOUNDS_OUT"
MEASURE_ENV = "HD2TEST_BOUNDS_MEASURE"


@dataclass(frozen=True)
class Figure:
    group: str
    name: str
    bound: float
    measured: float | None
    kind: str  # "max" | "min"

    def holds(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return value < self.bound if self.kind == "max" else value > self.bound


@cache
def table() -> dict[str, Any]:
    with PATH.open("rb") as f:
        return tomllib.load(f)


def group(name: str) -> dict[str, Any]:
    try:
        g: dict[str, Any] = table()[name]
    except KeyError:
        raise KeyError(f"no group [{name}] in {PATH.name}") from None
    return g


def figure(group_name: str, name: str) -> Figure:
    g = group(group_name)
    entry = g.get(name)
    if not isinstance(entry, dict) or "bound" not in entry:
        raise KeyError(
            f"no bound for {group_name}.{name} in {PATH.name}: "
            "python tests/bench/measure_bounds.py --write sets it from a measurement"
        )
    measured = entry.get("measured")
    return Figure(
        group_name,
        name,
        float(entry["bound"]),
        None if measured is None else float(measured),
        str(g.get("kind", "max")),
    )


def bound(group_name: str, name: str) -> float:
    return figure(group_name, name).bound


def measuring() -> bool:
    return os.environ.get(MEASURE_ENV, "") == "1"


def record(group_name: str, values: Mapping[str, float | None]) -> None:
    """Append the figures to the file named by HD2TEST_BOUNDS_OUT (when set)."""
    out = os.environ.get(OUT_ENV)
    if not out:
        return
    test = os.environ.get("PYTEST_CURRENT_TEST", "").rsplit(" (", 1)[0]
    with open(out, "a", encoding="utf-8") as f:
        for name, value in values.items():
            row = {"group": group_name, "figure": name, "value": value, "test": test}
            f.write(json.dumps(row) + "\n")


def failures(group_name: str, values: Mapping[str, float | None]) -> list[str]:
    """Record the figures; the ones outside their bounds, described (empty: all hold, or
    measuring)."""
    record(group_name, values)
    if measuring():
        return []
    bad = []
    for name, value in values.items():
        fig = figure(group_name, name)
        if value is None or not fig.holds(float(value)):
            side = "<" if fig.kind == "max" else ">"
            bad.append(
                f"{group_name}.{name} = {value!r}, bound {side} {fig.bound:.3g} "
                f"(set from a measured {fig.measured:.3g})"
                if fig.measured is not None
                else f"{group_name}.{name} = {value!r}, bound {side} {fig.bound:.3g}"
            )
    return bad


def check(group_name: str, values: Mapping[str, float | None]) -> None:
    """Record the figures, then fail the test on any outside its bound."""
    bad = failures(group_name, values)
    assert not bad, "; ".join(bad)
