"""Applying the API's requests, at a tick boundary, in the loop thread
(docs/architecture.md, "One owner per piece of state").

:class:`RequestHandler` owns what requests change (the gains in force, with the reference
and the state machine it is handed) and answers each request with the part of the state it
changed, or a :class:`~hd2ctl.messages.RequestError`: refused (the state does not allow it,
HTTP 409), invalid (a value out of bounds, 422) or failed (anything else: a bug, logged; 500).
Nothing a request does can stop the loop.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
from collections.abc import Callable

from hd2ctl.bounds import block_values, from_block
from hd2ctl.control.path import PathSpec
from hd2ctl.control.registry import gain_blocks
from hd2ctl.link.port import RobotPort
from hd2ctl.messages import (
    Estop,
    Event,
    GainsState,
    PathSetting,
    RecordingNote,
    ReferenceLimits,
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
from hd2ctl.messages.wire import to_builtins
from hd2ctl.runtime.counters import Counters
from hd2ctl.runtime.engine import ControlEngine
from hd2ctl.runtime.factory import ControllerSettings
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceSetting
from hd2ctl.runtime.safety import StateMachine, Transition, TransitionRefusedError
from hd2ctl.types import Command

__all__ = ["Outcome", "RequestHandler", "RequestQueue", "state_event"]

log = logging.getLogger("hd2ctl.runtime.service")

#: What applying a request gives back: the part of the state it changed.
Outcome = Status | ReferenceState | GainsState
#: The loop's queue of requests, each with the future its answer goes to.
RequestQueue = queue.SimpleQueue[tuple[Request, concurrent.futures.Future[Outcome]]]


def state_event(tr: Transition) -> Event:
    """The event of a transition of the state machine."""
    return Event(t=tr.t, kind="state", state=StateChange(str(tr.old), str(tr.new), tr.reason))


class RequestHandler:
    """Applies requests to the loop's state. ``emit`` publishes an event; ``status``
    publishes (and gives) the status after a change; ``start_refusal`` says why a start
    would be refused now (the supervisor's)."""

    def __init__(
        self,
        *,
        settings: ControllerSettings,
        engine: ControlEngine,
        reference: ReferenceGenerator,
        machine: StateMachine,
        link: RobotPort,
        counters: Counters,
        emit: Callable[[Event], None],
        status: Callable[[], Status],
        start_refusal: Callable[[], str | None],
    ) -> None:
        self.settings = settings
        self._engine = engine
        self._reference = reference
        self._machine = machine
        self._link = link
        self._counters = counters
        self._emit = emit
        self._status = status
        self._start_refusal = start_refusal
        self.applied = 0  # requests applied so far (replies and snapshots carry the count)
        self.gains = self._gains_state()
        self.reference = self._reference_state()

    # --- the queue ----------------------------------------------------------------------------
    def drain(
        self,
        requests: queue.SimpleQueue[tuple[Request, concurrent.futures.Future[Outcome]]],
        t: float,
    ) -> None:
        """Apply every queued request at service time ``t``, in order, answering each."""
        while True:
            try:
                request, fut = requests.get_nowait()
            except queue.Empty:
                return
            try:
                result = self.apply(request, t)
            except RequestRefusedError as exc:  # TransitionRefusedError among them
                if not fut.done():
                    fut.set_exception(exc)
            except ValueError as exc:  # GainError among them
                if not fut.done():
                    fut.set_exception(RequestInvalidError(str(exc)))
            except Exception as exc:  # never let a request kill the loop
                log.exception("applying %r failed", request)
                if not fut.done():
                    fut.set_exception(RequestFailedError(f"{type(exc).__name__}: {exc}"))
            else:
                self.applied += 1  # before the reply goes out (set_result runs its callbacks)
                if not fut.done():
                    fut.set_result(result)

    def apply(self, request: Request, t: float) -> Outcome:
        """One request at service time ``t``; raises for one refused or invalid."""
        if isinstance(request, Estop):
            self.estop(request.reason, t)
            return self._status()
        if isinstance(request, Reset):
            tr = self._machine.reset(t)  # refused while RUNNING
            self._link.clear_estop()
            if tr is not None:
                self._emit(state_event(tr))
            return self._status()
        if isinstance(request, RunAction):
            return self._run_action(request.action, t)
        if isinstance(request, SetReference):
            return self._set_reference(request, t)
        if isinstance(request, SetGains):
            return self._set_gains(request, t)
        if isinstance(request, RecordingNote):  # the recorder's news, as an event
            self._emit(Event(t=t, kind="recording", recording=request.notice))
            return self._status()
        raise ValueError(f"unknown request {request!r}")

    # --- each request -------------------------------------------------------------------------
    def estop(self, reason: str, t: float) -> None:
        """E-stop: the robot's latch at once (one ESTOP command now, every later one too),
        zero volts, STOPPED_BY_ESTOP from any state."""
        self._link.estop()
        self._link.write(Command.zero())
        tr = self._machine.estop(t, reason)
        if tr is not None:
            log.warning("E-STOP: %s", reason)
            self._emit(state_event(tr))

    def _run_action(self, action: str, t: float) -> Status:
        engine = self._engine
        if action == "start":
            refusal = self._start_refusal()
            if refusal is not None:
                raise TransitionRefusedError(refusal)
            tr = self._machine.start(t, link_ok=True)
            self._reference.restart_at(engine.model.model().x)
            for c in engine.controllers.values():
                c.reset(None)
            self._emit(state_event(tr))
        elif action == "stop":
            stopped = self._machine.stop(t)
            if stopped is not None:
                self._emit(state_event(stopped))
        elif action == "reset_identifier":
            engine.reset_identifier()
            self._counters.identifier_resets += 1
            self._emit(Event(t=t, kind="identifier_reset"))
        else:
            raise ValueError(f"unknown action {action!r}")
        return self._status()

    def _set_reference(self, r: SetReference, t: float) -> ReferenceState:
        path = None if r.path is None else PathSpec.from_json(to_builtins(r.path))
        self._reference.apply(ReferenceSetting(r.mode, r.v, r.omega, r.profile, r.points, path))
        self.reference = self._reference_state()
        self._emit(Event(t=t, kind="reference", reference=self.reference))
        return self.reference

    def _set_gains(self, g: SetGains, t: float) -> GainsState:
        engine = self._engine
        if g.controller is not None and g.controller not in engine.controllers:
            raise ValueError(f"unknown controller {g.controller!r}")
        blocks = gain_blocks()
        unknown = sorted(set(g.blocks) - set(blocks))
        if unknown:
            raise ValueError(f"unknown gains blocks {', '.join(unknown)}")
        # every block validated (GainError: 422) before anything changes
        given = {name: from_block(blocks[name], values) for name, values in g.blocks.items()}
        self.settings = s = self.settings.with_gains(**given)
        for c in engine.controllers.values():
            c.set_gains(s.gains)  # each takes the blocks it is built with (the registry's)
        if "ekf" in given:
            engine.set_ekf_params(s.ekf)
        if g.delay is not None:
            engine.identifier.delay = g.delay
        if g.controller is not None:
            engine.select(g.controller)
        self.gains = self._gains_state()
        self._emit(Event(t=t, kind="gains", gains=self.gains))
        return self.gains

    # --- the parts they change, as messages ---------------------------------------------------
    def _gains_state(self) -> GainsState:
        """The gains in force (GET /api/gains): every block of the registry."""
        blocks = {name: block_values(value) for name, value in self.settings.gains.items()}
        return GainsState(self._engine.active, self._engine.identifier.delay, blocks)

    def _reference_state(self) -> ReferenceState:
        s = self._reference.setting
        lim = self._reference.limits
        return ReferenceState(
            mode=s.mode,
            v=s.v,
            omega=s.omega,
            profile=s.profile,
            points=s.points,
            path=None if s.path is None else _path_setting(s.path),
            limits=ReferenceLimits(lim.v_max, lim.omega_max, lim.a_max, lim.alpha_max),
        )


def _path_setting(spec: PathSpec) -> PathSetting:
    d = spec.to_json()
    return PathSetting(
        points=tuple(tuple(p) for p in d["points"]),
        speed=d["speed"],
        loop=d["loop"],
        lookahead=d["lookahead"],
    )
