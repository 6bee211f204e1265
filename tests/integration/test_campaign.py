"""``hd2ctl campaign`` as a user runs it: local processes and a real Dask cluster give the same
rows, and a campaign killed mid-way and run again gives the rows of an uninterrupted one.

The runs are short (1.5 s simulated at T = 3 ms, 500 ticks, about 0.3 s of CPU each) and few,
so that the file stays within a minute on the CI machine.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hd2ctl.experiments.campaign import run_campaign
from hd2ctl.experiments.campaign_spec import parse_spec
from hd2ctl.experiments.campaign_store import (
    PARTS_DIR,
    RUNS_FILE,
    CampaignMismatchError,
    RowStore,
    rows_equal_but_wall_time,
)

pytestmark = pytest.mark.integration

SHORT = """
[run]
duration_s = 1.5
transient_s = 0.5
controllers = ["inverse_optimal", "super_twisting"]
profile = ["comparison", "realtime_2"]
[plant]
m = { dist = "log-uniform", factor = [0.5, 2.0] }
d = { dist = "log-uniform", factor = [0.5, 3.0] }
R_a = { dist = "uniform", low = 0.3, high = 1.2 }
[link]
delay_ms = { dist = "uniform", low = 0.0, high = 45.0 }
loss_model = ["both", "uplink", "downlink"]
loss_rate = { dist = "uniform", low = 0.0, high = 0.2 }
[failure]
rmse_x_m = 0.01
"""
# the bound on x sits among the short runs' figures (scored from 0.5 s, the start phase's
# end: inverse optimal 0.3-1.7 mm, super-twisting 0.5-131 mm on seed 11), so that some rows
# fail and some pass: the failed column is compared too


def _campaign(out: Path, runs: int, **kw: object) -> dict[str, object]:
    spec = parse_spec(SHORT)
    return run_campaign(out, runs=runs, seed=11, spec=spec, spec_text=SHORT, figures=False, **kw)  # type: ignore[arg-type]


def test_a_dask_local_cluster_and_local_processes_give_identical_rows(tmp_path: Path) -> None:
    from distributed import LocalCluster

    local = _campaign(tmp_path / "local", 3, workers=2)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = _campaign(tmp_path / "dask", 3, scheduler=cluster.scheduler_address)
    a = pq.read_table(tmp_path / "local" / RUNS_FILE)
    b = pq.read_table(tmp_path / "dask" / RUNS_FILE)
    assert a.num_rows == b.num_rows == 6
    assert a.column("run").to_pylist() == [0, 0, 1, 1, 2, 2]
    assert rows_equal_but_wall_time(a, b)
    failed = a.column("failed").to_pylist()
    assert any(failed) and not all(failed), failed  # the bound sits among the rows
    assert local["failed"] == dask["failed"] == sum(failed)
    assert str(dask["executor"]).startswith("dask: tcp://")
    for c in ("inverse_optimal", "super_twisting"):
        assert (
            local["per_controller"][c]["tracking_rmse"]
            == dask["per_controller"][c][  # type: ignore[index]
                "tracking_rmse"
            ]
        )


def _cli(out: Path, spec: Path, runs: int) -> list[str]:
    return [sys.executable, "-m", "hd2ctl.cli", "campaign", "--runs", str(runs), "--seed", "11",
            "--out", str(out), "--spec", str(spec), "--workers", "2", "--no-figures"]  # fmt: skip


def test_a_killed_campaign_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path: Path) -> None:
    spec = tmp_path / "short.toml"
    spec.write_text(SHORT, encoding="utf-8")
    runs = 6  # 12 rows
    out = tmp_path / "killed"
    # a new session: the kill takes the worker processes too, as a lost machine would
    proc = subprocess.Popen(
        _cli(out, spec, runs), start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not any((out / PARTS_DIR).glob("*.parquet")):
            assert proc.poll() is None, "the campaign ended before writing its first row"
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    kept = RowStore(out).read()
    assert 1 <= kept.num_rows < 2 * runs, kept.num_rows  # killed mid-way
    assert not (out / RUNS_FILE).exists() and not (out / "summary.json").exists()

    resumed = subprocess.run(_cli(out, spec, runs), capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{2 * runs - kept.num_rows} rows to run ({kept.num_rows} on disk)" in resumed.stderr
    _campaign(tmp_path / "whole", runs, workers=2)
    a = pq.read_table(out / RUNS_FILE)
    b = pq.read_table(tmp_path / "whole" / RUNS_FILE)
    assert a.num_rows == 2 * runs
    assert rows_equal_but_wall_time(a, b)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"] == 2 * runs and summary["rows_run_now"] == 2 * runs - kept.num_rows
    assert list((out / PARTS_DIR).glob("*")) == []  # gathered into runs.parquet

    # a campaign run again once complete runs nothing and changes no row
    again = _campaign(out, runs, workers=2)
    assert again["rows_run_now"] == 0
    assert rows_equal_but_wall_time(pq.read_table(out / RUNS_FILE), b)


def test_an_output_directory_of_another_campaign_is_refused(tmp_path: Path) -> None:
    spec = parse_spec(SHORT)
    RowStore(tmp_path).open({"seed": 11, "spec": spec.as_dict()}, SHORT)
    other = parse_spec(SHORT.replace("duration_s = 1.5", "duration_s = 2.0"))
    with pytest.raises(
        CampaignMismatchError, match=r"another spec \(run\.duration_s: 1\.5 there, 2\.0 here\)"
    ):
        RowStore(tmp_path).open({"seed": 11, "spec": other.as_dict()}, SHORT)
    with pytest.raises(CampaignMismatchError, match=r"another seed \(value: 11 there, 12 here\)"):
        RowStore(tmp_path).open({"seed": 12, "spec": spec.as_dict()}, SHORT)


def test_the_command_names_a_bad_spec_key_and_its_bound(tmp_path: Path) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text("[link]\nloss_rate = { low = 0.0, high = 1.5 }\n", encoding="utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "hd2ctl.cli", "campaign", "--runs", "2", "--out",
         str(tmp_path / "o"), "--spec", str(spec)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    assert f"--spec: {spec}: link.loss_rate.high must be <= 1, got 1.5" in out.stderr
    assert not (tmp_path / "o").exists()  # nothing written
