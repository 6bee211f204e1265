"""Benchmark of the numerical core: one identifier step and one plant step, with and without numba.

Run it from the repository root::

    python tests/bench/bench_core.py                # timings (docs/benchmarks.md)
    python tests/bench/bench_core.py --accuracy     # identification figures (docs/method.md)

Timed, each over >= 20,000 steps (median and p99 of the per-step wall time, microseconds):

* identifier step: ``observe(x(k))`` + ``predict(u(k))`` of the default RHONN at T = 1 ms, all
  seven neurons evaluated (eq. 4-8) and trained (decoupled EKF, eq. 9-12), on a recorded plant
  trajectory under the open-loop excitation of the identification tests;
* the EKF update alone (``DecoupledEkf.update``, the numba kernel ``ekf_update``);
* plant step at T = 1 ms and T = 3 ms (RK4 on the default fine step of 0.1 ms: 10 and 30 substeps).

For the record of what the JIT buys, the same steps run again in a subprocess with
``NUMBA_DISABLE_JIT=1`` (the very same code as plain Python; fewer steps).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
T_IDENT = 1e-3


def _excitation(t: float) -> tuple[float, float]:
    """The identification tests' open-loop voltages (tests/unit/test_identification_model_free)."""
    return (
        8.0 + 6.0 * math.sin(2 * math.pi * 0.5 * t) + 3.0 * math.sin(2 * math.pi * 1.7 * t),
        8.0 + 6.0 * math.sin(2 * math.pi * 0.35 * t + 1.0) + 3.0 * math.sin(2 * math.pi * 2.3 * t),
    )


def _time_each(n: int, step: Callable[[int], object]) -> np.ndarray:
    """Wall time of each call step(k), k = 0..n-1, in microseconds."""
    out = np.empty(n)
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        step(k)
        out[k] = clock() - t0
    return out / 1e3


def _stats(us: np.ndarray) -> dict[str, float]:
    return {
        "n": int(us.size),
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(us.mean()),
    }


def measure(steps: int, warmup: int) -> dict[str, dict[str, float]]:
    from hd2ctl.identification.ekf import DecoupledEkf, EkfParams
    from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
    from hd2ctl.robot.plant import PlantParams, TrackedRobotPlant

    params = PlantParams()
    total = steps + warmup
    # a recorded trajectory, so that the identifier's timing holds only the identifier
    plant = TrackedRobotPlant(params)
    xs = np.empty((total, 7))
    us = np.array([_excitation(k * T_IDENT) for k in range(total)])
    for k in range(total):
        xs[k] = plant.x
        plant.step(us[k], T_IDENT)

    results: dict[str, dict[str, float]] = {}

    ident = RhonnIdentifier(default_structure(params.geometry, T_IDENT), EkfParams(), seed=0)

    def ident_step(k: int) -> None:
        ident.observe(xs[k])
        ident.predict(us[k])

    for k in range(warmup):
        ident_step(k)
    before = ident.counters.trained
    timed = _time_each(steps, lambda k: ident_step(warmup + k))
    if ident.counters.trained - before != steps:  # every timed step trained all seven neurons
        raise RuntimeError("not every timed identifier step trained")
    results["identifier step (observe + predict, 7 neurons), T = 1 ms"] = _stats(timed)

    mask = np.ones((7, 5), dtype=bool)
    ekf = DecoupledEkf(mask, EkfParams(), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    H = rng.uniform(0.0, 1.0, (total, 7, 5))
    e = rng.normal(0.0, 1e-3, (total, 7))
    for k in range(warmup):
        ekf.update(H[k], e[k])
    timed = _time_each(steps, lambda k: ekf.update(H[warmup + k], e[warmup + k]))
    results["EKF update alone (7 neurons x 5 weights)"] = _stats(timed)

    for T in (1e-3, 3e-3):
        plant = TrackedRobotPlant(params)
        for k in range(warmup):
            plant.step(us[k], T)

        def plant_step(k: int, p: TrackedRobotPlant = plant, T: float = T) -> None:
            p.step(us[warmup + k], T)

        timed = _time_each(steps, plant_step)
        results[f"plant step, T = {T * 1e3:g} ms ({round(T / 1e-4)} RK4 substeps of 0.1 ms)"] = (
            _stats(timed)
        )
    return results


def machine() -> dict[str, str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    return {
        "cpu": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def _print_table(jit: dict[str, dict[str, float]], nojit: dict[str, dict[str, float]]) -> None:
    print(f"{'':<62} {'steps':>7} {'median':>9} {'p99':>9} {'mean':>9}   (microseconds)")
    for name, s in jit.items():
        cells = f"{s['median_us']:>9.2f} {s['p99_us']:>9.2f} {s['mean_us']:>9.2f}"
        print(f"{name:<62} {s['n']:>7} {cells}")
    print()
    print("same steps with NUMBA_DISABLE_JIT=1 (plain Python), and the ratio of medians:")
    for name, s in nojit.items():
        ratio = s["median_us"] / jit[name]["median_us"]
        print(
            f"{name:<62} {s['n']:>7} {s['median_us']:>9.2f} {s['p99_us']:>9.2f} "
            f"{s['mean_us']:>9.2f}   x{ratio:.1f}"
        )


def accuracy() -> None:
    """The identification figures quoted in docs/method.md §2.7 and §3.1."""
    spec = importlib.util.spec_from_file_location(
        "_ident_tests", HERE.parent / "unit" / "test_identification_model_free.py"
    )
    if spec is None or spec.loader is None:
        raise RuntimeError("cannot load the identification tests")
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(HERE.parent))  # tests/: the module imports tests/bounds.py
    spec.loader.exec_module(mod)
    from hd2ctl.identification.ekf import EkfParams
    from hd2ctl.robot.plant import SensorModel
    from hd2ctl.types import STATE_NAMES

    head = " ".join(f"{n:>7}" for n in STATE_NAMES)
    print("one-step identification RMSE over the last 3/4 of a 20 s run / the state's range, %")
    print("(range over the whole run; 'scored' divides by the range over the last 3/4 instead)")
    for label, kw in (
        ("noise-free", {}),
        ("HD2-like sensor noise", {"sensor": SensorModel.hd2_like()}),
    ):
        print(f"\n{label}:\n{'plant':>8} {'T':>5}  {head}   worst  scored")
        for name, params in mod.PLANTS.items():
            for T in (1e-3, 3e-3):
                xs, errors, _ = mod.identification_run(params, T, **kw)
                start = len(xs) // 4
                ratio = 100 * mod.rmse_over_range(xs, errors, start)
                tail = xs[start:]
                rmse = np.sqrt(np.mean(errors[start:] ** 2, axis=0))
                scored = 100 * rmse / (tail.max(axis=0) - tail.min(axis=0))
                cells = " ".join(f"{v:>7.3f}" for v in ratio)
                print(f"{name:>8} {T * 1e3:>3g}ms  {cells}   {ratio.max():.3f}  {scored.max():.3f}")
    print(
        f"\nrecovery: default -> heavy at {mod.T_CHANGE:g} s; windows of {mod.RECOVERY_WINDOW}"
        " samples; worst state's window RMSE over its steady level (either plant, settled)"
    )
    print(f"{'T':>5} {'peak':>8}  back within {mod.RECOVERED:g}x the steady level after")
    for T in (1e-3, 3e-3):
        fig = mod.recovery_figures(T)
        print(f"{T * 1e3:>3g}ms {fig['peak']:>8.3f}  {fig['recovered_after_s']:.3f} s")

    print("\nEKF measurement noise R, default plant; RMSE of the currents (mA) and / range (%)")
    print(f"{'T':>5} {'R':>7} {'sensor':>10} {'i1 mA':>9} {'i2 mA':>9} {'i1 %':>7} {'i2 %':>7}")
    for T in (1e-3, 3e-3):
        for r in (0.1, 1.0, 10.0, 100.0, 1e4):
            for label, sensor in (("none", None), ("HD2-like", SensorModel.hd2_like())):
                xs, errors, _ = mod.identification_run(
                    mod.PLANTS["default"], T, ekf=EkfParams(r=r), sensor=sensor
                )
                start = len(xs) // 4
                rmse = np.sqrt(np.mean(errors[start:, 5:7] ** 2, axis=0))
                ratio = 100 * mod.rmse_over_range(xs, errors, start)[5:7]
                print(
                    f"{T * 1e3:>3g}ms {r:>7g} {label:>10} {1e3 * rmse[0]:>9.2f} "
                    f"{1e3 * rmse[1]:>9.2f} {ratio[0]:>7.3f} {ratio[1]:>7.3f}"
                )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=20_000, help="timed steps per case (JIT)")
    ap.add_argument("--nojit-steps", type=int, default=2_000, help="timed steps without JIT")
    ap.add_argument("--warmup", type=int, default=1_000)
    ap.add_argument("--accuracy", action="store_true", help="print the identification figures")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:  # the subprocess: print the measurements as JSON
        print(json.dumps(measure(args.steps, args.warmup)))
        return
    if args.accuracy:
        accuracy()
        return
    if args.steps < 20_000:
        print(f"note: {args.steps} steps (the documented figures use >= 20,000)")

    for k, v in machine().items():
        print(f"{k:>9}: {v}")
    print(f"  command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print()
    jit = measure(args.steps, args.warmup)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, __file__, "--worker", "--steps", str(args.nojit_steps), "--warmup", "100"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    nojit = json.loads(out.stdout.strip().splitlines()[-1])
    _print_table(jit, nojit)


if __name__ == "__main__":
    main()
