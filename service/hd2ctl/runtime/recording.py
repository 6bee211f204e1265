"""Recording runs, driven by the state machine's transitions (docs/recordings.md).

A run is recorded from the transition into RUNNING until one second after the transition
out of it (so the stop, the e-stop or the fault and what followed are in the file). The
control process's frame sink (runtime/worker.py), the one thread that carries the loop's
frames onward, hands every frame (with the bytes it encoded for the API process) and every
event to :class:`RecordingSwitch`, in the loop's order: the switch opens a recording when a
state event enters RUNNING, writes frames and events into it, and closes it on the first
frame past the tail. The recorder's writer thread does the writing; nothing here waits on the
disk but the file's creation (closing is left to the writer: ``stop_run(wait=False)``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

from hd2ctl.config import ServiceConfig
from hd2ctl.messages import (
    Event,
    Frame,
    RecordingHealth,
    RecordingNotice,
    event_record,
    json_schema,
)
from hd2ctl.messages.events import event_record_schema
from hd2ctl.recordings import foxglove
from hd2ctl.recordings.writer import (
    ChannelSpec,
    Limits,
    Recorder,
    RecorderError,
    config_message_schema,
    free_bytes,
)

__all__ = ["TAIL_S", "RecordingSwitch", "recording_limits"]

log = logging.getLogger(__name__)

TAIL_S = 1.0  # recorded after leaving RUNNING
_RUNNING = "RUNNING"


def recording_limits(config: ServiceConfig) -> Limits:
    """The recorder's limits from ``[service] record_*`` (MB as 10**6 bytes)."""
    s = config.service
    return Limits(
        max_file_bytes=round(s.record_max_file_mb * 1e6),
        max_file_s=s.record_max_file_s,
        max_total_bytes=round(s.record_max_total_mb * 1e6),
        min_free_bytes=round(s.record_min_free_mb * 1e6),
    )


class RecordingSwitch:
    """``t0_unix_ns``: the Unix time, ns, of service time 0 (``ControlService.t0_unix_ns``):
    a frame or event at service time ``t`` is logged at ``t0_unix_ns + t * 1e9``, so tools
    show the run's real date and time. ``limits``: file split, retention and free space
    (recordings/writer.py, Limits). ``notify``: called (from the frame sink's or the
    recorder's writer thread; it must only queue) with each of the recorder's notices: the
    control process makes each a ``recording`` event. Called from one thread only (the
    frame sink's), except :meth:`health` (any thread)."""

    def __init__(
        self,
        directory: Path,
        config: Mapping[str, Any],
        *,
        t0_unix_ns: int,
        config_schema: Mapping[str, Any] | None = None,
        limits: Limits | None = None,
        notify: Callable[[RecordingNotice], None] | None = None,
    ) -> None:
        self.directory = directory
        self._t0_ns = t0_unix_ns
        self._config = dict(config)
        # Foxglove's well-known messages beside the project's channels (docs/foxglove.md)
        self._foxglove = foxglove.FoxgloveFeed(float(self._config.get("robot", {}).get("R", 0.25)))
        # every channel's schema generated from the message set (the configuration's from
        # its own model): Foxglove, and any reader, sees every field's name
        self.recorder = Recorder(
            directory,
            channels=[
                ChannelSpec(topic, name, foxglove.schema(name)) for topic, name in foxglove.CHANNELS
            ],
            tick_schema=json_schema(Frame, title="hd2ctl tick"),
            event_schema=event_record_schema(),
            config_schema=None if config_schema is None else config_message_schema(config_schema),
            limits=limits,
            on_notice=notify,
        )
        self._recording = False
        self._left_running_at: float | None = None  # service time of the exit from RUNNING

    def event(self, event: Event) -> None:
        """A transition into RUNNING opens a recording (the event is its first); one out of
        it starts the tail; every event is written while recording."""
        try:
            change = event.state
            if change is not None and change.to == _RUNNING and not self._recording:
                try:
                    info = self.recorder.start_run(self._config, t_ns=self._t_ns(event.t))
                except RecorderError:  # refused (free space) or no file: said and notified
                    return
                self._recording, self._left_running_at = True, None
                self._foxglove.reset()
                log.info("recording %s", info.path)
            elif change is not None and change.to == _RUNNING:
                self._left_running_at = None  # back in RUNNING within the tail: one file
            elif change is not None and change.from_ == _RUNNING:
                self._left_running_at = event.t
            if self._recording:
                t_ns, record = self._t_ns(event.t), event_record(event)
                self.recorder.write_event(t_ns, record)
                topic, log_record = foxglove.log_message(record, t_ns)
                self.recorder.write_message(topic, t_ns, log_record)
        except Exception:  # a recording failure must never stop the service
            log.exception("recording failed")

    def tick(self, frame: Frame, encoded: bytes) -> None:
        """One frame with its encoding (written as it is): recorded while recording; the
        first one past the tail closes the recording."""
        if not self._recording:
            return
        try:
            t_ns = self._t_ns(frame.t)
            self.recorder.write_tick(t_ns, encoded)
            for topic, message in self._foxglove.frame(frame, t_ns):
                self.recorder.write_message(topic, t_ns, message)
            left = self._left_running_at
            if left is not None and frame.t - left > TAIL_S:
                self.recorder.stop_run(wait=False)  # the writer finishes the file
                self._recording, self._left_running_at = False, None
        except Exception:
            log.exception("recording failed")

    def _t_ns(self, t: float) -> int:
        return self._t0_ns + round(t * 1e9)

    @property
    def current_id(self) -> str | None:
        cur = self.recorder.current
        return None if cur is None else cur.id

    def health(self, *, free: bool = True) -> RecordingHealth:
        """The recorder's state and counters for the status (any thread): ``failed`` while
        the run being recorded has lost its writer, and after a run that failed or was
        refused until the next one starts; ``free``: also read the free space (a statvfs)."""
        rec = self.recorder
        stats = rec.stats()
        cur = rec.current
        state: Literal["recording", "idle", "failed"]
        if cur is not None:
            state = "recording"
        elif rec.failed or rec.last_error is not None:
            state = "failed"
        else:
            state = "idle"
        return RecordingHealth(
            state=state,
            id=None if cur is None else cur.id,
            error=rec.last_error,
            written=stats.written,
            dropped=stats.dropped,
            bytes=stats.bytes,
            failures=stats.failures,
            splits=stats.splits,
            removed=stats.removed,
            refused=stats.refused,
            free_bytes=free_bytes(self.directory) if free else None,
        )

    def close(self) -> None:
        """Finish the current run (summary and footer) and wait for every file to be done."""
        try:
            self.recorder.stop_run()
        except Exception:
            log.exception("recording failed")
        self.recorder.join(10)
