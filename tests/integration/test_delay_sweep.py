"""The delay and loss sweep's claims for the service's default scheme (docs/results.md, "Delay
and loss"): the sweep's own runs, in process, on two worker processes."""

from __future__ import annotations

import concurrent.futures as cf
from typing import Any

import pytest

import bounds
from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.sweep import SCHEMES, sweep_name, sweep_row, sweep_scenarios
from hd2ctl.robot.plant import PlantParams
from hd2ctl.runtime.engine import DEFAULT_SCHEME

pytestmark = [pytest.mark.integration, pytest.mark.slow]

DEFAULT = DEFAULT_SCHEME.value


def _row(sc: Scenario) -> dict[str, Any]:
    return sweep_row(sc, simulate(sc))


@pytest.fixture(scope="module")
def rows() -> dict[str, dict[str, Any]]:
    wanted = {
        sweep_name(d, loss, s)
        for d in (9, 21, 45)
        for loss in (0.0, 0.05, 0.2)
        for s in (DEFAULT, "aligned")
    } | {sweep_name(21, 0.0, "uncompensated")}
    scs = [sc for sc in sweep_scenarios(PlantParams(), 0) if sc.name in wanted]
    with cf.ProcessPoolExecutor(2) as pool:
        return {sc.name: r for sc, r in zip(scs, pool.map(_row, scs), strict=True)}


def test_every_row_names_its_scheme_and_only_the_default_is_marked(
    rows: dict[str, dict[str, Any]],
) -> None:
    assert DEFAULT in SCHEMES
    for name, r in rows.items():
        assert name.endswith(r["scheme"])
        assert r.get("default", False) is (r["scheme"] == DEFAULT)


def test_the_sweeps_figures_stay_within_the_measured_bounds(
    rows: dict[str, dict[str, Any]],
) -> None:
    """Deterministic (seed 0): bounds at 1.5x the figures measured (tests/bounds.toml): the
    default scheme at 21 ms and 45 ms, the aligned one at 21 ms, what 20 % loss adds to it,
    and how much worse the paper's uncompensated scheme is."""
    axes = ("x", "y", "theta")

    def t(d: int, loss: float, s: str) -> dict[str, float]:
        return dict(rows[sweep_name(d, loss, s)]["tracking_rmse"])

    a0, a20, u0 = t(21, 0.0, "aligned"), t(21, 0.2, "aligned"), t(21, 0.0, "uncompensated")
    bounds.check(
        "delay_sweep_default",
        {
            **{f"21ms_loss0.{k}": t(21, 0.0, DEFAULT)[k] for k in axes},
            **{f"21ms_loss20.{k}": t(21, 0.2, DEFAULT)[k] for k in axes},
            **{f"45ms_loss5.{k}": t(45, 0.05, DEFAULT)[k] for k in axes},
        },
    )
    bounds.check(
        "delay_sweep",
        {
            **{f"aligned_21ms.{k}": a0[k] for k in axes},
            **{f"loss20_over_lossless.{k}": a20[k] / a0[k] for k in axes},
        },
    )
    bounds.check(
        "delay_sweep_uncompensated", {f"over_aligned.{k}": u0[k] / a0[k] for k in ("x", "theta")}
    )


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_default_scheme_at_21_ms_tracks_within_half_a_millimetre_and_2_mrad(
    rows: dict[str, dict[str, Any]], loss: float
) -> None:
    # measured (seed 0, 2026-12-18): 0 %: 0.17 / 0.17 mm, 0.19 mrad; 20 %: 0.18 / 0.25, 0.79
    t = rows[sweep_name(21, loss, DEFAULT)]["tracking_rmse"]
    assert t["x"] < 0.5e-3 and t["y"] < 0.5e-3 and t["theta"] < 2e-3, t


def test_default_scheme_at_45_ms_with_5_percent_loss_tracks_within_a_millimetre(
    rows: dict[str, dict[str, Any]],
) -> None:
    t = rows[sweep_name(45, 0.05, DEFAULT)]["tracking_rmse"]  # measured 0.38 / 0.77 mm
    assert t["x"] < 1e-3 and t["y"] < 1e-3, t


@pytest.mark.parametrize("delay_ms", [9, 21, 45])
@pytest.mark.parametrize("loss", [0.0, 0.05, 0.2])
def test_default_scheme_is_never_more_than_10_percent_worse_than_aligned(
    rows: dict[str, dict[str, Any]], delay_ms: int, loss: float
) -> None:
    d = rows[sweep_name(delay_ms, loss, DEFAULT)]["tracking_rmse"]
    a = rows[sweep_name(delay_ms, loss, "aligned")]["tracking_rmse"]
    for k in ("x", "y", "theta"):
        assert d[k] <= 1.1 * a[k], (k, d, a)
