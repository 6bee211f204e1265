"""Recordings that never fail silently (issue 14, item 5), on real file systems: a full
disk (a 600 KB tmpfs), the free-space check, the file split by size and age, the retention
limit on the directory. The recorder's news (notices) are what the service turns into
events; tests/integration/test_recording_failure_service.py checks the service's side."""

from __future__ import annotations

import logging
import statistics
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from hd2ctl.messages import RecordingNotice
from hd2ctl.recordings.listing import list_recordings
from hd2ctl.recordings.reader import read_config, read_ticks
from hd2ctl.recordings.writer import Limits, Recorder, RecorderError

T0 = 1_797_000_000_000_000_000
PERIOD_NS = 3_000_000


def frame(i: int) -> dict[str, Any]:
    t = i * 0.003
    return {
        "k": i,
        "t": t,
        "x": [0.1 * k + 1e-3 * i for k in range(7)],
        "xhat": [0.1 * k + 1.1e-3 * i for k in range(7)],
        "ref": [0.5 * k + t for k in range(5)],
        "u": [1.25 + t, -1.5 + t],
        "w": [0.123456789 * k * t for k in range(10)],
    }


class Notices:
    def __init__(self) -> None:
        self.got: list[RecordingNotice] = []

    def __call__(self, notice: RecordingNotice) -> None:
        self.got.append(notice)

    def actions(self) -> list[str]:
        return [n.action for n in self.got]


def paced(rec: Recorder, seconds: float, stop: Any = None) -> list[float]:
    """write_tick every 3 ms, as the loop does; the duration of each call, s."""
    calls = []
    start = time.perf_counter()
    for i in range(int(seconds / 0.003)):
        while time.perf_counter() < start + i * 0.003:
            time.sleep(0.0002)
        a = time.perf_counter()
        rec.write_tick(T0 + i * PERIOD_NS, frame(i))
        calls.append(time.perf_counter() - a)
        if stop is not None and stop():
            break
    return calls


def test_a_full_disk_is_a_failure_notice_and_the_file_so_far_reads_back(
    tiny_tmpfs: Path, caplog: pytest.LogCaptureFixture
) -> None:
    notices = Notices()
    rec = Recorder(tiny_tmpfs, compression="none", on_notice=notices)  # ~700 B a tick
    info = rec.start_run({"run": "disk full"}, t_ns=T0)
    with caplog.at_level(logging.ERROR, logger="hd2ctl.recordings.writer"):
        # 600 KB at ~230 KB/s: full after ~2.5 s; keep ticking 1 s after the failure
        t_failed: list[float] = []

        def failed_a_second_ago() -> bool:
            if rec.failed and not t_failed:
                t_failed.append(time.monotonic())
            return bool(t_failed) and time.monotonic() - t_failed[0] > 1.0

        calls = paced(rec, 15.0, failed_a_second_ago)
    assert rec.failed, "the disk never filled"
    assert notices.actions() == ["started", "failed"]
    failure = notices.got[1]
    assert failure.id == info.id and "No space left" in failure.reason
    assert rec.current is None  # the status no longer names it
    assert rec.stats().failures == 1 and rec.stats().dropped > 0
    assert rec.last_error is not None and "No space left" in rec.last_error
    assert any("the writer failed" in r.getMessage() for r in caplog.records)
    # the file is closed at once: the listing no longer says it is being written
    (listed,) = list_recordings(tiny_tmpfs)
    assert listed.id == info.id and not listed.recording and not listed.complete
    # the loop's side never waited on the disk: write_tick only queues (median ~10 us; the
    # bound is for a call that would have waited on a write or an fsync, 1-100 ms here)
    assert statistics.median(calls) < 200e-6, statistics.median(calls)
    with pytest.raises(RecorderError, match="No space left"):
        rec.stop_run()
    ticks = read_ticks(info.path)
    assert ticks.recovered > 300  # about 2 s of ticks reached the file
    assert [m.sequence for m in ticks.messages] == list(range(ticks.recovered))
    assert [m.data["k"] for m in ticks.messages] == list(range(ticks.recovered))
    assert read_config(info.path) is not None


def test_a_run_is_refused_below_the_free_space_threshold(tiny_tmpfs: Path) -> None:
    notices = Notices()
    rec = Recorder(tiny_tmpfs, limits=Limits(min_free_bytes=10_000_000), on_notice=notices)
    with pytest.raises(RecorderError, match="MB free"):
        rec.start_run({}, t_ns=T0)
    assert notices.actions() == ["refused"]
    assert "record_min_free_mb" in notices.got[0].reason
    assert rec.stats().refused == 1 and rec.current is None
    assert list(tiny_tmpfs.iterdir()) == []  # no file


def test_a_file_is_closed_complete_when_the_free_space_falls_below_the_threshold(
    tiny_tmpfs: Path,
) -> None:
    notices = Notices()
    limits = Limits(min_free_bytes=300_000)  # stop with half the 600 KB still free
    rec = Recorder(tiny_tmpfs, compression="none", limits=limits, on_notice=notices)
    info = rec.start_run({}, t_ns=T0)
    paced(rec, 10.0, lambda: rec.failed)
    assert notices.actions() == ["started", "stopped"]
    assert "record_min_free_mb" in notices.got[1].reason
    assert rec.stop_run() is not None  # no writer error: closed on purpose
    (listed,) = list_recordings(tiny_tmpfs)
    assert listed.id == info.id and listed.complete and listed.tick_count
    with open(info.path, "rb") as f:  # the reference reader, through the index
        n = sum(1 for _ in make_reader(f).iter_messages(topics=["/tick"]))
    assert n == listed.tick_count > 100


def test_a_run_goes_on_in_a_new_file_at_the_size_limit(tmp_path: Path) -> None:
    notices = Notices()
    rec = Recorder(
        tmp_path, compression="none", limits=Limits(max_file_bytes=60_000), on_notice=notices
    )
    first = rec.start_run({"n": 1}, t_ns=T0)
    n = 1000
    for i in range(n):  # 3 s of ticks, ~700 KB uncompressed: about 11 files
        assert rec.write_tick(T0 + i * PERIOD_NS, frame(i))
        if i % 50 == 0:
            time.sleep(0.15)
    rec.stop_run()
    files = list_recordings(tmp_path)
    assert len(files) >= 4 and all(f.complete for f in files)
    assert notices.actions() == ["started", *["split"] * (len(files) - 1), "stopped"]
    ks, seqs = [], []
    for part, f in enumerate(files):
        cfg = read_config(f.path)
        assert cfg is not None
        assert cfg["run"]["run_id"] == first.id and cfg["run"]["part"] == part
        ticks = read_ticks(f.path)
        ks += [m.data["k"] for m in ticks.messages]
        seqs += [m.sequence for m in ticks.messages]
    assert ks == list(range(n)) and seqs == list(range(n))  # nothing lost at a split
    for f in files[:-1]:  # a file closes within one flush of the limit
        assert 60_000 <= f.size_bytes < 60_000 + 2 * 67 * 800, f.size_bytes


def test_a_run_goes_on_in_a_new_file_at_the_age_limit(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, limits=Limits(max_file_s=0.5))
    rec.start_run({}, t_ns=T0)
    paced(rec, 1.8)
    rec.stop_run()
    files = list_recordings(tmp_path)
    assert 3 <= len(files) <= 5, [f.id for f in files]  # 1.8 s in 0.5 s files
    assert sum(f.tick_count or 0 for f in files) == int(1.8 / 0.003)


def test_the_retention_limit_removes_the_oldest_recordings_first_and_says_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    made = []
    for run in range(5):  # five finished recordings of ~40 KB
        rec = Recorder(tmp_path, compression="none")
        rec.start_run({"run": run}, t_ns=T0)
        for i in range(60):
            rec.write_tick(T0 + i * PERIOD_NS, frame(i))
        info = rec.stop_run()
        assert info is not None
        made.append(info)
        time.sleep(1.05)  # ids are to the second: keep them in order
    sizes = [m.size_bytes for m in made]
    limit = sum(sizes[-3:]) + sizes[0] // 2  # room for three files and a half
    notices = Notices()
    rec = Recorder(
        tmp_path, compression="none", limits=Limits(max_total_bytes=limit), on_notice=notices
    )
    with caplog.at_level(logging.WARNING, logger="hd2ctl.recordings.writer"):
        rec.start_run({}, t_ns=T0)
        for i in range(60):  # as large as the others: closing it goes over the limit
            rec.write_tick(T0 + i * PERIOD_NS, frame(i))
        rec.stop_run()
    left = [f.id for f in list_recordings(tmp_path)]
    # the two oldest went at the start; the new file then pushed out the third
    assert [n.id for n in notices.got if n.action == "removed"] == [m.id for m in made[:3]]
    assert left == [m.id for m in made[3:]] + [left[-1]]
    assert rec.stats().removed == 3
    logged = [r.getMessage() for r in caplog.records if "retention" in r.getMessage()]
    assert len(logged) == 3 and made[0].id in logged[0]


def test_the_retention_limit_never_removes_the_file_being_written(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, compression="none", limits=Limits(max_total_bytes=1))
    info = rec.start_run({}, t_ns=T0)
    for i in range(200):
        rec.write_tick(T0 + i * PERIOD_NS, frame(i))
    assert info.path.exists()
    done = rec.stop_run()
    assert done is not None and done.complete and info.path.exists()  # the newest stays
