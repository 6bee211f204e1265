"""Recordings on disk, for the API: list, download (MCAP), export (CSV)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from hd2ctl.messages import RecordingEntry
from hd2ctl.recordings.csv_export import iter_csv
from hd2ctl.recordings.listing import list_recordings, open_recording


class RecordingsDir:
    """The recordings in ``directory``. Whether one is being written is read from the file
    (the recorder's lock on it, RecordingInfo.recording), not from a status snapshot that
    may be a tick behind."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    def list(self) -> list[RecordingEntry]:
        return [
            RecordingEntry(
                id=r.id,
                size_bytes=r.size_bytes,
                started_at=r.started_at,
                complete=r.complete,
                recording=r.recording,
                tick_count=r.tick_count,
                url=f"/api/recordings/{r.id}",
                csv_url=f"/api/recordings/{r.id}?format=csv",
            )
            for r in reversed(list_recordings(self.directory))
        ]

    def path(self, recording_id: str) -> Path:
        return open_recording(self.directory, recording_id).path

    def csv_lines(self, recording_id: str) -> Iterator[str]:
        return iter_csv(self.path(recording_id))
