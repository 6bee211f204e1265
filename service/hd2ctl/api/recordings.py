"""Recordings on disk, for the API: list, download (MCAP), export (CSV)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hd2ctl.runtime.recorder import iter_csv, list_recordings, open_recording


class RecordingsDir:
    """The recordings in ``directory``; ``current`` names the one being written, if any."""

    def __init__(self, directory: Path, current: Callable[[], str | None] = lambda: None) -> None:
        self.directory = directory
        self._current = current

    def list(self) -> list[dict[str, Any]]:
        current = self._current()
        return [
            {
                "id": r.id,
                "size_bytes": r.size_bytes,
                "started_at": r.started_at,
                "complete": r.complete,
                "recording": r.id == current,
                "tick_count": r.tick_count,
                "url": f"/api/recordings/{r.id}",
                "csv_url": f"/api/recordings/{r.id}?format=csv",
            }
            for r in reversed(list_recordings(self.directory))
        ]

    def path(self, recording_id: str) -> Path:
        return open_recording(self.directory, recording_id).path

    def csv_lines(self, recording_id: str) -> Iterator[str]:
        return iter_csv(self.path(recording_id))
