"""Reading recordings back, finished or killed (docs/recordings.md, "Reading"): a finished
file through its index (mcap.reader), a killed one (no summary, no footer, maybe a torn last
record) record by record up to the first incomplete or damaged record."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from hd2ctl.recordings.format import (
    CONFIG_TOPIC,
    EVENT_TOPIC,
    MAGIC,
    TICK_TOPIC,
    read_footer,
    records,
    stream,
)

__all__ = ["ReadResult", "RecordedMessage", "Scan", "read_config", "read_events", "read_ticks"]

log = logging.getLogger(__name__)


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


class Scan:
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
            if read_footer(f, size) is not None:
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
        if f.read(len(MAGIC)) != MAGIC:
            if size < len(MAGIC):  # killed before the magic reached the disk
                self.ignored_bytes = size
                return
            raise ValueError(f"{self.path} is not an MCAP file")
        wanted: set[int] = set()
        good_end = len(MAGIC)
        for opcode, body in records(f, good_end, size):
            try:
                if opcode == Opcode.CHUNK:
                    chunk: Chunk = Chunk.read(stream(body))
                    parsed = breakup_chunk(chunk, validate_crc=True)
                elif opcode in (Opcode.CHANNEL, Opcode.MESSAGE, Opcode.SCHEMA):
                    parsed = [_parse(opcode, body)]
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    good_end = size  # the data section ended: nothing is missing
                    break
                elif opcode == 0:  # not an opcode: zeros after a crash, or garbage
                    break
                else:
                    parsed = []
            except Exception as exc:  # a whole record that does not parse: damaged, stop here
                log.warning("%s: damaged record at byte %d: %s", self.path, good_end, exc)
                break
            good_end += 9 + len(body)
            for record in parsed:
                if isinstance(record, Channel) and record.topic == self.topic:
                    wanted.add(record.id)
                elif isinstance(record, Message) and record.channel_id in wanted:
                    yield record.log_time, record.sequence, record.data
        self.ignored_bytes = size - good_end


def _parse(opcode: int, body: bytes) -> Channel | Message | Schema:
    if opcode == Opcode.CHANNEL:
        channel: Channel = Channel.read(stream(body))
        return channel
    if opcode == Opcode.MESSAGE:
        message: Message = Message.read(stream(body), len(body))
        return message
    schema: Schema = Schema.read(stream(body))
    return schema


def _read(path: str | os.PathLike[str], topic: str) -> ReadResult:
    scan = Scan(path, topic)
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
