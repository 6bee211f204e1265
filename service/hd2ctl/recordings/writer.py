"""Recorder: every tick of every run to an MCAP file that Foxglove opens (docs/recordings.md).

One job: the control loop hands over a tick frame or an event; a writer thread of the recorder
serialises it to JSON and appends it to the run's MCAP file. The calling thread only checks,
counts and puts the item on a queue, under a lock that the writer thread never takes, so
:meth:`Recorder.write_tick` never waits for the writer or the disk (its measured cost is in
docs/recordings.md). When the queue is full the item is dropped and counted, never raised.

File layout, one file per run, ``<directory>/<id>.mcap`` with ``id`` like
``20261213T021500Z-3fa2c1`` (UTC start time, then 6 random hex digits):

* channels ``/tick`` (one message per control tick), ``/event`` (``{"kind": ..., ...}``) and
  ``/config`` (one message at the start: the service configuration and run metadata); message
  encoding ``json``, schema encoding ``jsonschema``;
* log time = publish time = the caller's ``t_ns``; ``sequence`` = the number of the
  ``write_*`` call on that channel in this run, dropped calls included, so a gap marks a drop;
* small zstd chunks, one every ``flush_interval_s`` (0.2 s), each written and flushed to the
  OS as soon as it is closed, and ``os.fsync`` every ``fsync_interval_s`` (0.5 s). A SIGKILL
  loses the open chunk (at most ``flush_interval_s``) plus whatever was still queued; a power
  cut also loses what came after the last fsync;
* a normal stop writes the summary (schemas, channels, statistics, chunk and metadata indexes,
  summary offsets) and the footer, so ``mcap.reader.make_reader`` and Foxglove seek by index.

Reading back is recordings/reader.py's job, listing recordings/listing.py's, the CSV export
recordings/csv_export.py's.

The caller hands over ownership of each frame: it must not mutate the dict (or anything nested
in it) after the call, because it is serialised later, on the writer thread.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import logging
import operator
import os
import platform
import secrets
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from queue import Empty, SimpleQueue
from typing import IO, Any, Final, Literal, Protocol

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from hd2ctl import __version__
from hd2ctl.messages import encode
from hd2ctl.recordings.format import SUFFIX, TOPICS, RecordingInfo, started_at
from hd2ctl.recordings.listing import describe

__all__ = [
    "Recorder",
    "RecorderError",
    "RecorderStats",
    "config_message_schema",
]

log = logging.getLogger(__name__)

_U64_MAX: Final = (1 << 64) - 1
_U32: Final = 1 << 32
_POLL_S: Final = 0.01  # how often the writer thread drains the queue

DEFAULT_TICK_SCHEMA: Final[Mapping[str, Any]] = {"type": "object"}

_EVENT_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "hd2ctl event",
    "description": "Something that happened in the run: an API change applied, a state "
    "transition, a fault. 'kind' says which; the other fields depend on it.",
    "type": "object",
    "properties": {"kind": {"type": "string"}},
    "required": ["kind"],
    "additionalProperties": True,
}

_CONFIG_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "hd2ctl run configuration",
    "type": "object",
    "properties": {
        "run": {
            "type": "object",
            "properties": {
                "id": {"type": "string"},
                "started_at": {"type": "string", "description": "UTC, ISO 8601"},
                "started_at_unix_ns": {"type": "integer"},
                "t0_ns": {"type": "integer", "description": "the caller's clock at start"},
                "hd2ctl_version": {"type": "string"},
                "mcap_library": {"type": "string"},
                "python": {"type": "string"},
                "host": {"type": "string"},
            },
        },
        "config": {"type": "object", "description": "the service configuration"},
    },
    "required": ["run", "config"],
}


def config_message_schema(config: Mapping[str, Any]) -> dict[str, Any]:
    """The /config channel's schema with ``config`` as the schema of its configuration."""
    schema: dict[str, Any] = json.loads(json.dumps(_CONFIG_SCHEMA))
    schema["properties"]["config"] = dict(config)
    return schema


_COMPRESSION: Final = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

_TICK, _EVENT, _CONFIG = 0, 1, 2  # channel indexes, in the order of TOPICS


class RecorderError(RuntimeError):
    """The recorder was used out of order (a second start_run) or its writer failed."""


@dataclass(frozen=True, slots=True)
class RecorderStats:
    """Counters for /metrics, since the Recorder was created (all runs).

    written: messages written to files (ticks, events and the config messages); dropped:
    messages not recorded (queue full, writer failed, or not JSON-serialisable); queue_max: the
    highest queue depth seen; bytes: size of the current (else the last) recording as flushed
    to the OS; last_flush_age_s: seconds since the writer last flushed, None when not recording.
    """

    written: int
    dropped: int
    queue_max: int
    bytes: int
    last_flush_age_s: float | None


class _McapWriter(Protocol):
    """The part of mcap.writer.Writer this module uses, with the types it has at run time."""

    def start(self, profile: str = ..., library: str = ...) -> None: ...
    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...
    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] = ...
    ) -> int: ...
    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = ...
    ) -> None: ...
    def add_metadata(self, name: str, data: dict[str, str]) -> None: ...
    def flush(self) -> None: ...
    def finish(self) -> None: ...


# --- JSON ------------------------------------------------------------------------------------


def _encode(obj: Any) -> bytes:
    """Compact JSON through the message codec (messages/wire.py: non-finite floats become
    null, numpy values Python ones). TypeError/ValueError when not JSON-able."""
    try:
        return encode(obj)
    except RecursionError as exc:
        raise ValueError("circular reference") from exc


# --- writing ---------------------------------------------------------------------------------


def _check_t_ns(t_ns: int) -> int:
    t = operator.index(t_ns)  # int or numpy integer; a float raises TypeError
    if not 0 <= t <= _U64_MAX:
        raise ValueError(f"t_ns must be in [0, 2**64), got {t}")
    return t


# A queued item: (channel, t_ns, sequence, payload). None tells the writer to finish.
_Item = tuple[int, int, int, Any]


class _Run:
    """The mutable state of one run, shared by the producers and the writer thread.

    Producers change ``accepted``, ``sequences`` and ``dropped`` under Recorder._lock; the
    writer thread alone changes ``taken``, the flush times, ``size`` and ``written``.
    """

    def __init__(
        self,
        recording_id: str,
        path: Path,
        file: IO[bytes],
        writer: _McapWriter,
        channel_ids: tuple[int, int, int],
    ) -> None:
        self.id = recording_id
        self.path = path
        self.file = file
        self.writer = writer
        self.channel_ids = channel_ids
        self.queue: SimpleQueue[_Item | None] = SimpleQueue()
        self.thread: threading.Thread | None = None
        self.closing = False  # stop_run has queued the end marker
        self.stopped = False  # the writer has taken it
        self.failed = False
        self.error: BaseException | None = None
        self.accepted = 0
        self.taken = 0
        self.sequences = [0, 0, 0]  # write_* calls per channel, dropped ones included
        self.dropped = 0  # by producers (queue full, writer failed)
        self.rejected = 0  # by the writer (not JSON-serialisable, or after it failed)
        self.dropped_logged = 0
        self.written = 0
        self.size = 0
        now = time.monotonic()
        self.last_flush = now
        self.last_fsync = now
        self.fsync_size = 0


class Recorder:
    """Records runs to MCAP files in ``directory``; one run at a time.

    Parameters
    ----------
    directory
        Where recordings go (created on the first run).
    tick_schema, event_schema, config_schema
        JSON schemas of the /tick frames (a dict with ``"type": "object"``), the /event
        records and the /config message; by default loose ones (any object; an event with a
        string ``kind``). The service gives the message set's (runtime/recording.py).
    queue_size
        Most items waiting for the writer; beyond that, items are dropped and counted. The
        default, 4096, holds 12 s of ticks at 3 ms.
    flush_interval_s
        Close the chunk and flush it to the OS this often: the most a SIGKILL loses (plus the
        queue). In (0, 1].
    fsync_interval_s
        ``os.fsync`` at most this often, after a flush (power loss safety); 0 means after every
        flush.
    chunk_size
        A chunk is also closed when it grows past this many bytes (uncompressed).
    compression
        Chunk compression: "zstd" (default), "lz4" or "none"; Foxglove reads all three.

    Call :meth:`write_tick` and :meth:`write_event` from the control loop: they never block
    on the writer and return False when the item was not recorded. Call :meth:`start_run`
    and :meth:`stop_run` from elsewhere: stop_run waits for the queue to drain.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        tick_schema: Mapping[str, Any] | None = None,
        event_schema: Mapping[str, Any] | None = None,
        config_schema: Mapping[str, Any] | None = None,
        queue_size: int = 4096,
        flush_interval_s: float = 0.2,
        fsync_interval_s: float = 0.5,
        chunk_size: int = 256 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
    ) -> None:
        schema = dict(DEFAULT_TICK_SCHEMA if tick_schema is None else tick_schema)
        if schema.get("type") != "object":
            raise ValueError('tick_schema must describe an object: {"type": "object", ...}')
        self._tick_schema = json.dumps(schema, separators=(",", ":")).encode()
        self._event_schema = json.dumps(event_schema or _EVENT_SCHEMA).encode()
        self._config_schema = json.dumps(config_schema or _CONFIG_SCHEMA).encode()
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1], got {flush_interval_s}")
        if not 0.0 <= fsync_interval_s <= 60.0:
            raise ValueError(f"fsync_interval_s must be in [0, 60], got {fsync_interval_s}")
        if chunk_size < 1024:
            raise ValueError(f"chunk_size must be >= 1024 bytes, got {chunk_size}")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}")
        self.directory = Path(directory)
        self._queue_size = queue_size
        self._flush_interval = flush_interval_s
        self._fsync_interval = fsync_interval_s
        self._chunk_size = chunk_size
        self._compression = _COMPRESSION[compression]
        self._lock = threading.Lock()  # producers only (and stop_run's hand-over)
        self._state_lock = threading.Lock()  # start_run / stop_run
        self._run: _Run | None = None
        self._last_size = 0
        self._queue_max = 0
        self._written_before = 0  # totals of finished runs
        self._dropped_before = 0
        self._finishing: list[_Run] = []  # stopped, their writer still finishing the file
        atexit.register(self._stop_at_exit)

    # -- the control loop's side -----------------------------------------------------------

    def write_tick(self, t_ns: int, frame: Mapping[str, Any] | bytes) -> bool:
        """Queue one tick frame (JSON-serialisable values) for /tick at log time ``t_ns``.

        ``frame`` may also be the frame already encoded as compact JSON (UTF-8 bytes, NaN
        and infinities as null, as ``hd2ctl.runtime.ipc.dumps`` gives it): it is recorded
        as it is, not encoded again. Returns True when queued, False when not recording or
        dropped (queue full).
        """
        return self._submit(_TICK, t_ns, frame)

    def write_event(self, t_ns: int, event: Mapping[str, Any]) -> bool:
        """Queue one event, ``{"kind": str, ...free fields}``, for /event at ``t_ns``."""
        kind = event.get("kind")
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"an event needs a non-empty string 'kind', got {kind!r}")
        return self._submit(_EVENT, t_ns, event)

    def _submit(self, channel: int, t_ns: int, payload: Any) -> bool:
        run = self._run
        if run is None:
            return False
        t = _check_t_ns(t_ns)
        with self._lock:
            if run.closing:
                return False
            seq = run.sequences[channel]
            run.sequences[channel] = seq + 1
            depth = run.accepted - run.taken
            if run.failed or depth >= self._queue_size:
                run.dropped += 1
                return False
            run.accepted += 1
            if depth + 1 > self._queue_max:
                self._queue_max = depth + 1
            run.queue.put((channel, t, seq, payload))
        return True

    # -- the service's side ----------------------------------------------------------------

    @property
    def current(self) -> RecordingInfo | None:
        """The recording in progress, if any (its file is not complete yet)."""
        run = self._run
        if run is None:
            return None
        return RecordingInfo(run.id, run.path, run.size, started_at(run.id), False, None, True)

    def start_run(self, config: Mapping[str, Any], *, t_ns: int) -> RecordingInfo:
        """Open a new recording, write /config (``config`` and run metadata) at ``t_ns``.

        Raises RecorderError when a run is already being recorded, ValueError/TypeError when
        ``config`` is not JSON-serialisable or ``t_ns`` is not a uint64.
        """
        t0 = _check_t_ns(t_ns)
        with self._state_lock:
            if self._run is not None:
                raise RecorderError(f"already recording {self._run.id}; stop_run first")
            wall = time.time_ns()
            started = datetime.fromtimestamp(wall / 1e9, UTC)
            self.directory.mkdir(parents=True, exist_ok=True)
            recording_id, path, file = self._create_file(started)
            try:
                run_meta = {
                    "id": recording_id,
                    "started_at": started.isoformat(timespec="microseconds"),
                    "started_at_unix_ns": wall,
                    "t0_ns": t0,
                    "hd2ctl_version": __version__,
                    "mcap_library": LIBRARY_IDENTIFIER,
                    "python": platform.python_version(),
                    "host": platform.node(),
                }
                config_data = _encode({"run": run_meta, "config": config})
                writer: _McapWriter = Writer(
                    file,
                    chunk_size=self._chunk_size,
                    compression=self._compression,
                )
                writer.start(profile="", library=f"hd2ctl/{__version__}; {LIBRARY_IDENTIFIER}")
                schemas = (
                    ("hd2ctl.Tick", self._tick_schema),
                    ("hd2ctl.Event", self._event_schema),
                    ("hd2ctl.Config", self._config_schema),
                )
                tick_id, event_id, config_id = (
                    writer.register_channel(
                        topic,
                        MessageEncoding.JSON,
                        writer.register_schema(name, SchemaEncoding.JSONSchema, data),
                    )
                    for topic, (name, data) in zip(TOPICS, schemas, strict=True)
                )
                writer.add_metadata(
                    "hd2ctl.run", {k: str(v) for k, v in run_meta.items() if k != "host"}
                )
                writer.add_message(config_id, t0, config_data, t0, 0)
                writer.flush()
                os.fsync(file.fileno())
                _fsync_directory(self.directory)
            except BaseException:
                file.close()
                path.unlink(missing_ok=True)
                raise
            run = _Run(recording_id, path, file, writer, (tick_id, event_id, config_id))
            run.sequences[_CONFIG] = 1
            run.written = 1
            run.size = run.fsync_size = file.tell()
            self._last_size = run.size
            run.thread = threading.Thread(
                target=self._writer_main, args=(run,), name=f"recorder-{recording_id}", daemon=True
            )
            run.thread.start()
            self._run = run
            log.info("recording %s to %s", recording_id, path)
            return RecordingInfo(
                recording_id, path, run.size, started_at(recording_id), False, None, True
            )

    def _create_file(self, started: datetime) -> tuple[str, Path, IO[bytes]]:
        for _ in range(8):
            recording_id = f"{started:%Y%m%dT%H%M%SZ}-{secrets.token_hex(3)}"
            path = self.directory / f"{recording_id}{SUFFIX}"
            try:
                file = open(path, "xb")  # noqa: SIM115 (kept open for the run, closed by _finish)
            except FileExistsError:
                continue
            # held until the file is closed (or the process dies): list_recordings tells a
            # recording being written from a killed one by it
            fcntl.flock(file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return recording_id, path, file
        raise RecorderError(f"could not create a new recording file in {self.directory}")

    def stop_run(self, *, wait: bool = True) -> RecordingInfo | None:
        """Drain the queue, write the summary and footer, close the file.

        Returns the finished recording, or None when nothing was being recorded (so a second
        call does nothing). Raises RecorderError when the writer failed during the run (the
        file is then closed as it was: readable like a killed recording). With ``wait``
        False it returns None at once and the writer thread finishes the file (a new run may
        start meanwhile: the service's frame sink does this, so that it never waits on the
        disk); :meth:`join` waits for the runs still being finished.
        """
        with self._state_lock:
            run = self._run
            if run is None:
                return None
            with self._lock:
                run.closing = True
                run.queue.put(None)
            self._run = None
            self._finishing.append(run)
        if not wait:
            return None
        if run.thread is not None:
            run.thread.join()
        if run.error is not None:
            raise RecorderError(f"recording {run.id} failed: {run.error}") from run.error
        return describe(run.path)

    def join(self, timeout: float | None = None) -> None:
        """Wait for the writers of the runs stopped without waiting."""
        for run in list(self._finishing):
            if run.thread is not None:
                run.thread.join(timeout)

    def _settle(self, run: _Run) -> None:
        """A run's writer is done: its totals join the Recorder's (on the writer thread)."""
        with self._lock:
            self._written_before += run.written
            self._dropped_before += run.dropped + run.rejected
            self._last_size = run.size
            if run in self._finishing:
                self._finishing.remove(run)
        log.info(
            "recording %s finished: %d ticks, %d events, %d dropped, %d bytes",
            run.id,
            run.sequences[_TICK],
            run.sequences[_EVENT],
            run.dropped + run.rejected,
            run.size,
        )

    def _stop_at_exit(self) -> None:
        try:
            self.stop_run()
        except RecorderError:
            log.exception("recorder: stopping the run at exit")
        self.join()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_run()

    def stats(self) -> RecorderStats:
        run = self._run
        if run is None:
            return RecorderStats(
                self._written_before, self._dropped_before, self._queue_max, self._last_size, None
            )
        return RecorderStats(
            written=self._written_before + run.written,
            dropped=self._dropped_before + run.dropped + run.rejected,
            queue_max=self._queue_max,
            bytes=run.size,
            last_flush_age_s=max(0.0, time.monotonic() - run.last_flush),
        )

    # -- the writer thread -----------------------------------------------------------------

    def _writer_main(self, run: _Run) -> None:
        try:
            self._write_until_stopped(run)
            self._finish(run)
        except BaseException as exc:  # disk full, I/O error: keep the loop going, report
            run.error = exc
            run.failed = True
            log.exception("recording %s: the writer failed; the rest of the run is dropped", run.id)
            if not run.stopped:
                self._discard_until_stopped(run)
            with contextlib.suppress(OSError):
                run.file.close()
        finally:
            self._settle(run)

    def _write_until_stopped(self, run: _Run) -> None:
        # Poll, never block on the queue: a put then wakes no thread (a put to a queue that a
        # thread waits on costs the caller a futex wake, often a context switch too). Each
        # poll drains what came in the last _POLL_S, a few ticks' worth (~20 us each).
        next_flush = run.last_flush + self._flush_interval
        while True:
            time.sleep(max(0.0, min(_POLL_S, next_flush - time.monotonic())))
            while True:
                try:
                    item = run.queue.get_nowait()
                except Empty:
                    break
                if item is None:
                    run.stopped = True
                    return
                run.taken += 1
                self._write_item(run, item)
            now = time.monotonic()
            if now >= next_flush:
                self._flush(run, now)
                next_flush = now + self._flush_interval

    def _write_item(self, run: _Run, item: _Item) -> None:
        channel, t, seq, payload = item
        try:
            data = payload if isinstance(payload, bytes) else _encode(payload)
        except (TypeError, ValueError) as exc:
            run.rejected += 1
            if run.rejected == 1:
                log.warning(
                    "recording %s: a %s message not recorded: %s", run.id, TOPICS[channel], exc
                )
            return
        run.writer.add_message(run.channel_ids[channel], t, data, t, seq % _U32)
        run.written += 1

    def _flush(self, run: _Run, now: float) -> None:
        run.writer.flush()  # close the chunk, write it and its message indexes, flush to the OS
        run.size = run.file.tell()
        run.last_flush = now
        if run.size != run.fsync_size and now - run.last_fsync >= self._fsync_interval:
            os.fsync(run.file.fileno())
            run.last_fsync = time.monotonic()
            run.fsync_size = run.size
        if run.dropped > run.dropped_logged:
            log.warning(
                "recording %s: %d messages dropped so far (queue full, %d slots)",
                run.id,
                run.dropped,
                self._queue_size,
            )
            run.dropped_logged = run.dropped

    def _finish(self, run: _Run) -> None:
        run.writer.add_metadata(
            "hd2ctl.run.end",
            {
                "ticks": str(run.sequences[_TICK]),
                "events": str(run.sequences[_EVENT]),
                "dropped": str(run.dropped + run.rejected),
            },
        )
        run.writer.finish()
        run.file.flush()
        run.size = run.file.tell()
        os.fsync(run.file.fileno())
        run.file.close()

    def _discard_until_stopped(self, run: _Run) -> None:
        while True:
            item = run.queue.get()
            if item is None:
                return
            run.taken += 1
            run.rejected += 1


def _fsync_directory(directory: Path) -> None:
    """Make a new file's directory entry durable (POSIX; a no-op where unsupported)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
