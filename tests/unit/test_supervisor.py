"""The supervisor: the state machine (runtime/safety.py) and the guards of the control service
(runtime/supervisor.py: each guard a reason or None, the per-tick check, the start refusal;
runtime/requests.py: e-stop and the run actions), in process.

The service is built as `hd2ctl serve` builds it (ControlService with the default
configuration) but its thread is not started: each test sets the state the guard looks at
(the link monitor's own loss tests, the identifier's reset counters, the loop's missed
deadlines) and runs one check of the supervisor, applying its fault as a tick does.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from hd2ctl.config import ServiceConfig
from hd2ctl.link.monitor import LinkState
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.messages import RunAction, Status
from hd2ctl.runtime.factory import build_link
from hd2ctl.runtime.safety import State, StateMachine, TransitionRefusedError
from hd2ctl.runtime.service import ControlService
from hd2ctl.runtime.supervisor import (
    Fault,
    heavy_loss,
    identifier_diverging,
    link_lost,
    miss_storm,
    robot_watchdog_tripped,
)

# --- the state machine -----------------------------------------------------------------------


def test_start_needs_idle_and_a_link_and_says_why_not() -> None:
    m = StateMachine()
    assert (m.state, m.armed) == (State.IDLE, False)
    with pytest.raises(TransitionRefusedError, match="link to the robot is not OK"):
        m.start(0.0, link_ok=False)
    assert m.state is State.IDLE and m.history == []
    tr = m.start(1.0, link_ok=True)
    assert (tr.t, tr.old, tr.new, tr.reason) == (1.0, State.IDLE, State.RUNNING, "start requested")
    assert m.armed and m.reason == "start requested"
    with pytest.raises(TransitionRefusedError, match="cannot start: already RUNNING"):
        m.start(2.0, link_ok=True)


def test_stop_leaves_running_only() -> None:
    m = StateMachine()
    assert m.stop(0.0) is None and m.state is State.IDLE
    m.start(0.0, link_ok=True)
    tr = m.stop(1.0)
    assert tr is not None and (tr.old, tr.new, tr.reason) == (
        State.RUNNING,
        State.IDLE,
        "stop requested",
    )
    assert not m.armed


@pytest.mark.parametrize("before", ["IDLE", "RUNNING", "FAULT"])
def test_estop_wins_from_any_state_and_only_reset_leaves_it(before: str) -> None:
    m = StateMachine()
    if before != "IDLE":
        m.start(0.0, link_ok=True)
    if before == "FAULT":
        m.fault(0.5, "numeric fault: x")
    tr = m.estop(1.0, "button")
    assert tr is not None and (tr.new, tr.reason) == (State.STOPPED_BY_ESTOP, "button")
    assert m.estop(2.0, "again") is None and m.reason == "button"  # latched, not re-entered
    assert m.stop(3.0) is None and m.fault(3.0, "late") is None
    with pytest.raises(TransitionRefusedError):
        m.start(3.0, link_ok=True)
    assert m.state is State.STOPPED_BY_ESTOP and not m.armed
    tr = m.reset(4.0)
    assert tr is not None and (tr.old, tr.new, tr.reason) == (
        State.STOPPED_BY_ESTOP,
        State.IDLE,
        "reset requested",
    )


def test_fault_stops_a_running_robot_only_and_is_latched_until_reset() -> None:
    m = StateMachine()
    assert m.fault(0.0, "link LOST") is None and m.state is State.IDLE
    assert m.reset(0.0) is None  # nothing to reset from IDLE
    m.start(1.0, link_ok=True)
    tr = m.fault(2.0, "link LOST")
    assert tr is not None and (tr.old, tr.new, tr.reason) == (
        State.RUNNING,
        State.FAULT,
        "link LOST",
    )
    assert m.fault(3.0, "another") is None and m.reason == "link LOST"
    assert not m.armed
    assert m.reset(4.0) is not None and m.state is State.IDLE
    assert [t.new for t in m.history] == [State.RUNNING, State.FAULT, State.IDLE]


def test_the_history_keeps_the_last_200_transitions() -> None:
    m = StateMachine()
    for k in range(150):
        m.start(float(k), link_ok=True)
        m.stop(k + 0.5)
    assert len(m.history) == 200
    assert m.history[-1].t == 149.5 and m.history[0].t == 50.0


# --- the service's guards --------------------------------------------------------------------
def _service(config: ServiceConfig) -> ControlService:
    """The service as `hd2ctl serve` builds it: on a link to a robot (one that never answers)."""
    return ControlService(config, build_link(config, ("127.0.0.1", 9)))


def _running(**control: object) -> ControlService:
    """A service, as `hd2ctl serve` builds it, put in RUNNING (its thread not started)."""
    config = ServiceConfig.model_validate({"control": control})
    svc = _service(config)
    svc.machine.start(0.0, link_ok=True)
    return svc


def _guard(svc: ControlService, t: float, *, fresh: bool) -> None:
    """The supervisor's check of one tick, its fault applied (what ControlService._tick does)."""
    fault = svc.supervisor.check(
        t,
        machine=svc.machine,
        monitor=svc.link.monitor,
        status=svc.link.status,
        fresh=fresh,
        identifier_resets=sum(svc.engine.identifier.counters.resets),
        loop=svc.loop,
    )
    if fault is not None:
        svc._fault(fault, t)


def _fault_reasons(svc: ControlService) -> list[str]:
    return [e.detail["reason"] for e in svc.events if e.detail.get("to") == "FAULT"]


def test_a_lost_link_faults_a_running_robot() -> None:
    svc = _running()
    assert svc.link.monitor.state.name == "LOST"  # no telemetry yet
    _guard(svc, 1.0, fresh=False)
    assert svc.machine.state is State.FAULT
    assert _fault_reasons(svc) == ["link LOST: no valid telemetry within the monitor's timeout"]


def test_a_lost_link_is_ignored_when_the_guard_is_off_and_when_not_running() -> None:
    svc = _running(fault_on_link_lost=False)
    _guard(svc, 1.0, fresh=False)
    assert svc.machine.state is State.RUNNING and not svc.events
    idle = _service(ServiceConfig())
    _guard(idle, 1.0, fresh=False)
    assert idle.machine.state is State.IDLE and not idle.events


@pytest.mark.parametrize("direction", ["down", "up"])
def test_heavy_loss_in_either_direction_faults_with_the_sequential_test_figures(
    direction: str,
) -> None:
    svc = _running(fault_on_link_lost=False)
    test = getattr(svc.link.monitor, f"{direction}_loss_test")
    while not test.decided:
        test.update(lost=1, received=1)  # 50 % loss
    _guard(svc, 1.0, fresh=True)
    (reason,) = _fault_reasons(svc)
    which = "downlink (telemetry)" if direction == "down" else "uplink (commands)"
    ctl = svc.config.control
    assert reason == (
        f"link loss: the {which} is losing about {ctl.loss_fault:.0%} or more, not "
        f"{ctl.loss_tolerated:.0%} (sequential test: {test.statistic:.0f} nats, "
        f"control.loss_evidence = {ctl.loss_evidence:g})"
    )
    assert svc.machine.state is State.FAULT


def test_heavy_loss_refuses_a_start_and_the_guard_off_allows_it() -> None:
    svc = _service(ServiceConfig())
    svc.counters.samples = 1
    mon = svc.link.monitor
    for k in range(400):  # 1.2 s of telemetry: the link leaves LOST (the start's other check)
        mon.on_telemetry(k * 0.003, seq=k, sample_time_s=k * 0.003)
        mon.update(k * 0.003)
    assert mon.state is not LinkState.LOST
    while not mon.down_loss_test.decided:
        mon.down_loss_test.update(lost=1, received=1)
    assert heavy_loss(svc.link.monitor, svc.config.control) is not None
    with pytest.raises(TransitionRefusedError, match="start refused: link loss"):
        svc.requests.apply(RunAction("start"), 1.2)
    off = _service(ServiceConfig.model_validate({"control": {"loss_fault": 0.0}}))
    while not off.link.monitor.down_loss_test.decided:
        off.link.monitor.down_loss_test.update(lost=1, received=1)
    assert heavy_loss(off.link.monitor, off.config.control) is None


def test_an_identifier_resetting_its_neurons_over_and_over_is_a_numeric_fault() -> None:
    svc = _running(fault_on_link_lost=False)
    limit = svc.config.control.divergence_resets
    counters = svc.engine.identifier.counters
    counters.resets[3] += limit - 1
    _guard(svc, 1.0, fresh=True)
    assert svc.machine.state is State.RUNNING  # one short of the limit
    counters.resets[5] += 1
    _guard(svc, 1.1, fresh=True)
    assert svc.machine.state is State.FAULT and svc.counters.faults == 1
    assert _fault_reasons(svc) == [
        f"numeric fault: identifier diverging ({limit} neuron resets in "
        f"{svc.config.control.storm_window:g} s)"
    ]
    # the window starts afresh: the resets that faulted it are not counted again
    assert svc.supervisor.count_resets(1.2, sum(counters.resets)) == 0


def test_neuron_resets_older_than_the_window_do_not_count() -> None:
    svc = _running(fault_on_link_lost=False)
    window = svc.config.control.storm_window
    svc.engine.identifier.counters.resets[3] += svc.config.control.divergence_resets - 1
    _guard(svc, 0.0, fresh=True)
    svc.engine.identifier.counters.resets[3] += 1
    _guard(svc, window + 0.01, fresh=True)  # the first ones left the window
    assert svc.machine.state is State.RUNNING
    total = sum(svc.engine.identifier.counters.resets)
    assert svc.supervisor.count_resets(window + 0.02, total) == 1


def test_a_deadline_miss_storm_faults() -> None:
    svc = _running(fault_on_link_lost=False)
    n = svc.config.control.storm_misses
    now = time.perf_counter()
    svc.loop._recent_missed.extend([now] * (n - 1))
    _guard(svc, 1.0, fresh=True)
    assert svc.machine.state is State.RUNNING
    svc.loop._recent_missed.append(now)
    _guard(svc, 1.0, fresh=True)
    assert _fault_reasons(svc) == [
        f"deadline-miss storm: {n} missed in {svc.config.control.storm_window:g} s"
    ]


def test_estop_is_taken_in_any_state_and_sets_the_link_latch() -> None:
    svc = _running()
    svc.requests.estop("button", 2.0)
    assert svc.machine.state is State.STOPPED_BY_ESTOP and svc.link._estop
    (ev,) = svc.events
    assert (ev.t, ev.kind, ev.detail) == (
        2.0,
        "state",
        {"from": State.RUNNING, "to": State.STOPPED_BY_ESTOP, "reason": "button"},
    )
    svc.requests.estop("again", 3.0)
    assert len(svc.events) == 1  # latched: no second transition


# --- what each transition says: its time, reason, event and log line ------------------------
def test_the_machine_starts_idle_for_the_reason_started_and_estop_defaults_its_reason() -> None:
    m = StateMachine()
    assert m.reason == "started"
    tr = m.estop(3.0)
    assert tr is not None and (tr.t, tr.reason) == (3.0, "e-stop") and m.reason == "e-stop"


def test_every_transition_carries_its_time_and_the_refusals_their_exact_reason() -> None:
    m = StateMachine()
    with pytest.raises(TransitionRefusedError) as refused:
        m.start(0.0, link_ok=False)
    assert str(refused.value) == "cannot start: the link to the robot is not OK"
    assert m.start(1.0, link_ok=True).t == 1.0
    with pytest.raises(TransitionRefusedError) as again:
        m.start(1.5, link_ok=True)
    assert str(again.value) == "cannot start: already RUNNING"
    fault = m.fault(2.0, "x")
    assert fault is not None and fault.t == 2.0
    reset = m.reset(3.0)
    assert reset is not None and reset.t == 3.0 and reset.reason == "reset requested"
    m.start(4.0, link_ok=True)
    stop = m.stop(5.0)
    assert stop is not None and stop.t == 5.0
    estop = m.estop(6.0, "b")
    assert estop is not None and estop.t == 6.0
    assert [t.t for t in m.history] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def _link_ok(svc: ControlService, now: float = 100.0) -> None:
    """Feed the service's link monitor a clean second of telemetry: the link is OK."""
    mon = svc.link.monitor
    for k in range(400):
        t = now + k * 0.003
        mon.on_telemetry(t, seq=k, sample_time_s=k * 0.003, echo_sent_s=t - 0.001)
        mon.update(t)
    assert mon.state.name == "OK"
    svc.counters.samples = 400
    svc.engine.identifier.observe(np.array([1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0]))  # a sample in


def test_a_fault_is_one_state_event_and_one_warning(caplog: pytest.LogCaptureFixture) -> None:
    svc = _running()
    with caplog.at_level("WARNING", logger="hd2ctl.runtime.service"):
        svc._fault(Fault("numeric fault: x"), 2.5)
        svc._fault(Fault("numeric fault: y"), 2.6)  # latched: nothing more
    (ev,) = svc.events
    assert (ev.t, ev.kind, ev.detail) == (
        2.5,
        "state",
        {"from": State.RUNNING, "to": State.FAULT, "reason": "numeric fault: x"},
    )
    assert svc.machine.history[-1].t == 2.5
    assert [r.getMessage() for r in caplog.records] == ["FAULT: numeric fault: x"]


def test_estop_is_logged_with_its_reason_and_time(caplog: pytest.LogCaptureFixture) -> None:
    svc = _running()
    with caplog.at_level("WARNING", logger="hd2ctl.runtime.service"):
        svc.requests.estop("button", 2.0)
    assert [r.getMessage() for r in caplog.records] == ["E-STOP: button"]
    assert (svc.machine.history[-1].t, svc.machine.reason) == (2.0, "button")


def test_start_needs_a_link_that_is_not_lost_and_a_sample() -> None:
    svc = _service(ServiceConfig())
    svc.counters.samples = 5  # samples, but the monitor still LOST
    with pytest.raises(TransitionRefusedError, match="link to the robot is not OK"):
        svc.requests.apply(RunAction("start"), 0.0)
    _link_ok(svc)
    svc.counters.samples = 0  # the monitor OK, but no sample taken in yet
    with pytest.raises(TransitionRefusedError, match="link to the robot is not OK"):
        svc.requests.apply(RunAction("start"), 0.0)
    assert not svc.events


def test_start_stop_and_reset_identifier_are_applied_and_recorded_as_events() -> None:
    svc = _service(ServiceConfig())
    _link_ok(svc)
    svc.reference.robot.reset(5.0, 6.0, 1.0)  # left elsewhere by a previous run
    status = svc.requests.apply(RunAction("start"), 1.0)
    assert isinstance(status, Status) and status.state == "RUNNING"
    assert svc.machine.state is State.RUNNING
    # the reference robot starts at the robot's pose (the model's state), at rest
    ref = svc.reference.hold()
    np.testing.assert_array_equal([ref.x_r, ref.y_r, ref.theta_r], svc.engine.model.model().x[:3])
    assert (svc.reference.v, svc.reference.omega) == (0.0, 0.0)
    svc.requests.apply(RunAction("stop"), 2.0)
    assert svc.machine.state is State.IDLE
    svc.requests.apply(RunAction("stop"), 2.5)  # not running: no transition, no event
    svc.requests.apply(RunAction("reset_identifier"), 3.0)
    assert svc.counters.identifier_resets == 1
    assert [(e.t, e.kind, e.detail) for e in svc.events] == [
        (1.0, "state", {"from": State.IDLE, "to": State.RUNNING, "reason": "start requested"}),
        (2.0, "state", {"from": State.RUNNING, "to": State.IDLE, "reason": "stop requested"}),
        (3.0, "identifier_reset", {}),
    ]
    with pytest.raises(ValueError, match="unknown action 'launch'"):
        svc.requests.apply(RunAction("launch"), 4.0)


def test_a_start_resets_every_controller_for_a_bumpless_switch_in() -> None:
    svc = _service(ServiceConfig())
    _link_ok(svc)
    st = svc.engine.controllers["super_twisting"]
    st.nu[:] = 5.0  # an integrator left wound up by an earlier run
    svc.requests.apply(RunAction("start"), 1.0)
    np.testing.assert_array_equal(st.nu, [0.0, 0.0])


def test_the_reset_window_counts_each_new_reset_once_and_drops_them_after_the_window() -> None:
    svc = _running(fault_on_link_lost=False)
    counters = svc.engine.identifier.counters
    assert svc.config.control.storm_window == 1.0

    def count(t: float) -> int:
        return svc.supervisor.count_resets(t, sum(counters.resets))

    assert count(0.0) == 0
    counters.resets[2] += 3
    assert count(0.5) == 3
    assert count(0.6) == 3  # no new one: still 3
    assert count(1.5) == 3  # exactly the window old: kept
    assert count(1.51) == 0  # older than the window: dropped
    counters.resets[4] += 20_000  # more than the window holds: capped, not lost
    assert count(2.0) == 10_000


def test_each_guard_faults_at_the_tick_time_with_its_reason_and_counts_numeric_faults() -> None:
    svc = _running(fault_on_link_lost=False)
    svc.counters.faults = 5
    limit = svc.config.control.divergence_resets
    svc.engine.identifier.counters.resets[3] += limit
    _guard(svc, 7.5, fresh=True)
    assert svc.counters.faults == 6  # added to, not set
    assert svc.machine.history[-1].t == 7.5 and svc.events[-1].t == 7.5
    assert svc.machine.reason.startswith("numeric fault: identifier diverging")
    loss = _running(fault_on_link_lost=False)
    while not loss.link.monitor.up_loss_test.decided:
        loss.link.monitor.up_loss_test.update(lost=1, received=1)
    _guard(loss, 8.5, fresh=True)
    assert loss.machine.history[-1].t == 8.5 and loss.events[-1].t == 8.5
    assert loss.machine.reason.startswith("link loss: the uplink (commands)")


def test_fault_hands_the_machine_its_reason() -> None:
    svc = _running()
    svc._fault(Fault("numeric fault: z"), 1.0)
    assert svc.machine.reason == "numeric fault: z"


def test_start_and_stop_transitions_carry_the_request_time_and_resets_are_counted() -> None:
    svc = _service(ServiceConfig())
    _link_ok(svc)
    svc.requests.apply(RunAction("start"), 1.25)
    assert svc.machine.history[-1].t == 1.25
    svc.requests.apply(RunAction("stop"), 2.25)
    assert svc.machine.history[-1].t == 2.25
    svc.requests.apply(RunAction("reset_identifier"), 3.0)
    svc.requests.apply(RunAction("reset_identifier"), 3.1)
    assert svc.counters.identifier_resets == 2


# --- each guard alone: its reason, or None ------------------------------------------------------
def test_each_guard_gives_its_reason_when_it_trips_and_none_when_quiet() -> None:
    svc = _service(ServiceConfig())
    ctl, mon = svc.config.control, svc.link.monitor
    assert link_lost(mon) == "link LOST: no valid telemetry within the monitor's timeout"
    _link_ok(svc)
    assert link_lost(mon) is None
    tripped = StatusFlags.WATCHDOG_TRIPPED | StatusFlags.MOTORS_ENABLED
    assert robot_watchdog_tripped(tripped, fresh=False) is None  # old news: no fresh sample
    assert robot_watchdog_tripped(StatusFlags.MOTORS_ENABLED, fresh=True) is None
    assert robot_watchdog_tripped(tripped, fresh=True) == (
        "robot watchdog tripped: no command reached the robot (uplink lost)"
    )
    assert heavy_loss(mon, ctl) is None
    while not mon.up_loss_test.decided:
        mon.up_loss_test.update(lost=1, received=1)
    assert (heavy_loss(mon, ctl) or "").startswith("link loss: the uplink (commands)")
    limit = ctl.divergence_resets
    assert identifier_diverging(limit - 1, ctl) is None
    assert identifier_diverging(limit, ctl) == (
        f"numeric fault: identifier diverging ({limit} neuron resets in {ctl.storm_window:g} s)"
    )
    assert miss_storm(ctl.storm_misses - 1, ctl) is None
    assert miss_storm(ctl.storm_misses, ctl) == (
        f"deadline-miss storm: {ctl.storm_misses} missed in {ctl.storm_window:g} s"
    )


def test_fresh_telemetry_of_a_tripped_robot_watchdog_faults_a_running_robot() -> None:
    svc = _running()
    _link_ok(svc)  # the link itself is OK: only the telemetry's flag can fault it

    def check(status: StatusFlags | None, fresh: bool) -> str | None:
        fault = svc.supervisor.check(
            101.3, machine=svc.machine, monitor=svc.link.monitor, status=status,
            fresh=fresh, identifier_resets=0, loop=svc.loop,
        )  # fmt: skip
        return None if fault is None else fault.reason

    tripped = StatusFlags.WATCHDOG_TRIPPED
    assert check(tripped, False) is None and check(StatusFlags.MOTORS_ENABLED, True) is None
    assert check(None, True) is None
    assert (
        check(tripped, True) == "robot watchdog tripped: no command reached the robot (uplink lost)"
    )
