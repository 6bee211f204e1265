"""The service's state machine (docs/architecture.md, "States").

    IDLE ---start---> RUNNING ---stop---> IDLE
    any  ---estop---> STOPPED_BY_ESTOP    (latched: only an explicit reset leaves it)
    RUNNING ---link LOST | numeric fault | deadline-miss storm---> FAULT
    STOPPED_BY_ESTOP | FAULT ---reset---> IDLE

Only RUNNING sends non-zero voltages. E-stop always wins: it is taken from any state, and
nothing but ``reset`` leaves STOPPED_BY_ESTOP. A request whose end state already holds
changes nothing and is no error (``stop`` when not RUNNING, ``estop`` when already
STOPPED_BY_ESTOP, ``reset`` in IDLE); one that cannot be made is refused with the reason
(``start`` unless IDLE with the link OK, ``reset`` while RUNNING).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from hd2ctl.messages import RequestRefusedError


class State(StrEnum):
    IDLE = "IDLE"
    RUNNING = "RUNNING"
    STOPPED_BY_ESTOP = "STOPPED_BY_ESTOP"
    FAULT = "FAULT"


class TransitionRefusedError(RequestRefusedError):
    """A transition that the current state does not allow; the message says why (HTTP 409)."""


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

    def start_refusal(self, *, link_ok: bool) -> str | None:
        """Why ``start`` would be refused now, or None when it would be taken."""
        if self.state is State.RUNNING:
            return "cannot start: already RUNNING"
        if self.state is not State.IDLE:
            return f"cannot start from {self.state}: reset first (POST /api/estop/reset)"
        if not link_ok:
            return "cannot start: the link to the robot is not OK"
        return None

    def start(self, t: float, *, link_ok: bool) -> Transition:
        refusal = self.start_refusal(link_ok=link_ok)
        if refusal is not None:
            raise TransitionRefusedError(refusal)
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
        """STOPPED_BY_ESTOP or FAULT -> IDLE; nothing to do in IDLE; refused while RUNNING
        (a reset does not stop a robot: stop or e-stop does)."""
        if self.state in (State.STOPPED_BY_ESTOP, State.FAULT):
            return self._go(State.IDLE, "reset requested", t)
        if self.state is State.RUNNING:
            raise TransitionRefusedError(
                "nothing to reset: the robot is RUNNING (reset leaves STOPPED_BY_ESTOP or "
                "FAULT); stop it with the run action stop, or e-stop"
            )
        return None
