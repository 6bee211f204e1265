"""The control service: one thread that owns the loop, the link, the engine and the state.

Everything that changes control state happens in this thread, at a tick boundary. Other
threads (the HTTP API, the viewer) talk to it in two ways only:

* :meth:`ControlService.submit` queues a validated request and returns a Future that the
  loop completes once the request is applied (or refused); e-stop additionally raises a flag
  that the loop checks first thing in every tick;
* snapshots (:meth:`status`, :meth:`loop_stats`, :meth:`link_stats`, the telemetry hub) are
  immutable values published by the loop, safe to read from anywhere.

One tick (docs/architecture.md): drain requests -> read the newest telemetry -> engine tick
(identify, control) -> write the command -> publish (hub, recorder) -> safety checks.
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
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Protocol

import msgspec
import numpy as np

from hd2ctl.bounds import block_values, from_block
from hd2ctl.config import ServiceConfig
from hd2ctl.control.kinematic import wrap_angle
from hd2ctl.control.registry import gain_blocks
from hd2ctl.link.monitor import LinkCapture, LinkState
from hd2ctl.link.port import RobotPort
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.messages import (
    Estop,
    Event,
    Frame,
    FrameLink,
    FrameLoop,
    GainsState,
    LinkStats,
    ReferenceState,
    Request,
    RequestFailedError,
    RequestInvalidError,
    RequestRefusedError,
    Reset,
    RunAction,
    SetGains,
    SetReference,
    StateChange,
    Status,
)
from hd2ctl.messages import Geometry as GeometryMessage
from hd2ctl.messages import ReferenceLimits as ReferenceLimitsMessage
from hd2ctl.runtime.engine import ControlEngine, TickOutput
from hd2ctl.runtime.factory import ControllerSettings, build_engine, warm_up
from hd2ctl.runtime.loop import FixedPeriodLoop, LoopStats
from hd2ctl.runtime.phase import PhaseLock
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceLimits, ReferenceSetting
from hd2ctl.runtime.safety import State, StateMachine, Transition, TransitionRefusedError
from hd2ctl.types import Command, Geometry, Measurement, Reference

log = logging.getLogger(__name__)


class TickSink(Protocol):
    """Something fed every tick's frame and every event, in the loop thread; must not block."""

    def tick(self, frame: Frame) -> None: ...

    def event(self, event: Event) -> None: ...


#: What applying a request gives back: the part of the state it changed.
Outcome = Status | ReferenceState | GainsState


@dataclass(slots=True)
class _Counters:
    samples: int = 0
    ticks_without_sample: int = 0
    trained: int = 0
    predicted_samples: int = 0  # samples replaced by the prediction (lost)
    faults: int = 0
    identifier_resets: int = 0


def gains_state(settings: ControllerSettings, engine: ControlEngine) -> GainsState:
    """The gains in force (what GET /api/gains returns): every block of the registry."""
    blocks = {name: block_values(value) for name, value in settings.gains.items()}
    return GainsState(engine.active, engine.identifier.delay, blocks)


class ControlService:
    """Starts and stops the control thread; the only way in is :meth:`submit`."""

    def __init__(
        self,
        config: ServiceConfig,
        robot: RobotPort,
        *,
        clock: Callable[[], float] | None = None,
    ) -> None:
        """``robot``: the link to the robot (runtime/factory.py ``build_link``) or a simulated
        one (robot/simulated.py). ``clock``: one clock for everything, s (a simulation's
        virtual clock; the service then runs by :meth:`tick`, without its thread); by default
        time.monotonic for the service's time and time.perf_counter for the deadlines."""
        self.config = config
        self.link = robot
        self._mono = clock or time.monotonic
        self._perf = clock or time.perf_counter
        self._sinks: list[TickSink] = []
        self.T = config.service.period
        self.geometry = Geometry(config.robot.r, config.robot.R)
        ctl = config.control
        g = config.gains
        self.settings = ControllerSettings(
            gains={name: g.block(name).to_gains() for name in gain_blocks()},
            u_limit=ctl.u_limit,
            identifier_delay=g.delay,
            scheme=ctl.scheme,
            start_ramp_s=ctl.start_ramp_s,
            start_floor_v=ctl.start_floor_v,
        )
        self.engine = build_engine(self.geometry, self.T, self.settings, ctl.controller, seed=0)
        r = config.reference
        self.reference = ReferenceGenerator(
            self.T, ReferenceLimits(r.v_max, r.omega_max, r.a_max, r.alpha_max)
        )
        self.machine = StateMachine()
        self.loop = FixedPeriodLoop(self.T, clock=self._perf)
        self.phase = PhaseLock(self.T) if config.service.phase_lock else None
        # the link stamps arrivals with time.monotonic, the loop runs on time.perf_counter
        self._clock_offset = self._perf() - self._mono()
        self.counters = _Counters()
        self._resets_seen = 0  # identifier neuron resets counted so far
        self._reset_times: deque[float] = deque(maxlen=10_000)
        self._requests: queue.SimpleQueue[tuple[Request, concurrent.futures.Future[Outcome]]] = (
            queue.SimpleQueue()
        )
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
        self._gains = gains_state(self.settings, self.engine)
        self._reference_snapshot = self._reference_message()
        # requests applied so far (the loop thread counts; replies and snapshots carry it, so
        # the API process can tell a snapshot built before a change it has seen applied)
        self.applied = 0
        self.local_address: tuple[str, int] | None = None
        # the last 500 events, oldest first: a tuple the loop thread replaces, never mutates
        self.events: tuple[Event, ...] = ()
        self._event_seq = 0
        self._next_snapshot = 0.0
        self._status = self._publish_status()

    # --- life cycle (any thread) ------------------------------------------------------------
    def attach(self, sink: TickSink) -> None:
        """Add a consumer of every frame and event, called in the loop thread (before start):
        it must only queue (the recorder's write_tick does)."""
        self._sinks.append(sink)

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
        self._requests.put((request, fut))
        return fut

    # --- snapshots (any thread) -------------------------------------------------------------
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
        return self._gains

    def reference_state(self) -> ReferenceState:
        return self._reference_snapshot

    def now(self) -> float:
        return self._mono() - self._t0

    @property
    def robot_address(self) -> tuple[str, int] | None:
        return self.link.robot_address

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

    def _after_tick(self) -> None:
        now = self._mono()
        if now >= self._next_snapshot:  # ~10 Hz: link and status snapshots
            self._link_capture = self.link.monitor.capture(now)  # no percentiles
            self._publish_status()
            self._next_snapshot = now + 0.1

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
                _, fut = self._requests.get_nowait()
            except queue.Empty:
                return
            if not fut.done():
                fut.set_exception(exc)

    # --- one tick ---------------------------------------------------------------------------
    def _tick(self) -> None:
        t = self.now()
        if self._estop_flag.is_set():  # e-stop first, before anything else this tick
            self._estop_flag.clear()
            self._apply_estop("e-stop requested", t)
        self._drain_requests(t)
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
        out = self.engine.tick(
            samples,
            reference,
            # the tick's instant on the link's clock (monotonic), as the samples' t_local
            now=self.loop.last_deadline - self._clock_offset,
            armed=running,
            command_seq=self.link.next_command_seq,
        )
        identify_s, control_s = self.engine.timing
        self.loop.split("identify", identify_s, "control", control_s)
        if out.fault is not None:
            self.counters.faults += 1
            self._fault(f"numeric fault: {out.fault}", t)
            self.engine.reset_identifier()
            out = dataclasses.replace(out, command=Command.zero())
        command = out.command if self.machine.armed else Command.zero()
        self.link.write(command)
        self.loop.stage("write")

        self._count(out, samples)
        frame = self._frame(t, out, reference, command)
        for sink in self._sinks:
            sink.tick(frame)
        self.loop.stage("publish")
        self._safety_checks(t, bool(samples))
        self.loop.end_tick()

    def _count(self, out: TickOutput, samples: list[Measurement]) -> None:
        c = self.counters
        c.samples += len(samples)
        c.ticks_without_sample += int(not samples)
        c.trained += out.trained
        c.predicted_samples += out.missing

    def _safety_checks(self, t: float, fresh: bool) -> None:
        ctl = self.config.control
        resets = self._count_identifier_resets(t, ctl.storm_window)
        if self.machine.state is not State.RUNNING:
            return
        link_state = self.link.monitor.state
        if ctl.fault_on_link_lost and link_state is LinkState.LOST:
            self._fault("link LOST: no valid telemetry within the monitor's timeout", t)
            return
        status = self.link.status
        if ctl.fault_on_link_lost and fresh and status and StatusFlags.WATCHDOG_TRIPPED in status:
            # the telemetry flows but no command reached the robot within its watchdog time:
            # the uplink is lost. The robot stopped itself and would drive again on the next
            # command, towards a reference that has moved on.
            self._fault("robot watchdog tripped: no command reached the robot (uplink lost)", t)
            return
        heavy_loss = self._heavy_loss()
        if heavy_loss is not None:
            # the watchdogs detect silence, not loss: at 50 % independent loss each way a
            # command still reaches the robot every 6 ms on average and neither ever fires
            self._fault(heavy_loss, t)
            return
        if resets >= ctl.divergence_resets:
            # neurons whose weights left their bound, over and over: the model the
            # controllers design on is not converging (numeric fault: zero volts, fresh weights)
            self.counters.faults += 1
            self._fault(
                f"numeric fault: identifier diverging ({resets} neuron resets in "
                f"{ctl.storm_window:g} s)",
                t,
            )
            self.engine.reset_identifier()
            self._reset_times.clear()
            return
        missed = self.loop.missed_in_last(ctl.storm_window)
        if missed >= ctl.storm_misses:
            self._fault(f"deadline-miss storm: {missed} missed in {ctl.storm_window:g} s", t)

    def _heavy_loss(self) -> str | None:
        """The fault reason while the link monitor's sequential loss test decides for
        ``control.loss_fault`` in either direction, else None (O(1): run every tick)."""
        ctl = self.config.control
        if not ctl.loss_fault:
            return None
        mon = self.link.monitor
        for direction, test in (
            ("downlink (telemetry)", mon.down_loss_test),
            ("uplink (commands)", mon.up_loss_test),
        ):
            if test.decided:
                return (
                    f"link loss: the {direction} is losing about {ctl.loss_fault:.0%} or more, "
                    f"not {ctl.loss_tolerated:.0%} (sequential test: {test.statistic:.0f} nats, "
                    f"control.loss_evidence = {ctl.loss_evidence:g})"
                )
        return None

    def _count_identifier_resets(self, t: float, window: float) -> int:
        """Neuron resets of the identifier within the last ``window`` s (O(1) per tick)."""
        total = sum(self.engine.identifier.counters.resets)
        new, self._resets_seen = total - self._resets_seen, total
        times = self._reset_times
        if new > 0:
            times.extend([t] * min(new, times.maxlen or new))
        while times and times[0] < t - window:
            times.popleft()
        return len(times)

    def _fault(self, reason: str, t: float) -> None:
        tr = self.machine.fault(t, reason)
        if tr is not None:
            log.warning("FAULT: %s", reason)
            self._state_event(tr)

    def _apply_estop(self, reason: str, t: float) -> None:
        self.link.estop()
        self.link.write(Command.zero())
        tr = self.machine.estop(t, reason)
        if tr is not None:
            log.warning("E-STOP: %s", reason)
            self._state_event(tr)

    # --- requests ---------------------------------------------------------------------------
    def _drain_requests(self, t: float) -> None:
        while True:
            try:
                request, fut = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                result = self._apply(request, t)
            except RequestRefusedError as exc:  # TransitionRefusedError among them
                if not fut.done():
                    fut.set_exception(exc)
            except ValueError as exc:  # GainError among them
                if not fut.done():
                    fut.set_exception(RequestInvalidError(str(exc)))
            except Exception as exc:  # never let a request kill the loop
                log.exception("applying %r failed", request)
                if not fut.done():
                    failed = RequestFailedError(f"{type(exc).__name__}: {exc}")
                    fut.set_exception(failed)
            else:
                self.applied += 1  # before the reply goes out (set_result runs its callbacks)
                if not fut.done():
                    fut.set_result(result)

    def _apply(self, request: Request, t: float) -> Outcome:
        if isinstance(request, Estop):
            self._apply_estop(request.reason, t)
            return self._publish_status()
        if isinstance(request, Reset):
            tr = self.machine.reset(t)  # refused while RUNNING
            self.link.clear_estop()
            if tr is not None:
                self._state_event(tr)
            return self._publish_status()
        if isinstance(request, RunAction):
            return self._run_action(request.action, t)
        if isinstance(request, SetReference):
            self.reference.apply(
                ReferenceSetting(
                    request.mode, request.v, request.omega, request.profile, request.points
                )
            )
            self._reference_snapshot = self._reference_message()
            self._event(Event(t=t, kind="reference", reference=self._reference_snapshot))
            return self._reference_snapshot
        if isinstance(request, SetGains):
            return self._set_gains(request, t)
        raise ValueError(f"unknown request {request!r}")

    def _run_action(self, action: str, t: float) -> Status:
        if action == "start":
            refusal = self._start_refusal()
            if refusal is not None:
                raise TransitionRefusedError(refusal)
            tr = self.machine.start(t, link_ok=True)
            self.reference.restart_at(self.engine.model.model().x)
            for c in self.engine.controllers.values():
                c.reset(None)
            self._state_event(tr)
        elif action == "stop":
            tr2 = self.machine.stop(t)
            if tr2 is not None:
                self._state_event(tr2)
        elif action == "reset_identifier":
            self.engine.reset_identifier()
            self.counters.identifier_resets += 1
            self._event(Event(t=t, kind="identifier_reset"))
        else:
            raise ValueError(f"unknown action {action!r}")
        return self._publish_status()

    def _start_refusal(self) -> str | None:
        """Why a start would be refused now (the 409's reason), or None: the state must be
        IDLE, the link not LOST with a sample received, the loss guard not deciding."""
        link_ok = self.link.monitor.state is not LinkState.LOST and self.counters.samples > 0
        refusal = self.machine.start_refusal(link_ok=link_ok)
        if refusal is None:
            heavy_loss = self._heavy_loss()
            if heavy_loss is not None:  # it would FAULT at once
                return f"start refused: {heavy_loss}"
        return refusal

    def _set_gains(self, g: SetGains, t: float) -> GainsState:
        if g.controller is not None and g.controller not in self.engine.controllers:
            raise ValueError(f"unknown controller {g.controller!r}")
        blocks = gain_blocks()
        unknown = sorted(set(g.blocks) - set(blocks))
        if unknown:
            raise ValueError(f"unknown gains blocks {', '.join(unknown)}")
        # every block validated (GainError: 422) before anything changes
        given = {name: from_block(blocks[name], values) for name, values in g.blocks.items()}
        self.settings = s = self.settings.with_gains(**given)
        for c in self.engine.controllers.values():
            c.set_gains(s.gains)  # each takes the blocks it is built with (the registry's)
        if "ekf" in given:
            self.engine.set_ekf_params(s.ekf)
        if g.delay is not None:
            self.engine.identifier.delay = g.delay
        if g.controller is not None:
            self.engine.select(g.controller)
        self._gains = gains_state(self.settings, self.engine)
        self._event(Event(t=t, kind="gains", gains=self._gains))
        return self._gains

    # --- snapshots and frames ---------------------------------------------------------------
    def _state_event(self, tr: Transition) -> None:
        change = StateChange(str(tr.old), str(tr.new), tr.reason)
        self._event(Event(t=tr.t, kind="state", state=change))

    def _event(self, event: Event) -> None:
        ev = msgspec.structs.replace(event, seq=self._event_seq)
        self._event_seq += 1
        self.events = (*self.events[-499:], ev)
        for sink in self._sinks:
            sink.event(ev)

    def _reference_message(self) -> ReferenceState:
        s = self.reference.setting
        lim = self.reference.limits
        return ReferenceState(
            mode=s.mode,
            v=s.v,
            omega=s.omega,
            profile=s.profile,
            points=s.points,
            limits=ReferenceLimitsMessage(lim.v_max, lim.omega_max, lim.a_max, lim.alpha_max),
        )

    def _publish_status(self) -> Status:
        st = Status(
            state=str(self.machine.state),
            reason=self.machine.reason,
            controller=self.engine.active,
            scheme=self.engine.scheme.value,
            link_state=str(self.link.monitor.state),
            link_address=_fmt(self.local_address),
            robot_address=_fmt(self.robot_address),
            period_s=self.T,
            uptime_s=self.now(),
            clock_origin_s=self._t0,  # service time 0 on the monotonic clock
            ticks=self.loop.ticks,
            samples=self.counters.samples,
            predicted_samples=self.counters.predicted_samples,
            ticks_without_sample=self.counters.ticks_without_sample,
            trained=self.counters.trained,
            faults=self.counters.faults,
            identifier_resets=tuple(self.engine.identifier.counters.resets),
            robot_status=tuple(f.name for f in _flags(self.link.status)),
            phase_lead_s=None if self.phase is None else self.phase.lead,
            geometry=GeometryMessage(self.geometry.r, self.geometry.R),
            start_refusal=self._start_refusal(),
        )
        self._status = st
        return st

    def _frame(self, t: float, out: TickOutput, ref: Reference, command: Command) -> Frame:
        x = out.x_used
        # the tracking error the controller acts on: the reference and the state estimate of
        # the same instant (t_used: the sample's, or the command's action instant) in the
        # timed schemes, the reference of now against x_used otherwise
        r = out.ref_used or ref
        e_track = (r.x_r - x[0], r.y_r - x[1], wrap_angle(r.theta_r - x[2]))
        now = self.loop.last_deadline - self._clock_offset
        t_used = out.t_used - now
        ctrl = self.engine.controllers[self.engine.active]
        capture = self._link_capture  # the newest 10 Hz capture's scalars
        link = _NO_LINK if capture is None else capture.scalars
        return Frame(
            k=self.loop.ticks,
            t=round(t, 6),
            state=str(self.machine.state),
            controller=out.controller,
            x=None if out.sample is None else wire_vector(out.sample),
            x_used=wire_vector(x),
            xhat=wire_vector(out.xhat_sample),
            e_ident=wire_vector(out.ident_error),
            ref=wire_vector((ref.x_r, ref.y_r, ref.theta_r, ref.v_r, ref.omega_r)),
            e_track=wire_vector(e_track),
            ref_used=wire_vector((r.x_r, r.y_r, r.theta_r, r.v_r, r.omega_r)),
            t_used=round(t_used, 6),  # NaN when the scheme does not place it: null
            chi2_ref=wire_vector(getattr(ctrl, "chi2_ref", (np.nan, np.nan))),
            u=wire_vector(command.u),
            saturated=command.saturated,
            lost=out.sample is None,
            horizon=out.horizon,
            delay_ticks=out.delay_ticks,
            action_lag_s=None if out.action_lag_s is None else round(out.action_lag_s, 6),
            link=FrameLink(
                state=str(self.link.monitor.state),
                rtt_s=link.get("rtt_last_s"),
                loss_down=link.get("down_loss_window"),
                loss_up=link.get("up_loss_window"),
                jitter_s=link.get("jitter_s"),
                age_s=link.get("age_last_s"),
            ),
            loop=FrameLoop(round(self.loop.last_lateness, 7), self.loop.missed),
        )


_NO_LINK: Mapping[str, Any] = MappingProxyType({})


def wire_vector(values: Any) -> tuple[float, ...]:
    """A vector for a frame: floats rounded to 9 decimals (a non-finite one stays so, and is
    null on the wire: the NaN rule, messages/wire.py)."""
    return tuple([round(v, 9) for v in np.asarray(values, dtype=np.float64).tolist()])


def _fmt(addr: tuple[str, int] | None) -> str | None:
    return None if addr is None else f"{addr[0]}:{addr[1]}"


def _flags(status: Any) -> list[Any]:
    if status is None:
        return []
    return [f for f in type(status) if f in status and f.name]
