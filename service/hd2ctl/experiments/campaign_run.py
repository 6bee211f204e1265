"""One run of a campaign: its draws from (seed, index) alone, its scenario, its row.

:func:`draw` gives run ``index``'s plant, delay, loss and profile; each number has its own
random stream, ``SeedSequence(seed, spawn_key=(index, crc32(name)))``, so a run's draws do
not depend on the worker, on the order, or on which other keys the spec draws. The run's
own seed (sensor noise, each direction's loss, the identifier's initial weights,
closed_loop.simulate) comes from the stream named ``run_seed`` the same way. Every
controller of the spec runs on the same draws and seed: the comparison is paired.

:func:`run_case` is the pure function the campaign submits (to local processes or to a Dask
cluster): one :func:`~hd2ctl.experiments.closed_loop.simulate` of the scenario that
:func:`scenario_for` builds, and its row. The laptop side of the scenario is built from
``spec.gains`` (the same ``ControllerSettings`` for every run), the sample time and the
plant's geometry r, R; the drawn parameters go to the plant only (closed_loop.py keeps that
wall).
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from hd2ctl.experiments.campaign_spec import (
    CAMPAIGN_PROFILES,
    PLANT_KEYS,
    CampaignSpec,
    Choice,
    Distribution,
)
from hd2ctl.experiments.closed_loop import Scenario, Trace, simulate
from hd2ctl.experiments.comparison import TUNED_BY_REGIME
from hd2ctl.experiments.metrics import identification_rmse, max_abs_u, tracking_rmse
from hd2ctl.experiments.reproduce import saturated_fraction
from hd2ctl.robot.plant import PlantParams, SensorModel
from hd2ctl.types import STATE_NAMES

RMSE_COLUMNS: Final = ("rmse_x_m", "rmse_y_m", "rmse_theta_rad")


@dataclass(frozen=True, slots=True)
class Draw:
    """What run ``index`` of a campaign drew (the far side of the link only)."""

    index: int
    run_seed: int
    plant: PlantParams
    delay_ms: float
    delay_up_ticks: int
    delay_down_ticks: int
    loss_model: str
    loss_rate: float
    profile: str

    @property
    def loss_up(self) -> float:
        return self.loss_rate if self.loss_model in ("both", "uplink") else 0.0

    @property
    def loss_down(self) -> float:
        return self.loss_rate if self.loss_model in ("both", "downlink") else 0.0


def _stream(seed: int, index: int, name: str) -> np.random.Generator:
    ss = np.random.SeedSequence(seed, spawn_key=(index, zlib.crc32(name.encode())))
    return np.random.default_rng(ss)


def _number(d: Distribution, seed: int, index: int, name: str) -> float:
    return d.at(float(_stream(seed, index, name).random())) if d.drawn else d.low


def _choice(c: Choice, seed: int, index: int, name: str) -> str:
    if not c.drawn:
        return c.options[0]
    return c.options[int(_stream(seed, index, name).integers(len(c.options)))]


def draw(spec: CampaignSpec, seed: int, index: int) -> Draw:
    """Run ``index``'s draws: a function of (spec, seed, index) alone."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got {seed}, {index}")
    plant = PlantParams(**{k: _number(spec.plant[k], seed, index, k) for k in PLANT_KEYS})
    delay_ms = _number(spec.delay_ms, seed, index, "delay_ms")
    ticks = round(delay_ms * 1e-3 / spec.T)
    run_seed = int(
        np.random.SeedSequence(seed, spawn_key=(index, zlib.crc32(b"run_seed"))).generate_state(1)[
            0
        ]
    )
    return Draw(
        index=index,
        run_seed=run_seed,
        plant=plant,
        delay_ms=delay_ms,
        # split as the delay sweep does: the odd tick on the telemetry
        delay_up_ticks=ticks // 2,
        delay_down_ticks=ticks - ticks // 2,
        loss_model=_choice(spec.loss_model, seed, index, "loss_model"),
        loss_rate=_number(spec.loss_rate, seed, index, "loss_rate"),
        profile=_choice(spec.profile, seed, index, "profile"),
    )


def scenario_for(spec: CampaignSpec, d: Draw, controller: str) -> Scenario:
    """The closed-loop scenario of a draw: the draw on the far side, the spec's gains on the
    laptop side."""
    settings = TUNED_BY_REGIME[spec.gains]
    return Scenario(
        f"campaign_{d.index}_{controller}",
        controller,
        T=spec.T,
        duration=spec.duration_s,
        transient=spec.transient_s,
        profile=CAMPAIGN_PROFILES[d.profile],
        plant=d.plant,
        settings=settings,
        sensor=SensorModel.hd2_like() if spec.sensor == "hd2_like" else None,
        delay_up=d.delay_up_ticks,
        delay_down=d.delay_down_ticks,
        loss_up=d.loss_up,
        loss_down=d.loss_down,
        seed=d.run_seed,
        description=f"campaign run {d.index}",
    )


def failure_of(spec: CampaignSpec, rmse: dict[str, float], fault_ticks: int) -> str:
    """Why a run failed ("" when it did not): a fault, or the first RMSE above its bound."""
    if fault_ticks:
        return "fault"
    bounds = spec.failure
    for key, bound in (
        ("x", bounds.rmse_x_m),
        ("y", bounds.rmse_y_m),
        ("theta", bounds.rmse_theta_rad),
    ):
        v = rmse[key]
        if not math.isfinite(v) or v > bound:
            return f"rmse_{key}"
    return ""


def row_of(
    spec: CampaignSpec, d: Draw, controller: str, tr: Trace | None, wall_s: float, error: str = ""
) -> dict[str, Any]:
    """The row of one run (SI units): its draws, its figures, and whether it failed; a run
    whose simulation raised (``tr`` None) has no figures and fails with ``error``."""
    nan = math.nan
    if tr is None:
        rmse = {"x": nan, "y": nan, "theta": nan}
        ident = dict.fromkeys(STATE_NAMES, nan)
        fault_ticks, first_fault, u_max, saturated, lost = 0, nan, nan, nan, nan
        failure = f"error: {error}"
    else:
        rmse = tracking_rmse(tr, spec.transient_s)
        ident = identification_rmse(tr, spec.transient_s)
        fault_ticks = int(tr.fault.sum())
        first_fault = float(tr.t[np.argmax(tr.fault > 0)]) if fault_ticks else nan
        u_max = max_abs_u(tr)
        saturated = saturated_fraction(tr, TUNED_BY_REGIME[spec.gains].u_limit)
        lost = float(tr.lost.mean())
        failure = failure_of(spec, rmse, fault_ticks)
    row = {
        "run": d.index,
        "controller": controller,
        "run_seed": d.run_seed,
        **{k: getattr(d.plant, k) for k in PLANT_KEYS},
        "delay_ms": d.delay_ms,
        "delay_up_ticks": d.delay_up_ticks,
        "delay_down_ticks": d.delay_down_ticks,
        "loss_model": d.loss_model,
        "loss_rate": d.loss_rate,
        "profile": d.profile,
        "rmse_x_m": rmse["x"],
        "rmse_y_m": rmse["y"],
        "rmse_theta_rad": rmse["theta"],
        **{f"ident_rmse_{k}": ident[k] for k in STATE_NAMES},
        "max_abs_u_v": u_max,
        "saturated_fraction": saturated,
        "lost_fraction": lost,
        "fault_ticks": fault_ticks,
        "first_fault_s": first_fault,
        "failed": bool(failure),
        "failure": failure,
        "wall_time_s": wall_s,
    }
    # a figure that cannot be computed (no sample after the transient, no fault) is null
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


def run_case(spec: CampaignSpec, seed: int, index: int, controller: str) -> dict[str, Any]:
    """Draw run ``index``, simulate it with ``controller``, return its row (pure but for
    ``wall_time_s``)."""
    d = draw(spec, seed, index)
    sc = scenario_for(spec, d, controller)
    t0 = time.perf_counter()
    try:
        tr = simulate(sc)
    except Exception as exc:  # a run that raises is a failed run with its reason: the next
        # runs go on (the same draws raise the same way, so a resume gives the same row)
        return row_of(
            spec, d, controller, None, time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"
        )
    return row_of(spec, d, controller, tr, time.perf_counter() - t0)
