"""``hd2ctl reproduce``'s runner: run the paper's scenarios, the delay sweep and the
comparison over seeds, and write the record, its report (experiments/report.py) and the
figures.

Outputs, in the directory given (docs/results.md describes each field):

    OUT/results.json    the figures of merit, SI units (a stable interface: RESULTS_KEYS)
    OUT/results.md      the same as Markdown tables (mm and mrad)
    OUT/figures/*.png   the paper's views of every scenario (hd2ctl.experiments.figures)

The scenarios run in parallel, one per process (``concurrent.futures.ProcessPoolExecutor``);
each draws its random numbers from its own generator seeded with ``--seed``, so the numbers
do not depend on the scheduling or on the number of processes. A tqdm bar on stderr counts
the simulated ticks.

Every figure of merit comes from :mod:`hd2ctl.experiments.metrics` (tracking after the
scenario's transient); the few extras (lost, saturated and chattering fractions) are defined
here, next to :func:`scenario_summary`.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as dt
import json
import math
import multiprocessing as mp
import os
import platform
import queue
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Final, TextIO

import numpy as np

import hd2ctl
from hd2ctl.experiments.closed_loop import Scenario, Trace, simulate
from hd2ctl.experiments.comparison import comparison_row, comparison_scenarios, summarise
from hd2ctl.experiments.metrics import (
    identification_range,
    identification_rmse,
    max_abs_u,
    tracking_rmse,
)
from hd2ctl.experiments.prediction import prediction_rmse
from hd2ctl.experiments.report import MULTISEED, render_markdown
from hd2ctl.experiments.scenarios import paper_scenarios
from hd2ctl.experiments.sweep import sweep_figure, sweep_row, sweep_scenarios
from hd2ctl.robot.plant import PlantParams

SCENARIO_NAMES: Final = (
    "simulation",
    "comparison_inverse_optimal",
    "comparison_super_twisting",
    "realtime_1",
    "realtime_2",
    "comparison_realtime_inverse_optimal",
    "comparison_realtime_super_twisting",
)
"""The scenarios of :func:`~hd2ctl.experiments.scenarios.paper_scenarios`, in report order:
the paper's five, then the comparison under the real-time impairments."""

RESULTS_KEYS: Final = ("scenarios", "wall_time_s", "seed", "plant", "machine", "version")
"""Top-level keys of results.json that are always present (more may be added)."""

SCENARIO_KEYS: Final = (
    "controller",
    "description",
    "T",
    "duration_s",
    "transient_s",
    "ticks",
    "tracking_rmse",
    "identification_rmse",
    "identification_range",
    "max_abs_u",
    "lost_fraction",
    "saturated_fraction",
    "chattering_fraction",
    "wall_time_s",
)
"""Keys of every results.json scenario entry (more may be added)."""

CHATTER_V: Final = 1.0  # a command step larger than this, V, counts as chattering


def chattering_fraction(tr: Trace, transient: float, threshold: float = CHATTER_V) -> float:
    """Fraction of ticks after the transient with max_j |u_j(k) - u_j(k-1)| > threshold (V)."""
    du = np.abs(np.diff(tr.u, axis=0)).max(axis=1)
    m = tr.t[1:] >= transient
    return float(np.mean(du[m] > threshold)) if m.any() else math.nan


def saturated_fraction(tr: Trace, u_limit: float) -> float:
    """Fraction of ticks whose command has a voltage at the limit +-u_limit."""
    return float(np.mean(np.abs(tr.u).max(axis=1) >= u_limit * (1.0 - 1e-12)))


def _finite_or_none(value: float) -> float | None:
    """JSON has no NaN: a figure that cannot be computed is null."""
    return float(value) if math.isfinite(value) else None


def _clean(d: Mapping[str, float]) -> dict[str, float | None]:
    return {k: _finite_or_none(v) for k, v in d.items()}


def impairments(sc: Scenario) -> dict[str, Any]:
    """The far side's impairments of a scenario, as plain data."""
    out: dict[str, Any] = {
        "sensor": None
        if sc.sensor is None
        else {"noise_std": list(sc.sensor.noise_std), "quantum": list(sc.sensor.quantum)},
        "delay_up_ticks": sc.delay_up,
        "delay_down_ticks": sc.delay_down,
        "loss_up": sc.loss_up,
        "loss_down": sc.loss_down,
        "parameter_change": None,
        "disturbance": None if sc.disturbance is None else asdict(sc.disturbance),
    }
    if sc.parameter_change is not None:
        new = sc.parameter_change.params
        changed = {
            f.name: getattr(new, f.name)
            for f in fields(new)
            if getattr(new, f.name) != getattr(sc.plant, f.name)
        }
        out["parameter_change"] = {"at_s": sc.parameter_change.at_s, "params": changed}
    return out


def scenario_summary(sc: Scenario, tr: Trace, wall_time_s: float) -> dict[str, Any]:
    """The results.json entry of one scenario (SI units; null where not computable)."""
    ident = identification_rmse(tr, sc.transient)
    rng = identification_range(tr, sc.transient)
    relative = {k: ident[k] / rng[k] if rng[k] > 0 else math.nan for k in ident}
    steps = prediction_rmse(sc, tr) if tr.probes else {}
    return {
        "controller": sc.controller,
        "description": sc.description,
        "profile": sc.profile.name,
        "T": sc.T,
        "duration_s": sc.duration,
        "transient_s": sc.transient,
        "ticks": len(tr.t),
        "impairments": impairments(sc),
        "tracking_rmse": _clean(tracking_rmse(tr, sc.transient)),
        "identification_rmse": _clean(ident),
        "identification_range": _clean(rng),
        "identification_rmse_relative": _clean(relative),
        # parallel-model error over 1, 10, 30 periods (speeds and currents): the identifier
        # the controllers design on, and the action-time scheme's predictor
        "identification_rmse_steps": {
            model: {h: _clean(v) for h, v in by_h.items()} for model, by_h in steps.items()
        },
        "max_abs_u": max_abs_u(tr),
        "u_limit": sc.settings.u_limit,
        "lost_fraction": float(np.mean(tr.lost)),
        "saturated_fraction": saturated_fraction(tr, sc.settings.u_limit),
        "chattering_fraction": _finite_or_none(chattering_fraction(tr, sc.transient)),
        "wall_time_s": wall_time_s,
        "speed": sc.duration / wall_time_s if wall_time_s > 0 else None,
    }


# --- running, in parallel ---------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ScenarioRun:
    """One finished scenario: its trace, the wall time of its simulation, the figures made
    and the wall time they took."""

    scenario: Scenario
    trace: Trace
    wall_time_s: float
    figures: tuple[str, ...] = ()
    figures_wall_time_s: float = 0.0


_progress_queue: Any = None  # set in each worker by _init_worker


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q


def _report(ticks: int) -> None:
    if _progress_queue is not None and ticks:
        _progress_queue.put(ticks)


def _run_one(sc: Scenario, figures_dir: str | None) -> ScenarioRun:
    """Simulate one scenario (in a worker process), and draw its figures if asked."""
    t0 = time.perf_counter()
    tr = simulate(sc, progress=_report)
    wall = time.perf_counter() - t0
    made: tuple[str, ...] = ()
    t1 = time.perf_counter()
    if figures_dir is not None:
        from hd2ctl.experiments.figures import scenario_figures

        made = tuple(p.name for p in scenario_figures(sc, tr, Path(figures_dir)))
    return ScenarioRun(sc, tr, wall, made, time.perf_counter() - t1)


def n_ticks(sc: Scenario) -> int:
    return round(sc.duration / sc.T)


def run_scenarios(
    scenarios: Sequence[Scenario],
    *,
    jobs: int = 2,
    figures_dir: Path | None = None,
    progress: TextIO | None = sys.stderr,
) -> list[ScenarioRun]:
    """Run the scenarios on ``jobs`` processes (1: in this process); results in input order.

    ``progress`` is the stream of the tqdm bar (None: no bar).
    """
    total = sum(n_ticks(sc) for sc in scenarios)
    fig = None if figures_dir is None else str(figures_dir)
    bar = _bar(total, progress)
    try:
        if jobs <= 1:
            global _progress_queue
            local: queue.SimpleQueue[int] = queue.SimpleQueue()
            _progress_queue = local
            try:
                runs = []
                for sc in scenarios:
                    runs.append(_run_one(sc, fig))
                    _drain(local, bar)
                return runs
            finally:
                _progress_queue = None
        ctx = mp.get_context()
        q = ctx.Queue()
        with cf.ProcessPoolExecutor(
            max_workers=min(jobs, len(scenarios)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(q,),
        ) as pool:
            futures = [pool.submit(_run_one, sc, fig) for sc in scenarios]
            pending = set(futures)
            while pending:
                _, pending = cf.wait(pending, timeout=0.1)
                _drain(q, bar)
            _drain(q, bar)
            return [f.result() for f in futures]  # raises a worker's exception, if any
    finally:
        if bar is not None:
            bar.close()


def _bar(total: int, stream: TextIO | None) -> Any:
    if stream is None:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="tick", unit_scale=True, file=stream, desc="reproduce")


def _drain(q: Any, bar: Any) -> None:
    while True:
        try:
            n = q.get_nowait()
        except queue.Empty:
            return
        if bar is not None:
            bar.update(n)


# --- the run, its record, its Markdown ---------------------------------------------------
def machine_info() -> dict[str, Any]:
    """CPU model (from /proc/cpuinfo), core count, OS and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numba

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
    }


SWEEP: Final = "delay_sweep"  # the name --only knows the sweep by


def select_scenarios(plant: PlantParams, seed: int, only: Sequence[str] = ()) -> list[Scenario]:
    """The paper's scenarios on ``plant``, or those named in ``only`` (ValueError if unknown;
    ``delay_sweep`` and ``comparison_multiseed`` name the sweep and the comparison over
    seeds, run separately). Each keeps its identifiers' weights every 50 ms for the
    multi-step prediction error."""
    scenarios = [
        replace(sc, probe_every=max(1, round(0.05 / sc.T))) for sc in paper_scenarios(plant, seed)
    ]
    by_name = {sc.name: sc for sc in scenarios}
    unknown = [name for name in only if name not in by_name and name not in (SWEEP, MULTISEED)]
    if unknown:
        raise ValueError(f"unknown scenario {unknown[0]!r} (known: {', '.join(by_name)})")
    if not only:
        return scenarios
    return [sc for sc in scenarios if sc.name in set(only)]


def reproduce(
    out: Path,
    *,
    plant: PlantParams | None = None,
    seed: int = 0,
    only: Sequence[str] = (),
    figures: bool = True,
    sweep: bool = True,
    seeds: int = 10,
    jobs: int = 2,
    progress: TextIO | None = sys.stderr,
    command: str = "",
) -> dict[str, Any]:
    """Run, write results.json, results.md and the figures under ``out``; return the record.

    The laptop side of every scenario is configured from TUNED only, whatever ``plant``
    (paper_scenarios passes only the plant's geometry to the engine).
    """
    plant = plant or PlantParams()
    scenarios = select_scenarios(plant, seed, only)
    with_sweep = sweep and (not only or SWEEP in only)
    sweep_list = sweep_scenarios(plant, seed) if with_sweep else []
    with_multi = seeds > 0 and (not only or MULTISEED in only)
    seed_list = list(range(seeds))
    multi_list = comparison_scenarios(seed_list, plant) if with_multi else []
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures" if figures else None
    if fig_dir is not None:
        fig_dir.mkdir(exist_ok=True)
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    runs = (
        run_scenarios(scenarios, jobs=jobs, figures_dir=fig_dir, progress=progress)
        if scenarios
        else []
    )
    sweep_runs = run_scenarios(sweep_list, jobs=jobs, progress=progress) if sweep_list else []
    sweep_rows = [sweep_row(r.scenario, r.trace) for r in sweep_runs]
    multi_runs = run_scenarios(multi_list, jobs=jobs, progress=progress) if multi_list else []
    multi_rows = [comparison_row(r.scenario, r.trace) for r in multi_runs]
    figure_files = [name for run in runs for name in run.figures]
    if fig_dir is not None and sweep_rows:
        figure_files.append(sweep_figure(sweep_rows, fig_dir / "delay_sweep.png").name)
    if fig_dir is not None:
        from hd2ctl.experiments.figures import comparison_figure

        pair = {run.scenario.name: run for run in runs}
        a, b = pair.get("comparison_inverse_optimal"), pair.get("comparison_super_twisting")
        if a is not None and b is not None:
            path = comparison_figure(
                (a.scenario, a.trace), (b.scenario, b.trace), fig_dir / "comparison_errors.png"
            )
            figure_files.append(path.name)
    wall = time.perf_counter() - t0
    sim_seconds = sum(sc.duration for sc in (*scenarios, *sweep_list, *multi_list))
    record: dict[str, Any] = {
        "version": hd2ctl.__version__,
        "command": command,
        "date": started.isoformat(timespec="seconds"),
        "seed": seed,
        "jobs": jobs,
        "plant": asdict(plant),
        "machine": machine_info(),
        "wall_time_s": wall,
        "simulated_s": sim_seconds,
        "ticks": sum(len(run.trace.t) for run in (*runs, *sweep_runs, *multi_runs)),
        "speed": sim_seconds / wall,
        "scenarios": {
            run.scenario.name: {
                **scenario_summary(run.scenario, run.trace, run.wall_time_s),
                "figures_wall_time_s": run.figures_wall_time_s,
            }
            for run in runs
        },
        "figures": sorted(figure_files),
    }
    if sweep_rows:
        record["delay_sweep"] = sweep_rows
    if multi_rows:
        record[MULTISEED] = summarise(multi_rows, seed_list)
        record[MULTISEED]["runs"] = multi_rows
    (out / "results.json").write_text(
        json.dumps(record, indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    (out / "results.md").write_text(render_markdown(record), encoding="utf-8")
    return record
