"""The issue-14 report, replayed on the service: the record directory on a 600 KB tmpfs.
The writer's failure must be an event, a status field, a metric (the dashboard's warning is
tests/browser/test_dashboard_recordings.py's), the file so far must read back, and the loop
must tick on; a run with too little free space is refused the same loud way."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest

from hd2ctl.recordings.reader import read_ticks
from support import emulator, service, start_running

pytestmark = pytest.mark.integration


def _metric(text: str, name: str) -> float:
    m = re.search(rf"^{re.escape(name)} (\S+)$", text, re.M)
    assert m, name
    return float(m.group(1))


def _recording_events(c: Any) -> list[dict[str, Any]]:
    return [e for e in c.get("/api/events").json() if e["kind"] == "recording"]


def test_a_full_record_disk_is_an_event_a_status_field_and_a_metric(
    tmp_path: Path, tiny_tmpfs: Path
) -> None:
    with (
        emulator() as emu,
        service(
            tmp_path,
            "--robot",
            f"127.0.0.1:{emu.port}",
            "--record-dir",
            str(tiny_tmpfs),
            env={"HD2CTL_SERVICE_RECORD_MIN_FREE_MB": "0"},  # let the disk fill
        ) as svc,
        svc.client() as c,
    ):
        start_running(c)
        st = svc.wait_until(lambda: c.get("/api/status").json()["recording_id"], timeout=5)
        recording_id = st
        # ~60 KB/s at 3 ms: the 600 KB fill in about 10 s
        status = svc.wait_until(
            lambda: (s := c.get("/api/status").json())["recording"]["state"] == "failed" and s,
            timeout=40,
        )
        assert status["recording_id"] is None
        assert "No space left" in status["recording"]["error"]
        assert status["recording"]["failures"] == 1
        events = svc.wait_until(
            lambda: [e for e in _recording_events(c) if e["action"] == "failed"], timeout=3
        )
        assert events[0]["id"] == recording_id and "No space left" in events[0]["reason"]
        listed = c.get("/api/recordings").json()
        assert [r["id"] for r in listed] == [recording_id]
        assert listed[0]["recording"] is False and listed[0]["complete"] is False
        metrics = c.get("/metrics").text
        assert _metric(metrics, "hd2ctl_recording_failures_total") == 1.0
        assert _metric(metrics, 'hd2ctl_recording_state{state="failed"}') == 1.0
        # the loop ticks on: a second's ticks after the failure
        t0, k0 = time.monotonic(), c.get("/api/status").json()["ticks"]
        time.sleep(1.0)
        k1, t1 = c.get("/api/status").json()["ticks"], time.monotonic()
        assert c.get("/api/status").json()["state"] == "RUNNING"
        assert (k1 - k0) / (t1 - t0) > 0.8 / 0.003, (k1 - k0) / (t1 - t0)
        c.post("/api/run", json={"action": "stop"})
    ticks = read_ticks(tiny_tmpfs / f"{recording_id}.mcap")
    assert ticks.recovered > 1000  # several seconds of the run
    assert [m.sequence for m in ticks.messages] == list(range(ticks.recovered))


def test_a_run_with_too_little_free_space_is_refused_loudly(
    tmp_path: Path, tiny_tmpfs: Path
) -> None:
    with (
        emulator() as emu,
        service(
            tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--record-dir", str(tiny_tmpfs)
        ) as svc,  # the default threshold, 100 MB, against 600 KB
        svc.client() as c,
    ):
        start_running(c)
        refused = svc.wait_until(
            lambda: [e for e in _recording_events(c) if e["action"] == "refused"], timeout=5
        )
        assert "record_min_free_mb" in refused[0]["reason"]
        status = c.get("/api/status").json()
        assert status["recording"]["state"] == "failed" and status["recording_id"] is None
        assert "not recorded" in status["recording"]["error"]
        assert status["recording"]["free_bytes"] <= 600 * 1024
        assert _metric(c.get("/metrics").text, "hd2ctl_recording_refused_runs_total") == 1.0
        assert c.get("/api/recordings").json() == []
        c.post("/api/run", json={"action": "stop"})
