"""Grid search of the controllers' gains on the comparison scenario (docs/results.md, "Tuning").

Run it from the repository root (about 3 minutes on 2 processes)::

    python tests/bench/tune_controllers.py                 # the grids below, printed as tables
    python tests/bench/tune_controllers.py --json out.json # and every run's figures as JSON

The scenario is the reproduction's comparison run (``paper_scenarios``:
COMPARISON_PROFILE, T = 1 ms, 20 s, noise-free, the default plant, seed 0), with only the
gains under search changed in TUNED. Each controller is tuned on its own gains:

1. super-twisting: k1 x k2 (kinematic gains as in TUNED);
2. inverse optimal: P_v x P_i, R_v = R_i = I (kinematic gains as in TUNED);
3. for each controller, with its best inner gains from 1 or 2, the kinematic gains
   k_x x k_y x k_theta;
4. not part of the search: from each controller's best, every gain that sits at an end of
   its grid is moved one step outside it (one at a time, then all together), to show
   whether the optimum lies inside the grid.

Objective (smaller is better), over the ticks after the 2 s transient::

    J = x_rmse / 1 mm + y_rmse / 1 mm + theta_rmse / 5 mrad + CHATTER_WEIGHT * chattering

with ``chattering`` the fraction of ticks with max_j |u_j(k) - u_j(k-1)| > 1 V
(hd2ctl.experiments.reproduce.chattering_fraction) and CHATTER_WEIGHT = 1: a controller that
changes its command by more than a volt at every tick pays as much as 1 mm of RMSE.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import itertools
import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from hd2ctl.control.gains import InverseOptimalGains, SuperTwistingGains
from hd2ctl.experiments.closed_loop import ControllerSettings, Scenario, simulate
from hd2ctl.experiments.metrics import max_abs_u, tracking_rmse
from hd2ctl.experiments.reproduce import chattering_fraction, saturated_fraction
from hd2ctl.experiments.scenarios import TUNED, paper_scenarios
from hd2ctl.robot.plant import PlantParams

CHATTER_WEIGHT = 1.0
ST_K1 = (2.0, 4.0, 6.0, 8.0, 12.0, 16.0)
ST_K2 = (25.0, 50.0, 100.0, 200.0, 400.0)
IO_P_V = (1e4, 1e5, 1e6, 1e7)
IO_P_I = (1e3, 1e4, 1e5, 1e6)
K_X = (2.0, 3.0, 5.0)
K_Y = (10.0, 20.0, 40.0)
K_THETA = (3.0, 5.0, 8.0)

Gains = dict[str, float]


def comparison_scenario(controller: str, seed: int = 0, duration: float = 20.0) -> Scenario:
    """The reproduction's comparison scenario of ``controller`` (default plant)."""
    (sc,) = [
        s for s in paper_scenarios(PlantParams(), seed) if s.name == f"comparison_{controller}"
    ]
    return replace(sc, duration=duration)


def settings_for(controller: str, gains: Gains) -> ControllerSettings:
    """TUNED with the searched gains replaced (the others stay as in TUNED)."""
    s = TUNED
    kin = {k: gains[k] for k in ("k_x", "k_y", "k_theta") if k in gains}
    if kin:
        s = s.with_gains(kinematic=replace(s.kinematic, **kin))
    if controller == "super_twisting" and ("k1" in gains or "k2" in gains):
        old = s.block("super_twisting", SuperTwistingGains)
        st = SuperTwistingGains(k1=gains.get("k1", old.k1), k2=gains.get("k2", old.k2))
        s = s.with_gains(super_twisting=st)
    if controller == "inverse_optimal" and ("P_v" in gains or "P_i" in gains):
        io = s.block("inverse_optimal", InverseOptimalGains)
        s = s.with_gains(
            inverse_optimal=InverseOptimalGains(
                P_v=gains["P_v"] * np.eye(2) if "P_v" in gains else io.P_v,
                R_v=np.eye(2),
                P_i=gains["P_i"] * np.eye(2) if "P_i" in gains else io.P_i,
                R_i=np.eye(2),
                i_max=io.i_max,
            ),
        )
    return s


def objective(m: dict[str, float]) -> float:
    return m["x"] / 1e-3 + m["y"] / 1e-3 + m["theta"] / 5e-3 + CHATTER_WEIGHT * m["chattering"]


def evaluate(job: tuple[str, Gains, int, float]) -> dict[str, Any]:
    """One closed-loop run (in a worker); non-finite figures give J = inf."""
    controller, gains, seed, duration = job
    sc = replace(
        comparison_scenario(controller, seed, duration), settings=settings_for(controller, gains)
    )
    t0 = time.perf_counter()
    tr = simulate(sc)
    m = dict(tracking_rmse(tr, sc.transient))
    m["chattering"] = chattering_fraction(tr, sc.transient)
    m["saturated"] = saturated_fraction(tr, sc.settings.u_limit)
    m["max_abs_u"] = max_abs_u(tr)
    J = objective(m)
    return {
        "controller": controller,
        "gains": gains,
        **m,
        "J": J if math.isfinite(J) else math.inf,
        "wall_s": time.perf_counter() - t0,
    }


GRIDS: dict[str, tuple[float, ...]] = {
    "k1": ST_K1,
    "k2": ST_K2,
    "P_v": IO_P_V,
    "P_i": IO_P_I,
    "k_x": K_X,
    "k_y": K_Y,
    "k_theta": K_THETA,
}


def beyond_the_edges(gains: Gains) -> list[Gains]:
    """For each gain at an end of its grid, the gains with that one moved a step outside
    (the grid's end ratio); then all of them at once. Tells whether the optimum is inside."""
    moved: dict[str, float] = {}
    for k, v in gains.items():
        grid = GRIDS[k]
        if v == grid[-1]:
            moved[k] = v * grid[-1] / grid[-2]
        elif v == grid[0]:
            moved[k] = v * grid[0] / grid[1]
    probes = [{**gains, k: v} for k, v in moved.items()]
    if len(moved) > 1:
        probes.append({**gains, **moved})
    return probes


def run_grid(
    pool: cf.Executor, controller: str, grid: Iterable[Gains], seed: int, duration: float
) -> list[dict[str, Any]]:
    jobs = [(controller, g, seed, duration) for g in grid]
    return list(pool.map(evaluate, jobs))


def _g(v: float) -> str:
    return f"{v:.0e}" if v >= 1e3 else f"{v:g}"


def print_table(title: str, rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> None:
    print(f"\n{title}  ({len(rows)} runs, sorted by J)")
    head = [*keys, "x mm", "y mm", "th mrad", "chatter", "sat", "J"]
    print("  ".join(f"{h:>8}" for h in head))
    for r in sorted(rows, key=lambda r: r["J"]):
        cells = [_g(r["gains"][k]) for k in keys]
        cells += [
            f"{r['x'] * 1e3:.4f}",
            f"{r['y'] * 1e3:.4f}",
            f"{r['theta'] * 1e3:.4f}",
            f"{100 * r['chattering']:.2f}%",
            f"{100 * r['saturated']:.2f}%",
            f"{r['J']:.4f}",
        ]
        print("  ".join(f"{c:>8}" for c in cells))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=20.0, help="s (default 20)")
    ap.add_argument("--json", default=None, help="write every run to this file")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    kin0 = {
        "k_x": TUNED.kinematic.k_x,
        "k_y": TUNED.kinematic.k_y,
        "k_theta": TUNED.kinematic.k_theta,
    }
    results: dict[str, list[dict[str, Any]]] = {}
    best: dict[str, dict[str, Any]] = {}
    with cf.ProcessPoolExecutor(max_workers=args.jobs) as pool:
        st_grid = [{"k1": a, "k2": b, **kin0} for a, b in itertools.product(ST_K1, ST_K2)]
        io_grid = [{"P_v": a, "P_i": b, **kin0} for a, b in itertools.product(IO_P_V, IO_P_I)]
        results["super_twisting_inner"] = run_grid(
            pool, "super_twisting", st_grid, args.seed, args.duration
        )
        print_table(
            "super-twisting: k1 (V/(rad/s)^0.5) x k2 (V/s), kinematic as TUNED",
            results["super_twisting_inner"],
            ("k1", "k2"),
        )
        results["inverse_optimal_inner"] = run_grid(
            pool, "inverse_optimal", io_grid, args.seed, args.duration
        )
        print_table(
            "inverse optimal: P_v x P_i (R_v = R_i = I), kinematic as TUNED",
            results["inverse_optimal_inner"],
            ("P_v", "P_i"),
        )
        for ctrl, inner_keys in (
            ("super_twisting", ("k1", "k2")),
            ("inverse_optimal", ("P_v", "P_i")),
        ):
            inner = min(results[f"{ctrl}_inner"], key=lambda r: r["J"])["gains"]
            fixed = {k: inner[k] for k in inner_keys}
            grid = [
                {**fixed, "k_x": a, "k_y": b, "k_theta": c}
                for a, b, c in itertools.product(K_X, K_Y, K_THETA)
            ]
            results[f"{ctrl}_kinematic"] = run_grid(pool, ctrl, grid, args.seed, args.duration)
            print_table(
                f"{ctrl.replace('_', ' ')}: k_x x k_y x k_theta at "
                + ", ".join(f"{k} = {_g(v)}" for k, v in fixed.items()),
                results[f"{ctrl}_kinematic"],
                ("k_x", "k_y", "k_theta"),
            )
            best[ctrl] = min(
                results[f"{ctrl}_inner"] + results[f"{ctrl}_kinematic"], key=lambda r: r["J"]
            )
        tuned_runs = run_grid(pool, "super_twisting", [{}], args.seed, args.duration) + run_grid(
            pool, "inverse_optimal", [{}], args.seed, args.duration
        )
        for ctrl, r in best.items():
            probes = beyond_the_edges(r["gains"])
            if probes:
                results[f"{ctrl}_beyond"] = run_grid(pool, ctrl, probes, args.seed, args.duration)
                print_table(
                    f"{ctrl.replace('_', ' ')}: one step beyond the grid's edge from the best "
                    "(not part of the search)",
                    results[f"{ctrl}_beyond"],
                    tuple(r["gains"]),
                )

    print("\nbest per controller (J over both stages), and TUNED as in scenarios.py:")
    for r in [*best.values(), *tuned_runs]:
        label = "best " if r in best.values() else "TUNED"
        gains = ", ".join(f"{k} = {_g(v)}" for k, v in r["gains"].items()) or "as TUNED"
        print(
            f"  {label} {r['controller']:<16} {gains:<48} x {r['x'] * 1e3:.4f} mm, "
            f"y {r['y'] * 1e3:.4f} mm, theta {r['theta'] * 1e3:.4f} mrad, "
            f"chattering {100 * r['chattering']:.2f} %, J {r['J']:.4f}"
        )
    for ctrl in best:
        pure = min(
            results[f"{ctrl}_inner"] + results[f"{ctrl}_kinematic"],
            key=lambda r: r["x"] / 1e-3 + r["y"] / 1e-3 + r["theta"] / 5e-3,
        )
        print(
            f"  best on tracking alone, {ctrl}: "
            + ", ".join(f"{k} = {_g(v)}" for k, v in pure["gains"].items())
            + f" (chattering {100 * pure['chattering']:.2f} %)"
        )
    n_runs = sum(len(v) for v in results.values()) + len(tuned_runs)
    wall = time.perf_counter() - t0
    print(f"\n{n_runs} runs of {args.duration:g} s in {wall:.0f} s wall on {args.jobs} processes")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(
                {"results": results, "best": best, "tuned": tuned_runs, "wall_s": wall},
                fh,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
