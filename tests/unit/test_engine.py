"""The control engine (runtime/engine.py): bumpless switching, the two ways of pairing
samples with commands for training, numeric faults, and the closed loop it runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bounds
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains
from hd2ctl.control.reference import ReferenceRobot, Sinusoid
from hd2ctl.control.super_twisting import SuperTwistingController
from hd2ctl.experiments.closed_loop import ControllerSettings, Scenario, build_engine, simulate
from hd2ctl.experiments.metrics import tracking_rmse
from hd2ctl.experiments.scenarios import SIMULATION_PROFILE, TUNED
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.robot.plant import PlantParams, TrackedRobotPlant
from hd2ctl.runtime.engine import ControlEngine, PresentModel, TickOutput
from hd2ctl.types import N_STATES, Command, FloatArray, Geometry, Measurement, Reference

GEOMETRY = Geometry(r=0.065, R=0.25)
T = 1e-3
REF = Reference(0.0, 0.0, 0.0, 0.3, 0.1)


class FixedController:
    """A controller stub: the same command every tick (or an exception)."""

    name = "fixed"

    def __init__(self, u: tuple[float, float] = (1.0, -1.0), exc: Exception | None = None):
        self.u = np.array(u)
        self.exc = exc
        self.calls: list[FloatArray] = []

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        self.calls.append(np.array(measurement.x))
        if self.exc is not None:
            raise self.exc
        return Command(self.u)

    def reset(self, u_last: FloatArray | None = None) -> None:
        pass


class ScriptedController(FixedController):
    """Command k is script[k]: lets a test know every command the engine sent."""

    def __init__(self, script: list[tuple[float, float]]):
        super().__init__()
        self.script = list(script)

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        self.calls.append(np.array(measurement.x))
        return Command(np.array(self.script[len(self.calls) - 1]))


def _identifier() -> RhonnIdentifier:
    return RhonnIdentifier(default_structure(GEOMETRY, T), TUNED.ekf, seed=3)


def _engine(
    controller: FixedController, *, aligned: bool = True, compensate: bool = False
) -> tuple[ControlEngine, RhonnIdentifier]:
    ident = _identifier()
    model = PresentModel(ident)
    scheme = ("predicted" if compensate else "aligned") if aligned else "uncompensated"
    eng = ControlEngine(ident, {"c": controller}, "c", model, scheme=scheme)
    return eng, ident


def _samples(n: int, seed: int = 1) -> list[Measurement]:
    """n plausible samples j = 0..n-1, each with the voltages applied over j-1 -> j."""
    rng = np.random.default_rng(seed)
    out = []
    for j in range(n):
        x = np.array([0.001 * j, 0.0, 0.0, 2.0, 2.0, 1.0, 1.0]) + 0.1 * rng.standard_normal(7)
        out.append(
            Measurement(
                t=j * T, x=x, u_applied=rng.uniform(-5, 5, 2), seq=j, applied_command_seq=-1
            )
        )
    return out


# --- switching ---------------------------------------------------------------------------
def _run_closed_loop(
    engine: ControlEngine, plant: TrackedRobotPlant, rr: ReferenceRobot, n: int
) -> TickOutput:
    out = None
    for k in range(n):
        rr.set_velocity(*SIMULATION_PROFILE(k * T))
        out = engine.tick([Measurement(k * T, plant.x, plant.u_applied, seq=k)], rr.reference())
        plant.step(out.command.u, T)
        rr.advance(T)
    assert out is not None
    return out


def test_engine_switch_inverse_optimal_to_super_twisting_is_bumpless() -> None:
    engine = build_engine(GEOMETRY, T, TUNED, "inverse_optimal", seed=0)
    plant, rr = TrackedRobotPlant(PlantParams()), ReferenceRobot()
    last = _run_closed_loop(engine, plant, rr, 1500)
    assert last.controller == "inverse_optimal" and last.fault is None
    u_before = np.array(last.command.u)

    # a super-twisting controller switched in cold would start elsewhere: the test can fail
    cold = SuperTwistingController(
        GEOMETRY,
        T,
        kinematic=TUNED.kinematic,
        gains=TUNED.block("super_twisting", SuperTwistingGains),
    )
    meas = Measurement(1500 * T, plant.x, plant.u_applied, seq=1500)
    rr.set_velocity(*SIMULATION_PROFILE(1500 * T))
    assert np.abs(cold.update(meas, rr.reference()).u - u_before).max() > 0.5

    engine.select("super_twisting")
    out = engine.tick([meas], rr.reference())
    assert out.controller == "super_twisting" and engine.active == "super_twisting"
    np.testing.assert_allclose(out.command.u, u_before, atol=1e-12)
    # and from there on the super-twisting law runs (the next command is not frozen)
    plant.step(out.command.u, T)
    rr.advance(T)
    nxt = engine.tick([Measurement(1501 * T, plant.x, plant.u_applied, seq=1501)], rr.reference())
    assert not np.array_equal(nxt.command.u, u_before)


def test_engine_select_unknown_controller_raises_and_keeps_the_active_one() -> None:
    engine = build_engine(GEOMETRY, T, TUNED, "inverse_optimal", seed=0)
    with pytest.raises(ValueError, match="unknown controller"):
        engine.select("pid")
    assert engine.active == "inverse_optimal"


# --- aligned scheme: true pairs only -------------------------------------------------------
def test_engine_aligned_pairs_samples_in_order_and_ignores_duplicates_and_older() -> None:
    s = _samples(7)
    ctrl = FixedController((1.0, -1.0))
    engine, ident = _engine(ctrl)

    a = engine.tick([s[0]], REF)
    assert a.trained == 0 and math.isnan(a.xhat_sample[0])  # nothing to pair it with yet
    b = engine.tick([s[2], s[1]], REF)  # out of order
    assert b.trained == 2 and b.missing == 0
    weights_b = ident.weights
    counters_b = (ident.counters.steps, ident.counters.trained)
    c = engine.tick([s[2], s[1], s[2]], REF)  # a duplicate and an older one: never paired
    assert c.trained == 0 and np.isnan(c.ident_error).all()
    np.testing.assert_array_equal(ident.weights, weights_b)
    assert (ident.counters.steps, ident.counters.trained) == counters_b
    d = engine.tick([s[5]], REF)  # s3 and s4 lost
    assert d.missing == 2 and d.trained == 0  # the pair after a gap is not trained on
    e = engine.tick([s[6]], REF)
    assert e.trained == 1

    # a twin identifier trained by hand on the true pairs (x(j-1), u(j-1 -> j)) -> x(j)
    twin = _identifier()
    twin.observe(s[0].x)
    xhat1 = twin.predict(s[1].u_applied)
    twin.observe(s[1].x)
    xhat2 = twin.predict(s[2].u_applied)
    twin.observe(s[2].x)
    for _ in range(2):  # the gap, stepped over with the command the robot held
        twin.predict(ctrl.u)
        twin.observe(None)
    twin.predict(s[5].u_applied)
    twin.observe(s[5].x)
    xhat6 = twin.predict(s[6].u_applied)
    twin.observe(s[6].x)

    np.testing.assert_array_equal(ident.weights, twin.weights)
    np.testing.assert_array_equal(b.xhat_sample, xhat2)
    np.testing.assert_array_equal(b.ident_error, s[2].x - xhat2)
    np.testing.assert_array_equal(e.xhat_sample, xhat6)
    assert not np.array_equal(xhat1, xhat2)
    cnt = ident.counters
    assert (cnt.steps, cnt.trained, cnt.missing, cnt.untrained_after_gap) == (7, 3, 2, 1)
    assert twin.counters.trained == 3


def test_engine_aligned_trains_on_applied_voltages_not_on_the_commands_sent() -> None:
    s = _samples(3)
    engine, ident = _engine(FixedController((20.0, -20.0)))  # far from any u_applied
    for m in s:
        engine.tick([m], REF)
    twin = _identifier()
    twin.observe(s[0].x)
    for m in s[1:]:
        twin.predict(m.u_applied)
        twin.observe(m.x)
    np.testing.assert_array_equal(ident.weights, twin.weights)


def test_engine_aligned_with_no_sample_acts_on_the_newest_one() -> None:
    s = _samples(2)
    ctrl = FixedController()
    engine, ident = _engine(ctrl)
    engine.tick([s[0]], REF)
    out = engine.tick([], REF)
    assert not out.measured and out.trained == 0
    np.testing.assert_array_equal(ctrl.calls[-1], s[0].x)
    assert ident.counters.steps == 1  # nothing was observed: the identifier did not step


# --- the paper scheme ----------------------------------------------------------------------
def test_engine_paper_scheme_pairs_the_newest_sample_with_the_command_just_sent() -> None:
    s = _samples(5)
    script = [(1.0, 2.0), (3.0, -1.0), (0.5, 0.5), (-2.0, 4.0), (0.0, 1.0)]
    ctrl = ScriptedController(script)
    engine, ident = _engine(ctrl, aligned=False)
    outs = [
        engine.tick([s[0]], REF),
        engine.tick([s[1]], REF),
        engine.tick([s[2], s[3]], REF),  # two at once: only the newest is x(k)
        engine.tick([], REF),  # none: run on the prediction
        engine.tick([s[4]], REF),
    ]
    # the twin, as the engine docstring states it: observe x(k), command u(k), predict
    twin = _identifier()
    twin.observe(s[0].x)
    p1 = twin.predict(script[0])  # the command sent, not s[1].u_applied
    twin.observe(s[1].x)
    twin.predict(script[1])
    twin.observe(s[3].x)
    p3 = twin.predict(script[2])
    twin.observe(None)
    twin.predict(script[3])
    twin.observe(s[4].x)
    twin.predict(script[4])
    np.testing.assert_array_equal(ident.weights, twin.weights)
    np.testing.assert_array_equal(outs[1].xhat_sample, p1)
    assert outs[3].missing == 1 and not outs[3].measured
    np.testing.assert_array_equal(ctrl.calls[3], p3)  # the controller ran on the prediction
    np.testing.assert_array_equal(ctrl.calls[2], s[3].x)
    assert ident.counters.missing == 1


# --- faults ------------------------------------------------------------------------------
@pytest.mark.parametrize("aligned", [True, False])
def test_engine_controller_exception_gives_zero_volts_and_a_fault(aligned: bool) -> None:
    engine, _ = _engine(
        FixedController(exc=FloatingPointError("overflow in the law")), aligned=aligned
    )
    out = engine.tick(_samples(1), REF)
    np.testing.assert_array_equal(out.command.u, [0.0, 0.0])
    assert out.fault is not None and "overflow in the law" in out.fault
    np.testing.assert_array_equal(engine.u_last, [0.0, 0.0])


class NanController(FixedController):
    def update(self, measurement: Measurement, reference: Reference) -> Command:
        return Command(np.array([math.nan, 1.0]))  # Command refuses it: ValueError


def test_engine_controller_producing_nan_gives_zero_volts_and_a_fault() -> None:
    engine, _ = _engine(NanController())
    out = engine.tick(_samples(1), REF)
    np.testing.assert_array_equal(out.command.u, [0.0, 0.0])
    assert out.fault is not None and out.fault.startswith("controller:")


@pytest.mark.parametrize("aligned", [True, False])
def test_engine_nan_sample_is_skipped_and_the_command_stays_finite(aligned: bool) -> None:
    s = _samples(4)
    ctrl = FixedController()
    engine, ident = _engine(ctrl, aligned=aligned)
    engine.tick([s[0]], REF)
    engine.tick([s[1]], REF)
    bad = Measurement(t=2 * T, x=np.full(N_STATES, math.nan), u_applied=s[2].u_applied, seq=2)
    out = engine.tick([bad], REF)
    assert np.isfinite(out.command.u).all() and np.isfinite(out.x_used).all()
    assert np.isfinite(ctrl.calls[-1]).all()  # the controller ran on the prediction
    assert ident.counters.non_finite == 1
    assert np.isfinite(ident.weights).all()
    out = engine.tick([s[3]], REF)
    assert np.isfinite(out.command.u).all()


def test_engine_nan_applied_voltage_in_a_sample_is_not_trained_on_and_does_not_raise() -> None:
    s = _samples(4)
    engine, ident = _engine(FixedController())
    engine.tick([s[0]], REF)
    engine.tick([s[1]], REF)
    trained = ident.counters.trained
    bad = Measurement(t=2 * T, x=s[2].x, u_applied=[math.nan, 0.0], seq=2)
    out = engine.tick([bad], REF)
    assert np.isfinite(out.command.u).all() and np.isfinite(out.x_used).all()
    assert ident.counters.trained == trained  # no pair with an unknown input
    assert np.isfinite(ident.weights).all()
    out = engine.tick([s[3]], REF)  # and the next sample is taken in normally
    assert out.missing == 0 and np.isfinite(out.command.u).all()


@pytest.mark.parametrize(("aligned", "compensate"), [(False, False), (True, True)])
def test_engine_non_finite_prediction_gives_zero_volts_a_fault_and_a_fresh_identifier(
    aligned: bool, compensate: bool
) -> None:
    s = _samples(3)
    engine, ident = _engine(FixedController(), aligned=aligned, compensate=compensate)
    engine.tick([s[0]], REF)
    # a poisoned neuron (training would reset it, so no sample arrives to train on): the
    # prediction the tick needs is not finite
    ident.ekf.W[5, :] = math.inf
    out = engine.tick([], REF)
    np.testing.assert_array_equal(out.command.u, [0.0, 0.0])
    assert out.fault is not None
    assert np.isfinite(ident.weights).all()  # reset
    out = engine.tick([s[2]], REF)
    assert out.fault is None and np.isfinite(out.command.u).all()


def test_engine_disarmed_sends_zero_but_keeps_identifying() -> None:
    s = _samples(3)
    engine, ident = _engine(FixedController((5.0, 5.0)))
    for m in s:
        out = engine.tick([m], REF, armed=False)
        np.testing.assert_array_equal(out.command.u, [0.0, 0.0])
    assert ident.counters.trained == 2 and out.fault is None


# --- the closed loop -----------------------------------------------------------------------
@pytest.mark.parametrize("controller", ["inverse_optimal", "super_twisting"])
def test_engine_closed_loop_short_run_tracks_within_the_measured_bounds(controller: str) -> None:
    # the service's defaults (their super-twisting gains settle in this short a run)
    defaults = ControllerSettings()
    sc = Scenario("short", controller, T, 3.0, SIMULATION_PROFILE, settings=defaults)
    tr = simulate(sc)
    assert np.isfinite(tr.u).all() and np.abs(tr.u).max() <= defaults.u_limit
    assert np.isfinite(tr.x).all() and np.isfinite(tr.x_used).all()
    track = tracking_rmse(tr, 2.0)
    bounds.check("engine_closed_loop", {f"{controller}.{a}": track[a] for a in ("x", "y", "theta")})


@settings(max_examples=12, deadline=None)
@given(
    controller=st.sampled_from(["inverse_optimal", "super_twisting"]),
    v0=st.floats(-0.4, 0.4),
    v_amp=st.floats(0.0, 0.2),
    omega0=st.floats(-1.0, 1.0),
    omega_amp=st.floats(0.0, 1.0),
    kin=st.tuples(st.floats(0.01, 1e3), st.floats(0.01, 1e3), st.floats(0.01, 1e3)),
    p=st.tuples(st.floats(1e-3, 1e9), st.floats(1e-3, 1e9), st.floats(1e-3, 1e3)),
    k=st.tuples(st.floats(0.01, 1e3), st.floats(0.01, 1e5)),
    u_limit=st.floats(1.0, 24.0),
)
def test_engine_closed_loop_commands_are_finite_and_within_the_limit(
    controller: str,
    v0: float,
    v_amp: float,
    omega0: float,
    omega_amp: float,
    kin: tuple[float, float, float],
    p: tuple[float, float, float],
    k: tuple[float, float],
    u_limit: float,
) -> None:
    """Random references within the robot's reach and random gains within their bounds."""
    s = ControllerSettings.of(
        kinematic=KinematicGains(*kin),
        inverse_optimal=InverseOptimalGains(P_v=p[0], P_i=p[1], R_v=p[2], R_i=p[2]),
        super_twisting=SuperTwistingGains(*k),
        u_limit=u_limit,
    )
    profile = Sinusoid(v0=v0, v_amp=v_amp, omega0=omega0, omega_amp=omega_amp)
    tr = simulate(Scenario("random", controller, T, 1.0, profile, settings=s))
    assert np.isfinite(tr.u).all()
    assert np.abs(tr.u).max() <= u_limit
    assert np.isfinite(tr.x).all() and np.isfinite(tr.x_used).all()
