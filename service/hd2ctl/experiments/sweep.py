"""The delay and loss sweep of ``hd2ctl reproduce`` (docs/results.md, "Delay and loss").

Total loop delay 0, 9, 21 and 45 ms (split between the two directions, the odd tick on the
telemetry) by random loss 0, 5 and 20 % in both directions, at T = 3 ms, on the comparison's
references with the HD2 sensor model, for the schemes of runtime/engine.py:

* ``uncompensated``: the paper's scheme: the identifier trains on the newest sample with the
  current command (its l follows the measured delay), the controller acts on the sample;
* ``aligned``: training on the pairs the telemetry reports, the controller on the newest
  sample against the reference of now;
* ``sample_time``: aligned, the newest sample against the reference of its own instant;
* ``action_time``: aligned, the state advanced to the instant the new command starts acting
  (pose by the geometry, speeds and currents by the predictor RHONN), against the reference
  of that instant; the service's default;
* ``action_time_pose``: as ``action_time`` with only the pose advanced.

(``predicted``, the roll-forward of the whole state over the fixed-weight model, diverges at
every delay of 9 ms and more, docs/method.md §6.3; it is left out of the sweep.)

Each run lasts 10 s and is scored from 3 s: the start phase ends at 0.5 s and the
identifier's one-step current error is back at its level of the rest of the run by 2-3 s in
every case (docs/results.md), so 7 s of tracking are scored, the turns at 5 and 8 s among
them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from hd2ctl.experiments.closed_loop import Scenario
from hd2ctl.experiments.metrics import max_abs_u, tracking_rmse
from hd2ctl.experiments.scenarios import COMPARISON_PROFILE, TUNED_REALTIME
from hd2ctl.robot.plant import PlantParams, SensorModel
from hd2ctl.runtime.engine import DEFAULT_SCHEME

DELAYS_MS = (0, 9, 21, 45)
LOSSES = (0.0, 0.05, 0.2)
SCHEMES: tuple[str, ...] = (
    "uncompensated",
    "aligned",
    "sample_time",
    "action_time",
    "action_time_pose",
)
T_SWEEP = 3e-3
DURATION_S = 10.0
TRANSIENT_S = 3.0


def sweep_name(delay_ms: int, loss: float, scheme: str) -> str:
    return f"sweep_{delay_ms}ms_loss{round(loss * 100)}_{scheme}"


def sweep_scenarios(plant: PlantParams, seed: int) -> list[Scenario]:
    out = []
    for delay_ms in DELAYS_MS:
        ticks = round(delay_ms * 1e-3 / T_SWEEP)
        for loss in LOSSES:
            for scheme in SCHEMES:
                out.append(
                    Scenario(
                        sweep_name(delay_ms, loss, scheme),
                        "inverse_optimal",
                        T=T_SWEEP,
                        duration=DURATION_S,
                        transient=TRANSIENT_S,
                        profile=COMPARISON_PROFILE,
                        plant=plant,
                        settings=replace(TUNED_REALTIME, scheme=scheme),
                        sensor=SensorModel.hd2_like(),
                        delay_up=ticks // 2,
                        delay_down=ticks - ticks // 2,
                        loss_up=loss,
                        loss_down=loss,
                        seed=seed,
                        description=f"{delay_ms} ms loop delay, {loss:.0%} loss, {scheme}",
                    )
                )
    return out


def sweep_row(sc: Scenario, trace: Any) -> dict[str, Any]:
    """One results.json "delay_sweep" row; the service's default scheme has "default": true."""
    delay_ms, loss, scheme = _parse(sc.name)
    rmse = tracking_rmse(trace, sc.transient)
    row = {
        "delay_s": delay_ms * 1e-3,
        "delay_ticks": sc.delay_up + sc.delay_down,
        "loss": loss,
        "scheme": scheme,
        "tracking_rmse": rmse,
        "max_abs_u": max_abs_u(trace),
    }
    if scheme == DEFAULT_SCHEME.value:
        row["default"] = True
    return row


def _parse(name: str) -> tuple[int, float, str]:
    _, delay, loss, scheme = name.split("_", 3)
    return int(delay.removesuffix("ms")), int(loss.removeprefix("loss")) / 100, scheme


def sweep_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: one row per (delay, loss), "x / y / theta" per scheme (mm, mm, mrad)."""
    schemes = [s for s in SCHEMES if any(r["scheme"] == s for r in rows)]
    names = [f"{s} (default)" if s == DEFAULT_SCHEME.value else s for s in schemes]
    head = "| delay (ms) | loss | " + " | ".join(names) + " |"
    sep = "| --- | --- |" + " --- |" * len(schemes)
    by = {(r["delay_s"], r["loss"], r["scheme"]): r for r in rows}
    lines = [head, sep]
    for d in DELAYS_MS:
        for loss in LOSSES:
            cells = []
            for s in schemes:
                r = by.get((d * 1e-3, loss, s))
                if r is None:
                    cells.append("")
                    continue
                t = r["tracking_rmse"]
                cells.append(f"{_g(t['x'] * 1e3)} / {_g(t['y'] * 1e3)} / {_g(t['theta'] * 1e3)}")
            lines.append(f"| {d} | {loss:.0%} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _g(v: float | None) -> str:
    return "" if v is None or v != v else f"{v:.3g}"


def sweep_figure(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Tracking RMSE (x and theta) against the loop delay, per scheme and loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 8), dpi=100)  # 1200 x 800 px like the rest
    styles = {
        "uncompensated": "o-",
        "aligned": "s-",
        "sample_time": "v-.",
        "action_time": "D-",
        "action_time_pose": "^--",
    }
    for ax, key, unit, scale in ((axes[0], "x", "mm", 1e3), (axes[1], "theta", "mrad", 1e3)):
        for scheme in SCHEMES:
            for loss in LOSSES:
                pts = sorted(
                    (r["delay_s"] * 1e3, r["tracking_rmse"][key] * scale)
                    for r in rows
                    if r["scheme"] == scheme and r["loss"] == loss
                )
                if pts:
                    ax.plot(*zip(*pts, strict=True), styles[scheme], label=f"{scheme}, {loss:.0%}")
        ax.set_yscale("log")
        ax.set_xlabel("total loop delay (ms)")
        ax.set_ylabel(f"tracking RMSE {key} ({unit})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Delay and loss sweep, T = 3 ms (inverse optimal, HD2 sensor model)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
