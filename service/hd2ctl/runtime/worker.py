"""The control process: the ControlService and the recorder, talking to the API process over
one AF_UNIX datagram socket (runtime/ipc.py).

Started by ``hd2ctl serve`` as ``python -m hd2ctl.runtime.worker --fd N --robot HOST:PORT``
with the configuration as JSON on stdin. Being a process of its own, the control loop
shares no GIL with the HTTP server, the WebSocket clients' JSON or the 3D viewer: their load
cannot delay a tick (docs/benchmarks.md measures it).

Threads here: the control thread (the loop), this main thread (receiving requests; mostly
blocked in recv), a snapshot thread (10 Hz, light: histogram summaries, no sorting), and the
recorder's threads.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import queue
import signal
import socket
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from hd2ctl.config import ServiceConfig, parse_address
from hd2ctl.runtime.ipc import MAX_DATAGRAM, DatagramSender, decode_request, dumps
from hd2ctl.runtime.recording import RecordingFeed
from hd2ctl.runtime.safety import TransitionRefusedError
from hd2ctl.runtime.service import ControlService, Event, RequestRefusedError
from hd2ctl.runtime.telemetry import drain
from hd2ctl.runtime.teleop import TeleopCommand

log = logging.getLogger("hd2ctl.worker")

SNAPSHOT_PERIOD_S = 0.1


class _FrameSink:
    """Hands every frame to the API process in batches, and to the recording, off the loop
    thread.

    The loop thread only puts the frame (or event) on a queue (:meth:`tick`, :meth:`event`,
    never block). A thread of its own looks at the queue every ``POLL_S``, JSON-encodes each
    frame once and sends what is there as ``{"type": "frames", "frames": [...]}`` datagrams of
    at most ``BATCH`` frames, without blocking: a datagram the API process has no room for is
    dropped and its frames counted in :attr:`dropped`. The same bytes go to the recording
    (``recording``), with the events, in the loop's order: the recorder does not encode the
    frame a second time. Encoding in the loop thread cost about a tenth of the control
    process's CPU at 1 ms (py-spy), on the tick's own time; polling rather than a blocking
    get() keeps this thread from being woken, and handed the GIL, on every tick.
    """

    POLL_S = 0.005
    BATCH = 16

    def __init__(self, sender: DatagramSender, recording: RecordingFeed | None = None) -> None:
        self._sender = sender
        self._recording = recording
        self._queue: queue.SimpleQueue[tuple[dict[str, Any] | None, Event | None]] = (
            queue.SimpleQueue()
        )
        self._stop = threading.Event()
        self.dropped = 0
        self._thread = threading.Thread(target=self._main, name="hd2ctl-frames", daemon=True)
        self._thread.start()

    def tick(self, frame: dict[str, Any]) -> None:
        self._queue.put((frame, None))

    def event(self, event: Event) -> None:
        if self._recording is not None:  # the API process gets events in the snapshots
            self._queue.put((None, event))

    def close(self) -> None:
        """Send what is queued, then stop the thread."""
        self._stop.set()
        self._thread.join(2.0)

    def _main(self) -> None:
        while True:
            stopping = self._stop.wait(self.POLL_S)
            self._flush()
            if stopping:
                return

    def _flush(self) -> None:
        batch: list[bytes] = []
        recording = self._recording
        for frame, event in drain(self._queue):  # polled (telemetry.drain), not woken per tick
            if frame is None:
                if recording is not None and event is not None:
                    recording.event(event)
                continue
            # one dumps per frame, not one for the batch: the C encoder holds the GIL for the
            # whole call, so this lets the loop thread in between frames (about 20 us each)
            data = dumps(frame)
            if recording is not None:
                recording.tick(frame, data)
            batch.append(data)
            if len(batch) == self.BATCH:
                self._send(batch)
                batch = []
        if batch:
            self._send(batch)

    def _send(self, batch: list[bytes]) -> None:
        data = b'{"type":"frames","frames":[' + b",".join(batch) + b"]}"
        if not self._sender.send_bytes(data):
            self.dropped += len(batch)


def encode_events(events: list[Event]) -> list[dict[str, Any]]:
    return [{"t": e.t, "kind": e.kind, "seq": e.seq, "detail": e.detail} for e in events]


def _reply(
    service: ControlService,
    sender: DatagramSender,
    request_id: int,
    events_after: int,
    fut: Future[Any],
) -> None:
    """Send the loop's answer to one request (called in the loop thread: never blocks),
    with the events the API process has not seen (``seq > events_after``, at most 100): the
    request's own among them, so GET /api/events shows an applied change once its reply is
    in."""
    events = encode_events([e for e in service.events[-100:] if e.seq > events_after])
    exc = fut.exception()
    if exc is None:
        sender.send(
            {
                "type": "reply",
                "id": request_id,
                "ok": True,
                "result": fut.result(),
                "applied": service.applied,
                "events": events,
            }
        )
        return
    kind = "refused" if isinstance(exc, TransitionRefusedError | RequestRefusedError) else "invalid"
    if not isinstance(exc, ValueError | TransitionRefusedError | RequestRefusedError):
        kind = "error"
    sender.send(
        {
            "type": "reply",
            "id": request_id,
            "ok": False,
            "error": str(exc),
            "kind": kind,
            "events": events,
        }
    )


def _snapshots(
    service: ControlService,
    sender: DatagramSender,
    frames: _FrameSink,
    feed: RecordingFeed | None,
    stop: threading.Event,
) -> None:
    while not stop.wait(SNAPSHOT_PERIOD_S):
        applied = service.applied  # first: every part read below is at least this new
        new = encode_events(service.events[-100:])
        status = dict(service.status())
        status["recording_id"] = None if feed is None else feed.current_id
        status["ipc_dropped"] = frames.dropped  # frames the API process had no room for
        status["control_pid"] = os.getpid()
        sender.send(
            {
                "type": "snapshot",
                "applied": applied,
                "status": status,
                "link": service.link_stats(),
                "loop": service.loop_stats().as_dict(),
                "gains": service.gains(),
                "reference": service.reference_state(),
                "events": new,
            }
        )


def _realtime_below(prio: int) -> None:
    """With service.realtime_priority set, this thread and every thread it starts (the
    recorder's, the snapshots', the control thread until it raises itself to ``prio``) run
    SCHED_FIFO one level below the control thread. They share the control thread's GIL: one
    of them preempted by a busy API process while holding it delayed ticks by milliseconds
    under HTTP and WebSocket load (docs/reliability.md, api_load)."""
    if prio < 2:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio - 1))
    except (PermissionError, AttributeError, OSError) as exc:
        log.info("could not set SCHED_FIFO %d for the control process (%s)", prio - 1, exc)


def run_worker(
    config: ServiceConfig, robot: tuple[str, int], sock: socket.socket, api_pid: int
) -> int:
    """Run the control process until the API process says shutdown, closes its end, or is
    gone (``api_pid`` is no longer this process's parent)."""
    _realtime_below(config.service.realtime_priority)
    sender = DatagramSender(sock.dup())
    service = ControlService(config, robot)
    feed = None
    if config.service.record:
        feed = RecordingFeed(
            Path(config.service.record_dir), config.public(), t0_unix_ns=service.t0_unix_ns
        )
    frames = _FrameSink(sender, feed)  # the one sink: it feeds the recording too
    service.attach(frames)
    stopping = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stopping.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)  # Ctrl-C reaches the whole group: stop cleanly
    service.start()
    sender.send({"type": "ready", "link_address": service.status().get("link_address")})
    reporter = threading.Thread(
        target=_snapshots,
        args=(service, sender, frames, feed, stopping),
        name="hd2ctl-snapshots",
        daemon=True,
    )
    reporter.start()
    sock.settimeout(0.2)
    try:
        while not stopping.is_set():
            try:
                data = sock.recv(MAX_DATAGRAM)
            except TimeoutError:
                # a datagram socket pair gives no end-of-file when the API process dies
                # (SIGKILL, the OOM killer): without this the loop would drive the robot on
                # with no API left to stop it
                # the pid the API process gave, not getppid() at this point: an API process
                # that died during the start-up (seconds of imports and JIT warm-up on a
                # loaded machine) has made init the parent by now, and that orphan ran on
                if os.getppid() != api_pid:
                    log.error("the API process (pid %d) is gone: stopping", api_pid)
                    break
                continue
            except OSError:
                break
            if not data:
                break  # the API process closed its end
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if msg.get("type") == "shutdown":
                break
            if msg.get("type") == "teleop":  # a driver's command: no reply (dead-man's input)
                try:
                    service.teleop(TeleopCommand.from_json(msg["command"]))
                except (ValueError, TypeError, KeyError) as exc:
                    log.warning("teleop command dropped: %s", exc)
                continue
            if msg.get("type") != "request":
                continue
            request_id = int(msg.get("id", -1))
            try:
                request = decode_request(msg["request"])
            except (ValueError, TypeError, KeyError) as exc:
                sender.send(
                    {
                        "type": "reply",
                        "id": request_id,
                        "ok": False,
                        "error": str(exc),
                        "kind": "invalid",
                    }
                )
                continue
            events_after = int(msg.get("events_after", -1))
            service.submit(request).add_done_callback(
                functools.partial(_reply, service, sender, request_id, events_after)
            )
    finally:
        stopping.set()
        service.stop()  # zero volts, then close the link
        frames.close()
        if feed is not None:
            feed.close()
        log.info("control process stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hd2ctl.runtime.worker")
    parser.add_argument("--fd", type=int, required=True)
    parser.add_argument("--robot", required=True)
    parser.add_argument("--api-pid", type=int, required=True, help="the API process's pid")
    args = parser.parse_args(argv)
    config = ServiceConfig.model_validate(json.loads(sys.stdin.read()))
    logging.basicConfig(
        level=config.service.log_level.upper(),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
    )
    sys.setswitchinterval(config.service.switch_interval)
    sock = socket.socket(fileno=args.fd)
    t0 = time.monotonic()
    log.info("control process starting (API process pid %d), robot %s", args.api_pid, args.robot)
    code = run_worker(config, parse_address(args.robot), sock, args.api_pid)
    log.info("control process ran %.1f s", time.monotonic() - t0)
    return code


if __name__ == "__main__":
    sys.exit(main())
