"""What the control loop uses of the robot: the RobotIO of hd2ctl/types.py (read, write),
widened to the rest the loop really calls (docs/architecture.md, "The robot's port").

:class:`~hd2ctl.link.udp.RobotLink` is the real one (UDP, a robot or the emulator);
:class:`~hd2ctl.robot.simulated.SimulatedRobot` runs the robot's firmware model, the link's
impairments and a virtual clock in the same process, so the service's tick, guards and
requests can be run deterministically, without sockets or sleeping. The control service
(runtime/service.py) is given one; it never builds one.
"""

from __future__ import annotations

from typing import Protocol

from hd2ctl.link.monitor import LinkMonitor
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.types import Command, Measurement

__all__ = ["Address", "RobotPort"]

Address = tuple[str, int]


class RobotPort(Protocol):
    """The robot as the control loop sees it, through the link."""

    @property
    def monitor(self) -> LinkMonitor:
        """Link quality, the LOST/DEGRADED/OK state and the sequential loss tests (guards)."""
        ...

    async def start(self) -> None:
        """Open the link (bind, first HELLO)."""
        ...

    async def close(self) -> None: ...

    @property
    def local_address(self) -> Address:
        """This side's address (for the status)."""
        ...

    @property
    def robot_address(self) -> Address | None: ...

    def read_all(self) -> list[Measurement]:
        """Every new telemetry sample since the last call; one tick for the monitor."""
        ...

    def write(self, command: Command) -> None:
        """Send one command; never blocks."""
        ...

    @property
    def next_command_seq(self) -> int:
        """The sequence number the next command gets (the robot reports it back)."""
        ...

    @property
    def latest_arrival(self) -> float | None:
        """When the newest telemetry arrived, on the link's clock, s."""
        ...

    @property
    def status(self) -> StatusFlags | None:
        """The robot's status flags in the newest telemetry."""
        ...

    def estop(self) -> None:
        """Stop the robot at once and latch the e-stop in every later command."""
        ...

    def clear_estop(self) -> None:
        """Ask the robot to release its e-stop latch."""
        ...
