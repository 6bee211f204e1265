"""The service's state machine (docs/architecture.md, "States").

    IDLE ---start---> RUNNING ---stop---> IDLE
    any  ---estop---> STOPPED_BY_ESTOP    (latched: only an explicit reset leaves it)
    RUNNING ---link LOST | numeric fault | deadline-miss storm---> FAULT
    STOPPED_BY_ESTOP | FAULT ---reset---> IDLE

Only RUNNING sends non-zero voltages. E-stop always wins: it is taken from any state, and
nothing but ``reset`` leaves STOPPED_BY_ESTOP. ``start`` is refused (with the reason) unless
the state is IDLE and the link is OK.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class State(StrEnum):
    IDLE = "IDLE"
    RUNNING = "RUNNING"
    STOPPED_BY_ESTOP = "STOPPED_BY_ESTOP"
    FAULT = "FAULT"


class TransitionRefusedError(RuntimeError):
    """A transition that the current state does not allow; the message says why."""


@dataclass(frozen=True, slots=True)
class Transition:
    t: float
    old: State
    new: State
    reason: str


class StateMachine:
    def __init__(self) -> None:
        self.state = State.IDLE
        self.reason = "started"
        self.history: list[Transition] = []

    @property
    def armed(self) -> bool:
        """Whether non-zero voltages may be sent."""
        return self.state is State.RUNNING

    def _go(self, new: State, reason: str, t: float) -> Transition:
        tr = Transition(t, self.state, new, reason)
        self.state, self.reason = new, reason
        self.history.append(tr)
        del self.history[:-200]
        return tr

    def start(self, t: float, *, link_ok: bool) -> Transition:
        if self.state is not State.IDLE:
            raise TransitionRefusedError(f"cannot start from {self.state}: reset first")
        if not link_ok:
            raise TransitionRefusedError("cannot start: the link to the robot is not OK")
        return self._go(State.RUNNING, "start requested", t)

    def stop(self, t: float) -> Transition | None:
        if self.state is State.RUNNING:
            return self._go(State.IDLE, "stop requested", t)
        return None  # stopping when not running is not an error

    def estop(self, t: float, reason: str = "e-stop") -> Transition | None:
        if self.state is State.STOPPED_BY_ESTOP:
            return None
        return self._go(State.STOPPED_BY_ESTOP, reason, t)

    def fault(self, t: float, reason: str) -> Transition | None:
        """A fault stops a running robot; in other states it is recorded but changes nothing."""
        if self.state is State.RUNNING:
            return self._go(State.FAULT, reason, t)
        return None

    def reset(self, t: float) -> Transition | None:
        if self.state in (State.STOPPED_BY_ESTOP, State.FAULT):
            return self._go(State.IDLE, "reset requested", t)
        return None
