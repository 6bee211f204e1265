"""The control service on a simulated robot, in this process, on a virtual clock
(robot/simulated.py): every tick run by hand, in order, with no socket, thread or sleep."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import Future

from hd2ctl.api.hub import FrameHub
from hd2ctl.config import ServiceConfig
from hd2ctl.messages import (
    Event,
    Frame,
    GainsState,
    LinkStats,
    LoopFigures,
    ReferenceState,
    Request,
    Status,
)
from hd2ctl.robot.firmware import FirmwareConfig
from hd2ctl.robot.impairments import ImpairmentConfig
from hd2ctl.robot.simulated import ROBOT_ADDRESS, SimulatedRobot, SimulationConfig, VirtualClock
from hd2ctl.runtime.factory import link_config
from hd2ctl.runtime.service import ControlService, Outcome


class _Collect:
    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.events: list[Event] = []

    def tick(self, frame: Frame) -> None:
        self.frames.append(frame)

    def event(self, event: Event) -> None:
        self.events.append(event)


class SimulatedService:
    """``hd2ctl serve``'s control service, given a SimulatedRobot instead of a RobotLink."""

    def __init__(
        self,
        config: ServiceConfig | None = None,
        *,
        uplink: ImpairmentConfig | None = None,
        downlink: ImpairmentConfig | None = None,
        seed: int = 0,
        collect: bool = True,
    ) -> None:
        """``collect``: keep every tick's frame in :attr:`frames` (read back from the
        telemetry ring each tick; a benchmark of the tick turns it off, as the live service
        reads no frame in the tick)."""
        self.config = cfg = config or ServiceConfig()
        self.clock = VirtualClock()
        self.robot = SimulatedRobot(
            SimulationConfig(
                link=link_config(cfg, ROBOT_ADDRESS),
                firmware=FirmwareConfig(period_s=cfg.service.period),
                uplink=uplink or ImpairmentConfig(),
                downlink=downlink or ImpairmentConfig(),
                seed=seed,
            ),
            self.clock,
        )
        self.service = ControlService(cfg, self.robot, clock=self.clock)
        self.sink = _Collect()
        if collect:
            self.service.attach(self.sink)
        asyncio.run(self.service.open())

    @property
    def frames(self) -> list[Frame]:
        return self.sink.frames

    @property
    def state(self) -> str:
        return str(self.service.machine.state)

    def now(self) -> float:
        """Service time, s."""
        return self.service.now()

    def tick(self) -> Frame | None:
        """Run the robot's side to the next deadline, then one tick there; its frame (None
        when not collecting)."""
        self.robot.advance_to(self.service.next_tick_at)
        self.service.tick()
        return self.frames[-1] if self.sink.frames else None

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.service.T)):
            self.tick()

    def run_until(self, predicate: Callable[[], bool], timeout_s: float) -> float:
        """Tick until ``predicate()``; the service time it took. AssertionError on timeout."""
        t_start = self.now()
        while not predicate():
            if self.now() - t_start > timeout_s:
                raise AssertionError(f"not within {timeout_s} s (service time)")
            self.tick()
        return self.now() - t_start

    def submit(self, request: Request) -> Future[Outcome]:
        return self.service.submit(request)

    def apply(self, request: Request) -> Outcome:
        """Submit and run the tick that applies it; its result (or its RequestError)."""
        fut = self.submit(request)
        self.tick()
        return fut.result(timeout=0)

    def set_impairments(
        self, *, uplink: ImpairmentConfig | None = None, downlink: ImpairmentConfig | None = None
    ) -> None:
        if uplink is not None:
            self.robot.uplink.configure(uplink)
        if downlink is not None:
            self.robot.downlink.configure(downlink)


class LocalHandle:
    """The API's ControlHandle (api/app.py) on a SimulatedService in this process: what
    api/client.py's ControlClient is for the control process. Its hub reads the service's
    telemetry ring, as the API process's reads the control process's."""

    def __init__(self, sim: SimulatedService) -> None:
        self._sim = sim
        self.config = sim.config
        self.T = sim.service.T
        self.hub = FrameHub(sim.service.frames)

    def submit(self, request: Request) -> Future[Outcome]:
        return self._sim.service.submit(request)

    def status(self) -> Status:
        return self._sim.service.status()

    def link_stats(self) -> LinkStats | None:
        return self._sim.service.link_stats()

    def loop_stats(self) -> LoopFigures:
        return self._sim.service.loop_stats().message()

    def gains(self) -> GainsState:
        return self._sim.service.gains()

    def reference_state(self) -> ReferenceState:
        return self._sim.service.reference_state()

    @property
    def events(self) -> tuple[Event, ...]:
        return self._sim.service.events
