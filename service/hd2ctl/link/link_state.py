"""The link's state machine (docs/link.md §2): OK, DEGRADED or LOST. A worse state is entered
at once; a better one only after the condition for it has held without interruption for
``recover_hold_s`` (hysteresis); from LOST the link goes to the best state that has held
that long."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

__all__ = ["LinkState", "LinkStateMachine", "StateChange"]


class LinkState(StrEnum):
    """The link's health, best first."""

    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


_RANK: Final = {LinkState.OK: 0, LinkState.DEGRADED: 1, LinkState.LOST: 2}


@dataclass(frozen=True, slots=True)
class StateChange:
    """One transition of the link state at laptop time ``t`` (s)."""

    t: float
    old: LinkState
    new: LinkState


class LinkStateMachine:
    def __init__(self, recover_hold_s: float, now: float) -> None:
        self._hold = recover_hold_s
        self.state = LinkState.LOST
        self.since = now
        self._better_since: dict[LinkState, float | None] = {
            LinkState.OK: None,
            LinkState.DEGRADED: None,
        }
        self.transitions = 0
        self.history: deque[StateChange] = deque(maxlen=64)

    def update(self, now: float, target: LinkState) -> LinkState:
        """The conditions say ``target`` at ``now``: the state after the hysteresis."""
        rank = _RANK[target]
        for level in (LinkState.OK, LinkState.DEGRADED):
            if _RANK[level] >= rank:  # the target is at least this good
                if self._better_since[level] is None:
                    self._better_since[level] = now
            else:
                self._better_since[level] = None
        if rank > _RANK[self.state]:
            self._enter(target, now)
            return self.state
        for level in (LinkState.OK, LinkState.DEGRADED):
            since = self._better_since[level]
            if _RANK[level] >= _RANK[self.state]:
                break
            if since is not None and now - since >= self._hold:
                self._enter(level, now)
                break
        return self.state

    def _enter(self, state: LinkState, now: float) -> None:
        if state is self.state:
            return
        self.history.append(StateChange(now, self.state, state))
        self.state = state
        self.since = now
        self.transitions += 1
