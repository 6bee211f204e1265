"""The recordings in a directory: which there are, how large, whether finished, being
written or cut short (docs/recordings.md, "Listing")."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Statistics, SummaryOffset

from hd2ctl.recordings.format import (
    FOOTER_TAIL,
    RECORDING_ID_PATTERN,
    SUFFIX,
    TICK_TOPIC,
    InvalidRecordingIdError,
    RecordingInfo,
    read_footer,
    records,
    started_at,
    stream,
)

__all__ = ["describe", "list_recordings", "open_recording"]


def list_recordings(directory: str | os.PathLike[str]) -> list[RecordingInfo]:
    """The recordings in ``directory``, oldest first (files named ``<id>.mcap`` only): by the
    start time in the id, then by the time the file was last written."""
    root = Path(directory)
    if not root.is_dir():
        return []
    found = []
    for p in root.iterdir():
        if p.suffix != SUFFIX or not RECORDING_ID_PATTERN.fullmatch(p.stem) or not p.is_file():
            continue
        try:
            found.append((p.stem[:16], p.stat().st_mtime_ns, describe(p)))
        except FileNotFoundError:  # deleted meanwhile (the retention limit)
            continue
    # ids are to the second: files of one second (a run split by size) in the order they
    # were last written, which is the order they were made in
    return [info for _, _, info in sorted(found, key=lambda f: (f[0], f[1]))]


def open_recording(directory: str | os.PathLike[str], recording_id: str) -> RecordingInfo:
    """The recording ``recording_id`` in ``directory``.

    Raises InvalidRecordingIdError (a ValueError) for anything that is not a recording id
    (so no path can be smuggled in), FileNotFoundError when there is no such recording.
    """
    if not isinstance(recording_id, str) or not RECORDING_ID_PATTERN.fullmatch(recording_id):
        raise InvalidRecordingIdError(
            f"invalid recording id {recording_id!r}: expected YYYYMMDDTHHMMSSZ-xxxxxx"
        )
    path = Path(directory) / f"{recording_id}{SUFFIX}"
    if not path.is_file():
        raise FileNotFoundError(f"no recording {recording_id} in {directory}")
    return describe(path)


def describe(path: Path) -> RecordingInfo:
    with open(path, "rb") as f:
        # the lock first: a writer that finishes after this still shows as complete below,
        # never as neither complete nor recording
        locked = _locked(f)
        size = os.fstat(f.fileno()).st_size
        footer = read_footer(f, size)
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
        started_at=started_at(path.stem),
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


def _tick_count(f: IO[bytes], footer: Footer, size: int) -> int | None:
    """/tick messages from the statistics, found through the summary offsets (a few reads)."""
    if footer.summary_offset_start == 0:
        return None
    groups: dict[int, SummaryOffset] = {}
    footer_start = size - FOOTER_TAIL
    for opcode, body in records(f, footer.summary_offset_start, footer_start):
        if opcode == Opcode.SUMMARY_OFFSET:
            offset: SummaryOffset = SummaryOffset.read(stream(body))
            groups[offset.group_opcode] = offset
    channels, stats = groups.get(Opcode.CHANNEL), groups.get(Opcode.STATISTICS)
    if channels is None or stats is None:
        return None
    tick_ids = set()
    for opcode, body in records(
        f, channels.group_start, channels.group_start + channels.group_length
    ):
        if opcode == Opcode.CHANNEL:
            channel: Channel = Channel.read(stream(body))
            if channel.topic == TICK_TOPIC:
                tick_ids.add(channel.id)
    for opcode, body in records(f, stats.group_start, stats.group_start + stats.group_length):
        if opcode == Opcode.STATISTICS:
            statistics: Statistics = Statistics.read(stream(body))
            return sum(statistics.channel_message_counts.get(i, 0) for i in tick_ids)
    return None
