"""Figures of merit of a run (docs/results.md, "Definitions"), in SI units."""

from __future__ import annotations

import numpy as np

from hd2ctl.experiments.closed_loop import Trace
from hd2ctl.types import STATE_NAMES


def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def tracking_errors(tr: Trace) -> np.ndarray:
    """(n, 3): reference minus real pose, the heading error wrapped to [-pi, pi)."""
    e = tr.ref[:, :3] - tr.x[:, :3]
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return e


def tracking_rmse(tr: Trace, transient: float) -> dict[str, float]:
    """RMSE of x, y (m) and theta (rad) of the real robot against the reference robot."""
    m = tr.t >= transient
    e = tracking_errors(tr)[m]
    return {"x": _rms(e[:, 0]), "y": _rms(e[:, 1]), "theta": _rms(e[:, 2])}


def tracking_rmse_measured(tr: Trace, transient: float) -> dict[str, float]:
    """The tracking RMSE the service itself reports (frames' e_track): the reference minus
    the state the controller acted on (the newest sample, or its prediction), not the truth.
    With a delayed link it includes the lag of the sample."""
    m = tr.t >= transient
    e = tr.ref[m, :3] - tr.x_used[m, :3]
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return {"x": _rms(e[:, 0]), "y": _rms(e[:, 1]), "theta": _rms(e[:, 2])}


def identification_rmse(tr: Trace, transient: float) -> dict[str, float]:
    """One-step RMSE of each state: the sample received minus the identifier's prediction
    of it (made one tick earlier); ticks whose sample was lost are left out."""
    m = tr.t >= transient
    e = tr.ident_error[m]
    return {name: _rms(e[:, j]) for j, name in enumerate(STATE_NAMES)}


def identification_range(tr: Trace, transient: float) -> dict[str, float]:
    """Peak-to-peak range of each real state after the transient (for the 2% bound)."""
    x = tr.x[tr.t >= transient]
    return {name: float(np.ptp(x[:, j])) for j, name in enumerate(STATE_NAMES)}


def max_abs_u(tr: Trace) -> float:
    return float(np.abs(tr.u).max())
