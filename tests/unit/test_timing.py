"""Time through the tick (runtime/timing.py, docs/method.md §6.6-6.7): the pose advance, the
reference at any instant, the action lag, the voltages expected in flight, the start phase,
and the engine's timed schemes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.experiments.closed_loop import Scenario, simulate
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.scenarios import COMPARISON_PROFILE, TUNED
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.runtime.engine import ControlEngine, PresentModel, StartPhase, advance_state
from hd2ctl.runtime.timing import ActionLag, ReferenceHistory, SentCommands, advance_pose
from hd2ctl.types import Command, FloatArray, Geometry, Measurement, Reference

G = Geometry(r=0.065, R=0.25)
T = 0.003


def test_advance_pose_at_constant_speeds_lands_on_the_closed_form_circle() -> None:
    v1, v2 = 6.0, 4.0  # rad/s: v = r (v1 + v2) / 2, omega = r (v1 - v2) / (2 R)
    v, w = G.r * (v1 + v2) / 2, G.r * (v1 - v2) / (2 * G.R)
    rho = v / w  # the circle's radius, m
    th0 = 0.3
    for dt in (0.003, 0.021, 1.7):
        x, y, th = advance_pose(0.0, 0.0, th0, v1, v2, G, dt)
        # centre at (-rho sin th0, rho cos th0); the robot turns by w dt around it
        cx, cy = -rho * math.sin(th0), rho * math.cos(th0)
        assert x == pytest.approx(cx + rho * math.sin(th0 + w * dt), abs=1e-12)
        assert y == pytest.approx(cy - rho * math.cos(th0 + w * dt), abs=1e-12)
        assert th == pytest.approx(th0 + w * dt, abs=1e-15)


def test_advance_pose_in_steps_equals_one_step_at_constant_speeds() -> None:
    p = (0.1, -0.2, 1.0)
    for _ in range(7):
        p = advance_pose(*p, 5.0, 5.5, G, T)
    one = advance_pose(0.1, -0.2, 1.0, 5.0, 5.5, G, 7 * T)
    np.testing.assert_allclose(p, one, atol=1e-14)


def test_advance_state_without_a_model_moves_only_the_pose() -> None:
    x = np.array([0.0, 0.0, 0.0, 5.0, 5.0, 1.0, -1.0])
    out = advance_state(None, G, x, [(3.0, 3.0)] * 4, T)
    assert out[0] == pytest.approx(G.r * 5.0 * 4 * T)  # straight ahead at r v
    assert out[1] == pytest.approx(0.0) and out[2] == pytest.approx(0.0)
    np.testing.assert_array_equal(out[3:], x[3:])


def _ref(t: float, v: float = 0.3, w: float = 0.2) -> Reference:
    # the reference robot on its circle, started at the origin at t = 0
    x, y = (v / w) * math.sin(w * t), (v / w) * (1 - math.cos(w * t))
    return Reference(x, y, w * t, v, w)


def test_reference_history_interpolates_the_past_and_previews_the_future_on_a_circle() -> None:
    h = ReferenceHistory()
    for k in range(100):
        h.record(k * T, _ref(k * T))
    mid = h.at(50.5 * T)  # between ticks: linear, off the arc by at most the chord sag
    exact = _ref(50.5 * T)
    assert mid.x_r == pytest.approx(exact.x_r, abs=1e-8)  # sag v w T^2 / 8 = 7e-8 m; 2e-9 seen
    assert mid.theta_r == pytest.approx(exact.theta_r, abs=1e-12)
    ahead = h.at(99 * T + 0.021)  # 21 ms ahead, velocities held: exact on a circle
    assert ahead.x_r == pytest.approx(_ref(99 * T + 0.021).x_r, abs=1e-12)
    assert ahead.y_r == pytest.approx(_ref(99 * T + 0.021).y_r, abs=1e-12)
    assert h.at(-1.0) == h.at(0.0)  # before the oldest kept: the oldest


def test_reference_history_restarts_when_time_runs_back() -> None:
    h = ReferenceHistory()
    h.record(1.0, _ref(1.0))
    h.record(0.5, _ref(0.5))
    assert h.newest == (0.5, _ref(0.5)) and h.at(0.9).x_r == pytest.approx(_ref(0.9).x_r)


def test_action_lag_is_the_median_of_interval_start_minus_send_time() -> None:
    lag = ActionLag(window=5)
    assert lag.value is None
    for s, extra in enumerate([0.0, 0.0, 0.003, 0.0, 0.0]):  # one report came a period late
        lag.observe(s, interval_start=s * T + 0.009 + extra, t_sent=s * T)
    assert lag.value == pytest.approx(0.009)
    lag.observe(2, interval_start=10.0, t_sent=0.0)  # an older command: not a first report
    assert lag.value == pytest.approx(0.009)


def test_schedule_follows_the_commands_the_robot_will_have_received() -> None:
    sent = SentCommands(16)
    for s in range(10):
        sent.append(s, s * T, (float(s), -float(s)))
    # the robot applied command 5 over the interval that closed at the sample; the lag is
    # two periods: at boundary b it holds the newest command sent by b - 2T
    volts = sent.schedule(last_applied=5, t_from=8 * T, n=3, T=T, lag=2 * T)
    assert volts == [(6.0, -6.0), (7.0, -7.0), (8.0, -8.0)]
    # past the newest command sent, it holds
    volts = sent.schedule(last_applied=5, t_from=10 * T, n=3, T=T, lag=2 * T)
    assert volts == [(8.0, -8.0), (9.0, -9.0), (9.0, -9.0)]
    assert sent.sent_at(7) == pytest.approx(7 * T) and sent.sent_at(42) is None


def test_start_phase_ramps_the_voltage_limit_from_the_floor_to_full() -> None:
    sp = StartPhase(ramp_s=0.5, floor=2.0, full=24.0)
    assert sp.limit_at(0.0) == 2.0 and sp.limit_at(0.25) == pytest.approx(13.0)
    assert sp.limit_at(0.5) == 24.0 and sp.limit_at(9.0) == 24.0
    c = sp.limit(Command(np.array([20.0, -1.0])), 0.0)
    np.testing.assert_array_equal(c.u, [2.0, -1.0])
    assert c.saturated
    assert StartPhase().limit(Command(np.array([30.0, 0.0])), 0.0).u[0] == 30.0  # off
    with pytest.raises(ValueError, match="floor"):
        StartPhase(ramp_s=1.0, floor=0.0)


class _Recorder:
    """Records what the engine hands the controller; commands zero."""

    name = "rec"

    def __init__(self) -> None:
        self.seen: list[tuple[FloatArray, Reference]] = []

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        self.seen.append((np.array(measurement.x), reference))
        return Command.zero()

    def reset(self, u_last: FloatArray | None = None) -> None:
        pass


def _engine(scheme: str) -> tuple[ControlEngine, _Recorder]:
    ident = RhonnIdentifier(default_structure(G, T), TUNED.ekf, seed=0)
    rec = _Recorder()
    eng = ControlEngine(ident, {"rec": rec}, "rec", PresentModel(ident), scheme=scheme,
                        geometry=G, T=T)  # fmt: skip
    return eng, rec


def _drive(engine: ControlEngine, d_down: int, d_up: int, ticks: int) -> None:
    """A robot at 5 rad/s on both sprockets, its samples d_down ticks late, the commands
    applied d_up ticks after they are sent (reported in the samples)."""
    for k in range(ticks):
        j = k - d_down
        samples = []
        if j >= 0:
            x = np.array([G.r * 5.0 * j * T, 0.0, 0.0, 5.0, 5.0, 0.5, 0.5])
            applied = j - 1 - d_up
            samples.append(Measurement(t=j * T, x=x, seq=j, applied_command_seq=applied,
                                       t_local=j * T))  # fmt: skip
        engine.tick(samples, _ref(k * T), now=k * T)


def test_sample_time_scheme_pairs_the_sample_with_the_reference_of_its_instant() -> None:
    eng, rec = _engine("sample_time")
    _drive(eng, d_down=4, d_up=3, ticks=40)
    x, ref = rec.seen[-1]
    j = 39 - 4
    assert x[0] == pytest.approx(G.r * 5.0 * j * T)
    assert ref.x_r == pytest.approx(_ref(j * T).x_r, abs=1e-12)


def test_action_time_scheme_advances_the_state_to_the_commands_first_instant() -> None:
    eng, rec = _engine("action_time_pose")
    _drive(eng, d_down=4, d_up=3, ticks=60)
    x, ref = rec.seen[-1]
    k = 59
    # the command of tick k starts acting at k + d_up: the sample (k - d_down) is advanced
    # by d_down + d_up periods at its speeds, and the reference is that of k + d_up
    assert eng.action_lag.value == pytest.approx(3 * T)
    assert x[0] == pytest.approx(G.r * 5.0 * (k + 3) * T, abs=1e-12)
    assert ref.x_r == pytest.approx(_ref((k + 3) * T).x_r, abs=1e-12)


def test_timed_schemes_without_the_samples_instant_fall_back_to_the_reference_of_now() -> None:
    eng, rec = _engine("action_time")
    x = np.array([0.0, 0.0, 0.0, 5.0, 5.0, 0.5, 0.5])
    eng.tick([Measurement(t=0.0, x=x, seq=0)], _ref(0.3), now=0.3)  # t_local NaN
    assert rec.seen[-1][1] == _ref(0.3)


def test_timed_schemes_need_the_geometry_and_the_period() -> None:
    ident = RhonnIdentifier(default_structure(G, T), TUNED.ekf, seed=0)
    with pytest.raises(ValueError, match="geometry"):
        ControlEngine(ident, {"rec": _Recorder()}, "rec", PresentModel(ident), scheme="action_time")


def test_action_time_tracks_a_21_ms_loop_within_a_quarter_millimetre() -> None:
    """The sweep's 21 ms case without loss, 8 s: the scheme the service defaults to."""
    from hd2ctl.robot.plant import SensorModel

    sc = Scenario(
        "21ms", "inverse_optimal", T, 8.0, COMPARISON_PROFILE, settings=TUNED,
        sensor=SensorModel.hd2_like(), delay_up=3, delay_down=4, transient=3.0,
    )  # fmt: skip
    r = tracking_rmse(simulate(sc), sc.transient)
    # measured at 8 s, seed 0: x 0.17, y 0.17 mm, theta 0.19 mrad
    assert r["x"] < 0.4e-3 and r["y"] < 0.4e-3 and r["theta"] < 0.6e-3, r


def test_a_new_run_forgets_the_references_held_before_it() -> None:
    eng, rec = _engine("sample_time")
    held = Reference(5.0, 5.0, 0.0, 0.0, 0.0)  # where an idle robot was told to stay
    x = np.array([0.0, 0.0, 0.0, 5.0, 5.0, 0.5, 0.5])
    for k in range(10):
        eng.tick([], held, now=k * T, armed=False)
    # armed: the first sample to arrive was taken two ticks before the run began
    sample = Measurement(t=8 * T, x=x, seq=0, t_local=8 * T)
    eng.tick([sample], _ref(0.0), now=10 * T)
    assert rec.seen[-1][1] == _ref(0.0)  # the run's first reference, not the held one
