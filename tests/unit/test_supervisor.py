"""The supervisor: the state machine (runtime/safety.py) and the guards of the control service
(runtime/service.py: the per-tick safety checks, e-stop, the start refusal), in process.

The service is built as `hd2ctl serve` builds it (ControlService with the default
configuration) but its thread is not started: each test sets the state the guard looks at
(the link monitor's own loss tests, the identifier's reset counters, the loop's missed
deadlines) and runs one safety check, as a tick does.
"""

from __future__ import annotations

import time

import pytest

from hd2ctl.config import ServiceConfig
from hd2ctl.runtime.safety import State, StateMachine, TransitionRefusedError
from hd2ctl.runtime.service import ControlService, RequestRefusedError, RunAction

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
    with pytest.raises(TransitionRefusedError, match="cannot start from RUNNING: reset first"):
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
def _running(**control: object) -> ControlService:
    """A service, as `hd2ctl serve` builds it, put in RUNNING (its thread not started)."""
    config = ServiceConfig.model_validate({"control": control})
    svc = ControlService(config, ("127.0.0.1", 9))
    svc.machine.start(0.0, link_ok=True)
    return svc


def _fault_reasons(svc: ControlService) -> list[str]:
    return [e.detail["reason"] for e in svc.events if e.detail.get("to") == "FAULT"]


def test_a_lost_link_faults_a_running_robot() -> None:
    svc = _running()
    assert svc.link.monitor.state.name == "LOST"  # no telemetry yet
    svc._safety_checks(1.0, fresh=False)
    assert svc.machine.state is State.FAULT
    assert _fault_reasons(svc) == ["link LOST: no valid telemetry within the monitor's timeout"]


def test_a_lost_link_is_ignored_when_the_guard_is_off_and_when_not_running() -> None:
    svc = _running(fault_on_link_lost=False)
    svc._safety_checks(1.0, fresh=False)
    assert svc.machine.state is State.RUNNING and svc.events == []
    idle = ControlService(ServiceConfig(), ("127.0.0.1", 9))
    idle._safety_checks(1.0, fresh=False)
    assert idle.machine.state is State.IDLE and idle.events == []


@pytest.mark.parametrize("direction", ["down", "up"])
def test_heavy_loss_in_either_direction_faults_with_the_sequential_test_figures(
    direction: str,
) -> None:
    svc = _running(fault_on_link_lost=False)
    test = getattr(svc.link.monitor, f"{direction}_loss_test")
    while not test.decided:
        test.update(lost=1, received=1)  # 50 % loss
    svc._safety_checks(1.0, fresh=True)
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
    svc = ControlService(ServiceConfig(), ("127.0.0.1", 9))
    svc.counters.samples = 1
    while not svc.link.monitor.down_loss_test.decided:
        svc.link.monitor.down_loss_test.update(lost=1, received=1)
    assert svc._heavy_loss() is not None
    with pytest.raises(RequestRefusedError, match="start refused: link loss"):
        svc._apply(RunAction("start"), 0.0)
    off = ControlService(
        ServiceConfig.model_validate({"control": {"loss_fault": 0.0}}), ("127.0.0.1", 9)
    )
    while not off.link.monitor.down_loss_test.decided:
        off.link.monitor.down_loss_test.update(lost=1, received=1)
    assert off._heavy_loss() is None


def test_an_identifier_resetting_its_neurons_over_and_over_is_a_numeric_fault() -> None:
    svc = _running(fault_on_link_lost=False)
    limit = svc.config.control.divergence_resets
    counters = svc.engine.identifier.counters
    counters.resets[3] += limit - 1
    svc._safety_checks(1.0, fresh=True)
    assert svc.machine.state is State.RUNNING  # one short of the limit
    counters.resets[5] += 1
    svc._safety_checks(1.1, fresh=True)
    assert svc.machine.state is State.FAULT and svc.counters.faults == 1
    assert _fault_reasons(svc) == [
        f"numeric fault: identifier diverging ({limit} neuron resets in "
        f"{svc.config.control.storm_window:g} s)"
    ]
    # the window starts afresh: the resets that faulted it are not counted again
    assert svc._count_identifier_resets(1.2, svc.config.control.storm_window) == 0


def test_neuron_resets_older_than_the_window_do_not_count() -> None:
    svc = _running(fault_on_link_lost=False)
    window = svc.config.control.storm_window
    svc.engine.identifier.counters.resets[3] += svc.config.control.divergence_resets - 1
    svc._safety_checks(0.0, fresh=True)
    svc.engine.identifier.counters.resets[3] += 1
    svc._safety_checks(window + 0.01, fresh=True)  # the first ones left the window
    assert svc.machine.state is State.RUNNING
    assert svc._count_identifier_resets(window + 0.02, window) == 1


def test_a_deadline_miss_storm_faults() -> None:
    svc = _running(fault_on_link_lost=False)
    n = svc.config.control.storm_misses
    now = time.perf_counter()
    svc.loop._recent_missed.extend([now] * (n - 1))
    svc._safety_checks(1.0, fresh=True)
    assert svc.machine.state is State.RUNNING
    svc.loop._recent_missed.append(now)
    svc._safety_checks(1.0, fresh=True)
    assert _fault_reasons(svc) == [
        f"deadline-miss storm: {n} missed in {svc.config.control.storm_window:g} s"
    ]


def test_estop_is_taken_in_any_state_and_sets_the_link_latch() -> None:
    svc = _running()
    svc._apply_estop("button", 2.0)
    assert svc.machine.state is State.STOPPED_BY_ESTOP and svc.link._estop
    (ev,) = svc.events
    assert (ev.t, ev.kind, ev.detail) == (
        2.0,
        "state",
        {"from": State.RUNNING, "to": State.STOPPED_BY_ESTOP, "reason": "button"},
    )
    svc._apply_estop("again", 3.0)
    assert len(svc.events) == 1  # latched: no second transition
