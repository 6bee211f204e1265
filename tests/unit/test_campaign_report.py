"""A campaign's summary and figures (experiments/campaign_report.py) and its row store
(campaign_store.py), on rows made here with known figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from hd2ctl.experiments.campaign_report import summarise, write_figures
from hd2ctl.experiments.campaign_run import draw
from hd2ctl.experiments.campaign_spec import PLANT_KEYS, parse_spec
from hd2ctl.experiments.campaign_store import SCHEMA, RowStore
from hd2ctl.types import STATE_NAMES

SPEC = parse_spec(
    """
[run]
controllers = ["inverse_optimal", "super_twisting"]
profile = ["comparison", "realtime_2"]
[plant]
d = { dist = "log-uniform", low = 0.4, high = 2.4 }
[link]
delay_ms = { dist = "uniform", low = 0.0, high = 45.0 }
"""
)


def _rows(n: int) -> list[dict[str, Any]]:
    """Rows of n draws: super-twisting's RMSE x grows with d and fails above d = 1.2."""
    rows = []
    for i in range(n):
        dr = draw(SPEC, 0, i)
        for c in SPEC.controllers:
            x = 1e-5 * (1 + i) if c == "inverse_optimal" else 0.01 * dr.plant.d / 1.2
            failure = "rmse_x" if x > SPEC.failure.rmse_x_m else ""
            rows.append({
                "run": i, "controller": c, "run_seed": dr.run_seed,
                **{k: getattr(dr.plant, k) for k in PLANT_KEYS},
                "delay_ms": dr.delay_ms, "delay_up_ticks": dr.delay_up_ticks,
                "delay_down_ticks": dr.delay_down_ticks, "loss_model": dr.loss_model,
                "loss_rate": dr.loss_rate, "profile": dr.profile,
                "rmse_x_m": x, "rmse_y_m": x / 2, "rmse_theta_rad": None if i == 0 else x,
                **{f"ident_rmse_{k}": 0.0 for k in STATE_NAMES},
                "max_abs_u_v": 24.0, "saturated_fraction": 0.0, "lost_fraction": 0.0,
                "fault_ticks": 0, "first_fault_s": None, "failed": bool(failure),
                "failure": failure, "wall_time_s": 1.0,
            })  # fmt: skip
    return rows


def test_the_summary_gives_each_controllers_percentiles_and_failure_region() -> None:
    rows = _rows(200)
    table = pa.Table.from_pylist(rows, schema=SCHEMA)
    s = summarise(table, SPEC, runs=150, seed=0)  # the rows of runs 150-199 are left out
    assert (s["runs"], s["rows"]) == (150, 300)
    io, st = s["per_controller"]["inverse_optimal"], s["per_controller"]["super_twisting"]
    x_io = np.array([1e-5 * (1 + i) for i in range(150)])
    assert io["tracking_rmse"]["x"] == {
        "p50": pytest.approx(np.percentile(x_io, 50)),
        "p90": pytest.approx(np.percentile(x_io, 90)),
        "p99": pytest.approx(np.percentile(x_io, 99)),
    }
    assert io["failed"] == 0 and io["rmse_not_finite"] == 1  # run 0's theta is null
    assert io["tracking_rmse"]["theta"]["p50"] == pytest.approx(np.percentile(x_io[1:], 50))
    d = np.array([r["d"] for r in rows if r["controller"] == "super_twisting"][:150])
    assert st["failed"] == int((d > 1.2).sum()) == s["failed"] == s["failed_runs"] > 0
    assert st["failures"] == {"rmse_x": st["failed"]}
    region = st["failure_region"]["d"]
    # sixths of the log range of d: the edges, and every row above 1.2 failed
    assert region["edges"][0] == pytest.approx(0.4) and region["edges"][-1] == pytest.approx(2.4)
    assert region["edges"][3] == pytest.approx(math.sqrt(0.4 * 2.4))
    assert sum(region["rows"]) == 150
    assert region["failed_share"][:3] == [0.0, 0.0, 0.0]  # below 0.98: none fail
    assert region["failed_share"][-1] == 1.0  # above 1.78: all fail
    assert set(st["failure_region"]["delay_ms"]["failed_share"]) != {0.0}
    assert set(st["failure_region"]["profile"]) == {"comparison", "realtime_2"}


def test_the_figures_are_written_for_the_drawn_numbers(tmp_path: Path) -> None:
    table = pa.Table.from_pylist(_rows(30), schema=SCHEMA)
    paths = write_figures(table, SPEC, 30, tmp_path)
    names = sorted(Path(p).name for p in paths)
    assert names == ["failure_pairs.png", "failure_region.png", "rmse_theta.png",
                     "rmse_x.png", "rmse_y.png"]  # fmt: skip
    for p in paths:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_store_keeps_each_row_once_across_parts_and_runs_file(tmp_path: Path) -> None:
    rows = _rows(4)
    store = RowStore(tmp_path)
    store.open({"seed": 0, "spec": SPEC.as_dict()}, "")
    for r in rows[:5]:
        store.add(r)
    store.flush()
    assert store.done() == {(r["run"], r["controller"]) for r in rows[:5]}
    store.compact()  # runs.parquet with 5 rows, no parts
    again = RowStore(tmp_path)
    again.open({"seed": 0, "spec": SPEC.as_dict()}, "")
    for r in rows[3:]:  # two of them already in runs.parquet (a resume cut before its end)
        again.add(r)
    again.flush()
    (tmp_path / "parts" / "part-000099.tmp").write_bytes(b"half a part")  # never renamed
    table = again.read()
    assert table.num_rows == len(rows)
    assert table.column("run").to_pylist() == [0, 0, 1, 1, 2, 2, 3, 3]
