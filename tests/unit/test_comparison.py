"""The comparison over seeds (experiments/comparison.py) and its paired random streams
(experiments/closed_loop.py): runs that differ only in the controller or the loss rate see the
same sensor noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.comparison import (
    CONTROLLERS,
    REGIMES,
    comparison_row,
    comparison_scenarios,
    effort,
    regime_of,
    summarise,
)
from hd2ctl.experiments.scenarios import COMPARISON_PROFILE, TUNED
from hd2ctl.robot.plant import SensorModel

GAUSS = SensorModel(noise_std=(1e-4, 1e-4, 5e-4, 0.02, 0.02, 0.05, 0.05))


def _noise(controller: str, loss: float) -> tuple[np.ndarray, np.ndarray]:
    sc = Scenario(
        "paired", controller, 3e-3, 1.0, COMPARISON_PROFILE, settings=TUNED, sensor=GAUSS,
        loss_down=loss, loss_up=loss, seed=7,
    )  # fmt: skip
    tr = simulate(sc)
    return tr.x_meas - tr.x, ~np.isnan(tr.x_meas[:, 0])


def test_two_controllers_on_one_seed_see_the_same_sensor_noise() -> None:
    a, got_a = _noise("inverse_optimal", 0.05)
    b, got_b = _noise("super_twisting", 0.05)
    both = got_a & got_b
    np.testing.assert_allclose(a[both], b[both], atol=1e-12)
    np.testing.assert_array_equal(got_a, got_b)  # and lose the same samples


def test_a_loss_draw_never_shifts_the_noise_draws() -> None:
    a, got_a = _noise("inverse_optimal", 0.0)
    b, got_b = _noise("inverse_optimal", 0.2)
    assert got_a.all() and 0.1 < 1 - got_b.mean() < 0.3
    np.testing.assert_allclose(a[got_b], b[got_b], atol=1e-12)


def test_the_comparison_runs_every_controller_in_every_regime_on_every_seed() -> None:
    scs = comparison_scenarios([0, 1, 2])
    assert len(scs) == len(REGIMES) * len(CONTROLLERS) * 3
    assert {regime_of(s) for s in scs} == set(REGIMES)
    rt = [s for s in scs if regime_of(s) == "realtime"]
    assert all(s.T == 3e-3 and s.sensor is not None and s.loss_up == s.loss_down == 0.05
               for s in rt)  # fmt: skip
    nf = [s for s in scs if regime_of(s) == "noise_free"]
    assert all(s.T == 1e-3 and s.sensor is None and s.loss_down == 0 for s in nf)


def test_effort_is_the_rms_step_and_the_total_variation_per_second() -> None:
    sc = Scenario("e", "inverse_optimal", 1e-3, 0.01, COMPARISON_PROFILE, settings=TUNED)
    tr = simulate(sc)
    u = np.zeros((10, 2))
    u[5:, 0] = 2.0  # one step of 2 V on one motor at 5 ms
    tr = type(tr)(**{**{f: getattr(tr, f) for f in tr.__dataclass_fields__}, "u": u})
    e = effort(tr, 0.0)
    assert e["rms_du"] == pytest.approx(math.sqrt(4.0 / 18))  # 18 entries, one of them 2 V
    assert e["tv_u_per_s"] == pytest.approx(2.0 / 0.009)


def test_summary_gives_median_and_the_10th_and_90th_percentiles_over_seeds() -> None:
    rows = []
    for seed in range(10):
        sc = comparison_scenarios([seed])[0]
        row = {"regime": "noise_free", "controller": "inverse_optimal", "seed": seed}
        row.update({k: float(seed) for k in ("x", "y", "theta", "x_whole", "y_whole",
                                            "theta_whole", "rms_du", "tv_u_per_s")})  # fmt: skip
        rows.append(row)
        assert regime_of(sc) == "noise_free"
    out = summarise(rows, list(range(10)))
    f = out["regimes"]["noise_free"]["inverse_optimal"]["x"]
    assert f == {"median": 4.5, "p10": pytest.approx(0.9), "p90": pytest.approx(8.1)}
    assert "realtime" not in out["regimes"]  # no rows, no entry


def test_a_row_names_its_regime_controller_and_seed() -> None:
    sc = comparison_scenarios([3])[-1]
    short = type(sc)(**{**{f: getattr(sc, f) for f in sc.__dataclass_fields__}, "duration": 0.2})
    row = comparison_row(short, simulate(short))
    assert (row["regime"], row["controller"], row["seed"]) == ("realtime", CONTROLLERS[-1], 3)
    assert {"x", "theta_whole", "rms_du", "tv_u_per_s"} <= set(row)
