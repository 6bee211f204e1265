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

import msgspec

from hd2ctl.config import ServiceConfig, config_json_schema, parse_address
from hd2ctl.messages import (
    Applied,
    Event,
    GainsState,
    Ready,
    RecordingNote,
    ReferenceState,
    Rejected,
    RequestError,
    RequestMessage,
    Shutdown,
    Snapshot,
    Status,
    Teleop,
    ToControl,
    encode,
)
from hd2ctl.messages.ring import FrameRing, RingReader, frame_of
from hd2ctl.messages.wire import DecodeError, union_decoder
from hd2ctl.runtime.factory import build_link
from hd2ctl.runtime.ipc import MAX_DATAGRAM, DatagramSender
from hd2ctl.runtime.queues import drain
from hd2ctl.runtime.recording import RecordingSwitch, recording_limits
from hd2ctl.runtime.service import ControlService, Outcome

log = logging.getLogger("hd2ctl.worker")

SNAPSHOT_PERIOD_S = 0.1
FRAME_SLOTS = 4096  # the telemetry ring: 4 s at 1 ms


class _RecordingFeed:
    """The recording's reader of the telemetry ring, off the loop thread.

    The loop thread writes every frame into the ring (messages/ring.py) and only puts each
    event on a queue, stamped with the number of frames written before it (:meth:`event`,
    never blocks). A thread of its own looks every ``POLL_S``, reads the frames written since
    (a :class:`~hd2ctl.messages.ring.RingReader`), encodes each once and hands frames and
    events to the recording (runtime/recording.py) in the loop's order: the state events
    open and close its files. A feed that falls a whole ring behind skips to the newest
    frames (counted in :attr:`missed`); it never delays the loop. Polling rather than a
    blocking get() keeps this thread from being woken, and handed the GIL, on every tick.
    """

    POLL_S = 0.005

    def __init__(self, ring: FrameRing, recording: RecordingSwitch) -> None:
        self._ring = ring
        self._reader = RingReader(ring, start=ring.written)
        self._recording = recording
        self._queue: queue.SimpleQueue[tuple[int, Event]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="hd2ctl-recording", daemon=True)
        self._thread.start()

    @property
    def missed(self) -> int:
        return self._reader.missed

    def event(self, event: Event) -> None:
        self._queue.put((self._ring.written, event))

    def close(self) -> None:
        """Record what is written and queued, then stop the thread."""
        self._stop.set()
        self._thread.join(2.0)

    def _main(self) -> None:
        while True:
            stopping = self._stop.wait(self.POLL_S)
            self._flush()
            if stopping:
                return

    def _flush(self) -> None:
        for before, event in drain(self._queue):  # polled, not woken per tick
            self._frames(before)
            self._recording.event(event)
        self._frames(self._ring.written)

    def _frames(self, end: int) -> None:
        """The frames up to (not including) index ``end`` to the recording."""
        reader, recording = self._reader, self._recording
        while reader.cursor < end:
            for values in reader.poll(limit=min(end - reader.cursor, 256)):
                frame = frame_of(values)
                recording.tick(frame, encode(frame))


def _stamped(
    status: Status,
    frames: _RecordingFeed | None,
    feed: RecordingSwitch | None,
    *,
    free: bool = False,
) -> Status:
    """The status with what only the control process knows: the recording in progress and
    the recorder's health (``free``: with the free space, a statvfs: not in the loop
    thread), the frames the recording missed (a whole ring behind), this process's pid."""
    return msgspec.structs.replace(
        status,
        recording_id=None if feed is None else feed.current_id,
        recording=None if feed is None else feed.health(free=free),
        ipc_dropped=0 if frames is None else frames.missed,
        control_pid=os.getpid(),
    )


def _reply(
    service: ControlService,
    sender: DatagramSender,
    frames: _RecordingFeed | None,
    feed: RecordingSwitch | None,
    request_id: int,
    events_after: int,
    fut: Future[Outcome],
) -> None:
    """Send the loop's answer to one request (called in the loop thread: never blocks),
    with the events the API process has not seen (``seq > events_after``, at most 100): the
    request's own among them, so GET /api/events shows an applied change once its reply is
    in."""
    events = tuple(e for e in service.events[-100:] if e.seq > events_after)
    exc = fut.exception()
    if exc is None:
        result = fut.result()
        sender.send(
            Applied(
                id=request_id,
                applied=service.applied,
                status=_stamped(result, frames, feed) if isinstance(result, Status) else None,
                reference=result if isinstance(result, ReferenceState) else None,
                gains=result if isinstance(result, GainsState) else None,
                events=events,
            )
        )
        return
    kind = exc.kind if isinstance(exc, RequestError) else "failed"
    sender.send(Rejected(id=request_id, kind=kind, error=str(exc), events=events))


def _snapshots(
    service: ControlService,
    sender: DatagramSender,
    frames: _RecordingFeed | None,
    feed: RecordingSwitch | None,
    stop: threading.Event,
) -> None:
    while not stop.wait(SNAPSHOT_PERIOD_S):
        applied = service.applied  # first: every part read below is at least this new
        events = service.events[-100:]
        sender.send(
            Snapshot(
                applied=applied,
                status=_stamped(service.status(), frames, feed, free=True),
                link=service.link_stats(),
                loop=service.loop_stats().message(),
                gains=service.gains(),
                reference=service.reference_state(),
                events=events,
            )
        )


def _ignore(fut: Future[Outcome]) -> None:
    """A request nobody waits for (its failure is logged by the loop)."""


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
    ring = FrameRing.create(FRAME_SLOTS)  # the frames, for the API process and the recorder
    try:
        return _run(config, robot, sock, api_pid, sender, ring)
    finally:
        ring.close()  # unlinks it (the resource tracker does if this process is killed)


def _run(
    config: ServiceConfig,
    robot: tuple[str, int],
    sock: socket.socket,
    api_pid: int,
    sender: DatagramSender,
    ring: FrameRing,
) -> int:
    service = ControlService(config, build_link(config, robot), frames=ring)
    feed = None
    frames: _RecordingFeed | None = None
    if config.service.record:
        feed = RecordingSwitch(
            Path(config.service.record_dir),
            config.public(),
            t0_unix_ns=service.t0_unix_ns,
            config_schema=config_json_schema(),
            limits=recording_limits(config),
            # the recorder's news becomes an event, published by the loop like any other
            notify=lambda notice: _ignore(service.submit(RecordingNote(notice=notice))),
        )
        frames = _RecordingFeed(ring, feed)
    if frames is not None:
        service.attach_events(frames)
    stopping = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stopping.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)  # Ctrl-C reaches the whole group: stop cleanly
    service.start()
    sender.send(Ready(service.status().link_address, frames_ring=ring.name))
    reporter = threading.Thread(
        target=_snapshots,
        args=(service, sender, frames, feed, stopping),
        name="hd2ctl-snapshots",
        daemon=True,
    )
    reporter.start()
    sock.settimeout(0.2)
    read = union_decoder(ToControl)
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
                msg = read(data)
            except DecodeError as exc:
                _reject_undecodable(sender, data, exc)
                continue
            if isinstance(msg, Shutdown):
                break
            if isinstance(msg, Teleop):  # a driver's command: no reply (dead-man's input)
                service.teleop(msg.command)
                continue
            if not isinstance(msg, RequestMessage):
                continue
            service.submit(msg.request).add_done_callback(
                functools.partial(_reply, service, sender, frames, feed, msg.id, msg.events_after)
            )
    finally:
        stopping.set()
        service.stop()  # zero volts, then close the link
        if frames is not None:
            frames.close()
        if feed is not None:
            feed.close()
        log.info("control process stopped")
    return 0


def _reject_undecodable(sender: DatagramSender, data: bytes, exc: DecodeError) -> None:
    """A datagram that is not a message of the set: answered as an invalid request when
    its id can be read, else dropped (logged)."""
    try:
        loose = msgspec.json.decode(data)
    except DecodeError:
        loose = None
    request_id = loose.get("id") if isinstance(loose, dict) else None
    if isinstance(request_id, int) and not isinstance(request_id, bool):
        sender.send(Rejected(id=request_id, kind="invalid", error=str(exc)))
    else:
        log.warning("dropped a datagram that is not a message: %s", exc)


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
