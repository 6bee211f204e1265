"""The API process's handle on the control process (:class:`ControlClient`): submit
requests, read the newest figures and events, the telemetry hub; over the socket pair of
runtime/ipc.py, in the message set (hd2ctl/messages).

A reader thread receives the control process's datagrams: the ready message names the
telemetry ring (messages/ring.py) the local FrameHub attaches (WebSocket clients and the
viewer read the frames from there), snapshots replace the cached figures, answers complete
the futures that :meth:`ControlClient.submit` returned.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import json
import logging
import os
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass

import msgspec

from hd2ctl.api.hub import FrameHub
from hd2ctl.config import ServiceConfig
from hd2ctl.messages import (
    Applied,
    Event,
    FromControl,
    GainsState,
    LinkStats,
    LoopFigures,
    Ready,
    ReferenceState,
    Rejected,
    Request,
    RequestMessage,
    Shutdown,
    Snapshot,
    Status,
    Teleop,
    TeleopCommand,
    encode,
)
from hd2ctl.messages.control import ERRORS
from hd2ctl.messages.ring import FrameRing
from hd2ctl.messages.wire import DecodeError, union_decoder

log = logging.getLogger(__name__)

MAX_DATAGRAM = 1 << 20  # runtime/ipc.py's


class ControlProcessError(RuntimeError):
    """The control process did not start or died."""


#: What a request gives back: the part of the state it changed.
Outcome = Status | ReferenceState | GainsState


def merge_snapshot(cache: Snapshot | None, snapshot: Snapshot, applied_seen: int) -> Snapshot:
    """The API process's new cache when a snapshot arrives (read your writes).

    A snapshot says how many requests the control process had applied when it began to read
    its parts (``applied``); an answer says the count after its own change. A snapshot older
    than an answer already taken into ``cache`` (``applied < applied_seen``) was built before
    that change: its status, gains and reference would set the cache back, so those parts
    stay as cached; its other figures (link, loop, events) are taken.
    """
    if cache is not None and snapshot.applied < applied_seen:
        return msgspec.structs.replace(
            snapshot, status=cache.status, gains=cache.gains, reference=cache.reference
        )
    return snapshot


@dataclass(frozen=True, slots=True)
class _Pending:
    future: concurrent.futures.Future[Outcome]


class ControlClient:
    def __init__(self, config: ServiceConfig, robot: tuple[str, int]) -> None:
        self.config = config
        self.T = config.service.period
        self.hub = FrameHub()
        self._sock, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        # requests up to MAX_DATAGRAM (runtime/ipc.py's SEND_BUFFER, repeated: the API
        # process does not import the runtime)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 2 * MAX_DATAGRAM)
        self._proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hd2ctl.runtime.worker",
                "--fd",
                str(child.fileno()),
                "--robot",
                f"{robot[0]}:{robot[1]}",
                "--api-pid",
                str(os.getpid()),
            ],
            stdin=subprocess.PIPE,
            pass_fds=(child.fileno(),),
            text=True,
        )
        assert self._proc.stdin is not None
        self._proc.stdin.write(json.dumps(config.model_dump(mode="json")))  # secrets: a pipe
        self._proc.stdin.close()
        child.close()
        self._ids = itertools.count(1)
        self._pending: dict[int, _Pending] = {}
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._first_snapshot = threading.Event()
        self._snapshot: Snapshot | None = None
        self._applied = 0  # the control process's count of applied requests, as answers said
        self._events: tuple[Event, ...] = ()
        self._reader = threading.Thread(target=self._read, name="hd2ctl-ipc", daemon=True)
        self._reader.start()
        if not self._ready.wait(30):
            self.stop()
            raise ControlProcessError("the control process did not start within 30 s")
        self._first_snapshot.wait(2.0)

    # --- the reader thread ------------------------------------------------------------------
    def _read(self) -> None:
        read = union_decoder(FromControl)
        while True:
            try:
                data = self._sock.recv(MAX_DATAGRAM)
            except OSError:
                break
            if not data:
                break
            try:
                msg = read(data)
            except DecodeError as exc:
                log.error("the control process sent a datagram that is not a message: %s", exc)
                continue
            if isinstance(msg, Snapshot):
                with self._lock:
                    self._snapshot = merge_snapshot(self._snapshot, msg, self._applied)
                self._merge_events(msg.events)
                self._first_snapshot.set()
            elif isinstance(msg, Applied | Rejected):
                self._answer(msg)
            elif isinstance(msg, Ready):
                if msg.frames_ring is not None:
                    try:
                        self.hub.attach(FrameRing.attach(msg.frames_ring))
                    except (OSError, ValueError) as exc:
                        log.error("cannot read the control process's telemetry ring: %s", exc)
                self._ready.set()
        with self._lock:
            for pending in self._pending.values():
                if not pending.future.done():
                    pending.future.set_exception(ControlProcessError("the control process is gone"))
            self._pending.clear()

    def _answer(self, msg: Applied | Rejected) -> None:
        self._merge_events(msg.events)  # before the future completes
        with self._lock:
            pending = self._pending.pop(msg.id, None)
        if pending is None or pending.future.done():
            return
        if isinstance(msg, Rejected):
            pending.future.set_exception(ERRORS[msg.kind](msg.error))
            return
        result: Outcome | None = msg.status or msg.reference or msg.gains
        if result is None:
            pending.future.set_exception(ControlProcessError("an answer with no result"))
            return
        # read your writes: the cached figures show the applied change at once
        with self._lock:
            self._applied = max(self._applied, msg.applied)
            cache = self._snapshot
            if cache is not None:
                if isinstance(result, Status):
                    cache = msgspec.structs.replace(cache, status=result)
                elif isinstance(result, ReferenceState):
                    cache = msgspec.structs.replace(cache, reference=result)
                else:
                    cache = msgspec.structs.replace(cache, gains=result)
                self._snapshot = cache
        pending.future.set_result(result)

    def _merge_events(self, incoming: tuple[Event, ...]) -> None:
        """Take events from a snapshot or an answer: one tuple by ``seq``, the last 500."""
        if not incoming:
            return
        with self._lock:
            known = {e.seq: e for e in self._events}
            known.update((e.seq, e) for e in incoming)
            self._events = tuple(known[k] for k in sorted(known))[-500:]

    # --- what the API reads -----------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def submit(self, request: Request) -> concurrent.futures.Future[Outcome]:
        """Send ``request``; the future gives the part of the state it changed, or raises
        the RequestError the control process answered with (or ControlProcessError)."""
        fut: concurrent.futures.Future[Outcome] = concurrent.futures.Future()
        rid = next(self._ids)
        with self._lock:
            self._pending[rid] = _Pending(fut)
            events_after = self._events[-1].seq if self._events else -1
        try:
            self._sock.send(encode(RequestMessage(rid, request, events_after)))
        except OSError as exc:
            with self._lock:
                self._pending.pop(rid, None)
            fut.set_exception(ControlProcessError(f"cannot reach the control process: {exc}"))
        return fut

    def teleop(self, command: TeleopCommand) -> None:
        """Hand a driver's command to the control process (no reply: its dead-man answers
        for it)."""
        try:
            self._sock.send(encode(Teleop(command)))
        except OSError as exc:  # the control process is gone: its robot has stopped
            log.warning("teleop command not delivered: %s", exc)

    def _current(self) -> Snapshot:
        snapshot = self._snapshot
        if snapshot is None:
            raise ControlProcessError("no snapshot from the control process yet")
        return snapshot

    def status(self) -> Status:
        return self._current().status

    def link_stats(self) -> LinkStats | None:
        return self._current().link

    def loop_stats(self) -> LoopFigures:
        snapshot = self._snapshot
        return LoopFigures(period_s=self.T) if snapshot is None else snapshot.loop

    def gains(self) -> GainsState:
        return self._current().gains

    def reference_state(self) -> ReferenceState:
        return self._current().reference

    @property
    def events(self) -> tuple[Event, ...]:
        return self._events

    def recording_id(self) -> str | None:
        snapshot = self._snapshot
        return None if snapshot is None else snapshot.status.recording_id

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the control process to stop (it commands zero volts first) and wait for it."""
        if self._proc.poll() is None:
            try:
                self._sock.send(encode(Shutdown()))
            except OSError:
                self._proc.terminate()
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("the control process did not stop in %.0f s: killing it", timeout)
                self._proc.kill()
                self._proc.wait()
        self._sock.close()
        self.hub.close()


__all__ = ["ControlClient", "ControlProcessError", "Outcome", "merge_snapshot"]
