"""The control service: one thread that owns the loop, the link, the engine and the state.

Everything that changes control state happens in this thread, at a tick boundary. Other
threads (the worker's request receiver, its snapshot thread) talk to it in two ways only:

* :meth:`ControlService.submit` queues a validated request and returns a Future that the
  loop completes once the request is applied (or refused); e-stop additionally raises a flag
  that the loop checks first thing in every tick;
* snapshots (:meth:`status`, :meth:`loop_stats`, :meth:`link_stats`, :meth:`gains`,
  :meth:`reference_state`, :attr:`events`) are immutable values published by the loop,
  safe to read from anywhere.

One tick (docs/architecture.md): drain requests -> read the newest telemetry -> engine tick
(identify, control) -> write the command -> publish the frame (a record in the telemetry
ring, messages/ring.py) -> the guards.
Its jobs are the service's parts: the requests (runtime/requests.py), the supervisor's guards
(runtime/supervisor.py), the frame and status builders (runtime/frames.py).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import gc
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Protocol

import msgspec
import numpy as np

from hd2ctl.config import ServiceConfig
from hd2ctl.control.registry import gain_blocks
from hd2ctl.link.monitor import LinkCapture
from hd2ctl.link.port import RobotPort
from hd2ctl.messages import (
    Estop,
    Event,
    Frame,
    GainsState,
    LinkStats,
    ReferenceState,
    Request,
    Status,
)
from hd2ctl.messages.ring import FrameRing
from hd2ctl.runtime.counters import Counters
from hd2ctl.runtime.engine import TickOutput
from hd2ctl.runtime.factory import ControllerSettings, build_engine, warm_up
from hd2ctl.runtime.frames import build_status, write_frame
from hd2ctl.runtime.loop import FixedPeriodLoop, LoopStats
from hd2ctl.runtime.phase import PhaseLock
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceLimits
from hd2ctl.runtime.requests import Outcome, RequestHandler, RequestQueue, state_event
from hd2ctl.runtime.safety import State, StateMachine
from hd2ctl.runtime.supervisor import Fault, Supervisor
from hd2ctl.runtime.teleop import TeleopCommand
from hd2ctl.types import Command, Geometry, Measurement

__all__ = ["ControlService", "EventSink", "Outcome", "TickSink"]

log = logging.getLogger(__name__)

EVENTS_KEPT = 500


class EventSink(Protocol):
    """Something fed every event, in the loop thread; must not block (the worker's
    recording feed, which reads the frames from the telemetry ring at its own pace)."""

    def event(self, event: Event) -> None: ...


class TickSink(EventSink, Protocol):
    """Something fed every tick's frame too, in the loop thread; must not block. The live
    service attaches none (its readers read the telemetry ring at their own pace): a frame
    sink costs the tick a frame read back from the ring (a simulation's collector,
    tests/sim.py)."""

    def tick(self, frame: Frame) -> None: ...


class ControlService:
    """Starts and stops the control thread; the only way in is :meth:`submit`."""

    def __init__(
        self,
        config: ServiceConfig,
        robot: RobotPort,
        *,
        clock: Callable[[], float] | None = None,
        frames: FrameRing | None = None,
    ) -> None:
        """``robot``: the link to the robot (runtime/factory.py ``build_link``) or a simulated
        one (robot/simulated.py). ``clock``: one clock for everything, s (a simulation's
        virtual clock; the service then runs by :meth:`tick`, without its thread); by default
        time.monotonic for the service's time and time.perf_counter for the deadlines.
        ``frames``: the telemetry ring every tick writes its frame into (the worker's, in
        shared memory; by default one in this process's memory)."""
        self.config = config
        self.link = robot
        self.frames = frames if frames is not None else FrameRing.local()
        self._mono = clock or time.monotonic
        self._perf = clock or time.perf_counter
        self._sinks: list[TickSink] = []
        self._event_sinks: list[EventSink] = []
        self.T = config.service.period
        self.geometry = Geometry(config.robot.r, config.robot.R)
        ctl = config.control
        g = config.gains
        settings = ControllerSettings(
            gains={name: g.block(name).to_gains() for name in gain_blocks()},
            u_limit=ctl.u_limit,
            identifier_delay=g.delay,
            scheme=ctl.scheme,
            start_ramp_s=ctl.start_ramp_s,
            start_floor_v=ctl.start_floor_v,
        )
        self.engine = build_engine(self.geometry, self.T, settings, ctl.controller, seed=0)
        r = config.reference
        self.reference = ReferenceGenerator(
            self.T, ReferenceLimits(r.v_max, r.omega_max, r.a_max, r.alpha_max), r.teleop_timeout
        )
        self.machine = StateMachine()
        self.loop = FixedPeriodLoop(self.T, clock=self._perf)
        self.phase = PhaseLock(self.T) if config.service.phase_lock else None
        # the link stamps arrivals with time.monotonic, the loop runs on time.perf_counter
        self._clock_offset = self._perf() - self._mono()
        self.counters = Counters()
        self.supervisor = Supervisor(ctl)
        self._queue: RequestQueue = queue.SimpleQueue()
        self._estop_flag = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = self._mono()
        # the Unix time of service time 0, ns: recordings stamp ticks and events with it
        self.t0_unix_ns = time.time_ns() - round((self._mono() - self._t0) * 1e9)
        self._error: BaseException | None = None
        # snapshots, replaced (never mutated) by the loop thread
        self._link_capture: LinkCapture | None = None
        self._link_stats: tuple[LinkCapture | None, LinkStats | None] = (None, None)
        self.local_address: tuple[str, int] | None = None
        # the last 500 events, oldest first: a tuple the loop thread replaces, never mutates
        self.events: tuple[Event, ...] = ()
        self._event_seq = 0
        self._next_snapshot = 0.0
        self.requests = RequestHandler(
            settings=settings,
            engine=self.engine,
            reference=self.reference,
            machine=self.machine,
            link=self.link,
            counters=self.counters,
            emit=self._event,
            status=self._publish_status,
            start_refusal=self.start_refusal,
        )
        self._status = self._publish_status()
        self.reference.teleop.on_event = lambda ev: self._event(
            Event(t=self.now(), kind="teleop", teleop=ev)
        )

    # --- life cycle (any thread) ------------------------------------------------------------
    def attach(self, sink: TickSink) -> None:
        """Add a consumer of every frame and event, called in the loop thread (before start):
        it must only queue."""
        self._sinks.append(sink)
        self._event_sinks.append(sink)

    def attach_events(self, sink: EventSink) -> None:
        """Add a consumer of every event only, called in the loop thread (before start)."""
        self._event_sinks.append(sink)

    def start(self, timeout: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._thread_main, name="hd2ctl-control")
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the control thread did not start")
        if self._error is not None:
            raise RuntimeError(f"the control thread failed: {self._error}") from self._error

    def stop(self, timeout: float = 5.0) -> None:
        """Command zero volts, stop the loop, close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def submit(self, request: Request) -> concurrent.futures.Future[Outcome]:
        """Queue ``request`` for the loop. The future gives the part of the state it changed,
        or raises a RequestError: RequestRefusedError (the state does not allow it: 409),
        RequestInvalidError (a value out of bounds: 422) or RequestFailedError (a bug: 500)."""
        fut: concurrent.futures.Future[Outcome] = concurrent.futures.Future()
        if isinstance(request, Estop):
            self._estop_flag.set()
        self._queue.put((request, fut))
        return fut

    def teleop(self, command: TeleopCommand) -> None:
        """A driver's command (any thread): taken by the loop at its next tick, through the
        dead-man (runtime/teleop.py)."""
        self.reference.teleop.offer(command)

    # --- snapshots (any thread) -------------------------------------------------------------
    @property
    def settings(self) -> ControllerSettings:
        """The settings in force (the gains change with PUT /api/gains)."""
        return self.requests.settings

    @property
    def applied(self) -> int:
        """Requests applied so far (replies and snapshots carry it, so the API process can
        tell a snapshot built before a change it has seen applied)."""
        return self.requests.applied

    def status(self) -> Status:
        return self._status

    def loop_stats(self) -> LoopStats:
        return self.loop.stats()

    def link_stats(self) -> LinkStats | None:
        """The newest link capture, its percentiles computed here, in the caller's thread
        (the worker's snapshot thread), not in the control thread; None before the first."""
        capture = self._link_capture
        done_for, stats = self._link_stats
        if capture is not None and capture is not done_for:
            stats = LinkStats(**capture.snapshot().as_dict())
            self._link_stats = (capture, stats)
        return stats

    def gains(self) -> GainsState:
        return self.requests.gains

    def reference_state(self) -> ReferenceState:
        return self.requests.reference

    def now(self) -> float:
        """Service time, s."""
        return self._mono() - self._t0

    @property
    def robot_address(self) -> tuple[str, int] | None:
        return self.link.robot_address

    def start_refusal(self) -> str | None:
        """Why a start would be refused now (the 409's reason), or None."""
        return self.supervisor.start_refusal(
            self.machine, self.link.monitor, samples=self.counters.samples
        )

    # --- the control thread -----------------------------------------------------------------
    def _thread_main(self) -> None:
        prio = self.config.service.realtime_priority
        if prio > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                log.info("control thread runs SCHED_FIFO at priority %d", prio)
            except (PermissionError, AttributeError, OSError) as exc:
                log.warning(
                    "could not set SCHED_FIFO priority %d for the control thread (%s): it runs "
                    "with normal scheduling (grant CAP_SYS_NICE or an rtprio limit, see "
                    "docs/deploy.md; service.realtime_priority = 0 turns the attempt off)",
                    prio,
                    exc,
                )
        try:
            asyncio.run(self._run())
        except BaseException as exc:  # the thread must never die silently
            self._error = exc
            log.exception("control thread failed")
            self._ready.set()

    async def open(self) -> None:
        """Compile the kernels (warm_up) and open the link: before the first tick."""
        warm_up(self.geometry, self.T, self.settings)
        await self.link.start()
        self.local_address = self.link.local_address
        robot = self.robot_address or ("?", 0)
        log.info(
            "link bound to %s:%d, robot at %s:%d, period %.1f ms",
            *self.local_address,
            *robot,
            self.T * 1e3,
        )
        self._publish_status()

    def tick(self) -> None:
        """One tick now, without waiting for its deadline: the caller's clock (the one given
        to the constructor) is at :attr:`next_tick_at` (a simulation drives the service this
        way, tests/sim.py); the thread's loop does the same after waiting."""
        self.loop.advance()
        self._tick()
        self._after_tick()

    @property
    def next_tick_at(self) -> float:
        """When the next tick is due, on the constructor's clock (the deadlines move with
        the phase lock)."""
        return self.loop.next_deadline

    async def _run(self) -> None:
        await self.open()
        # Everything alive now (modules, numba dispatchers, numpy, the engine) lives as long
        # as the process: frozen out of the collector's reach, a full collection no longer
        # walks it. Unfrozen, a gen-2 collection took 60-100 ms on the 2-core VM, in whichever
        # thread of the process triggered it, and the tick waited: late by about the link's
        # LOST timeout (docs/reliability.md).
        gc.collect()
        gc.freeze()
        self._ready.set()
        self.loop.start()
        try:
            while not self._stop.is_set():
                await self.loop.wait()
                self._tick()
                self._after_tick()
        finally:
            await self._shutdown()

    async def _shutdown(self) -> None:
        if self.machine.state is State.RUNNING:
            self.machine.stop(self.now())
        for _ in range(5):  # zero volts, a few times in case one is lost
            self.link.write(Command.zero())
            await asyncio.sleep(self.T)
        log.info("commanded zero volts; closing the link")
        self._fail_pending(RuntimeError("the service is stopping"))
        await self.link.close()
        self._publish_status()

    def _fail_pending(self, exc: BaseException) -> None:
        while True:
            try:
                _, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            if not fut.done():
                fut.set_exception(exc)

    # --- one tick ---------------------------------------------------------------------------
    def _tick(self) -> None:
        t = self.now()
        if self._estop_flag.is_set():  # e-stop first, before anything else this tick
            self._estop_flag.clear()
            self.requests.estop("e-stop requested", t)
        self.requests.drain(self._queue, t)
        samples = self.link.read_all()
        arrival = self.link.latest_arrival
        if samples and self.phase is not None and arrival is not None:
            self.loop.shift(
                self.phase.update(self.loop.last_deadline, arrival + self._clock_offset)
            )
        self.loop.stage("read")

        running = self.machine.state is State.RUNNING
        reference = (
            self.reference.next(self.loop.last_skipped) if running else self.reference.hold()
        )
        # the tick's instant on the link's clock (monotonic), as the samples' t_local
        now = self.loop.last_deadline - self._clock_offset
        out = self.engine.tick(
            samples, reference, now=now, armed=running, command_seq=self.link.next_command_seq
        )
        identify_s, control_s = self.engine.timing
        self.loop.split("identify", identify_s, "control", control_s)
        if out.fault is not None:
            self._fault(Fault(f"numeric fault: {out.fault}", numeric=True), t)
            out = dataclasses.replace(out, command=Command.zero())
        command = out.command if self.machine.armed else Command.zero()
        self.link.write(command)
        self.loop.stage("write")

        self._count(out, samples)
        index = write_frame(
            self.frames,
            k=self.loop.ticks,
            t=t,
            state=str(self.machine.state),
            out=out,
            reference=reference,
            command=command,
            now=now,
            chi2_ref=getattr(self.engine.controllers[self.engine.active], "chi2_ref", _NO_CHI2),
            link_state=str(self.link.monitor.state),
            capture=self._link_capture,  # the newest 10 Hz capture's scalars
            lateness_s=self.loop.last_lateness,
            missed=self.loop.missed,
        )
        if self._sinks:
            frame = self.frames.read_frame(index)
            assert frame is not None  # this thread wrote it a moment ago
            for sink in self._sinks:
                sink.tick(frame)
        self.loop.stage("publish")
        fault = self.supervisor.check(
            t,
            machine=self.machine,
            monitor=self.link.monitor,
            status=self.link.status,
            fresh=bool(samples),
            identifier_resets=sum(self.engine.identifier.counters.resets),
            loop=self.loop,
        )
        if fault is not None:
            self._fault(fault, t)
        self.loop.end_tick()

    def _after_tick(self) -> None:
        now = self._mono()
        if now >= self._next_snapshot:  # ~10 Hz: link and status snapshots
            self._link_capture = self.link.monitor.capture(now)  # no percentiles
            self._publish_status()
            self._next_snapshot = now + 0.1

    def _count(self, out: TickOutput, samples: list[Measurement]) -> None:
        c = self.counters
        c.samples += len(samples)
        c.ticks_without_sample += int(not samples)
        c.trained += out.trained
        c.predicted_samples += out.missing

    def _fault(self, fault: Fault, t: float) -> None:
        """FAULT (a RUNNING robot stops: zero volts from this tick's commands on); a numeric
        fault also counts and gives the identifier fresh weights."""
        if fault.numeric:
            self.counters.faults += 1
            self.engine.reset_identifier()
            self.supervisor.forget_resets()
        tr = self.machine.fault(t, fault.reason)
        if tr is not None:
            log.warning("FAULT: %s", fault.reason)
            self._event(state_event(tr))

    # --- events and the status ---------------------------------------------------------------
    def _event(self, event: Event) -> None:
        ev = msgspec.structs.replace(event, seq=self._event_seq)
        self._event_seq += 1
        self.events = (*self.events[-(EVENTS_KEPT - 1) :], ev)
        for sink in self._event_sinks:
            sink.event(ev)

    def _publish_status(self) -> Status:
        self._status = build_status(
            state=str(self.machine.state),
            reason=self.machine.reason,
            controller=self.engine.active,
            scheme=self.engine.scheme.value,
            link_state=str(self.link.monitor.state),
            link_address=self.local_address,
            robot_address=self.robot_address,
            period_s=self.T,
            uptime_s=self.now(),
            clock_origin_s=self._t0,  # service time 0 on the monotonic clock
            ticks=self.loop.ticks,
            counters=self.counters,
            identifier_resets=self.engine.identifier.counters.resets,
            robot_status=self.link.status,
            phase_lead_s=None if self.phase is None else self.phase.lead,
            geometry=(self.geometry.r, self.geometry.R),
            start_refusal=self.start_refusal(),
            teleop=self.reference.teleop.snapshot(),
            path=self.reference.path_progress(),
        )
        return self._status


_NO_CHI2 = (np.nan, np.nan)
