"""The recorder on real files: MCAP structure, reading back, listing, CSV, overflow, stats.

Every test writes real recordings under ``tmp_path`` and reads them with the mcap library's
own readers (``make_reader``) as well as the recorder's. Nothing is mocked: the one test that
needs a stalled writer stalls it with a real frame value whose serialisation waits on an event.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import shutil
import tempfile
import threading
import time
import zlib
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, Footer, Message, MessageIndex, SummaryOffset
from mcap.stream_reader import StreamReader, breakup_chunk

from hd2ctl.recordings.csv_export import iter_csv
from hd2ctl.recordings.format import (
    CONFIG_TOPIC,
    EVENT_TOPIC,
    TICK_TOPIC,
    InvalidRecordingIdError,
    RecordingInfo,
)
from hd2ctl.recordings.listing import list_recordings, open_recording
from hd2ctl.recordings.reader import read_config, read_events, read_ticks
from hd2ctl.recordings.writer import Recorder, RecorderError, RecorderStats

T0 = 1_797_000_000_000_000_000  # an epoch time in ns, as the service passes
PERIOD_NS = 3_000_000
CONFIG = {"service": {"period": 0.003, "record_dir": "recordings"}, "controller": "io"}


def frame(i: int) -> dict[str, Any]:
    """A realistic tick frame: ~40 floats, nested dicts, a list, a bool, a string."""
    t = i * 0.003
    return {
        "i": i,
        "t": t,
        "x": {f"x{k}": 0.1 * k + 1e-3 * i for k in range(7)},
        "x_hat": {f"x{k}": 0.1 * k + 1.1e-3 * i for k in range(7)},
        "x_ref": [0.5 * k + t for k in range(7)],
        "e": [1e-3 * k - t for k in range(7)],
        "u": [1.25 + t, -1.5 + t],
        "w": [0.123456789 * k * t for k in range(10)],
        "link": {"rtt_s": 0.0021, "loss": 0.0, "state": "ok"},
        "armed": i % 2 == 0,
    }


def record(
    directory: Path, n: int, *, events_every: int = 0, **options: Any
) -> tuple[RecordingInfo, list[dict[str, Any]]]:
    """Record n ticks (and an event every events_every ticks); return the info and events."""
    rec = Recorder(directory, **options)
    rec.start_run(CONFIG, t_ns=T0)
    events = []
    for i in range(n):
        assert rec.write_tick(T0 + i * PERIOD_NS, frame(i))
        if events_every and i % events_every == 0:
            event = {"kind": "state", "to": "running" if i % 2 else "armed", "tick": i}
            assert rec.write_event(T0 + i * PERIOD_NS, event)
            events.append(event)
    info = rec.stop_run()
    assert info is not None
    assert rec.stats().dropped == 0
    return info, events


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """300 ticks in many small chunks (chunk_size 4 KiB), 30 events; finished normally."""
    info, _ = record(tmp_path_factory.mktemp("small"), 300, events_every=10, chunk_size=4096)
    return info.path


# --- the file --------------------------------------------------------------------------------


def test_recording_10000_ticks_opens_with_make_reader(tmp_path: Path) -> None:
    schema = {"title": "a tick", "type": "object", "properties": {"i": {"type": "number"}}}
    info, events = record(
        tmp_path, 10_000, events_every=1000, tick_schema=schema, queue_size=20_000
    )
    assert info.complete and info.tick_count == 10_000
    with open(info.path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        assert header.library.startswith("hd2ctl/")
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {TICK_TOPIC, EVENT_TOPIC, CONFIG_TOPIC}
        for channel in topics.values():
            assert channel.message_encoding == "json"
            assert summary.schemas[channel.schema_id].encoding == "jsonschema"
        assert json.loads(summary.schemas[topics[TICK_TOPIC].schema_id].data) == schema
        stats = summary.statistics
        counts = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
        assert counts == {TICK_TOPIC: 10_000, EVENT_TOPIC: 10, CONFIG_TOPIC: 1}
        assert stats.message_count == 10_011
        assert stats.message_start_time == T0
        assert stats.message_end_time == T0 + 9_999 * PERIOD_NS
        assert stats.chunk_count == len(summary.chunk_indexes) >= 2
        assert {m.name for m in reader.iter_metadata()} == {"hd2ctl.run", "hd2ctl.run.end"}

        ticks, got_events = [], []
        for schema_record, channel, message in reader.iter_messages():
            assert schema_record is not None
            assert message.publish_time == message.log_time
            data = json.loads(message.data)
            if channel.topic == TICK_TOPIC:
                ticks.append((message.log_time, message.sequence, data))
            elif channel.topic == EVENT_TOPIC:
                got_events.append(data)
    assert len(ticks) == 10_000
    for i, (t, seq, data) in enumerate(ticks):
        assert (t, seq) == (T0 + i * PERIOD_NS, i)
        assert data == frame(i)
    assert got_events == events

    with open(info.path, "rb") as f:  # the whole file, linearly, with every CRC checked
        linear = NonSeekingReader(f, validate_crcs=True)
        assert sum(1 for _ in linear.iter_messages(log_time_order=False)) == 10_011
    assert info.path.read_bytes()[-8:] == b"\x89MCAP0\r\n"


def test_finished_file_indexes_point_at_their_records(small_recording: Path) -> None:
    """What ``mcap doctor`` checks: every offset in the summary lands on the right record."""
    data = small_recording.read_bytes()

    def record_at(offset: int) -> Any:
        return next(
            StreamReader(io.BytesIO(data[offset:]), skip_magic=True, emit_chunks=True).records
        )

    with open(small_recording, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    footer_at = len(data) - 8 - 29
    footer = record_at(footer_at)
    assert isinstance(footer, Footer) and footer.summary_start > 0
    # the summary CRC covers the summary section and the footer up to the CRC field
    assert zlib.crc32(data[footer.summary_start : footer_at + 25]) == footer.summary_crc
    offsets = [
        r
        for r in StreamReader(
            io.BytesIO(data[footer.summary_offset_start :]), skip_magic=True
        ).records
        if isinstance(r, SummaryOffset)
    ]
    assert {o.group_opcode for o in offsets} >= {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.METADATA_INDEX,
    }
    for o in offsets:  # each group holds only records of its opcode, and exactly fills it
        group = data[o.group_start : o.group_start + o.group_length]
        pos = 0
        while pos < len(group):
            assert group[pos] == o.group_opcode
            pos += 9 + int.from_bytes(group[pos + 1 : pos + 9], "little")
        assert pos == len(group)
    messages = 0
    for index in summary.chunk_indexes:
        chunk = record_at(index.chunk_start_offset)
        assert isinstance(chunk, Chunk) and chunk.compression == index.compression == "zstd"
        assert index.chunk_length == 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8 + len(chunk.data)
        records = breakup_chunk(chunk, validate_crc=True)
        in_chunk = [r for r in records if isinstance(r, Message)]
        assert min(m.log_time for m in in_chunk) == index.message_start_time
        assert max(m.log_time for m in in_chunk) == index.message_end_time
        for channel_id, offset in index.message_index_offsets.items():
            message_index = record_at(offset)
            assert isinstance(message_index, MessageIndex)
            assert message_index.channel_id == channel_id
            assert [t for t, _ in message_index.records] == [
                m.log_time for m in in_chunk if m.channel_id == channel_id
            ]
        messages += len(in_chunk)
    assert messages == summary.statistics.message_count
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)


def test_read_ticks_and_events_of_a_finished_recording(small_recording: Path) -> None:
    ticks = read_ticks(small_recording)
    assert ticks.complete and ticks.ignored_bytes == 0 and ticks.recovered == 300
    assert [m.data for m in ticks.messages] == [frame(i) for i in range(300)]
    assert [m.sequence for m in ticks.messages] == list(range(300))
    events = read_events(small_recording)
    assert events.recovered == 30
    assert [m.data["tick"] for m in events.messages] == list(range(0, 300, 10))
    assert all(m.data["kind"] == "state" for m in events.messages)


def test_read_config_holds_config_and_run_metadata(small_recording: Path) -> None:
    config = read_config(small_recording)
    assert config is not None
    assert config["config"] == CONFIG
    run = config["run"]
    assert run["id"] == small_recording.stem and run["t0_ns"] == T0
    datetime.fromisoformat(run["started_at"])


def test_truncated_copy_without_the_last_byte_recovers_every_tick(
    small_recording: Path, tmp_path: Path
) -> None:
    data = small_recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-1])
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017 (any error will do)
        make_reader(f).get_summary()  # the standard reader needs the footer
    ticks = read_ticks(cut)
    assert not ticks.complete
    assert ticks.messages == read_ticks(small_recording).messages
    assert read_events(cut).recovered == 30


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_truncated_anywhere_reads_a_prefix_never_raises(
    small_recording: Path, fraction: float
) -> None:
    data = small_recording.read_bytes()
    n = int(fraction * len(data))
    with tempfile.TemporaryDirectory() as d:
        cut = Path(d) / "cut.mcap"
        cut.write_bytes(data[:n])
        ticks = read_ticks(cut)
        lines = list(iter_csv(cut))
    assert not ticks.complete or n == len(data)
    assert [m.data for m in ticks.messages] == [frame(i) for i in range(ticks.recovered)]
    assert len(lines) == 1 + ticks.recovered
    assert 0 <= ticks.ignored_bytes <= n


def test_zeros_after_the_last_record_are_ignored(small_recording: Path, tmp_path: Path) -> None:
    data = small_recording.read_bytes()
    cut = tmp_path / "zeros.mcap"
    cut.write_bytes(data[: len(data) // 2] + bytes(4096))  # what some file systems leave
    ticks = read_ticks(cut)
    assert ticks.recovered > 0 and ticks.ignored_bytes >= 4096
    assert [m.data for m in ticks.messages] == [frame(i) for i in range(ticks.recovered)]


def test_a_damaged_chunk_ends_recovery_there(small_recording: Path, tmp_path: Path) -> None:
    with open(small_recording, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    k = len(chunks) // 2
    last_good = chunks[k - 1].message_end_time  # ticks in chunks before k: those up to here
    before = sum(1 for m in read_ticks(small_recording).messages if m.t_ns <= last_good)
    data = bytearray(small_recording.read_bytes())
    data[chunks[k].chunk_start_offset + chunks[k].chunk_length - 10] ^= 0xFF  # inside its data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[: summary.chunk_indexes[-1].chunk_start_offset + 1]))
    ticks = read_ticks(bad)
    assert 0 < ticks.recovered == before < 300
    assert [m.data for m in ticks.messages] == [frame(i) for i in range(ticks.recovered)]


def test_not_an_mcap_file_raises(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello, this is not a recording")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_ticks(path)


def test_live_recording_is_readable_before_stop(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, flush_interval_s=0.05)
    info = rec.start_run(CONFIG, t_ns=T0)
    for i in range(50):
        rec.write_tick(T0 + i * PERIOD_NS, frame(i))
    time.sleep(0.3)  # several flush intervals
    live = read_ticks(info.path)
    assert not live.complete and live.recovered == 50
    assert rec.stats().bytes == info.path.stat().st_size
    rec.stop_run()
    assert read_ticks(info.path).complete


# --- listing and ids -------------------------------------------------------------------------


def test_the_listing_says_recording_while_a_recorder_writes_and_complete_once_it_stopped(
    tmp_path: Path,
) -> None:
    # issue 19: the API took "recording" from a status snapshot that lagged the file
    rec = Recorder(tmp_path, flush_interval_s=0.05)
    info = rec.start_run(CONFIG, t_ns=T0)
    assert info.recording and rec.current is not None and rec.current.recording
    (live,) = list_recordings(tmp_path)
    assert (live.complete, live.recording) == (False, True)
    rec.write_tick(T0, frame(0))
    rec.stop_run()
    (done,) = list_recordings(tmp_path)
    assert (done.complete, done.recording) == (True, False)
    killed = tmp_path / "20200101T000000Z-abcdef.mcap"  # no footer and no writer: neither
    killed.write_bytes(info.path.read_bytes()[:-50])
    assert (
        open_recording(tmp_path, killed.stem).complete,
        open_recording(tmp_path, killed.stem).recording,
    ) == (False, False)


def test_list_recordings_and_open_recording(tmp_path: Path) -> None:
    first, _ = record(tmp_path, 20)
    second, _ = record(tmp_path, 30)
    (tmp_path / "notes.txt").write_text("not a recording")
    (tmp_path / "x.mcap").write_bytes(b"")
    (tmp_path / "20261213T021500Z-zzzzzz.mcap").write_bytes(b"")
    crashed = tmp_path / "20200101T000000Z-abcdef.mcap"
    crashed.write_bytes(first.path.read_bytes()[:-50])

    listed = list_recordings(tmp_path)
    # oldest first: by the time in the id, then (one second) by the time last written
    assert [r.id for r in listed] == [crashed.stem, first.id, second.id]
    by_id = {r.id: r for r in listed}
    assert by_id[first.id].tick_count == 20 and by_id[second.id].tick_count == 30
    assert by_id[first.id].complete and not by_id[crashed.stem].complete
    assert by_id[crashed.stem].tick_count is None
    for r in listed:
        assert r.size_bytes == r.path.stat().st_size
        assert datetime.fromisoformat(r.started_at).tzinfo is not None
    assert by_id[crashed.stem].started_at == "2020-01-01T00:00:00Z"

    assert open_recording(tmp_path, second.id) == by_id[second.id]
    with pytest.raises(FileNotFoundError):
        open_recording(tmp_path, "20200101T000000Z-000000")
    assert list_recordings(tmp_path / "missing") == []


@pytest.mark.parametrize(
    "bad",
    [
        "../x",
        "",
        "/etc/passwd",
        "../20261213T021500Z-abcdef",
        "20261213T021500Z-abcdef/../../x",
        "20261213T021500Z-ABCDEF",
        "20261213T021500Z-abcdef.mcap",
        "20261213T021500Z-abcdef\n",
        "２0261213T021500Z-abcdef",  # a full-width digit: \d would take it
        "20261213T021500Z-abcde",
    ],
)
def test_open_recording_rejects_what_is_not_an_id(tmp_path: Path, bad: str) -> None:
    with pytest.raises(InvalidRecordingIdError) as caught:
        open_recording(tmp_path, bad)
    assert isinstance(caught.value, ValueError)


def test_open_recording_rejects_an_absolute_path_to_a_real_recording(tmp_path: Path) -> None:
    info, _ = record(tmp_path, 3)
    with pytest.raises(ValueError):
        open_recording(tmp_path, str(info.path.resolve()))


# --- CSV -------------------------------------------------------------------------------------


def test_iter_csv_header_and_one_row_per_tick(small_recording: Path) -> None:
    lines = list(iter_csv(small_recording))
    assert all(line.endswith("\n") for line in lines)
    rows = list(csv.reader(io.StringIO("".join(lines))))
    header = rows[0]
    assert header[:3] == ["log_time_ns", "i", "t"]
    assert header[3:10] == [f"x.x{k}" for k in range(7)]
    assert "x_ref[0]" in header and "x_ref[6]" in header and "w[9]" in header
    assert header[-4:] == ["link.rtt_s", "link.loss", "link.state", "armed"]
    assert len(header) == 1 + 2 + 7 + 7 + 7 + 7 + 2 + 10 + 3 + 1
    assert len(rows) == 1 + 300
    for i, row in enumerate(rows[1:]):
        cells = dict(zip(header, row, strict=True))
        assert int(cells["log_time_ns"]) == T0 + i * PERIOD_NS
        assert int(cells["i"]) == i
        assert float(cells["x.x3"]) == frame(i)["x"]["x3"]  # exact: the shortest repr
        assert float(cells["w[9]"]) == frame(i)["w"][9]
        assert cells["link.state"] == "ok"
        assert cells["armed"] == ("true" if i % 2 == 0 else "false")


def test_iter_csv_later_frames_fill_the_first_frames_columns(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    info = rec.start_run({}, t_ns=0)
    rec.write_tick(1, {"a": 1, "b": {"c": [1.5, 2.5]}, "s": 'x, "quoted"'})
    rec.write_tick(2, {"a": 2, "new": 7})  # b and s missing, new is not a column
    rec.write_tick(3, {"a": float("nan"), "b": {"c": [9.0]}, "s": None})
    rec.stop_run()
    rows = list(csv.reader(io.StringIO("".join(iter_csv(info.path)))))
    assert rows == [
        ["log_time_ns", "a", "b.c[0]", "b.c[1]", "s"],
        ["1", "1", "1.5", "2.5", 'x, "quoted"'],
        ["2", "2", "", "", ""],
        ["3", "", "9.0", "", ""],
    ]


def test_iter_csv_flattens_lists_of_dicts_and_nested_lists(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    info = rec.start_run({}, t_ns=0)
    rec.write_tick(1, {"tracks": [{"v": 0.5, "i": [1, 2]}, {"v": -0.5, "i": [3, 4]}], "e": []})
    rec.stop_run()
    rows = list(csv.reader(io.StringIO("".join(iter_csv(info.path)))))
    header = "log_time_ns,tracks[0].v,tracks[0].i[0],tracks[0].i[1],tracks[1].v,tracks[1].i[0]"
    assert rows == [
        [*header.split(","), "tracks[1].i[1]"],
        ["1", "0.5", "1", "2", "-0.5", "3", "4"],
    ]


def test_iter_csv_of_a_run_without_ticks_is_a_header(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    info = rec.start_run({}, t_ns=0)
    rec.stop_run()
    assert list(iter_csv(info.path)) == ["log_time_ns\n"]


def test_iter_csv_is_lazy(small_recording: Path) -> None:
    lines = iter_csv(small_recording)
    assert isinstance(lines, Iterator)
    assert next(lines).startswith("log_time_ns,")
    assert next(lines).startswith(f"{T0},0,")


# --- the queue -------------------------------------------------------------------------------


class _Gate:
    """A frame value whose serialisation waits until released: a real stalled writer."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()

    def tolist(self) -> int:  # the recorder serialises anything with tolist() (numpy)
        self.entered.set()
        self.release.wait(10.0)
        return 0


def test_queue_overflow_is_counted_not_raised_and_never_blocks(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, queue_size=4)
    info = rec.start_run({}, t_ns=0)
    gate = _Gate()
    assert rec.write_tick(1, {"gate": gate})
    assert gate.entered.wait(5.0)  # the writer thread is now stuck inside this frame
    slowest = 0.0
    accepted = []
    for i in range(1000):
        start = time.perf_counter()
        accepted.append(rec.write_tick(2 + i, {"i": i}))
        slowest = max(slowest, time.perf_counter() - start)
    assert not rec.write_event(5000, {"kind": "fault", "why": "queue full too"})
    assert accepted == [True] * 4 + [False] * 996
    assert slowest < 0.05  # never waits for the writer (typically a few microseconds)
    stats = rec.stats()
    assert stats.dropped == 997 and stats.queue_max == 4
    gate.release.set()
    rec.stop_run()
    ticks = read_ticks(info.path)
    assert [m.data for m in ticks.messages] == [{"gate": 0}] + [{"i": i} for i in range(4)]
    assert [m.sequence for m in ticks.messages] == [0, 1, 2, 3, 4]
    assert rec.stats().dropped == 997


PERIOD_S = PERIOD_NS * 1e-9


def test_default_settings_keep_up_at_3ms_for_two_seconds(tmp_path: Path) -> None:
    """Real time at 3 ms for 2 s (667 ticks): the writer (polling every 10 ms) stays within a
    few ticks of the loop. Measured on the 2-core VM: queue_max 5-8. The bound, 100 ticks
    (0.3 s behind), is about keeping up, not timing: a writer that cannot keep up falls
    behind by a fixed share of every tick, e.g. one sleeping 10 ms a message reaches ~470."""
    rec = Recorder(tmp_path)
    info = rec.start_run(CONFIG, t_ns=T0)
    n = round(2.0 / PERIOD_S)
    start = time.perf_counter()
    for i in range(n):
        while time.perf_counter() < start + i * PERIOD_S:
            time.sleep(0.0005)
        assert rec.write_tick(T0 + i * PERIOD_NS, frame(i))
    stats = rec.stats()
    rec.stop_run()
    assert stats.dropped == 0 and stats.queue_max < 100, stats
    assert read_ticks(info.path).recovered == n


def test_the_writer_takes_a_fraction_of_the_period_per_message(tmp_path: Path) -> None:
    """3000 frames queued at once, then stop_run (which drains the queue and finishes the
    file): the writer's time per message, everything included, against the 3 ms period.
    Measured on the 2-core VM: 115-160 us (4-5 % of the period); the bound is a third of the
    period, so that the writer keeps up with room to spare."""
    frames = [frame(i) for i in range(3000)]
    rec = Recorder(tmp_path)
    info = rec.start_run(CONFIG, t_ns=T0)
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        assert rec.write_tick(T0 + i * PERIOD_NS, f)
    rec.stop_run()
    per_message = (time.perf_counter() - t0) / len(frames)
    assert per_message < PERIOD_S / 3, f"{per_message * 1e6:.0f} us per message"
    assert read_ticks(info.path).recovered == len(frames)


# --- values ----------------------------------------------------------------------------------


def test_nonfinite_floats_become_null_and_numpy_values_lists(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    info = rec.start_run({"gain": np.float64(2.5)}, t_ns=0)
    rec.write_tick(1, {"a": math.nan, "b": [math.inf, -math.inf, 1.0], "c": {"d": math.nan}})
    rec.write_tick(2, {"v": np.arange(3.0), "n": np.int64(7), "f": np.float32(0.5)})
    rec.write_tick(3, {"m": np.array([[1, 2], [3, 4]]), "x": np.float32("nan")})
    rec.stop_run()
    assert [m.data for m in read_ticks(info.path).messages] == [
        {"a": None, "b": [None, None, 1.0], "c": {"d": None}},
        {"v": [0.0, 1.0, 2.0], "n": 7, "f": 0.5},
        {"m": [[1, 2], [3, 4]], "x": None},
    ]
    config = read_config(info.path)
    assert config is not None and config["config"] == {"gain": 2.5}


def test_an_unserialisable_frame_is_dropped_and_the_run_goes_on(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    info = rec.start_run({}, t_ns=0)
    circular: dict[str, Any] = {}
    circular["self"] = circular
    assert rec.write_tick(1, {"i": 0})
    assert rec.write_tick(2, {"bad": object()})  # accepted by the queue, refused by JSON
    assert rec.write_tick(3, circular)
    assert rec.write_tick(4, {"i": 3})
    rec.stop_run()
    ticks = read_ticks(info.path)
    assert [m.data for m in ticks.messages] == [{"i": 0}, {"i": 3}]
    assert [m.sequence for m in ticks.messages] == [0, 3]
    assert rec.stats().dropped == 2


# --- life cycle and validation ---------------------------------------------------------------


def test_stop_run_is_idempotent_and_writes_outside_a_run_are_ignored(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    assert not rec.write_tick(1, {"i": 0})
    assert rec.stop_run() is None
    info = rec.start_run({}, t_ns=0)
    current = rec.current
    assert current is not None and current.id == info.id and not current.complete
    assert rec.write_tick(1, {"i": 0})
    done = rec.stop_run()
    assert done is not None and done.complete and done.tick_count == 1
    assert rec.stop_run() is None and rec.current is None
    assert not rec.write_tick(2, {"i": 1})
    assert not rec.write_event(2, {"kind": "late"})
    assert rec.stats().dropped == 0


def test_runs_one_after_another_get_their_own_files(tmp_path: Path) -> None:
    with Recorder(tmp_path) as rec:
        a = rec.start_run({"run": 1}, t_ns=0)
        rec.write_tick(1, {"i": 1})
        with pytest.raises(RecorderError):
            rec.start_run({"run": 2}, t_ns=0)
        rec.stop_run()
        b = rec.start_run({"run": 2}, t_ns=5)
        rec.write_tick(6, {"i": 2})
    assert a.id != b.id
    assert [r.complete for r in list_recordings(tmp_path)] == [True, True]
    assert [m.data for m in read_ticks(b.path).messages] == [{"i": 2}]
    stats = rec.stats()
    assert stats.written == 4 and stats.last_flush_age_s is None  # 2 configs + 2 ticks


def test_stats_while_recording(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, flush_interval_s=0.05)
    rec.start_run({}, t_ns=0)
    for i in range(10):
        rec.write_tick(i, {"i": i})
    time.sleep(0.2)
    stats = rec.stats()
    assert isinstance(stats, RecorderStats)
    assert stats.written == 11 and stats.dropped == 0 and 1 <= stats.queue_max <= 10
    assert stats.last_flush_age_s is not None and 0.0 <= stats.last_flush_age_s < 0.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        stats.written = 0  # type: ignore[misc]
    info = rec.stop_run()
    assert info is not None and rec.stats().bytes == info.size_bytes


def test_bad_arguments_raise(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="object"):
        Recorder(tmp_path, tick_schema={"type": "array"})
    with pytest.raises(ValueError):
        Recorder(tmp_path, queue_size=0)
    with pytest.raises(ValueError):
        Recorder(tmp_path, flush_interval_s=2.0)
    rec = Recorder(tmp_path)
    with pytest.raises(TypeError):
        rec.start_run({"x": object()}, t_ns=0)
    assert list(tmp_path.iterdir()) == []  # no file left behind
    with pytest.raises(ValueError):
        rec.start_run({}, t_ns=-1)
    rec.start_run({}, t_ns=0)
    with pytest.raises(ValueError):
        rec.write_tick(-1, {})
    with pytest.raises(TypeError):
        rec.write_tick(1.5, {})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="kind"):
        rec.write_event(1, {"what": "no kind"})
    assert rec.write_tick(np.int64(7), {"ok": True})  # type: ignore[arg-type]
    rec.stop_run()
    assert [m.t_ns for m in read_ticks(next(tmp_path.iterdir())).messages] == [7]


def test_uncompressed_and_lz4_recordings_read_back(tmp_path: Path) -> None:
    for compression in ("none", "lz4"):
        directory = tmp_path / compression
        info, _ = record(directory, 50, compression=compression)
        assert [m.data for m in read_ticks(info.path).messages] == [frame(i) for i in range(50)]
        cut = directory / "cut.mcap"
        shutil.copyfile(info.path, cut)
        with open(cut, "r+b") as f:
            f.truncate(info.size_bytes - 1)
        assert read_ticks(cut).recovered == 50


def test_ticks_given_as_encoded_json_read_back_like_ticks_given_as_dicts(tmp_path: Path) -> None:
    from hd2ctl.messages import encode as dumps  # the frame sink's encoder (runtime/worker.py)

    frames = [frame(i) for i in range(50)]
    frames[7]["e"][0] = math.nan  # the encoder writes null, as the recorder's own does
    with Recorder(tmp_path) as rec:
        info = rec.start_run(CONFIG, t_ns=T0)
        for i, f in enumerate(frames):
            assert rec.write_tick(T0 + i * PERIOD_NS, dumps(f) if i % 2 else f)
        rec.stop_run()
    ticks = read_ticks(info.path)
    assert ticks.complete and ticks.recovered == 50
    expected = [dict(f) for f in frames]
    expected[7] = {**frames[7], "e": [None, *frames[7]["e"][1:]]}
    assert [m.data for m in ticks.messages] == expected
