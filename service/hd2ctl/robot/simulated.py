"""The robot and the link in this process, on a virtual clock: the control service's tick,
guards and requests run deterministically, with no sockets and no sleeping
(tests/unit/test_service_simulated.py).

:class:`SimulatedRobot` is a :class:`~hd2ctl.link.port.RobotPort`: the laptop side is the real
:class:`~hd2ctl.link.udp.RobotLink` (codec, sessions, HELLO, the link monitor and its guards),
attached to an in-memory transport instead of a UDP socket. Its datagrams cross the same
:class:`~hd2ctl.robot.impairments.ImpairedChannel` models as the emulator's (delay, loss,
bursts, blackouts) to the same :class:`~hd2ctl.robot.firmware.Firmware` model (watchdog,
e-stop latch, PWM, sensors, the plant), and back. Nothing reads a real clock: the robot's
clock is the :class:`VirtualClock`'s, and :meth:`SimulatedRobot.advance_to` runs the robot's
side up to an instant, event by event in time order, each datagram received at its own
arrival time.

The emulator (robot/emulator.py) is the same robot behind a real socket and the real clock,
in its own process; experiments/closed_loop.py uses the same Firmware model, tick-synchronous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hd2ctl.link.monitor import LinkMonitor
from hd2ctl.link.port import Address, RobotPort
from hd2ctl.link.protocol import PacketType, StatusFlags
from hd2ctl.link.udp import LinkConfig, RobotLink
from hd2ctl.robot.firmware import Firmware, FirmwareConfig
from hd2ctl.robot.impairments import ImpairedChannel, ImpairmentConfig
from hd2ctl.robot.plant import PlantParams
from hd2ctl.types import Command, Measurement

__all__ = ["ROBOT_ADDRESS", "SimulatedRobot", "SimulationConfig", "VirtualClock"]

ROBOT_ADDRESS: Address = ("192.0.2.1", 47000)  # documentation range: no real host
LAPTOP_ADDRESS: Address = ("192.0.2.2", 47001)


class VirtualClock:
    """Seconds that pass only when told to (:meth:`advance_to`)."""

    def __init__(self, start: float = 1000.0) -> None:
        self._t = float(start)

    def __call__(self) -> float:
        return self._t

    def advance_to(self, t: float) -> None:
        if t < self._t:
            raise ValueError(f"the clock does not go back: {t} < {self._t}")
        self._t = t


@dataclass(frozen=True, slots=True)
class SimulationConfig:
    """The far side of the simulated link: the firmware (period, watchdog, sensors), the
    plant's parameters, each direction's impairments (uplink = commands, downlink =
    telemetry; times on the virtual clock), the seed of every random stream; and the laptop
    side's link settings (a RobotLink's, as runtime/factory.py makes them)."""

    link: LinkConfig = field(default_factory=lambda: LinkConfig(robot=ROBOT_ADDRESS))
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    params: PlantParams | None = None
    uplink: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    downlink: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    seed: int = 0


class _MemoryTransport:
    """The link's datagram transport: what it sends goes into the uplink channel."""

    def __init__(self, robot: SimulatedRobot) -> None:
        self._robot = robot
        self._closing = False

    def sendto(self, data: bytes | bytearray, addr: Address) -> None:
        if not self._closing:
            self._robot.uplink.submit(bytes(data), self._robot.clock())

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        self._closing = True

    def get_extra_info(self, name: str, default: object = None) -> object:
        return LAPTOP_ADDRESS if name == "sockname" else default


class SimulatedRobot:
    """A RobotPort on a virtual clock; see the module docstring."""

    def __init__(self, config: SimulationConfig, clock: VirtualClock) -> None:
        self.config = config
        self.clock = clock
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self.firmware = Firmware(
            config.firmware,
            params=config.params,
            key=config.link.key,
            rng=np.random.default_rng(seeds[0]),
        )
        self.uplink: ImpairedChannel[bytes] = ImpairedChannel(
            config.uplink, rng=np.random.default_rng(seeds[1])
        )
        self.downlink: ImpairedChannel[bytes] = ImpairedChannel(
            config.downlink, rng=np.random.default_rng(seeds[2])
        )
        self.link = RobotLink(config.link, clock=clock)
        self._transport = _MemoryTransport(self)
        self._t0 = clock()  # robot time 0 (its boot)
        self._next_hello = math.inf
        self._has_peer = False

    # --- the robot's side, on the virtual clock -------------------------------------------
    def robot_us(self, t: float) -> int:
        """The robot's clock at virtual time ``t``, µs since its boot."""
        return round((t - self._t0) * 1e6)

    def _sample_at(self) -> float:
        return self._t0 + self.firmware.next_sample_us * 1e-6

    def advance_to(self, t: float) -> None:
        """Run the robot and the link's datagrams up to ``t``: commands reach the firmware,
        samples are taken and sent, telemetry reaches the link, each at its own instant."""
        while True:
            due = [self._sample_at(), self._next_hello]
            for channel in (self.uplink, self.downlink):
                when = channel.next_due()
                if when is not None:
                    due.append(when)
            when = min(due)
            if when > t:
                break
            self.clock.advance_to(max(when, self.clock()))
            self._step(self.clock())
        self.clock.advance_to(t)

    def _step(self, now: float) -> None:
        fw = self.firmware
        for data in self.uplink.due(now):
            rx = fw.receive(data, self.robot_us(now), from_peer=self._has_peer)
            if rx.accepted and rx.kind is PacketType.HELLO:
                self._has_peer = True
            if rx.reply is not None:
                self.downlink.submit(rx.reply, now)
        if now >= self._sample_at():
            datagram = fw.sample(self.robot_us(self._sample_at()))
            if datagram is not None and self._has_peer:
                self.downlink.submit(datagram, now)
        for data in self.downlink.due(now):
            self.link.receive(data, ROBOT_ADDRESS)
        if now >= self._next_hello:
            if self.link.hello_due():
                self.link.send_hello()
            self._next_hello = now + self.config.link.hello_interval_s

    # --- RobotPort ---------------------------------------------------------------------------
    @property
    def monitor(self) -> LinkMonitor:
        return self.link.monitor

    async def start(self) -> None:
        self.open()

    def open(self) -> None:
        """Attach the link to the simulated robot (its first HELLO goes out now)."""
        self.link.attach(self._transport, ROBOT_ADDRESS)
        self._next_hello = self.clock() + self.config.link.hello_interval_s

    async def close(self) -> None:
        self._transport.close()

    @property
    def local_address(self) -> Address:
        return self.link.local_address

    @property
    def robot_address(self) -> Address | None:
        return self.link.robot_address

    def read_all(self) -> list[Measurement]:
        return self.link.read_all()

    def write(self, command: Command) -> None:
        self.link.write(command)

    @property
    def next_command_seq(self) -> int:
        return self.link.next_command_seq

    @property
    def latest_arrival(self) -> float | None:
        return self.link.latest_arrival

    @property
    def status(self) -> StatusFlags | None:
        return self.link.status

    def estop(self) -> None:
        self.link.estop()

    def clear_estop(self) -> None:
        self.link.clear_estop()


def _is_port(robot: SimulatedRobot) -> RobotPort:
    return robot  # mypy checks that a SimulatedRobot is a RobotPort
