"""Recording runs: the glue between the control loop and the recorder.

A run is recorded from the tick the service enters RUNNING until one second after it leaves
it (so the stop, the e-stop or the fault and what followed are in the file). The producer, the
control process's frame sink (runtime/worker.py), hands on what the loop thread queued, in the
loop's order, with each frame's JSON; it only puts frames and events on a queue
(:meth:`RecordingFeed.tick`, never blocking). The feed's own thread starts and stops runs
(file creation, the final summary) and hands items to the
:class:`~hd2ctl.runtime.recorder.Recorder`, whose writer thread writes them.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from hd2ctl.messages import Event, Frame, event_record, json_schema
from hd2ctl.messages.events import event_record_schema
from hd2ctl.recordings.writer import Recorder, config_message_schema
from hd2ctl.runtime.telemetry import drain

log = logging.getLogger(__name__)

TAIL_S = 1.0  # recorded after leaving RUNNING
POLL_S = 0.01  # the feed thread looks at its queue this often


class RecordingFeed:
    """``t0_unix_ns``: the Unix time, ns, of service time 0 (``ControlService.t0_unix_ns``):
    a frame or event at service time ``t`` is logged at ``t0_unix_ns + t * 1e9``, so tools
    show the run's real date and time (docs/recordings.md)."""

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
        # every channel's schema generated from the message set (the configuration's from
        # its own model): Foxglove, and any reader, sees every field's name
        self.recorder = Recorder(
            directory,
            tick_schema=json_schema(Frame, title="hd2ctl tick"),
            event_schema=event_record_schema(),
            config_schema=None if config_schema is None else config_message_schema(config_schema),
        )
        self._config = dict(config)
        self._queue: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._main, name="hd2ctl-recording", daemon=True)
        self._thread.start()
        self.dropped_before_start = 0

    # --- the producer's side (TickSink): never blocks ----------------------------------------
    def tick(self, frame: Frame, encoded: bytes) -> None:
        """Queue one frame with its encoding, which the recorder writes as it is (the
        control process's frame sink encodes every frame once, for the API process and for
        this)."""
        self._queue.put(("tick", (frame, encoded)))

    def event(self, event: Event) -> None:
        self._queue.put(("event", event_record(event)))

    # --- the feed's thread ------------------------------------------------------------------
    def _items(self) -> Iterator[tuple[str, Any] | None]:
        """Everything queued, polled every 10 ms (telemetry.drain)."""
        while True:
            time.sleep(POLL_S)
            yield from drain(self._queue)

    def _main(self) -> None:
        rec = self.recorder
        recording = False
        left_running_at: float | None = None
        for item in self._items():
            if item is None:
                break
            kind, data = item
            try:
                if kind == "tick":
                    frame, encoded = data
                    t = frame.t
                    running = frame.state == "RUNNING"
                    if running and not recording:
                        info = rec.start_run(self._config, t_ns=self._t_ns(t))
                        recording, left_running_at = True, None
                        log.info("recording %s", info.path)
                    elif recording and not running:
                        left_running_at = t if left_running_at is None else left_running_at
                        if t - left_running_at > TAIL_S:
                            rec.write_tick(self._t_ns(t), encoded)
                            done = rec.stop_run()
                            recording = False
                            if done is not None:
                                log.info("recording %s closed", done.id)
                            continue
                    elif running:
                        left_running_at = None
                    if recording:
                        rec.write_tick(self._t_ns(t), encoded)
                elif kind == "event" and recording:
                    rec.write_event(self._t_ns(float(data["t"])), data)
            except Exception:  # a recording failure must never stop the service
                log.exception("recording failed")
        rec.stop_run()

    def _t_ns(self, t: float) -> int:
        return self._t0_ns + round(t * 1e9)

    @property
    def current_id(self) -> str | None:
        cur = self.recorder.current
        return None if cur is None else cur.id

    def close(self) -> None:
        """Finish the current run (summary and footer) and stop the thread."""
        self._queue.put(None)
        self._thread.join(10)
