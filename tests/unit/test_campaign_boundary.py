"""A campaign's draws reach the plant only: the laptop side (identifier, controllers, engine)
is built from the same arguments in every run, whatever the plant, the delay or the loss
(docs/campaign.md, "What the laptop side is told").

The static half of the wall is tests/unit/test_model_free_boundary.py: no module of the
laptop side imports hd2ctl.robot, so none can import the campaign's modules (they do). This
file checks the dynamic half: closed_loop.simulate builds the engine through
``build_engine``, which is watched here (and still called) while real runs go through
:func:`~hd2ctl.experiments.campaign_run.run_case`.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import pytest

import hd2ctl.experiments.closed_loop as closed_loop
from hd2ctl.experiments.campaign_run import run_case
from hd2ctl.experiments.campaign_spec import PLANT_KEYS, parse_spec
from hd2ctl.experiments.comparison import TUNED_BY_REGIME
from hd2ctl.robot.plant import PlantParams
from hd2ctl.types import Geometry

SPEC = """
[run]
duration_s = 0.3
transient_s = 0.1
controllers = ["inverse_optimal", "super_twisting"]
[plant]
m = { dist = "log-uniform", factor = [0.5, 2.0] }
I = { dist = "log-uniform", factor = [0.5, 2.0] }
d = { dist = "log-uniform", factor = [0.5, 3.0] }
R_a = { dist = "log-uniform", factor = [0.5, 2.0] }
k_t = { dist = "log-uniform", factor = [0.8, 1.25] }
u_max = { dist = "uniform", low = 21.0, high = 25.2 }
[link]
delay_ms = { dist = "uniform", low = 0.0, high = 45.0 }
loss_rate = { dist = "uniform", low = 0.0, high = 0.2 }
"""


def test_the_laptop_side_is_built_from_the_same_arguments_in_every_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    spec = parse_spec(SPEC)
    built: list[tuple[Any, ...]] = []
    real = closed_loop.build_engine

    def watched(geometry: Any, T: Any, settings: Any, controller: Any, *, seed: int) -> Any:
        built.append((geometry, T, settings, controller))
        return real(geometry, T, settings, controller, seed=seed)

    monkeypatch.setattr(closed_loop, "build_engine", watched)
    runs = range(4)
    rows = [run_case(spec, 3, i, c) for i in runs for c in spec.controllers]
    assert len(built) == len(rows) == 8
    # the plants differed in every drawn key ...
    for key in ("m", "I", "d", "R_a", "k_t", "u_max"):
        assert len({r[key] for r in rows}) == len(runs), key
    assert len({r["delay_ms"] for r in rows}) == len(runs)
    # ... and the laptop side got the same geometry, period and settings every time
    geometries, periods, settings, controllers = zip(*built, strict=True)
    assert set(geometries) == {Geometry(r=PlantParams().r, R=PlantParams().R)}
    assert set(periods) == {spec.T}
    assert all(s == TUNED_BY_REGIME[spec.gains] for s in settings)
    assert list(controllers) == [c for _ in runs for c in spec.controllers]
    for args in built:
        assert not any(isinstance(a, PlantParams) for a in args)
    # nothing the laptop side is configured with is named like a plant parameter but r, R
    names = {f.name for f in fields(Geometry)} | {f.name for f in fields(settings[0])}
    assert names & set(PLANT_KEYS) == {"r", "R"}
