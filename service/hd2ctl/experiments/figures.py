"""The paper's figures of one run, as PNG files (matplotlib, Agg, no pyplot state).

Every figure is FIGURE_SIZE_PX = 1200 x 800 pixels (12 x 8 inches at 100 dpi). Per scenario
``NAME`` (docs/results.md, "Figures"):

    NAME_references.png        v_r and omega_r
    NAME_pose.png              x, y, theta: real vs identified vs reference; the path in the plane
    NAME_tracking_errors.png   reference minus real pose (metrics.tracking_errors), mm and mrad
    NAME_speeds_currents.png   v1, v2, i1, i2: real vs identified
    NAME_voltages.png          u1, u2 as sent

and for the comparison, ``comparison_errors.png``: the tracking errors of the two controllers
side by side, on shared axes.

"Identified" is the identifier's one-step prediction of each received sample, drawn at the
time that sample was taken (the uplink delay earlier than its arrival); ticks without a
sample are skipped. The y axis of a state spans the real state (and its reference) with a
10 % margin: the identified curve's first ticks, from random weights, fall outside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hd2ctl.experiments.closed_loop import Scenario, Trace
from hd2ctl.experiments.metrics import tracking_errors
from hd2ctl.types import I1, I2, STATE_NAMES, STATE_UNITS, THETA, V1, V2, FloatArray, X, Y

DPI: Final = 100
FIGURE_SIZE_IN: Final = (12.0, 8.0)
FIGURE_SIZE_PX: Final = (int(FIGURE_SIZE_IN[0] * DPI), int(FIGURE_SIZE_IN[1] * DPI))

_REAL: dict[str, Any] = {"color": "tab:blue", "lw": 1.2, "label": "real"}
_IDENT: dict[str, Any] = {"color": "tab:orange", "lw": 1.0, "ls": "--", "label": "identified"}
_REF: dict[str, Any] = {"color": "black", "lw": 0.9, "ls": ":", "label": "reference"}


def _figure(title: str) -> Figure:
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, format="png")  # no bbox_inches: the size stays fixed
    return path


def _identified(sc: Scenario, tr: Trace, j: int) -> tuple[FloatArray, FloatArray]:
    """(t, xhat_j) at the time each received sample was taken; ticks without one dropped."""
    ok = np.isfinite(tr.xhat[:, j])
    return tr.t[ok] - sc.delay_up * sc.T, tr.xhat[ok, j]


def _state_axes(ax: Axes, sc: Scenario, tr: Trace, j: int, ref: FloatArray | None) -> None:
    """Real, identified (and reference) of state j; the y axis spans the real state (and
    the reference) with a margin, so the identifier's first ticks, from random weights,
    do not flatten the rest of the run."""
    ax.plot(tr.t, tr.x[:, j], **_REAL)
    ax.plot(*_identified(sc, tr, j), **_IDENT)
    shown = tr.x[:, j]
    if ref is not None:
        ax.plot(tr.t, ref, **_REF)
        shown = np.concatenate([shown, ref])
    lo, hi = float(np.min(shown)), float(np.max(shown))
    pad = 0.1 * (hi - lo) or 0.1 * max(abs(hi), 1e-3)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_ylabel(f"{STATE_NAMES[j]} ({STATE_UNITS[j]})")
    ax.grid(True, alpha=0.3)


def references_figure(sc: Scenario, tr: Trace, path: Path) -> Path:
    fig = _figure(f"{sc.name}: velocity references ({sc.profile.name})")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(tr.t, tr.ref[:, 3], color="black")
    ax1.set_ylabel("v_r (m/s)")
    ax2.plot(tr.t, tr.ref[:, 4], color="black")
    ax2.set_ylabel("omega_r (rad/s)")
    ax2.set_xlabel("t (s)")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def pose_figure(sc: Scenario, tr: Trace, path: Path) -> Path:
    fig = _figure(f"{sc.name}: pose, real vs identified vs reference ({sc.controller})")
    axes = fig.subplots(2, 2)
    for ax, j in zip((axes[0, 0], axes[0, 1], axes[1, 0]), (X, Y, THETA), strict=True):
        _state_axes(ax, sc, tr, j, tr.ref[:, j])
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(loc="best")
    path_ax = axes[1, 1]
    path_ax.plot(tr.x[:, X], tr.x[:, Y], **_REAL)
    path_ax.plot(tr.ref[:, 0], tr.ref[:, 1], **_REF)
    path_ax.set_xlabel("x (m)")
    path_ax.set_ylabel("y (m)")
    path_ax.set_aspect("equal", adjustable="datalim")
    path_ax.grid(True, alpha=0.3)
    path_ax.legend(loc="best")
    return _save(fig, path)


def _error_axes(axes: Sequence[Axes], sc: Scenario, tr: Trace, label: str | None) -> None:
    e = tracking_errors(tr)
    scale = (1e3, 1e3, 1e3)
    names = ("e_x (mm)", "e_y (mm)", "e_theta (mrad)")
    for ax, j in zip(axes, range(3), strict=True):
        ax.plot(tr.t, e[:, j] * scale[j], lw=0.9, label=label)
        ax.axvline(sc.transient, color="grey", lw=0.8, ls="--")
        ax.set_ylabel(names[j])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")


def tracking_errors_figure(sc: Scenario, tr: Trace, path: Path) -> Path:
    fig = _figure(f"{sc.name}: tracking errors, reference minus real ({sc.controller})")
    axes = fig.subplots(3, 1, sharex=True)
    _error_axes(list(axes), sc, tr, None)
    return _save(fig, path)


def speeds_currents_figure(sc: Scenario, tr: Trace, path: Path) -> Path:
    fig = _figure(f"{sc.name}: sprocket speeds and currents, real vs identified")
    axes = fig.subplots(2, 2, sharex=True)
    for ax, j in zip(axes.flat, (V1, V2, I1, I2), strict=True):
        _state_axes(ax, sc, tr, j, None)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(loc="best")
    return _save(fig, path)


def voltages_figure(sc: Scenario, tr: Trace, path: Path) -> Path:
    fig = _figure(f"{sc.name}: control voltages sent ({sc.controller})")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, j in zip(axes, range(2), strict=True):
        ax.plot(tr.t, tr.u[:, j], lw=0.8)
        ax.axhline(sc.settings.u_limit, color="grey", lw=0.8, ls="--")
        ax.axhline(-sc.settings.u_limit, color="grey", lw=0.8, ls="--")
        ax.set_ylabel(f"u{j + 1} (V)")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    return _save(fig, path)


FIGURES: Final = (
    ("references", references_figure),
    ("pose", pose_figure),
    ("tracking_errors", tracking_errors_figure),
    ("speeds_currents", speeds_currents_figure),
    ("voltages", voltages_figure),
)


def scenario_figures(sc: Scenario, tr: Trace, out_dir: Path) -> list[Path]:
    """All the per-scenario figures, ``out_dir/NAME_VIEW.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return [draw(sc, tr, out_dir / f"{sc.name}_{view}.png") for view, draw in FIGURES]


def comparison_figure(a: tuple[Scenario, Trace], b: tuple[Scenario, Trace], path: Path) -> Path:
    """The tracking errors of two runs side by side (columns), same y axis per row."""
    fig = _figure("comparison: tracking errors on the same references and seed")
    axes = fig.subplots(3, 2, sharex=True, sharey="row")
    for col, (sc, tr) in enumerate((a, b)):
        _error_axes(list(axes[:, col]), sc, tr, None)
        axes[0, col].set_title(sc.controller.replace("_", " "))
    for ax in axes[:, 1]:
        ax.set_ylabel("")
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)
