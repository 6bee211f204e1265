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

Reading: :func:`read_ticks`, :func:`read_events`, :func:`read_config` and :func:`iter_csv`
read a finished file through its index and a killed one (no summary, no footer, maybe a torn
last record) record by record up to the first incomplete or damaged record.

The caller hands over ownership of each frame: it must not mutate the dict (or anything nested
in it) after the call, because it is serialised later, on the writer thread.
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import fcntl
import io
import json
import logging
import operator
import os
import platform
import re
import secrets
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from itertools import chain
from pathlib import Path
from queue import Empty, SimpleQueue
from typing import IO, Any, Final, Literal, Protocol

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Schema, Statistics, SummaryOffset
from mcap.stream_reader import breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from hd2ctl import __version__
from hd2ctl.messages import encode

__all__ = [
    "CONFIG_TOPIC",
    "EVENT_TOPIC",
    "RECORDING_ID_PATTERN",
    "TICK_TOPIC",
    "InvalidRecordingIdError",
    "ReadResult",
    "RecordedMessage",
    "Recorder",
    "RecorderError",
    "RecorderStats",
    "RecordingInfo",
    "iter_csv",
    "list_recordings",
    "open_recording",
    "read_config",
    "read_events",
    "read_ticks",
    "tick_schema_for",
]

log = logging.getLogger(__name__)

TICK_TOPIC: Final = "/tick"
EVENT_TOPIC: Final = "/event"
CONFIG_TOPIC: Final = "/config"

#: A recording id: UTC start time to the second, "-", 6 lowercase hex digits. ASCII only.
RECORDING_ID_PATTERN: Final = re.compile(r"[0-9]{8}T[0-9]{6}Z-[0-9a-f]{6}")
_SUFFIX: Final = ".mcap"
_MAGIC: Final = b"\x89MCAP0\r\n"
_FOOTER_TAIL: Final = 1 + 8 + 20 + len(_MAGIC)  # footer record (opcode, length, body) + magic
_U64_MAX: Final = (1 << 64) - 1
_U32: Final = 1 << 32
_CSV_TIME_COLUMN: Final = "log_time_ns"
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

# Channels, in registration order (channel ids 1, 2, 3 in the file).
_TICK, _EVENT, _CONFIG = 0, 1, 2
_TOPICS: Final = (TICK_TOPIC, EVENT_TOPIC, CONFIG_TOPIC)


class RecorderError(RuntimeError):
    """The recorder was used out of order (a second start_run) or its writer failed."""


class InvalidRecordingIdError(ValueError):
    """A recording id that does not match RECORDING_ID_PATTERN (so cannot name a file)."""


@dataclass(frozen=True, slots=True)
class RecordingInfo:
    """One recording on disk.

    ``complete``: the file ends with its footer (the run was stopped normally). ``tick_count``:
    the number of /tick messages, read from the file's statistics when it is complete; None
    when that would need a scan of the file (an unfinished or killed recording).
    ``recording``: a Recorder, in this process or another, is writing the file now (it holds
    an exclusive ``flock`` on it from creation until the file is closed) and the footer is
    not there yet. At most one of ``complete`` and ``recording`` is true; neither is for a
    killed run's file.
    """

    id: str
    path: Path
    size_bytes: int
    started_at: str
    complete: bool
    tick_count: int | None
    recording: bool = False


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


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message read back: its log time, its channel sequence number, the decoded JSON."""

    t_ns: int
    sequence: int
    data: dict[str, Any]


@dataclass(frozen=True, slots=True)
class ReadResult:
    """Messages of one channel read back from a recording.

    complete: the file had its footer and was read through its index (with make_reader, in
    log-time order); otherwise it was read record by record (in the order written, the same
    when t_ns never goes back) up to the first incomplete or damaged record, and
    ``ignored_bytes`` is how much of the file came after that point.
    """

    messages: tuple[RecordedMessage, ...]
    complete: bool
    ignored_bytes: int

    @property
    def recovered(self) -> int:
        """How many messages were read."""
        return len(self.messages)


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


def tick_schema_for(example: Mapping[str, Any]) -> dict[str, Any]:
    """A JSON schema (as a dict) for tick frames shaped like ``example``.

    Numbers (int or float) are ``number``, lists take the schema of their first item. Pass the
    result as ``Recorder(tick_schema=...)`` so Foxglove knows the fields of /tick.
    """
    schema = _schema_of(example)
    schema["title"] = "hd2ctl tick"
    return schema


def _schema_of(value: Any) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int | float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if value is None:
        return {"type": "null"}
    if isinstance(value, Mapping):
        return {
            "type": "object",
            "properties": {str(k): _schema_of(v) for k, v in value.items()},
        }
    if isinstance(value, list | tuple):
        return {"type": "array", "items": _schema_of(value[0]) if value else {}}
    tolist = getattr(value, "tolist", None)  # numpy values
    if callable(tolist):
        return _schema_of(tolist())
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


# --- writing ---------------------------------------------------------------------------------


def _check_t_ns(t_ns: int) -> int:
    t = operator.index(t_ns)  # int or numpy integer; a float raises TypeError
    if not 0 <= t <= _U64_MAX:
        raise ValueError(f"t_ns must be in [0, 2**64), got {t}")
    return t


def _started_at(recording_id: str) -> str:
    """ISO 8601 UTC time encoded in a recording id ("2026-12-13T02:15:00Z")."""
    stamp = datetime.strptime(recording_id[:16], "%Y%m%dT%H%M%SZ")
    return stamp.strftime("%Y-%m-%dT%H:%M:%SZ")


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
        return RecordingInfo(run.id, run.path, run.size, _started_at(run.id), False, None, True)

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
                    for topic, (name, data) in zip(_TOPICS, schemas, strict=True)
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
            atexit.register(self._stop_at_exit)
            log.info("recording %s to %s", recording_id, path)
            return RecordingInfo(
                recording_id, path, run.size, _started_at(recording_id), False, None, True
            )

    def _create_file(self, started: datetime) -> tuple[str, Path, IO[bytes]]:
        for _ in range(8):
            recording_id = f"{started:%Y%m%dT%H%M%SZ}-{secrets.token_hex(3)}"
            path = self.directory / f"{recording_id}{_SUFFIX}"
            try:
                file = open(path, "xb")  # noqa: SIM115 (kept open for the run, closed by _finish)
            except FileExistsError:
                continue
            # held until the file is closed (or the process dies): list_recordings tells a
            # recording being written from a killed one by it
            fcntl.flock(file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return recording_id, path, file
        raise RecorderError(f"could not create a new recording file in {self.directory}")

    def stop_run(self) -> RecordingInfo | None:
        """Drain the queue, write the summary and footer, close the file.

        Returns the finished recording, or None when nothing was being recorded (so a second
        call does nothing). Raises RecorderError when the writer failed during the run (the
        file is then closed as it was: readable like a killed recording).
        """
        with self._state_lock:
            run = self._run
            if run is None:
                return None
            with self._lock:
                run.closing = True
                run.queue.put(None)
            if run.thread is not None:
                run.thread.join()
            self._run = None
            atexit.unregister(self._stop_at_exit)
            self._written_before += run.written
            self._dropped_before += run.dropped + run.rejected
            self._last_size = run.size
            dropped = run.dropped + run.rejected
            if run.error is not None:
                raise RecorderError(f"recording {run.id} failed: {run.error}") from run.error
            log.info(
                "recording %s finished: %d ticks, %d events, %d dropped, %d bytes",
                run.id,
                run.sequences[_TICK],
                run.sequences[_EVENT],
                dropped,
                run.size,
            )
            return _describe(run.path)

    def _stop_at_exit(self) -> None:
        try:
            self.stop_run()
        except RecorderError:
            log.exception("recorder: stopping the run at exit")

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
                    "recording %s: a %s message not recorded: %s", run.id, _TOPICS[channel], exc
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


# --- listing ---------------------------------------------------------------------------------


def list_recordings(directory: str | os.PathLike[str]) -> list[RecordingInfo]:
    """The recordings in ``directory``, oldest first (files named ``<id>.mcap`` only)."""
    root = Path(directory)
    if not root.is_dir():
        return []
    found = [
        _describe(p)
        for p in root.iterdir()
        if p.suffix == _SUFFIX and RECORDING_ID_PATTERN.fullmatch(p.stem) and p.is_file()
    ]
    return sorted(found, key=lambda info: info.id)


def open_recording(directory: str | os.PathLike[str], recording_id: str) -> RecordingInfo:
    """The recording ``recording_id`` in ``directory``.

    Raises InvalidRecordingIdError (a ValueError) for anything that is not a recording id
    (so no path can be smuggled in), FileNotFoundError when there is no such recording.
    """
    if not isinstance(recording_id, str) or not RECORDING_ID_PATTERN.fullmatch(recording_id):
        raise InvalidRecordingIdError(
            f"invalid recording id {recording_id!r}: expected YYYYMMDDTHHMMSSZ-xxxxxx"
        )
    path = Path(directory) / f"{recording_id}{_SUFFIX}"
    if not path.is_file():
        raise FileNotFoundError(f"no recording {recording_id} in {directory}")
    return _describe(path)


def _describe(path: Path) -> RecordingInfo:
    with open(path, "rb") as f:
        # the lock first: a writer that finishes after this still shows as complete below,
        # never as neither complete nor recording
        locked = _locked(f)
        size = os.fstat(f.fileno()).st_size
        footer = _read_footer(f, size)
        ticks = None
        if footer is not None:
            try:
                ticks = _tick_count(f, footer, size)
            except Exception:  # a damaged summary: the count is just not cheap to know
                ticks = None
        recording = footer is None and locked
    return RecordingInfo(
        id=path.stem,
        path=path,
        size_bytes=size,
        started_at=_started_at(path.stem),
        complete=footer is not None,
        tick_count=ticks,
        recording=recording,
    )


def _locked(f: IO[bytes]) -> bool:
    """Whether a Recorder holds the file's write lock (it is writing the file)."""
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return False


def _read_footer(f: IO[bytes], size: int) -> Footer | None:
    """The footer when the file ends with one (a finished recording), else None."""
    if size < len(_MAGIC) + _FOOTER_TAIL:
        return None
    f.seek(size - _FOOTER_TAIL)
    tail = f.read(_FOOTER_TAIL)
    opcode, length = struct.unpack_from("<BQ", tail)
    if opcode != Opcode.FOOTER or length != 20 or tail[-len(_MAGIC) :] != _MAGIC:
        return None
    footer: Footer = Footer.read(_stream(tail[9:29]))
    return footer


def _tick_count(f: IO[bytes], footer: Footer, size: int) -> int | None:
    """/tick messages from the statistics, found through the summary offsets (a few reads)."""
    if footer.summary_offset_start == 0:
        return None
    groups: dict[int, SummaryOffset] = {}
    footer_start = size - _FOOTER_TAIL
    for opcode, body in _records(f, footer.summary_offset_start, footer_start):
        if opcode == Opcode.SUMMARY_OFFSET:
            offset: SummaryOffset = SummaryOffset.read(_stream(body))
            groups[offset.group_opcode] = offset
    channels, stats = groups.get(Opcode.CHANNEL), groups.get(Opcode.STATISTICS)
    if channels is None or stats is None:
        return None
    tick_ids = set()
    for opcode, body in _records(
        f, channels.group_start, channels.group_start + channels.group_length
    ):
        if opcode == Opcode.CHANNEL:
            channel: Channel = Channel.read(_stream(body))
            if channel.topic == TICK_TOPIC:
                tick_ids.add(channel.id)
    for opcode, body in _records(f, stats.group_start, stats.group_start + stats.group_length):
        if opcode == Opcode.STATISTICS:
            statistics: Statistics = Statistics.read(_stream(body))
            return sum(statistics.channel_message_counts.get(i, 0) for i in tick_ids)
    return None


# --- reading ---------------------------------------------------------------------------------


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _records(f: IO[bytes], start: int, end: int) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each whole record in [start, end); stops at the first torn one."""
    f.seek(start)
    pos = start
    while pos + 9 <= end:
        head = f.read(9)
        if len(head) < 9:
            return
        opcode, length = struct.unpack("<BQ", head)
        if length > end - pos - 9:
            return
        body = f.read(length)
        if len(body) < length:
            return
        pos += 9 + length
        yield opcode, body


class _Scan:
    """Messages of one topic in a recording, finished or not; see ReadResult for the fields."""

    def __init__(self, path: str | os.PathLike[str], topic: str) -> None:
        self.path = Path(path)
        self.topic = topic
        self.complete = False
        self.ignored_bytes = 0

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        """(log_time, sequence, data) of each message, in log-time order."""
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if _read_footer(f, size) is not None:
                f.seek(0)
                reader = make_reader(f, validate_crcs=True)
                try:
                    summary = reader.get_summary()
                except Exception as exc:  # a damaged summary: the data section may be fine
                    log.warning("%s: unreadable summary (%s); scanning the records", self.path, exc)
                    summary = None
                if summary is not None and summary.chunk_indexes:
                    self.complete = True
                    for _, _, message in reader.iter_messages(topics=[self.topic]):
                        yield message.log_time, message.sequence, message.data
                    return
            yield from self._records_of(f, size)

    def _records_of(self, f: IO[bytes], size: int) -> Iterator[tuple[int, int, bytes]]:
        """The truncated-file path: record by record, up to the first torn or bad record."""
        f.seek(0)
        if f.read(len(_MAGIC)) != _MAGIC:
            if size < len(_MAGIC):  # killed before the magic reached the disk
                self.ignored_bytes = size
                return
            raise ValueError(f"{self.path} is not an MCAP file")
        wanted: set[int] = set()
        good_end = len(_MAGIC)
        for opcode, body in _records(f, good_end, size):
            try:
                if opcode == Opcode.CHUNK:
                    chunk: Chunk = Chunk.read(_stream(body))
                    records = breakup_chunk(chunk, validate_crc=True)
                elif opcode in (Opcode.CHANNEL, Opcode.MESSAGE, Opcode.SCHEMA):
                    records = [_parse(opcode, body)]
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    good_end = size  # the data section ended: nothing is missing
                    break
                elif opcode == 0:  # not an opcode: zeros after a crash, or garbage
                    break
                else:
                    records = []
            except Exception as exc:  # a whole record that does not parse: damaged, stop here
                log.warning("%s: damaged record at byte %d: %s", self.path, good_end, exc)
                break
            good_end += 9 + len(body)
            for record in records:
                if isinstance(record, Channel) and record.topic == self.topic:
                    wanted.add(record.id)
                elif isinstance(record, Message) and record.channel_id in wanted:
                    yield record.log_time, record.sequence, record.data
        self.ignored_bytes = size - good_end


def _parse(opcode: int, body: bytes) -> Channel | Message | Schema:
    if opcode == Opcode.CHANNEL:
        channel: Channel = Channel.read(_stream(body))
        return channel
    if opcode == Opcode.MESSAGE:
        message: Message = Message.read(_stream(body), len(body))
        return message
    schema: Schema = Schema.read(_stream(body))
    return schema


def _read(path: str | os.PathLike[str], topic: str) -> ReadResult:
    scan = _Scan(path, topic)
    messages = tuple(RecordedMessage(t, seq, json.loads(data)) for t, seq, data in scan)
    return ReadResult(messages, scan.complete, scan.ignored_bytes)


def read_ticks(path: str | os.PathLike[str]) -> ReadResult:
    """All /tick messages of a recording, finished or killed (see ReadResult)."""
    return _read(path, TICK_TOPIC)


def read_events(path: str | os.PathLike[str]) -> ReadResult:
    """All /event messages of a recording, finished or killed."""
    return _read(path, EVENT_TOPIC)


def read_config(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The /config message (``{"run": {...}, "config": {...}}``), None if it is missing."""
    messages = _read(path, CONFIG_TOPIC).messages
    return messages[0].data if messages else None


# --- CSV -------------------------------------------------------------------------------------


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    """Nested dicts as ``a.b``, lists as ``name[0]``, ``name[1]``..., leaves as they are."""
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else str(key), out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _flatten(item, f"{prefix}[{i}]", out)
    else:
        out[prefix] = value
    return out


def _cell(value: Any) -> str | int | float:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return value
    return json.dumps(value, separators=(",", ":"))  # an empty list or dict


def iter_csv(path: str | os.PathLike[str]) -> Iterator[str]:
    """The /tick channel as CSV lines (each ending in "\\n"), streamed one chunk at a time.

    Columns: ``log_time_ns``, then the flattened keys of the first frame in its key order.
    Later frames fill those columns: a missing key is an empty cell, a new key is left out.
    Works on killed recordings too (up to where they were cut).
    """
    buffer = io.StringIO()
    out = csv.writer(buffer, lineterminator="\n")

    def line(row: list[Any]) -> str:
        buffer.seek(0)
        buffer.truncate()
        out.writerow(row)
        return buffer.getvalue()

    messages = iter(_Scan(path, TICK_TOPIC))
    first = next(messages, None)
    if first is None:
        yield line([_CSV_TIME_COLUMN])
        return
    columns = list(_flatten(json.loads(first[2]), "", {}))
    with_time = _CSV_TIME_COLUMN not in columns
    yield line([_CSV_TIME_COLUMN, *columns] if with_time else columns)
    for t, _, data in chain([first], messages):
        flat = _flatten(json.loads(data), "", {})
        row = [_cell(flat.get(c)) for c in columns]
        yield line([t, *row] if with_time else row)
