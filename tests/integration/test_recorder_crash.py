"""A recording survives the death of its process (docs/recordings.md, "Crash safety").

A child process records realistic frames every 3 ms and prints the index of each tick right
after handing it to the recorder; the test SIGKILLs it mid-run and reads the file it left:
no footer, no summary, maybe a torn last record. Every tick up to one second before the last
printed one must be there, intact and in order, and the CSV export must work on it.
"""

from __future__ import annotations

import csv
import inspect
import io
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from hd2ctl.recordings.csv_export import iter_csv
from hd2ctl.recordings.listing import list_recordings
from hd2ctl.recordings.reader import read_config, read_ticks

pytestmark = pytest.mark.integration

SERVICE_DIR = Path(__file__).resolve().parents[2] / "service"
PERIOD_S = 0.003
ONE_SECOND = round(1.0 / PERIOD_S)  # ticks


def frame(i: int) -> dict[str, Any]:
    """A realistic tick frame (~40 floats, nested dicts), a pure function of the index."""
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
        "armed": True,
    }


# The child records frame(i) every 3 ms for argv[3] seconds, printing i after each write_tick;
# then it exits without stop_run (mode "exit") or waits to be killed (mode "kill").
CHILD = (
    """
import sys, time
from typing import Any
from hd2ctl.recordings.writer import Recorder
"""
    + inspect.getsource(frame)
    + """
rec = Recorder(sys.argv[1])
T0 = time.time_ns()
info = rec.start_run({"period_s": 0.003, "mode": sys.argv[2]}, t_ns=T0)
print("path", info.path, flush=True)
start = time.perf_counter()
i = 0
while time.perf_counter() - start < float(sys.argv[3]):
    while time.perf_counter() < start + i * 0.003:
        time.sleep(0.0003)
    rec.write_tick(T0 + i * 3_000_000, frame(i))
    print(i, flush=True)
    i += 1
if sys.argv[2] == "exit":
    sys.exit(0)  # no stop_run: the recorder's atexit hook finishes the file
time.sleep(60)
"""
)


def start_child(directory: Path, mode: str, seconds: float) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(SERVICE_DIR), env.get("PYTHONPATH")]))
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(directory), mode, str(seconds)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def collect_lines(proc: subprocess.Popen[str]) -> tuple[list[str], threading.Thread]:
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.strip())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return lines, reader


def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    proc = start_child(tmp_path, "kill", 30.0)
    lines, reader = collect_lines(proc)
    try:
        deadline = time.monotonic() + 20.0
        while not any(line.isdigit() for line in lines) and time.monotonic() < deadline:
            time.sleep(0.01)  # the child's start-up (imports) is not part of the 2.5 s
        assert lines, f"the child printed nothing: {proc.stderr.read() if proc.stderr else ''}"
        time.sleep(2.5)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
    reader.join(10.0)  # the rest of the pipe: everything the child printed before it died
    assert proc.returncode == -signal.SIGKILL
    assert lines[0].startswith("path ")
    path = Path(lines[0].split(" ", 1)[1])
    printed = [int(line) for line in lines[1:] if line.isdigit()]
    assert printed == list(range(len(printed)))
    last = printed[-1]
    assert last > 2 * ONE_SECOND  # it did run for ~2.5 s at 3 ms

    ticks = read_ticks(path)
    assert not ticks.complete  # the truncated-file path: no footer, no summary
    recovered = [m.data for m in ticks.messages]
    assert len(recovered) >= last - ONE_SECOND, (len(recovered), last)
    assert len(recovered) <= last + 1
    for i, data in enumerate(recovered):  # intact and in order: no corrupt message
        assert data == frame(i), i
    assert [m.sequence for m in ticks.messages] == list(range(len(recovered)))
    config = read_config(path)
    assert config is not None and config["config"]["mode"] == "kill"

    rows = list(csv.reader(io.StringIO("".join(iter_csv(path)))))
    assert rows[0][:3] == ["log_time_ns", "i", "t"]
    assert len(rows) == 1 + len(recovered)
    assert [int(row[1]) for row in rows[1:]] == list(range(len(recovered)))

    (listed,) = list_recordings(tmp_path)
    assert listed.path == path and not listed.complete and listed.tick_count is None


def test_exit_without_stop_run_still_finishes_the_file(tmp_path: Path) -> None:
    proc = start_child(tmp_path, "exit", 0.3)
    out, err = proc.communicate(timeout=30.0)
    assert proc.returncode == 0, err
    lines = out.split()
    count = sum(1 for word in lines if word.isdigit())
    (listed,) = list_recordings(tmp_path)
    assert listed.complete and listed.tick_count == count
    assert read_ticks(listed.path).complete
