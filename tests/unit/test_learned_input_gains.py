"""Learned, bounded input weights (docs/method.md §2.3, eq. 8b and 11b): the projection keeps
them in their interval, they start at its upper bound, and the predictor RHONN that uses them
predicts ten and thirty steps ahead where the fixed-weight RHONN diverges."""

from __future__ import annotations

import numpy as np
import pytest

from hd2ctl.experiments.scenarios import TUNED
from hd2ctl.identification.ekf import DecoupledEkf, EkfParams
from hd2ctl.identification.rhonn import (
    LEARNED_INPUT_GAINS,
    Coupling,
    RhonnIdentifier,
    default_structure,
)
from hd2ctl.robot.plant import PlantParams, SensorModel, TrackedRobotPlant
from hd2ctl.runtime.engine import roll_forward
from hd2ctl.types import Geometry

G = Geometry(r=0.065, R=0.25)


def test_the_projection_keeps_every_bounded_weight_in_its_interval() -> None:
    mask = np.ones((2, 3), dtype=bool)
    lo = np.array([[-np.inf, 0.5, -np.inf], [-np.inf, -np.inf, 1.0]])
    hi = np.array([[np.inf, 2.0, np.inf], [np.inf, np.inf, 1.5]])
    ekf = DecoupledEkf(mask, EkfParams(p0=1e3), np.random.default_rng(0), bounds=(lo, hi))
    assert ekf.W[0, 1] == 2.0 and ekf.W[1, 2] == 1.5  # bounded weights start at the top
    rng = np.random.default_rng(1)
    for _ in range(500):  # errors far larger than the interval: the update pushes hard
        ekf.update(rng.normal(0, 5, (2, 3)), rng.normal(0, 100, 2))
        assert 0.5 <= ekf.W[0, 1] <= 2.0 and 1.0 <= ekf.W[1, 2] <= 1.5
    assert np.isfinite(ekf.W).all()


def test_default_structure_learns_its_four_input_weights_within_a_tenth_to_one_of_nominal() -> None:
    T = 0.003
    s = default_structure(G, T, input_gains=LEARNED_INPUT_GAINS)
    learned = [c for nr in s.neurons for c in nr.couplings if c.learned is not None]
    assert [c.weight for c in learned] == pytest.approx([50 * T, 50 * T, 1000 * T, 1000 * T])
    assert all(c.learned == (0.1, 1.0) for c in learned)
    ident = RhonnIdentifier(s, TUNED.ekf, seed=0)
    np.testing.assert_allclose(ident.learned_gains, [0.15, 0.15, 3.0, 3.0])
    assert default_structure(G, T).neurons[5].couplings[0].learned is None  # fixed by default


def test_a_learned_coupling_needs_sane_bounds() -> None:
    with pytest.raises(ValueError, match="lo <= hi"):
        Coupling("input", 0, 1.0, learned=(0.0, 1.0))
    with pytest.raises(ValueError, match="trig"):
        Coupling("state", 3, 1.0, "cos", learned=(0.1, 1.0))


def _open_loop_run(T: float, seconds: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Noisy samples and the applied voltages of the default plant under a slow random
    voltage (held 0.3 s, within +-12 V), to identify on."""
    rng = np.random.default_rng(seed)
    plant = TrackedRobotPlant(PlantParams())
    sensor = SensorModel.hd2_like()
    n = round(seconds / T)
    hold = round(0.3 / T)
    xs, us = np.empty((n, 7)), np.empty((n, 2))
    u = np.zeros(2)
    for k in range(n):
        if k % hold == 0:
            u = rng.uniform(-12, 12, 2)
        xs[k] = sensor.measure(plant.x, rng)
        plant.step(u, T)
        us[k] = plant.u_applied
    return xs, us


@pytest.mark.parametrize("learned", [None, LEARNED_INPUT_GAINS])
def test_the_learned_gains_stay_in_their_interval_while_identifying(learned: object) -> None:
    T = 0.003
    xs, us = _open_loop_run(T, 4.0)
    ident = RhonnIdentifier(default_structure(G, T, input_gains=learned), TUNED.ekf, seed=0)  # type: ignore[arg-type]
    for j in range(len(xs)):
        if j:
            ident.predict(us[j - 1])
        ident.observe(xs[j])
        g = ident.learned_gains
        if learned is not None:
            assert (g >= [0.015, 0.015, 0.3, 0.3]).all() and (g <= [0.15, 0.15, 3.0, 3.0]).all()
    assert ident.learned_gains.size == (0 if learned is None else 4)


def test_the_predictor_rhonn_predicts_ten_and_thirty_steps_where_fixed_weights_diverge() -> None:
    """Parallel model from a sample over the voltages applied next, against the samples
    then: the speeds and currents (the pose advance uses the geometry, not these)."""
    T = 0.003
    xs, us = _open_loop_run(T, 8.0)
    out = {}
    for learned in (None, LEARNED_INPUT_GAINS):
        ident = RhonnIdentifier(default_structure(G, T, input_gains=learned), TUNED.ekf, seed=0)
        err = {1: [], 10: [], 30: []}
        for j in range(len(xs) - 31):
            if j:
                ident.predict(us[j - 1])
            ident.observe(xs[j])
            if j * T >= 3.0 and j % 20 == 0:
                for h in err:
                    err[h].append(
                        roll_forward(ident, xs[j], list(us[j : j + h]))[3:] - xs[j + h, 3:]
                    )
        out[learned] = {h: np.sqrt(np.mean(np.square(e), axis=0)) for h, e in err.items()}
    fixed, lrn = out[None], out[LEARNED_INPUT_GAINS]
    print({h: (fixed[h].round(3).tolist(), lrn[h].round(3).tolist()) for h in (1, 10, 30)})
    # measured (seed 0), v1, v2 in rad/s, i1, i2 in A: learned 1 step 0.26 0.22 1.4 1.4,
    # 10 steps 1.5 1.3 2.1 1.9, 30 steps 2.2 1.9 3.3 3.0; fixed 1 step 0.26 0.22 9.7 8.8,
    # 10 steps 780 220 18000 2300, and 1e10-1e14 at 30 (the voltage steps every 0.3 s
    # are what the fixed 1000 T weight gets most wrong)
    assert (lrn[1][2:] < 3.0).all() and (fixed[1][2:] > 3 * lrn[1][2:]).all(), (fixed, lrn)
    assert (lrn[10][:2] < 3.0).all() and (lrn[10][2:] < 4.0).all(), lrn
    assert (lrn[30][:2] < 4.5).all() and (lrn[30][2:] < 6.5).all(), lrn
    assert (fixed[10][2:] > 100 * lrn[10][2:]).all(), (fixed[10], lrn[10])
