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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from queue import Empty, SimpleQueue
from typing import IO, Any, Final, Literal, Protocol

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from hd2ctl import __version__
from hd2ctl.messages import RecordingAction, RecordingNotice, encode
from hd2ctl.recordings.format import SUFFIX, TOPICS, RecordingInfo, started_at
from hd2ctl.recordings.listing import describe, list_recordings

__all__ = [
    "ChannelSpec",
    "Limits",
    "Recorder",
    "RecorderError",
    "RecorderStats",
    "config_message_schema",
    "free_bytes",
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
    to the OS; last_flush_age_s: seconds since the writer last flushed, None when not recording
    (or the writer failed); failures: runs whose writer failed (or whose file could not be
    created); splits: files closed for a size or age limit with the run going on in a new one;
    removed: files deleted by the retention limit; refused: runs not recorded for lack of
    free space.
    """

    written: int
    dropped: int
    queue_max: int
    bytes: int
    last_flush_age_s: float | None
    failures: int = 0
    splits: int = 0
    removed: int = 0
    refused: int = 0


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


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """A channel beyond /tick, /event and /config: its topic, its schema's name and the JSON
    Schema of its messages (Foxglove's well-known schemas use their own names,
    e.g. ``foxglove.PoseInFrame``)."""

    topic: str
    schema_name: str
    schema: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class Limits:
    """How big a recording may grow (docs/recordings.md, "Limits"); 0 turns a limit off.

    max_file_bytes, max_file_s: a run's file is closed (with its summary and footer) and the
    run goes on in a new file once it reaches this size or age, as rosbag2's
    ``--max-bag-size`` / ``--max-bag-duration``. max_total_bytes: when a file is closed and
    when a run starts, the oldest recordings not being written are deleted until the
    directory's recordings take at most this much. min_free_bytes: a run does not start when
    the file system has less free space than this, and a file being written is closed
    (complete) when the free space falls below it.
    """

    max_file_bytes: int = 0
    max_file_s: float = 0.0
    max_total_bytes: int = 0
    min_free_bytes: int = 0

    def __post_init__(self) -> None:
        for name in ("max_file_bytes", "max_file_s", "max_total_bytes", "min_free_bytes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class _Run:
    """The mutable state of one run, shared by the producers and the writer thread.

    Producers change ``accepted``, ``sequences`` and ``dropped`` under Recorder._lock; the
    writer thread alone changes ``taken``, the flush times, ``size``, ``written`` and, at a
    split, the file (``id``, ``path``, ``file``, ``writer``, ``part``).
    """

    def __init__(self, n_channels: int, config: Mapping[str, Any], t0: int) -> None:
        self.id = ""
        self.run_id = ""  # the id of the run's first file
        self.part = 0
        self.path = Path()
        self.file: IO[bytes] | None = None
        self.writer: _McapWriter | None = None
        self.channel_ids: tuple[int, ...] = ()
        self.config = config
        self.t0 = t0
        self.last_t = t0
        self.queue: SimpleQueue[_Item | None] = SimpleQueue()
        self.thread: threading.Thread | None = None
        self.closing = False  # stop_run has queued the end marker
        self.stopped = False  # the writer has taken it
        self.failed = False
        self.error: BaseException | None = None
        self.accepted = 0
        self.taken = 0
        self.sequences = [0] * n_channels  # write_* calls per channel, dropped ones included
        self.dropped = 0  # by producers (queue full, writer failed)
        self.rejected = 0  # by the writer (not JSON-serialisable, or after it failed)
        self.dropped_logged = 0
        self.written = 0
        self.size = 0
        self.bytes_before = 0  # bytes of the run's earlier files
        now = time.monotonic()
        self.opened = now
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
    channels
        More channels, each written with :meth:`write_message` (the service's Foxglove
        channels, recordings/foxglove.py).
    limits
        File size and age at which a run goes on in a new file, the directory's size limit
        and the free space a run needs (:class:`Limits`; none by default).
    on_notice
        Called with a :class:`~hd2ctl.messages.RecordingNotice` when a file is opened,
        split, closed or deleted, when a run is refused and when the writer fails; from the
        writer thread or the caller of start_run/stop_run. It must not block (the service
        queues it for the loop, which makes it an event).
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

    Call :meth:`write_tick`, :meth:`write_event` and :meth:`write_message` from the control
    loop: they never block on the writer and return False when the item was not recorded.
    Call :meth:`start_run` and :meth:`stop_run` from elsewhere: stop_run waits for the queue
    to drain.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        tick_schema: Mapping[str, Any] | None = None,
        event_schema: Mapping[str, Any] | None = None,
        config_schema: Mapping[str, Any] | None = None,
        channels: Sequence[ChannelSpec] = (),
        limits: Limits | None = None,
        on_notice: Callable[[RecordingNotice], None] | None = None,
        queue_size: int = 4096,
        flush_interval_s: float = 0.2,
        fsync_interval_s: float = 0.5,
        chunk_size: int = 256 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
    ) -> None:
        schema = dict(DEFAULT_TICK_SCHEMA if tick_schema is None else tick_schema)
        if schema.get("type") != "object":
            raise ValueError('tick_schema must describe an object: {"type": "object", ...}')
        base = (
            (TOPICS[_TICK], "hd2ctl.Tick", schema),
            (TOPICS[_EVENT], "hd2ctl.Event", event_schema or _EVENT_SCHEMA),
            (TOPICS[_CONFIG], "hd2ctl.Config", config_schema or _CONFIG_SCHEMA),
        )
        self._channels: tuple[tuple[str, str, bytes], ...] = tuple(
            (topic, name, json.dumps(data, separators=(",", ":")).encode())
            for topic, name, data in (
                *base,
                *((c.topic, c.schema_name, c.schema) for c in channels),
            )
        )
        topics = [c[0] for c in self._channels]
        if len(set(topics)) != len(topics):
            raise ValueError(f"two channels share a topic: {topics}")
        self._topic_index = {topic: i for i, topic in enumerate(topics)}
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
        self.limits = limits or Limits()
        self._on_notice = on_notice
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
        self._failures = 0
        self._splits = 0
        self._removed = 0
        self._refused = 0
        self.last_error: str | None = None  # the last failure or refusal, in words
        self._finishing: list[_Run] = []  # stopped, their writer still finishing the file
        atexit.register(self._stop_at_exit)

    # -- the control loop's side -----------------------------------------------------------

    def write_tick(self, t_ns: int, frame: Mapping[str, Any] | bytes) -> bool:
        """Queue one tick frame (JSON-serialisable values) for /tick at log time ``t_ns``.

        ``frame`` may also be the frame already encoded as compact JSON (UTF-8 bytes, NaN
        and infinities as null, as ``hd2ctl.messages.encode`` gives it): it is recorded
        as it is, not encoded again. Returns True when queued, False when not recording or
        dropped (queue full, or the writer failed).
        """
        return self._submit(_TICK, t_ns, frame)

    def write_event(self, t_ns: int, event: Mapping[str, Any]) -> bool:
        """Queue one event, ``{"kind": str, ...free fields}``, for /event at ``t_ns``."""
        kind = event.get("kind")
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"an event needs a non-empty string 'kind', got {kind!r}")
        return self._submit(_EVENT, t_ns, event)

    def write_message(self, topic: str, t_ns: int, message: Mapping[str, Any] | bytes) -> bool:
        """Queue one message for one of the ``channels`` given at construction (KeyError for
        a topic that is not one); like :meth:`write_tick` otherwise."""
        return self._submit(self._topic_index[topic], t_ns, message)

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
        """The file being written, if any (None once the writer has failed)."""
        run = self._run
        if run is None or run.failed or not run.id:
            return None
        return RecordingInfo(run.id, run.path, run.size, started_at(run.id), False, None, True)

    @property
    def failed(self) -> bool:
        """The run being recorded has lost its writer (the rest of it is dropped)."""
        run = self._run
        return run is not None and run.failed

    def start_run(self, config: Mapping[str, Any], *, t_ns: int) -> RecordingInfo:
        """Open a new recording, write /config (``config`` and run metadata) at ``t_ns``.

        Raises RecorderError when a run is already being recorded or the file system has
        less free space than ``limits.min_free_bytes`` (a ``refused`` notice), and
        ValueError/TypeError when ``config`` is not JSON-serialisable or ``t_ns`` is not a
        uint64.
        """
        t0 = _check_t_ns(t_ns)
        _encode(config)  # not JSON-able: raise before any file exists
        with self._state_lock:
            if self._run is not None:
                raise RecorderError(f"already recording {self._run.id}; stop_run first")
            self.directory.mkdir(parents=True, exist_ok=True)
            self._apply_retention(exclude=None)
            free = free_bytes(self.directory)
            need = self.limits.min_free_bytes
            if need and free is not None and free < need:
                reason = (
                    f"{free / 1e6:.1f} MB free in {self.directory}, below the "
                    f"{need / 1e6:.1f} MB a run needs (record_min_free_mb)"
                )
                self._refused += 1
                self.last_error = f"not recorded: {reason}"
                log.error("recording refused: %s", reason)
                self._notify("refused", "", reason)
                raise RecorderError(f"not recording: {reason}")
            run = _Run(len(self._channels), config, t0)
            try:
                self._open_file(run, t0)
            except OSError as exc:
                self._failures += 1
                self.last_error = f"could not open a recording: {exc}"
                log.error("recording: could not open a file in %s: %s", self.directory, exc)
                self._notify("failed", "", str(exc))
                raise RecorderError(
                    f"could not open a recording in {self.directory}: {exc}"
                ) from exc
            run.thread = threading.Thread(
                target=self._writer_main, args=(run,), name=f"recorder-{run.id}", daemon=True
            )
            run.thread.start()
            self._run = run
            self.last_error = None
            self._notify("started", run.id, str(run.path))
            return RecordingInfo(run.id, run.path, run.size, started_at(run.id), False, None, True)

    def _open_file(self, run: _Run, t_ns: int) -> None:
        """Create the run's next file: header, schemas, channels, ``hd2ctl.run`` metadata,
        /config at ``t_ns``; flushed and fsynced (with its directory) before it returns."""
        wall = time.time_ns()
        started = datetime.fromtimestamp(wall / 1e9, UTC)
        recording_id, path, file = self._create_file(started)
        try:
            run_meta: dict[str, Any] = {
                "id": recording_id,
                "started_at": started.isoformat(timespec="microseconds"),
                "started_at_unix_ns": wall,
                "t0_ns": t_ns,
                "run_id": run.run_id or recording_id,
                "part": run.part,
                "hd2ctl_version": __version__,
                "mcap_library": LIBRARY_IDENTIFIER,
                "python": platform.python_version(),
                "host": platform.node(),
            }
            config_data = _encode({"run": run_meta, "config": run.config})
            writer: _McapWriter = Writer(
                file, chunk_size=self._chunk_size, compression=self._compression
            )
            writer.start(profile="", library=f"hd2ctl/{__version__}; {LIBRARY_IDENTIFIER}")
            channel_ids = tuple(
                writer.register_channel(
                    topic,
                    MessageEncoding.JSON,
                    writer.register_schema(name, SchemaEncoding.JSONSchema, data),
                )
                for topic, name, data in self._channels
            )
            writer.add_metadata(
                "hd2ctl.run", {k: str(v) for k, v in run_meta.items() if k != "host"}
            )
            sequence = run.sequences[_CONFIG]
            writer.add_message(channel_ids[_CONFIG], t_ns, config_data, t_ns, sequence % _U32)
            writer.flush()
            os.fsync(file.fileno())
            _fsync_directory(self.directory)
        except BaseException:
            file.close()
            path.unlink(missing_ok=True)
            raise
        run.id, run.path, run.file, run.writer, run.channel_ids = (
            recording_id,
            path,
            file,
            writer,
            channel_ids,
        )
        run.run_id = run.run_id or recording_id
        run.sequences[_CONFIG] += 1
        run.written += 1
        run.size = run.fsync_size = file.tell()
        run.opened = run.last_flush = run.last_fsync = time.monotonic()
        self._last_size = run.size
        log.info("recording %s to %s", recording_id, path)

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
            run.bytes_before + run.size,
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
        common = {
            "queue_max": self._queue_max,
            "failures": self._failures,
            "splits": self._splits,
            "removed": self._removed,
            "refused": self._refused,
        }
        if run is None:
            return RecorderStats(
                written=self._written_before,
                dropped=self._dropped_before,
                bytes=self._last_size,
                last_flush_age_s=None,
                **common,
            )
        return RecorderStats(
            written=self._written_before + run.written,
            dropped=self._dropped_before + run.dropped + run.rejected,
            bytes=run.size,
            last_flush_age_s=None if run.failed else max(0.0, time.monotonic() - run.last_flush),
            **common,
        )

    def _notify(self, action: RecordingAction, recording_id: str, reason: str) -> None:
        if self._on_notice is None:
            return
        try:
            self._on_notice(RecordingNotice(action, recording_id, reason))
        except Exception:  # the notice is news, never a reason to stop writing
            log.exception("recorder: on_notice failed")

    # -- limits ------------------------------------------------------------------------------

    def _apply_retention(self, exclude: Path | None) -> None:
        """Delete the oldest recordings not being written until the directory's recordings
        take at most ``limits.max_total_bytes`` (each deletion logged and notified)."""
        limit = self.limits.max_total_bytes
        if not limit:
            return
        found = list_recordings(self.directory)
        total = sum(r.size_bytes for r in found)
        for info in found:  # oldest first
            if total <= limit:
                return
            if info.recording or info.path == exclude:
                continue
            try:
                info.path.unlink()
            except FileNotFoundError:
                total -= info.size_bytes
                continue
            except OSError as exc:
                log.warning("recording retention: could not delete %s: %s", info.path, exc)
                continue
            total -= info.size_bytes
            self._removed += 1
            reason = (
                f"{info.size_bytes} bytes freed: the recordings took more than "
                f"{limit / 1e6:.1f} MB (record_max_total_mb)"
            )
            log.warning("recording retention: deleted %s, %s", info.path.name, reason)
            self._notify("removed", info.id, reason)

    def _file_full(self, run: _Run, now: float) -> bool:
        """The file has reached its size or age limit: the run goes on in a new one."""
        lim = self.limits
        return bool(
            (lim.max_file_bytes and run.size >= lim.max_file_bytes)
            or (lim.max_file_s and now - run.opened >= lim.max_file_s)
        )

    def _low_space(self) -> str | None:
        need = self.limits.min_free_bytes
        if not need:
            return None
        free = free_bytes(self.directory)
        if free is None or free >= need:
            return None
        return f"{free / 1e6:.2f} MB free, below {need / 1e6:.2f} MB (record_min_free_mb)"

    # -- the writer thread -----------------------------------------------------------------

    def _writer_main(self, run: _Run) -> None:
        try:
            reason = self._write_until_stopped(run)
            self._finish(run)
            if reason is None:
                self._notify("stopped", run.id, "run ended")
            else:
                self.last_error = f"recording {run.id} stopped: {reason}"
                log.error(
                    "recording %s stopped: %s; the rest of the run is dropped", run.id, reason
                )
                self._notify("stopped", run.id, reason)
                self._after_failure(run)
        except BaseException as exc:  # disk full, I/O error: keep the loop going, report
            run.error = exc
            self._failures += 1
            self.last_error = f"recording {run.id} failed: {exc}"
            log.error(
                "recording %s: the writer failed (%s); the file is kept as written so far, "
                "the rest of the run is dropped",
                run.id,
                exc,
                exc_info=log.isEnabledFor(logging.DEBUG),
            )
            self._notify("failed", run.id, f"{type(exc).__name__}: {exc}")
            self._after_failure(run)
        finally:
            self._settle(run)

    def _after_failure(self, run: _Run) -> None:
        """Close the file at once (its lock goes with it: the listing no longer says it is
        being written), then count what comes until stop_run as dropped."""
        run.failed = True
        if run.file is not None:
            with contextlib.suppress(OSError):
                run.file.close()
        if not run.stopped:
            self._discard_until_stopped(run)

    def _write_until_stopped(self, run: _Run) -> str | None:
        """Write until stop_run's marker (None) or until the free space runs below the limit
        (the reason, the file then finished and closed)."""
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
                    return None
                run.taken += 1
                self._write_item(run, item)
            now = time.monotonic()
            if now >= next_flush:
                self._flush(run, now)
                next_flush = now + self._flush_interval
                low = self._low_space()
                if low is not None:
                    return low
                if self._file_full(run, now):
                    self._split(run)
                    next_flush = run.last_flush + self._flush_interval

    def _split(self, run: _Run) -> None:
        """Finish the file (summary, footer) and go on in a new one, same run."""
        old = run.id
        self._finish(run)
        run.bytes_before += run.size
        run.part += 1
        self._open_file(run, run.last_t)
        self._splits += 1
        log.info("recording %s continues in %s (part %d)", old, run.id, run.part)
        self._notify("split", run.id, f"after {old} (part {run.part})")

    def _write_item(self, run: _Run, item: _Item) -> None:
        channel, t, seq, payload = item
        try:
            data = payload if isinstance(payload, bytes) else _encode(payload)
        except (TypeError, ValueError) as exc:
            run.rejected += 1
            if run.rejected == 1:
                log.warning(
                    "recording %s: a %s message not recorded: %s",
                    run.id,
                    self._channels[channel][0],
                    exc,
                )
            return
        assert run.writer is not None
        run.writer.add_message(run.channel_ids[channel], t, data, t, seq % _U32)
        run.last_t = t
        run.written += 1

    def _flush(self, run: _Run, now: float) -> None:
        assert run.writer is not None and run.file is not None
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
        assert run.writer is not None and run.file is not None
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
        self._apply_retention(exclude=run.path)

    def _discard_until_stopped(self, run: _Run) -> None:
        while True:
            item = run.queue.get()
            if item is None:
                run.stopped = True
                return
            run.taken += 1
            run.rejected += 1


def free_bytes(directory: Path) -> int | None:
    """Bytes free for an unprivileged writer on ``directory``'s file system (None if unknown)."""
    try:
        st = os.statvfs(directory)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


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
