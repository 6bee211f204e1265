"""The state machine's answers per state (runtime/safety.py; docs/api.md, "Run control"):
a request whose end state holds is a no-op, one that cannot be made is refused with why."""

from __future__ import annotations

import pytest

from hd2ctl.runtime.safety import State, StateMachine, TransitionRefusedError


def _in(state: State) -> StateMachine:
    m = StateMachine()
    if state is State.RUNNING:
        m.start(0.0, link_ok=True)
    elif state is State.STOPPED_BY_ESTOP:
        m.estop(0.0)
    elif state is State.FAULT:
        m.start(0.0, link_ok=True)
        m.fault(0.1, "test")
    assert m.state is state
    return m


def test_start_is_taken_only_from_idle_with_the_link_ok_and_says_why_otherwise() -> None:
    assert _in(State.IDLE).start_refusal(link_ok=True) is None
    assert _in(State.IDLE).start(1.0, link_ok=True).new is State.RUNNING
    with pytest.raises(TransitionRefusedError, match="link to the robot is not OK"):
        _in(State.IDLE).start(1.0, link_ok=False)
    # issue 19: start while RUNNING said "reset first"
    with pytest.raises(TransitionRefusedError, match=r"^cannot start: already RUNNING$"):
        _in(State.RUNNING).start(1.0, link_ok=True)
    for state in (State.STOPPED_BY_ESTOP, State.FAULT):
        with pytest.raises(TransitionRefusedError, match=f"from {state}: reset first"):
            _in(state).start(1.0, link_ok=True)


def test_reset_leaves_a_latched_state_does_nothing_in_idle_and_is_refused_while_running() -> None:
    for state in (State.STOPPED_BY_ESTOP, State.FAULT):
        tr = _in(state).reset(1.0)
        assert tr is not None and tr.new is State.IDLE
    assert _in(State.IDLE).reset(1.0) is None
    m = _in(State.RUNNING)
    with pytest.raises(TransitionRefusedError, match="nothing to reset: the robot is RUNNING"):
        m.reset(1.0)
    assert m.state is State.RUNNING


def test_stop_and_estop_whose_end_state_holds_change_nothing() -> None:
    for state in (State.IDLE, State.STOPPED_BY_ESTOP, State.FAULT):
        m = _in(state)
        assert m.stop(1.0) is None and m.state is state
    assert _in(State.STOPPED_BY_ESTOP).estop(1.0) is None
    for state in (State.IDLE, State.RUNNING, State.FAULT):
        tr = _in(state).estop(1.0)
        assert tr is not None and tr.new is State.STOPPED_BY_ESTOP
