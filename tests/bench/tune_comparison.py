"""The same grid search for every controller of the comparison, in each regime
(docs/results.md, "Tuning"; hd2ctl.experiments.comparison).

Run it from the repository root (about 30 minutes on 2 processes of the 2-core VM)::

    python tests/bench/tune_comparison.py [--json out.json] [--regime noise_free]

For each regime (noise_free, realtime) and each controller, a 5 x 5 grid over the two gains
of its own law, every other gain as in TUNED_BY_REGIME, on the tuning seeds 100, 101, 102
(not the seeds reported by ``hd2ctl reproduce``), 20 s of the comparison's references:

* inverse optimal: P_v x P_i (R_v = R_i = I), one decade apart;
* super-twisting: k1 x k2, an octave apart;
* PI speed: kp x ki (k_aw = 50 /s), an octave apart (a first exploration on one seed put the
  real-time regime's best near kp = 2 to 4, ki = 320, the noise-free one's higher);
* super-twisting (kinematic): a x b scaling (k1_v, k1_w) = a (0.1, 0.5) and
  (k2_v, k2_w) = b (0.1, 0.5), an octave apart (a from 0.25 to 4, b from 1/16 to 1: a first
  pass with b from 0.25 to 4 found its best at the grid's lower edge of b, and one step
  beyond it better still), k_lat = 10, its speed loops at the super-twisting's best of the
  same regime (so it is tuned after super-twisting; with ``--controller`` naming it alone,
  at the super-twisting gains of TUNED_BY_REGIME).

Objective, the median over the tuning seeds of (smaller is better; after the 3 s transient)::

    J = x_rmse / 1 mm + y_rmse / 1 mm + theta_rmse / 5 mrad + chattering

with ``chattering`` the fraction of ticks whose command steps by more than 1 V. Then, not
part of the search, every gain of the best that sits at an end of its grid is moved one step
outside it, to show whether the optimum lies inside. The script prints each grid as a table
and the best per regime and controller; nothing is written into the code.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import itertools
import json
import math
import statistics
import sys
import time
from typing import Any

import numpy as np

from hd2ctl.control.gains import (
    InverseOptimalGains,
    PiSpeedGains,
    SuperTwistingGains,
    SuperTwistingKinematicGains,
)
from hd2ctl.experiments.closed_loop import ControllerSettings, simulate
from hd2ctl.experiments.comparison import REGIMES, TUNED_BY_REGIME, regime_scenario
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.reproduce import chattering_fraction

TUNING_SEEDS = (100, 101, 102)
IO_P_V = (1e3, 1e4, 1e5, 1e6, 1e7)
IO_P_I = (1e2, 1e3, 1e4, 1e5, 1e6)
ST_K1 = (1.0, 2.0, 4.0, 8.0, 16.0)
ST_K2 = (12.5, 25.0, 50.0, 100.0, 200.0)
STK_A = (0.25, 0.5, 1.0, 2.0, 4.0)
STK_B = (0.0625, 0.125, 0.25, 0.5, 1.0)
PI_KP = (1.0, 2.0, 4.0, 8.0, 16.0)
PI_KI = (80.0, 160.0, 320.0, 640.0, 1280.0)
GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "inverse_optimal": {"P_v": IO_P_V, "P_i": IO_P_I},
    "super_twisting": {"k1": ST_K1, "k2": ST_K2},
    "super_twisting_kinematic": {"a": STK_A, "b": STK_B},
    "pi_speed": {"kp": PI_KP, "ki": PI_KI},
}

Gains = dict[str, float]


def settings_for(regime: str, controller: str, gains: Gains, st_best: Gains) -> ControllerSettings:
    s = TUNED_BY_REGIME[regime]
    if controller == "inverse_optimal":
        io = s.block("inverse_optimal", InverseOptimalGains)
        return s.with_gains(
            inverse_optimal=InverseOptimalGains(
                P_v=gains["P_v"] * np.eye(2),
                R_v=io.R_v,
                P_i=gains["P_i"] * np.eye(2),
                R_i=io.R_i,
                i_max=io.i_max,
            ),
        )
    if controller == "super_twisting":
        return s.with_gains(super_twisting=SuperTwistingGains(k1=gains["k1"], k2=gains["k2"]))
    if controller == "pi_speed":
        pi = s.block("pi_speed", PiSpeedGains)
        return s.with_gains(pi_speed=PiSpeedGains(kp=gains["kp"], ki=gains["ki"], k_aw=pi.k_aw))
    a, b = gains["a"], gains["b"]
    return s.with_gains(
        super_twisting=(
            SuperTwistingGains(**st_best)
            if st_best
            else s.block("super_twisting", SuperTwistingGains)
        ),
        super_twisting_kinematic=SuperTwistingKinematicGains(
            k1_v=0.1 * a,
            k2_v=0.1 * b,
            k1_w=0.5 * a,
            k2_w=0.5 * b,
            k_lat=gains.get("k_lat", 10.0),
        ),
    )


def objective(m: dict[str, float]) -> float:
    return m["x"] / 1e-3 + m["y"] / 1e-3 + m["theta"] / 5e-3 + m["chattering"]


def evaluate(job: tuple[str, str, Gains, Gains, int]) -> dict[str, Any]:
    regime, controller, gains, st_best, seed = job
    sc = regime_scenario(
        regime, controller, seed, settings=settings_for(regime, controller, gains, st_best)
    )
    tr = simulate(sc)
    m = dict(tracking_rmse(tr, sc.transient))
    m["chattering"] = chattering_fraction(tr, sc.transient)
    J = objective(m)
    return {"gains": gains, "seed": seed, **m, "J": J if math.isfinite(J) else math.inf}


def run_grid(
    pool: cf.Executor, regime: str, controller: str, grid: list[Gains], st_best: Gains
) -> list[dict[str, Any]]:
    jobs = [(regime, controller, g, st_best, s) for g in grid for s in TUNING_SEEDS]
    runs = list(pool.map(evaluate, jobs))
    out = []
    for g in grid:
        mine = [r for r in runs if r["gains"] == g]
        out.append(
            {
                "gains": g,
                **{
                    k: statistics.median(r[k] for r in mine)
                    for k in ("x", "y", "theta", "chattering", "J")
                },
            }
        )
    return out


def beyond_the_edges(controller: str, gains: Gains) -> list[Gains]:
    grid = GRIDS[controller]
    probes = []
    for k, v in gains.items():
        if k not in grid:
            continue
        g = grid[k]
        if v == g[-1]:
            probes.append({**gains, k: v * g[-1] / g[-2]})
        elif v == g[0]:
            probes.append({**gains, k: v * g[0] / g[1]})
    return probes


def _g(v: float) -> str:
    return f"{v:.0e}" if v >= 1e3 else f"{v:g}"


def print_table(title: str, rows: list[dict[str, Any]]) -> None:
    keys = list(rows[0]["gains"])
    print(f"\n{title}  ({len(rows)} points x {len(TUNING_SEEDS)} seeds, medians, sorted by J)")
    print("  ".join(f"{h:>9}" for h in (*keys, "x mm", "y mm", "th mrad", "chatter", "J")))
    for r in sorted(rows, key=lambda r: r["J"]):
        cells = [_g(r["gains"][k]) for k in keys]
        cells += [
            f"{r['x'] * 1e3:.4f}",
            f"{r['y'] * 1e3:.4f}",
            f"{r['theta'] * 1e3:.4f}",
            f"{100 * r['chattering']:.2f}%",
            f"{r['J']:.4f}",
        ]
        print("  ".join(f"{c:>9}" for c in cells))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--regime", choices=REGIMES, action="append")
    ap.add_argument("--controller", choices=list(GRIDS), action="append")
    ap.add_argument("--json", default=None, help="write every grid point to this file")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    record: dict[str, Any] = {"seeds": list(TUNING_SEEDS), "regimes": {}}
    with cf.ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for regime in args.regime or REGIMES:
            rec: dict[str, Any] = {}
            st = TUNED_BY_REGIME[regime].block("super_twisting", SuperTwistingGains)
            st_best: Gains = {"k1": st.k1, "k2": st.k2}
            for ctrl in args.controller or list(GRIDS):
                names = list(GRIDS[ctrl])
                grid = [
                    dict(zip(names, p, strict=True))
                    for p in itertools.product(*GRIDS[ctrl].values())
                ]
                rows = run_grid(pool, regime, ctrl, grid, st_best)
                print_table(f"{regime}: {ctrl}", rows)
                best = min(rows, key=lambda r: r["J"])
                probes = beyond_the_edges(ctrl, best["gains"])
                if ctrl == "super_twisting_kinematic":
                    probes += [{**best["gains"], "k_lat": k} for k in (5.0, 20.0)]
                beyond = run_grid(pool, regime, ctrl, probes, st_best) if probes else []
                if beyond:
                    print_table(f"{regime}: {ctrl}, probes beyond the grid (not searched)", beyond)
                if ctrl == "super_twisting":
                    st_best = {k: best["gains"][k] for k in ("k1", "k2")}
                rec[ctrl] = {"grid": rows, "beyond": beyond, "best": best}
                print(f"best {regime} {ctrl}: {best['gains']} J {best['J']:.4f}", flush=True)
            record["regimes"][regime] = rec
    wall = time.perf_counter() - t0
    print(f"\n{wall:.0f} s wall on {args.jobs} processes")
    record["wall_s"] = wall
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(record, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
