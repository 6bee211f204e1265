"""The API process's handle on the control process: the same surface as ControlService
(submit, status, link_stats, loop_stats, gains, reference_state, events, hub), over the
socket pair of runtime/ipc.py.

A reader thread receives the control process's datagrams: every frame goes into the local
TelemetryHub (WebSocket clients and the viewer read from there), snapshots replace the
cached figures, replies complete the futures that :meth:`ControlClient.submit` returned.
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
from typing import Any

from hd2ctl.config import ServiceConfig
from hd2ctl.runtime.ipc import MAX_DATAGRAM, dumps, encode_request
from hd2ctl.runtime.loop import LoopStats
from hd2ctl.runtime.safety import TransitionRefusedError
from hd2ctl.runtime.service import Event, Request, RequestRefusedError
from hd2ctl.runtime.telemetry import TelemetryHub
from hd2ctl.runtime.teleop import TeleopCommand

log = logging.getLogger(__name__)


class ControlProcessError(RuntimeError):
    """The control process did not start or died."""


_WRITTEN = ("status", "gains", "reference")  # the snapshot parts that requests change


def merge_snapshot(
    cache: dict[str, Any], snapshot: dict[str, Any], applied_seen: int
) -> dict[str, Any]:
    """The API process's new cache when a snapshot arrives (read your writes).

    A snapshot says how many requests the control process had applied when it began to read
    its parts (``applied``); a reply says the count after its own change. A snapshot older
    than a reply already taken into ``cache`` (``applied < applied_seen``) was built before
    that change: its status, gains and reference would set the cache back, so those parts
    stay as cached; its other figures (link, loop, events) are taken.
    """
    if int(snapshot.get("applied", 0)) < applied_seen:
        return {**snapshot, **{k: cache[k] for k in _WRITTEN if k in cache}}
    return snapshot


class ControlClient:
    def __init__(self, config: ServiceConfig, robot: tuple[str, int]) -> None:
        self.config = config
        self.T = config.service.period
        self.hub = TelemetryHub()
        self._sock, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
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
        self._pending: dict[int, tuple[str, concurrent.futures.Future[Any]]] = {}
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._snapshot: dict[str, Any] = {}
        self._applied = 0  # the control process's count of applied requests, as replies said
        self._events: list[Event] = []
        self._reader = threading.Thread(target=self._read, name="hd2ctl-ipc", daemon=True)
        self._reader.start()
        if not self._ready.wait(30):
            self.stop()
            raise ControlProcessError("the control process did not start within 30 s")
        self._wait_snapshot()

    def _wait_snapshot(self) -> None:
        for _ in range(100):
            if self._snapshot:
                return
            threading.Event().wait(0.02)

    # --- the reader thread ------------------------------------------------------------------
    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_DATAGRAM)
            except OSError:
                break
            if not data:
                break
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            kind = msg.get("type")
            if kind == "frames":
                for frame in msg["frames"]:
                    self.hub.publish(frame)
            elif kind == "snapshot":
                with self._lock:
                    self._snapshot = merge_snapshot(self._snapshot, msg, self._applied)
                self._merge_events(msg["events"])
            elif kind == "reply":
                self._merge_events(msg.get("events", []))  # before the future completes
                with self._lock:
                    pending = self._pending.pop(int(msg["id"]), None)
                if pending is None:
                    continue
                part, fut = pending
                if not fut.done():
                    if msg["ok"]:
                        # read your writes: the cached figures show the applied change at once
                        result = msg["result"]
                        with self._lock:
                            self._applied = max(self._applied, int(msg.get("applied", 0)))
                            old = self._snapshot.get(part)
                            if part == "status" and isinstance(old, dict):
                                # keep what only snapshots carry (recording_id, control_pid, ...)
                                result = {**old, **result}
                            self._snapshot = {**self._snapshot, part: result}
                        fut.set_result(msg["result"])
                    elif msg.get("kind") == "refused":
                        fut.set_exception(TransitionRefusedError(msg["error"]))
                    elif msg.get("kind") == "invalid":
                        fut.set_exception(ValueError(msg["error"]))
                    else:
                        fut.set_exception(RequestRefusedError(msg["error"]))
            elif kind == "ready":
                self._ready.set()
        with self._lock:
            for _, fut in self._pending.values():
                if not fut.done():
                    fut.set_exception(ControlProcessError("the control process is gone"))
            self._pending.clear()

    def _merge_events(self, incoming: list[dict[str, Any]]) -> None:
        """Take events from a snapshot or a reply: one list by ``seq``, the last 500."""
        if not incoming:
            return
        with self._lock:
            known = {e.seq: e for e in self._events}
            for e in incoming:
                seq = int(e["seq"])
                known[seq] = Event(float(e["t"]), str(e["kind"]), dict(e["detail"]), seq)
            self._events = [known[k] for k in sorted(known)][-500:]

    # --- the ControlService surface ---------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def submit(self, request: Request) -> concurrent.futures.Future[Any]:
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        rid = next(self._ids)
        encoded = encode_request(request)
        part = {"reference": "reference", "gains": "gains"}.get(encoded["kind"], "status")
        with self._lock:
            self._pending[rid] = (part, fut)
            events_after = self._events[-1].seq if self._events else -1
        try:
            self._sock.send(
                dumps(
                    {
                        "type": "request",
                        "id": rid,
                        "request": encoded,
                        "events_after": events_after,
                    }
                )
            )
        except OSError as exc:
            with self._lock:
                self._pending.pop(rid, None)
            fut.set_exception(ControlProcessError(f"cannot reach the control process: {exc}"))
        return fut

    def teleop(self, command: TeleopCommand) -> None:
        """Hand a driver's command to the control process (no reply: its dead-man answers
        for it)."""
        try:
            self._sock.send(dumps({"type": "teleop", "command": command.to_json()}))
        except OSError as exc:  # the control process is gone: its robot has stopped
            log.warning("teleop command not delivered: %s", exc)

    def status(self) -> dict[str, Any]:
        st: dict[str, Any] = self._snapshot.get("status", {})
        return st

    def link_stats(self) -> dict[str, Any]:
        ln: dict[str, Any] = self._snapshot.get("link", {})
        return ln

    def loop_stats(self) -> LoopStats:
        return LoopStats.from_dict(self._snapshot.get("loop", {}), self.T)

    def gains(self) -> dict[str, Any]:
        g: dict[str, Any] = self._snapshot.get("gains", {})
        return g

    def reference_state(self) -> dict[str, Any]:
        r: dict[str, Any] = self._snapshot.get("reference", {})
        return r

    @property
    def events(self) -> list[Event]:
        return self._events

    def recording_id(self) -> str | None:
        rid = self.status().get("recording_id")
        return None if rid is None else str(rid)

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the control process to stop (it commands zero volts first) and wait for it."""
        if self._proc.poll() is None:
            try:
                self._sock.send(dumps({"type": "shutdown"}))
            except OSError:
                self._proc.terminate()
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("the control process did not stop in %.0f s: killing it", timeout)
                self._proc.kill()
                self._proc.wait()
        self._sock.close()
