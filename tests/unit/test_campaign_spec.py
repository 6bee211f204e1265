"""The campaign's spec (experiments/campaign_spec.py) and its draws (campaign_run.py): every
error names the key and its bound; run i's draws depend on (seed, i) alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.experiments.campaign_run import draw, failure_of, run_case, scenario_for
from hd2ctl.experiments.campaign_spec import (
    PLANT_KEYS,
    SpecError,
    load_spec,
    parse_spec,
)
from hd2ctl.experiments.closed_loop import simulate
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.robot.plant import PlantParams

NOMINAL = PlantParams()


def test_the_default_spec_draws_the_documented_ranges() -> None:
    spec, text = load_spec()
    assert "[plant]" in text
    assert spec.drawn_parameters() == [
        "m", "I", "I_w", "d", "L_a", "R_a", "k_t", "k_b", "u_max", "delay_ms", "loss_rate",
    ]  # fmt: skip
    # mass and inertia x0.5 to x2, friction x0.5 to x3, R_a and L_a x0.5 to x2 (issue 13)
    for key, (lo, hi) in {"m": (0.5, 2.0), "I": (0.5, 2.0), "d": (0.5, 3.0),
                          "R_a": (0.5, 2.0), "L_a": (0.5, 2.0)}.items():  # fmt: skip
        d = spec.plant[key]
        assert d.dist == "log-uniform"
        nominal = getattr(NOMINAL, key)
        assert (d.low, d.high) == pytest.approx((lo * nominal, hi * nominal))
    # the geometry the laptop side is told is not drawn
    assert not spec.plant["r"].drawn and not spec.plant["R"].drawn
    assert (spec.delay_ms.low, spec.delay_ms.high) == (0.0, 45.0)
    assert (spec.loss_rate.low, spec.loss_rate.high) == (0.0, 0.2)
    assert spec.loss_model.options == ("both", "uplink", "downlink")
    assert spec.controllers == ("inverse_optimal", "super_twisting")


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        (
            "[plant]\nm = { dist = 'log-uniform', low = -1.0, high = 2.0 }",
            "plant.m.low must be > 0, got -1.0",
        ),
        ("[plant]\nm = { dist = 'uniform', factor = [0.0, 2.0] }", "plant.m.factor must be > 0"),
        (
            "[plant]\nd = { dist = 'uniform', low = 2.0, high = 1.0 }",
            "plant.d.high must be >= low (2), got 1.0",
        ),
        ("[plant]\nmass = 3.0", "unknown key plant.mass (known: r, R, m,"),
        (
            "[plant]\nm = { dist = 'normal', low = 1.0, high = 2.0 }",
            "plant.m.dist must be uniform or log-uniform, got 'normal'",
        ),
        ("[plant]\nm = { dist = 'uniform', low = 1.0 }", "plant.m.high is missing"),
        ("[plant]\nk_t = 0.0", "plant.k_t must be > 0, got 0.0"),
        (
            "[link]\nloss_rate = { low = 0.0, high = 1.5 }",
            "link.loss_rate.high must be <= 1, got 1.5",
        ),
        ("[link]\nloss_rate = { low = 0.0, high = 1.0 }", "link.loss_rate: high must be below 1"),
        (
            "[link]\ndelay_ms = { low = -5.0, high = 10.0 }",
            "link.delay_ms.low must be >= 0, got -5.0",
        ),
        ("[link]\ndelay_ms = 2000.0", "link.delay_ms must be <= 1000, got 2000.0"),
        ("[link]\ndelay_ms = { factor = [1.0, 2.0] }", "link.delay_ms: factor is for [plant] keys"),
        (
            "[link]\nloss_model = ['both', 'sideways']",
            "link.loss_model: unknown 'sideways' (known: both, uplink, downlink)",
        ),
        ("[run]\nT_s = 0.0", "run.T_s must be >= 0.0001, got 0.0"),
        ("[run]\nduration_s = 10.0\ntransient_s = 10.0", "run.transient_s must be < 10, got 10.0"),
        ("[run]\nduration_s = 0.01", "run.duration_s must be >= 0.03, got 0.01"),
        ("[run]\ncontrollers = ['pid']", "run.controllers: unknown 'pid' (known: inverse_optimal,"),
        ("[run]\ncontrollers = []", "run.controllers must be a name or a non-empty list of names"),
        (
            "[run]\ncontrollers = ['super_twisting', 'super_twisting']",
            "run.controllers: each controller once",
        ),
        ("[run]\nprofile = 'zigzag'", "run.profile: unknown 'zigzag' (known: comparison,"),
        (
            "[run]\ngains = ['realtime', 'noise_free']",
            "run.gains must be one of noise_free, realtime",
        ),
        ("[run]\nspeed = 1", "unknown key run.speed (known: T_s,"),
        ("[failure]\nrmse_x_m = 0.0", "failure.rmse_x_m must be > 0, got 0.0"),
        (
            "[failure]\nrmse_theta_rad = 'big'",
            "failure.rmse_theta_rad must be a finite number, got 'big'",
        ),
        (
            "[nominal]\nm = -3.0",
            "nominal: plant parameter 'm' must be positive and finite, got -3.0",
        ),
        (
            "[links]\ndelay_ms = 1.0",
            "unknown key links (known: run, nominal, plant, link, failure)",
        ),
        ("[run\n", "not valid TOML"),
    ],
)
def test_a_spec_error_names_the_key_and_its_bound(toml: str, message: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(toml, "my.toml")
    assert str(info.value).startswith("my.toml: ")
    assert message in str(info.value)


def test_a_missing_spec_file_is_an_error_naming_it() -> None:
    with pytest.raises(SpecError, match=r"nope\.toml: No such file"):
        load_spec("nope.toml")


def test_factor_bounds_are_relative_to_the_nominal_plant() -> None:
    spec = parse_spec("[nominal]\nm = 40.0\n[plant]\nm = { dist = 'uniform', factor = [0.5, 2.0] }")
    assert (spec.plant["m"].low, spec.plant["m"].high) == (20.0, 80.0)
    assert spec.plant["I"].low == spec.plant["I"].high == NOMINAL.I  # left out: nominal


SPEC_TEXT = """
[plant]
m = { dist = "log-uniform", factor = [0.5, 2.0] }
d = { dist = "uniform", low = 0.4, high = 2.4 }
[link]
delay_ms = { dist = "uniform", low = 0.0, high = 45.0 }
loss_model = ["both", "uplink", "downlink"]
loss_rate = { dist = "uniform", low = 0.0, high = 0.2 }
"""


def test_a_runs_draws_depend_on_the_seed_and_its_index_alone() -> None:
    spec = parse_spec(SPEC_TEXT)
    forward = [draw(spec, 5, i) for i in range(40)]
    backward = [draw(spec, 5, i) for i in reversed(range(40))][::-1]
    assert forward == backward
    assert len({d.plant.m for d in forward}) == 40  # a new draw per run
    assert len({d.run_seed for d in forward}) == 40
    assert draw(spec, 6, 3) != draw(spec, 5, 3)  # and per seed
    # another key drawn beside them leaves these draws as they were: one stream per name
    extra = "I = { dist = 'uniform', low = 1.0, high = 2.0 }\n"
    wider = parse_spec(SPEC_TEXT.replace("[link]", extra + "[link]"))
    for i in range(40):
        a, b = draw(spec, 5, i), draw(wider, 5, i)
        assert (a.plant.m, a.plant.d, a.delay_ms, a.loss_rate, a.run_seed) == (
            b.plant.m, b.plant.d, b.delay_ms, b.loss_rate, b.run_seed
        )  # fmt: skip
        assert a.plant.I == NOMINAL.I != b.plant.I


def test_draws_fill_their_range_and_a_log_uniform_one_its_logarithm() -> None:
    spec = parse_spec(SPEC_TEXT)
    draws = [draw(spec, 0, i) for i in range(600)]
    m = np.array([d.plant.m for d in draws])
    dd = np.array([d.plant.d for d in draws])
    assert m.min() >= 12.5 and m.max() <= 50.0
    assert dd.min() >= 0.4 and dd.max() <= 2.4
    # half of a log-uniform draw lies below the geometric mean (25), half of a uniform one
    # below the midpoint (1.4): 600 draws put the share within 0.5 +- 0.06 (2.9 sigma)
    assert abs(np.mean(m < 25.0) - 0.5) < 0.06
    assert abs(np.mean(dd < 1.4) - 0.5) < 0.06
    assert abs(np.mean(m < math.sqrt(12.5 * 25.0)) - 0.25) < 0.06  # a quarter of the log range
    delays = np.array([d.delay_ms for d in draws])
    ticks = np.array([d.delay_up_ticks + d.delay_down_ticks for d in draws])
    assert np.array_equal(ticks, np.round(delays / 3.0).astype(int))
    assert all(0 <= d.delay_down_ticks - d.delay_up_ticks <= 1 for d in draws)
    models = [d.loss_model for d in draws]
    assert {models.count(k) for k in ("both", "uplink", "downlink")} <= set(range(170, 231))
    for d in draws:
        assert d.loss_up == (d.loss_rate if d.loss_model in ("both", "uplink") else 0.0)
        assert d.loss_down == (d.loss_rate if d.loss_model in ("both", "downlink") else 0.0)


def test_a_run_fails_on_a_fault_or_an_rmse_past_its_bound() -> None:
    spec = parse_spec("[failure]\nrmse_x_m = 0.01\nrmse_y_m = 0.02\nrmse_theta_rad = 0.05")
    ok = {"x": 0.0099, "y": 0.0199, "theta": 0.0499}
    assert failure_of(spec, ok, 0) == ""
    assert failure_of(spec, ok, 1) == "fault"
    assert failure_of(spec, {**ok, "x": 0.0101}, 0) == "rmse_x"
    assert failure_of(spec, {**ok, "y": 0.0201}, 0) == "rmse_y"
    assert failure_of(spec, {**ok, "theta": 0.0501}, 0) == "rmse_theta"
    assert failure_of(spec, {**ok, "y": math.nan}, 0) == "rmse_y"  # not computable: failed


def test_every_plant_key_can_be_drawn() -> None:
    body = "\n".join(f"{k} = {{ dist = 'log-uniform', factor = [0.9, 1.1] }}" for k in PLANT_KEYS)
    spec = parse_spec(f"[plant]\n{body}")
    assert spec.drawn_parameters()[: len(PLANT_KEYS)] == list(PLANT_KEYS)
    d = draw(spec, 1, 2)
    for k in PLANT_KEYS:
        assert 0.9 * getattr(NOMINAL, k) <= getattr(d.plant, k) <= 1.1 * getattr(NOMINAL, k)


def test_a_row_holds_the_figures_of_the_closed_loop_run_on_its_draws() -> None:
    short = "[run]\nduration_s = 0.6\ntransient_s = 0.3\n[plant]"
    spec = parse_spec(SPEC_TEXT.replace("[plant]", short))
    models = {}
    for i in range(12):
        d = draw(spec, 2, i)
        sc = scenario_for(spec, d, "super_twisting")
        assert sc.plant == d.plant and sc.seed == d.run_seed and sc.T == spec.T
        assert sc.delay_up + sc.delay_down == round(d.delay_ms / 3.0)
        assert (sc.loss_up > 0, sc.loss_down > 0) == {
            "both": (True, True), "uplink": (True, False), "downlink": (False, True)
        }[d.loss_model]  # fmt: skip
        models[d.loss_model] = i
    assert set(models) == {"both", "uplink", "downlink"}
    i = models["downlink"]
    row = run_case(spec, 2, i, "super_twisting")
    tr = simulate(scenario_for(spec, draw(spec, 2, i), "super_twisting"))
    rmse = tracking_rmse(tr, 0.3)
    assert (row["rmse_x_m"], row["rmse_y_m"], row["rmse_theta_rad"]) == (
        rmse["x"], rmse["y"], rmse["theta"]
    )  # fmt: skip
    assert row["lost_fraction"] == float(tr.lost.mean()) > 0
    assert row["max_abs_u_v"] == float(abs(tr.u).max())
    assert row["fault_ticks"] == 0 and row["first_fault_s"] is None
    assert row["run"] == i and row["controller"] == "super_twisting"
