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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hd2ctl.messages import Event, Frame, event_record, json_schema
from hd2ctl.messages.events import event_record_schema
from hd2ctl.recordings.writer import Recorder, config_message_schema

__all__ = ["TAIL_S", "RecordingSwitch"]

log = logging.getLogger(__name__)

TAIL_S = 1.0  # recorded after leaving RUNNING
_RUNNING = "RUNNING"


class RecordingSwitch:
    """``t0_unix_ns``: the Unix time, ns, of service time 0 (``ControlService.t0_unix_ns``):
    a frame or event at service time ``t`` is logged at ``t0_unix_ns + t * 1e9``, so tools
    show the run's real date and time. Called from one thread only (the frame sink's)."""

    def __init__(
        self,
        directory: Path,
        config: Mapping[str, Any],
        *,
        t0_unix_ns: int,
        config_schema: Mapping[str, Any] | None = None,
    ) -> None:
        self.directory = directory
        self._t0_ns = t0_unix_ns
        self._config = dict(config)
        # every channel's schema generated from the message set (the configuration's from
        # its own model): Foxglove, and any reader, sees every field's name
        self.recorder = Recorder(
            directory,
            tick_schema=json_schema(Frame, title="hd2ctl tick"),
            event_schema=event_record_schema(),
            config_schema=None if config_schema is None else config_message_schema(config_schema),
        )
        self._recording = False
        self._left_running_at: float | None = None  # service time of the exit from RUNNING

    def event(self, event: Event) -> None:
        """A transition into RUNNING opens a recording (the event is its first); one out of
        it starts the tail; every event is written while recording."""
        try:
            change = event.state
            if change is not None and change.to == _RUNNING and not self._recording:
                info = self.recorder.start_run(self._config, t_ns=self._t_ns(event.t))
                self._recording, self._left_running_at = True, None
                log.info("recording %s", info.path)
            elif change is not None and change.to == _RUNNING:
                self._left_running_at = None  # back in RUNNING within the tail: one file
            elif change is not None and change.from_ == _RUNNING:
                self._left_running_at = event.t
            if self._recording:
                self.recorder.write_event(self._t_ns(event.t), event_record(event))
        except Exception:  # a recording failure must never stop the service
            log.exception("recording failed")

    def tick(self, frame: Frame, encoded: bytes) -> None:
        """One frame with its encoding (written as it is): recorded while recording; the
        first one past the tail closes the recording."""
        if not self._recording:
            return
        try:
            self.recorder.write_tick(self._t_ns(frame.t), encoded)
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

    def close(self) -> None:
        """Finish the current run (summary and footer) and wait for every file to be done."""
        try:
            self.recorder.stop_run()
        except Exception:
            log.exception("recording failed")
        self.recorder.join(10)
