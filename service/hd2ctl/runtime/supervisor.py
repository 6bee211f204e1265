"""The supervisor: the guards that fault a running robot, and the start's refusal
(docs/architecture.md, "States").

Each guard is a function of what it watches that returns the fault's reason, or None when
it has nothing to say; :meth:`Supervisor.check` asks them in order (link lost, robot
watchdog, heavy loss, numeric divergence, deadline-miss storm) once per tick and returns the
first reason, as a :class:`Fault`. The service applies it (the state machine's FAULT, zero
volts, and for a numeric fault fresh weights): the supervisor changes nothing itself but its
window of identifier resets.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from hd2ctl.config import ControlSection
from hd2ctl.link.loss_test import LossCusum
from hd2ctl.link.monitor import LinkMonitor, LinkState
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.runtime.loop import FixedPeriodLoop
from hd2ctl.runtime.safety import StateMachine

__all__ = [
    "Fault",
    "Supervisor",
    "heavy_loss",
    "identifier_diverging",
    "link_lost",
    "miss_storm",
    "robot_watchdog_tripped",
]


@dataclass(frozen=True, slots=True)
class Fault:
    """Why a running robot must stop; ``numeric``: the identifier is to blame (counted as a
    numeric fault, and the identifier gets fresh weights)."""

    reason: str
    numeric: bool = False


# --- the guards: each the reason for a fault, or None ---------------------------------------
def link_lost(monitor: LinkMonitor) -> str | None:
    """No valid telemetry within the monitor's timeout (robot.watchdog, docs/link.md)."""
    if monitor.state is LinkState.LOST:
        return "link LOST: no valid telemetry within the monitor's timeout"
    return None


def robot_watchdog_tripped(status: StatusFlags | None, *, fresh: bool) -> str | None:
    """Fresh telemetry says the robot's watchdog tripped: it flows, but no command reached the
    robot within its watchdog time, so the uplink is lost. The robot stopped itself and would
    drive again on the next command, towards a reference that has moved on."""
    if fresh and status and StatusFlags.WATCHDOG_TRIPPED in status:
        return "robot watchdog tripped: no command reached the robot (uplink lost)"
    return None


def heavy_loss(monitor: LinkMonitor, control: ControlSection) -> str | None:
    """The link monitor's sequential loss test decides for ``control.loss_fault`` in either
    direction (O(1): asked every tick). The watchdogs detect silence, not loss: at 50 %
    independent loss each way a command still reaches the robot every 6 ms on average and
    neither ever fires."""
    if not control.loss_fault:
        return None
    tests: tuple[tuple[str, LossCusum], ...] = (
        ("downlink (telemetry)", monitor.down_loss_test),
        ("uplink (commands)", monitor.up_loss_test),
    )
    for direction, test in tests:
        if test.decided:
            return (
                f"link loss: the {direction} is losing about {control.loss_fault:.0%} or more, "
                f"not {control.loss_tolerated:.0%} (sequential test: {test.statistic:.0f} "
                f"nats, control.loss_evidence = {control.loss_evidence:g})"
            )
    return None


def identifier_diverging(resets: int, control: ControlSection) -> str | None:
    """``control.divergence_resets`` neuron resets within ``control.storm_window``: weights
    that leave their bound over and over, a model the controllers design on that does not
    converge."""
    if resets >= control.divergence_resets:
        return (
            f"numeric fault: identifier diverging ({resets} neuron resets in "
            f"{control.storm_window:g} s)"
        )
    return None


def miss_storm(missed: int, control: ControlSection) -> str | None:
    """``control.storm_misses`` ticks that missed their deadline within the window."""
    if missed >= control.storm_misses:
        return f"deadline-miss storm: {missed} missed in {control.storm_window:g} s"
    return None


class Supervisor:
    """The guards of one service, with the window of identifier resets they watch."""

    def __init__(self, control: ControlSection) -> None:
        self.control = control
        self._resets_seen = 0  # identifier neuron resets counted so far
        self._reset_times: deque[float] = deque(maxlen=10_000)

    def count_resets(self, t: float, total: int) -> int:
        """Take the identifier's running total of neuron resets at service time ``t``; the
        resets within the last ``control.storm_window`` s (O(1) per tick)."""
        new, self._resets_seen = total - self._resets_seen, total
        times = self._reset_times
        if new > 0:
            times.extend([t] * min(new, times.maxlen or new))
        while times and times[0] < t - self.control.storm_window:
            times.popleft()
        return len(times)

    def forget_resets(self) -> None:
        """The identifier got fresh weights: the resets that faulted it count no more."""
        self._reset_times.clear()

    def check(
        self,
        t: float,
        *,
        machine: StateMachine,
        monitor: LinkMonitor,
        status: StatusFlags | None,
        fresh: bool,
        identifier_resets: int,
        loop: FixedPeriodLoop,
    ) -> Fault | None:
        """The first guard's fault for a RUNNING service at service time ``t`` (None: none,
        or not RUNNING); ``fresh``: this tick brought telemetry."""
        ctl = self.control
        resets = self.count_resets(t, identifier_resets)  # counted in every state
        if not machine.armed:
            return None
        if ctl.fault_on_link_lost:
            reason = link_lost(monitor) or robot_watchdog_tripped(status, fresh=fresh)
            if reason is not None:
                return Fault(reason)
        reason = heavy_loss(monitor, ctl)
        if reason is not None:
            return Fault(reason)
        reason = identifier_diverging(resets, ctl)
        if reason is not None:
            return Fault(reason, numeric=True)
        reason = miss_storm(loop.missed_in_last(ctl.storm_window), ctl)
        return None if reason is None else Fault(reason)

    def start_refusal(
        self, machine: StateMachine, monitor: LinkMonitor, *, samples: int
    ) -> str | None:
        """Why a start would be refused now (the 409's reason), or None: the state must be
        IDLE, the link not LOST with a sample received, the loss guard not deciding (it would
        fault at once)."""
        link_ok = monitor.state is not LinkState.LOST and samples > 0
        refusal = machine.start_refusal(link_ok=link_ok)
        if refusal is None:
            loss = heavy_loss(monitor, self.control)
            if loss is not None:
                return f"start refused: {loss}"
        return refusal
