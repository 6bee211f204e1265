"""The paper's comparison, settled over many seeds in two regimes (docs/results.md,
"The comparison over seeds").

Two regimes, each on the comparison's references (COMPARISON_PROFILE, 20 s):

* ``noise_free``: T = 1 ms, no noise, no delay, no loss (the paper's simulation comparison);
* ``realtime``: T = 3 ms, the HD2 sensor model (noise and quantisation), one tick of delay
  each way, 5 % loss each way, +40 % mass and +50 % friction from 10 s, the service's
  default delay scheme.

Each controller of :data:`CONTROLLERS` runs with the gains the same grid search found for it
in that regime (:data:`TUNED_BY_REGIME`, ``tests/bench/tune_comparison.py``), on the seeds
given; a seed fixes the identifier's initial weights and every random stream of the run
(sensor noise, and each direction's loss, drawn independently: closed_loop.simulate), so two
runs that differ only in the controller see the same noise and lose the same packets.

Figures per run (:func:`run_figures`): tracking RMSE after the transient and over the whole
run, and the effort: RMS of the command's step Delta u and its total variation per second,
both over the scored interval. :func:`summarise` gives their median and 10th and 90th
percentiles over the seeds.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any, Final

import numpy as np

from hd2ctl.experiments.closed_loop import ControllerSettings, Scenario, Trace
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.scenarios import COMPARISON_PROFILE, TUNED, TUNED_REALTIME
from hd2ctl.robot.plant import ParameterChange, PlantParams, SensorModel

CONTROLLERS: Final = ("inverse_optimal", "super_twisting", "super_twisting_kinematic", "pi_speed")
REGIMES: Final = ("noise_free", "realtime")
DURATION_S: Final = 20.0
TRANSIENT_S: Final = 3.0
DEFAULT_SEEDS: Final = tuple(range(10))

TUNED_BY_REGIME: Final[dict[str, ControllerSettings]] = {
    "noise_free": TUNED,
    "realtime": TUNED_REALTIME,
}
"""Each regime's settings: the grid bests of tests/bench/tune_comparison.py (scenarios.py)."""


def regime_scenario(
    regime: str,
    controller: str,
    seed: int,
    *,
    plant: PlantParams | None = None,
    settings: ControllerSettings | None = None,
) -> Scenario:
    """One run of the comparison: ``controller`` in ``regime`` on ``seed``."""
    plant = plant or PlantParams()
    s = settings or TUNED_BY_REGIME[regime]
    common = dict(
        controller=controller,
        duration=DURATION_S,
        profile=COMPARISON_PROFILE,
        plant=plant,
        settings=s,
        transient=TRANSIENT_S,
        seed=seed,
    )
    name = f"multiseed_{regime}_{controller}_seed{seed}"
    if regime == "noise_free":
        return Scenario(name, T=1e-3, description="T = 1 ms, noise-free", **common)  # type: ignore[arg-type]
    if regime == "realtime":
        return Scenario(
            name,
            T=3e-3,
            sensor=SensorModel.hd2_like(),
            delay_up=1,
            delay_down=1,
            loss_up=0.05,
            loss_down=0.05,
            parameter_change=ParameterChange(
                10.0, replace(plant, m=plant.m * 1.4, d=plant.d * 1.5)
            ),
            description="T = 3 ms, HD2 sensors, 1 + 1 tick delay, 5 % loss each way, "
            "+40 % mass and +50 % friction at 10 s",
            **common,  # type: ignore[arg-type]
        )
    raise ValueError(f"unknown regime {regime!r} (known: {', '.join(REGIMES)})")


def comparison_scenarios(seeds: Sequence[int], plant: PlantParams | None = None) -> list[Scenario]:
    return [
        regime_scenario(regime, ctrl, seed, plant=plant)
        for regime in REGIMES
        for ctrl in CONTROLLERS
        for seed in seeds
    ]


def effort(tr: Trace, transient: float) -> dict[str, float]:
    """RMS of Delta u (V) and the total variation of u per second (V/s, both motors summed),
    over the ticks after ``transient``."""
    m = tr.t[1:] >= transient
    du = np.diff(tr.u, axis=0)[m]
    span = float(tr.t[-1] - transient) if m.any() else 0.0
    return {
        "rms_du": float(np.sqrt(np.mean(du**2))) if du.size else float("nan"),
        "tv_u_per_s": float(np.abs(du).sum() / span) if span > 0 else float("nan"),
    }


def run_figures(sc: Scenario, tr: Trace) -> dict[str, float]:
    """Tracking after the transient (x, y, theta), over the whole run (*_whole), effort."""
    after = tracking_rmse(tr, sc.transient)
    whole = tracking_rmse(tr, 0.0)
    return {
        **after,
        **{f"{k}_whole": v for k, v in whole.items()},
        **effort(tr, sc.transient),
    }


def regime_of(sc: Scenario) -> str:
    """The regime of a scenario made by :func:`regime_scenario`."""
    for regime in REGIMES:
        if sc.name.startswith(f"multiseed_{regime}_"):
            return regime
    raise ValueError(f"{sc.name!r} is not a run of the comparison over seeds")


def comparison_row(sc: Scenario, tr: Trace) -> dict[str, Any]:
    """One run of the comparison: its regime, controller, seed and figures (SI units)."""
    return {"regime": regime_of(sc), "controller": sc.controller, "seed": sc.seed,
            **run_figures(sc, tr)}  # fmt: skip


FIGURES: Final = ("x", "y", "theta", "x_whole", "y_whole", "theta_whole", "rms_du", "tv_u_per_s")


def _stats(values: Iterable[float]) -> dict[str, float | None]:
    a = np.array([v for v in values if np.isfinite(v)])
    if not a.size:
        return {"median": None, "p10": None, "p90": None}
    return {
        "median": float(np.median(a)),
        "p10": float(np.percentile(a, 10)),
        "p90": float(np.percentile(a, 90)),
    }


def summarise(rows: Sequence[Mapping[str, Any]], seeds: Sequence[int]) -> dict[str, Any]:
    """results.json "comparison_multiseed": per regime and controller, each figure's median
    and 10th / 90th percentiles over the seeds; ``rows`` are {"regime", "controller",
    "seed", **run_figures}."""
    out: dict[str, Any] = {
        "seeds": list(seeds),
        "duration_s": DURATION_S,
        "transient_s": TRANSIENT_S,
        "regimes": {},
    }
    for regime in REGIMES:
        per: dict[str, Any] = {}
        for ctrl in CONTROLLERS:
            mine = [r for r in rows if r["regime"] == regime and r["controller"] == ctrl]
            if mine:
                per[ctrl] = {k: _stats(r[k] for r in mine) for k in FIGURES}
        if per:
            out["regimes"][regime] = per
    return out
