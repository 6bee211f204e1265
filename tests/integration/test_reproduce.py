"""``hd2ctl reproduce`` as a user runs it: a subprocess, its files, its exit codes.

The run is shortened to two scenarios (``--only``) to stay well under a minute.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import pytest

import bounds
from hd2ctl.experiments.figures import FIGURE_SIZE_PX
from hd2ctl.experiments.reproduce import (
    RESULTS_KEYS,
    SCENARIO_KEYS,
    SCENARIO_NAMES,
    reproduce,
    run_scenarios,
    scenario_summary,
    select_scenarios,
)
from hd2ctl.experiments.scenarios import TUNED, TUNED_REALTIME
from hd2ctl.robot.plant import PlantParams
from hd2ctl.types import STATE_NAMES

pytestmark = pytest.mark.integration

ONLY = ("simulation", "comparison_super_twisting")


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hd2ctl.cli", "reproduce", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _png_size(path: Path) -> tuple[int, int]:
    """Width and height from the PNG signature and IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def _finite_numbers(d: dict[str, Any]) -> list[float]:
    return [v for v in d.values() if isinstance(v, float)]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("reproduce")
    args = ["--out", str(out)]
    for name in ONLY:
        args += ["--only", name]
    proc = _cli(*args)
    return out, proc


def test_reproduce_exits_zero_and_prints_wall_time_and_speed(
    run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    _, proc = run
    assert proc.returncode == 0, proc.stderr
    assert "s wall" in proc.stdout and "simulated s per wall s" in proc.stdout
    assert "tick" in proc.stderr  # the tqdm bar counts simulated ticks on stderr


def test_reproduce_results_json_has_the_documented_keys_and_finite_numbers(
    run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, proc = run
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    for key in RESULTS_KEYS:
        assert key in doc
    assert set(doc["scenarios"]) == set(ONLY)
    assert doc["seed"] == 0 and doc["wall_time_s"] > 0
    assert doc["plant"] == asdict(PlantParams())
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["cpu"]
    for name, s in doc["scenarios"].items():
        for key in SCENARIO_KEYS:
            assert key in s, (name, key)
        assert set(s["tracking_rmse"]) == {"x", "y", "theta"}
        assert set(s["identification_rmse"]) == set(STATE_NAMES)
        for group in ("tracking_rmse", "identification_rmse", "identification_range"):
            for v in s[group].values():
                assert isinstance(v, float) and math.isfinite(v) and v >= 0, (name, group)
        for v in _finite_numbers(s):
            assert math.isfinite(v)
        assert s["T"] == 1e-3 and s["duration_s"] == 20.0
        assert 0 < s["max_abs_u"] <= 24.0
    assert doc["scenarios"]["simulation"]["controller"] == "inverse_optimal"
    assert doc["scenarios"]["comparison_super_twisting"]["controller"] == "super_twisting"
    # the CLI's figures are the in-process simulation's, in SI units (m, rad): within the
    # bounds test_inverse_optimal.py asserts on the same scenario
    track = doc["scenarios"]["simulation"]["tracking_rmse"]
    bounds.check(
        "inverse_optimal_simulation",
        {f"default.track.{axis}": track[axis] for axis in ("x", "y", "theta")},
    )


def test_reproduce_results_md_has_the_tables(
    run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, proc = run
    assert proc.returncode == 0, proc.stderr
    md = (out / "results.md").read_text(encoding="utf-8")
    assert "## Tracking RMSE" in md and "## Identification" in md
    assert "| x (mm) | y (mm) | theta (mrad) |" in md
    for n in ("v1 (rad/s)", "v2 (rad/s)", "i1 (A)", "i2 (A)"):
        assert n in md
    for name in ONLY:
        assert md.count(f"| `{name}` |") == 2  # a row in each table
    assert "## Comparison" not in md  # only one of the two comparison runs was asked for


def test_reproduce_figures_are_pngs_of_the_documented_size(
    run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, proc = run
    assert proc.returncode == 0, proc.stderr
    figures = sorted((out / "figures").glob("*.png"))
    names = {p.name for p in figures}
    for name in ONLY:
        for view in ("references", "pose", "tracking_errors", "speeds_currents", "voltages"):
            assert f"{name}_{view}.png" in names
    assert FIGURE_SIZE_PX == (1200, 800)
    for p in figures:
        assert _png_size(p) == FIGURE_SIZE_PX, p.name


def test_reproduce_bad_plant_key_exits_2_naming_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "plant.toml"
    bad.write_text("[plant]\nm = 40.0\nmass_kg = 3.0\n", encoding="utf-8")
    proc = _cli("--out", str(tmp_path / "out"), "--plant", str(bad), "--no-figures")
    assert proc.returncode == 2
    assert "mass_kg" in proc.stderr
    assert not (tmp_path / "out" / "results.json").exists()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (b"\xff\xfe\x00binary", "plant.toml"),
        ("[plant]\nR_a = -1.0\n", "R_a"),
        ("[plant]\nk_t = 'strong'\n", "k_t"),
        ("[robot]\nm = 40.0\n", "[plant]"),
        ("[plant\nm = 40.0\n", "TOML"),
    ],
)
def test_reproduce_bad_plant_file_exits_2_with_the_reason(
    tmp_path: Path, text: str | bytes, needle: str
) -> None:
    bad = tmp_path / "plant.toml"
    bad.write_bytes(text if isinstance(text, bytes) else text.encode())
    proc = _cli("--out", str(tmp_path / "out"), "--plant", str(bad))
    assert proc.returncode == 2
    assert needle in proc.stderr


def test_reproduce_unknown_scenario_or_missing_plant_file_exits_2(tmp_path: Path) -> None:
    proc = _cli("--out", str(tmp_path), "--only", "simulaton")
    assert proc.returncode == 2 and "simulaton" in proc.stderr
    proc = _cli("--out", str(tmp_path), "--plant", str(tmp_path / "none.toml"))
    assert proc.returncode == 2 and "none.toml" in proc.stderr


def test_reproduce_scenarios_are_the_papers_five_then_the_realtime_comparison() -> None:
    names = [sc.name for sc in select_scenarios(PlantParams(), 0)]
    assert tuple(names) == SCENARIO_NAMES
    assert names[:5] == [
        "simulation",
        "comparison_inverse_optimal",
        "comparison_super_twisting",
        "realtime_1",
        "realtime_2",
    ]


def test_reproduce_numbers_do_not_depend_on_the_scheduling() -> None:
    """The same seed gives the same figures on one process or two (realtime_1 draws noise
    and losses from its generator)."""
    (sc,) = select_scenarios(PlantParams(), 7, ["realtime_1"])
    short = [replace(sc, duration=3.0)]
    one = run_scenarios(short * 2, jobs=1, progress=None)
    two = run_scenarios(short * 2, jobs=2, progress=None)
    sums = [scenario_summary(r.scenario, r.trace, 1.0) for r in (*one, *two)]
    for s in sums[1:]:
        assert s["tracking_rmse"] == sums[0]["tracking_rmse"]
        assert s["identification_rmse"] == sums[0]["identification_rmse"]
        assert s["lost_fraction"] == sums[0]["lost_fraction"] > 0


def test_reproduce_with_a_different_plant_keeps_the_laptop_settings(tmp_path: Path) -> None:
    """--plant changes only the far side: every scenario keeps its regime's laptop settings
    (TUNED, or TUNED_REALTIME for the real-time ones) and the plant given."""
    heavy = PlantParams(m=40.0, I=2.56, I_w=0.016)
    for sc in select_scenarios(heavy, 0):
        assert sc.plant == heavy
        want = TUNED_REALTIME if "realtime" in sc.name else TUNED
        assert sc.settings is want, sc.name
    record = reproduce(
        tmp_path, plant=heavy, only=["realtime_2"], figures=False, jobs=1, progress=None
    )
    assert record["plant"]["m"] == 40.0
    # the figures are those of the heavy plant: the same scenario run here on it gives them
    # exactly (one seed)
    got = record["scenarios"]["realtime_2"]
    (heavy_sc,) = select_scenarios(heavy, 0, ["realtime_2"])
    (run,) = run_scenarios([heavy_sc], jobs=1, progress=None)
    want = scenario_summary(run.scenario, run.trace, 1.0)
    for key in ("tracking_rmse", "identification_rmse", "identification_range"):
        assert got[key] == want[key], key
