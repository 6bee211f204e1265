"""Teleoperation on the control side: the driver's (v, omega) commands and the dead-man
(docs/api.md, "Teleop").

The API process forwards the commands of the one page that holds the teleop
(api/teleop.py); here they reach the reference generator through :class:`DeadMan`, which
brings the command to zero, through the reference's usual rate limits, when

* no command came for ``timeout`` seconds (``reference.teleop_timeout``, 0.25 s by default):
  the page, its socket or the API process stalled or died; measured here, in the control
  process, on the arrival of the commands, so a starved API process cannot hold the robot
  moving;
* the page said it stopped: it was hidden (``hidden``), its socket closed (``closed``, sent
  by the API process), another page took the teleop over (``takeover``), or the driver let go
  of it (``released``).

A *trip* is the dead-man setting a command that was not zero to zero; trips are counted per
reason (/metrics, ``hd2ctl_teleop_deadman_trips_total``) and each is an event ``teleop``.
A released key is not a trip: the page sends (0, 0) itself.

:meth:`DeadMan.offer` may be called from any thread (it stamps the arrival and queues);
:meth:`DeadMan.update` runs in the loop thread, once a tick.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable

from hd2ctl.messages.teleop import (
    DEFAULT_TIMEOUT,
    TRIP_REASONS,
    TeleopCommand,
    TeleopEvent,
    TeleopFigures,
    TeleopTrips,
)

__all__ = ["DEFAULT_TIMEOUT", "DeadMan", "TeleopCommand"]


class DeadMan:
    """The teleop command in force, zeroed when its driver goes quiet or says stop."""

    def __init__(
        self, timeout: float = DEFAULT_TIMEOUT, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"the dead-man timeout must be a positive number of s, got {timeout}")
        self.timeout = timeout
        self._clock = clock
        self._inbox: queue.SimpleQueue[tuple[TeleopCommand, float]] = queue.SimpleQueue()
        self.session: str | None = None  # the driver whose commands count
        self.seq = -1  # the newest seq taken from it
        self.v = 0.0
        self.omega = 0.0
        self._last_at = -math.inf  # arrival of the newest command taken, clock s
        self.live = False  # commands are coming (none missed for longer than the timeout)
        self.trips: dict[str, int] = dict.fromkeys(TRIP_REASONS, 0)
        self.commands = 0  # drive commands taken
        self.stale = 0  # commands dropped: their seq not newer than the one in force
        self.on_event: Callable[[TeleopEvent], None] | None = None

    def offer(self, command: TeleopCommand) -> None:
        """Queue a command with its arrival time (any thread)."""
        self._inbox.put((command, self._clock()))

    def update(self) -> tuple[float, float]:
        """Take the queued commands, apply the timeout, return (v, omega) in force now."""
        while True:
            try:
                command, at = self._inbox.get_nowait()
            except queue.Empty:
                break
            self._take(command, at)
        if self.live:
            silence = self._clock() - self._last_at
            if silence > self.timeout:
                self._zero("timeout", silence_s=round(silence, 4))
        return self.v, self.omega

    def snapshot(self) -> TeleopFigures:
        """The status snapshot's ``teleop``."""
        return TeleopFigures(
            timeout_s=self.timeout,
            driver=self.session,
            seq=self.seq,
            live=self.live,
            v=self.v,
            omega=self.omega,
            commands=self.commands,
            stale=self.stale,
            trips=TeleopTrips(**self.trips),
        )

    def _take(self, command: TeleopCommand, at: float) -> None:
        if command.stop is not None:
            if command.session == self.session:  # an old driver's stop changes nothing
                self._zero(command.stop)
            return
        if command.session != self.session:
            self.session, self.seq = command.session, -1
            self._emit(TeleopEvent(driver=command.session))
        if command.seq <= self.seq:
            self.stale += 1
            return
        self.seq = command.seq
        self.v, self.omega = command.v, command.omega
        self._last_at = at
        self.live = True
        self.commands += 1

    def _zero(self, reason: str, silence_s: float | None = None) -> None:
        moving = bool(self.v or self.omega)
        if moving:
            self.trips[reason] += 1
            self._emit(
                TeleopEvent(
                    driver=self.session,
                    trip=reason,
                    seq=self.seq,
                    v=self.v,
                    omega=self.omega,
                    silence_s=silence_s,
                )
            )
        self.v = self.omega = 0.0
        self.live = False

    def _emit(self, event: TeleopEvent) -> None:
        if self.on_event is not None:
            self.on_event(event)
