"""The identified models as multi-step predictors (docs/results.md, "Identification over
several steps"): from the newest sample at a probe tick, the model with the weights it had
then is run in parallel (on its own predictions) over the voltages the robot actually applied
next, and compared with the plant's true state h periods later (eq. 23).

Two models: the identifier the controllers design on (fixed input weights 50 T and 1000 T)
and, when the scheme has one, the predictor (the same structure with the input weights
learned within LEARNED_INPUT_GAINS of those values, docs/method.md §2.3). Only the speeds and
currents are scored: the action-time scheme advances the pose by the geometry, not by the pose
neurons.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np

from hd2ctl.experiments.closed_loop import Scenario, Trace
from hd2ctl.identification.rhonn import RhonnIdentifier
from hd2ctl.runtime.engine import roll_forward
from hd2ctl.runtime.factory import build_identifier, build_predictor
from hd2ctl.types import STATE_NAMES

HORIZONS: Final = (1, 10, 30)
SCORED: Final = STATE_NAMES[3:]  # v1, v2, i1, i2


def _errors(
    ident: RhonnIdentifier, tr: Trace, sc: Scenario, horizons: Sequence[int], predictor: bool
) -> dict[str, dict[str, float]]:
    n = len(tr.t)
    errs: dict[int, list[np.ndarray]] = {h: [] for h in horizons}
    for p in tr.probes:
        if tr.t[p.tick] < sc.transient:
            continue
        w = p.predictor_weights if predictor else p.weights
        if w is None:
            continue
        ident.ekf.W[:] = w
        j = p.sample_seq
        for h in horizons:
            if j + h < n:
                x = roll_forward(ident, p.sample, list(tr.u_applied[j : j + h]))
                errs[h].append(x[3:] - tr.x[j + h, 3:])
    out: dict[str, dict[str, float]] = {}
    for h, e in errs.items():
        if e:
            rms = np.sqrt(np.mean(np.square(e), axis=0))
            out[str(h)] = {name: float(v) for name, v in zip(SCORED, rms, strict=True)}
    return out


def prediction_rmse(
    sc: Scenario, tr: Trace, horizons: Sequence[int] = HORIZONS
) -> dict[str, dict[str, dict[str, float]]]:
    """{"identifier": {h: {state: RMSE}}, "predictor": {...}} (the second only when the run
    had one), over the probes after the transient; SI units."""
    g = sc.plant.geometry
    out = {
        "identifier": _errors(
            build_identifier(g, sc.T, sc.settings, seed=0), tr, sc, horizons, False
        )
    }
    if any(p.predictor_weights is not None for p in tr.probes):
        out["predictor"] = _errors(
            build_predictor(g, sc.T, sc.settings, seed=0), tr, sc, horizons, True
        )
    return out
