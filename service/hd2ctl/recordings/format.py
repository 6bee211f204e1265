"""The recordings' file format, shared by the writer, the reader and the listing: topics,
the recording id, the MCAP framing read by hand (docs/recordings.md, "File format")."""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import IO, Final

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Footer

__all__ = [
    "CONFIG_TOPIC",
    "EVENT_TOPIC",
    "FOOTER_TAIL",
    "MAGIC",
    "RECORDING_ID_PATTERN",
    "SUFFIX",
    "TICK_TOPIC",
    "TOPICS",
    "InvalidRecordingIdError",
    "RecordingInfo",
    "read_footer",
    "records",
    "started_at",
    "stream",
]

TICK_TOPIC: Final = "/tick"
EVENT_TOPIC: Final = "/event"
CONFIG_TOPIC: Final = "/config"
#: Channels, in registration order (channel ids 1, 2, 3 in the file).
TOPICS: Final = (TICK_TOPIC, EVENT_TOPIC, CONFIG_TOPIC)

#: A recording id: UTC start time to the second, "-", 6 lowercase hex digits. ASCII only.
RECORDING_ID_PATTERN: Final = re.compile(r"[0-9]{8}T[0-9]{6}Z-[0-9a-f]{6}")
SUFFIX: Final = ".mcap"
MAGIC: Final = b"\x89MCAP0\r\n"
FOOTER_TAIL: Final = 1 + 8 + 20 + len(MAGIC)  # footer record (opcode, length, body) + magic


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


def started_at(recording_id: str) -> str:
    """ISO 8601 UTC time encoded in a recording id ("2026-12-13T02:15:00Z")."""
    stamp = datetime.strptime(recording_id[:16], "%Y%m%dT%H%M%SZ")
    return stamp.strftime("%Y-%m-%dT%H:%M:%SZ")


def read_footer(f: IO[bytes], size: int) -> Footer | None:
    """The footer when the file ends with one (a finished recording), else None."""
    if size < len(MAGIC) + FOOTER_TAIL:
        return None
    f.seek(size - FOOTER_TAIL)
    tail = f.read(FOOTER_TAIL)
    opcode, length = struct.unpack_from("<BQ", tail)
    if opcode != Opcode.FOOTER or length != 20 or tail[-len(MAGIC) :] != MAGIC:
        return None
    footer: Footer = Footer.read(stream(tail[9:29]))
    return footer


def stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def records(f: IO[bytes], start: int, end: int) -> Iterator[tuple[int, bytes]]:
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
