"""The dashboard's recordings card in headless Chromium (issue 14, item 4): it follows the
runs by itself (no Refresh pressed), offers MCAP, CSV and the open-in-Foxglove steps with the
layout, and warns when a run is not being recorded (too little free space on a 600 KB
tmpfs; the writer's failure sets the same status:
tests/integration/test_recording_failure_service.py)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
from browser_helpers import TOKEN, reset_robot, run_robot

from support import Service, service

HEADERS = {"Authorization": f"Bearer {TOKEN}"}


def test_the_recordings_card_follows_a_run_without_refresh(
    open_page: Any, secured_service: Service
) -> None:
    with secured_service.client() as c:
        reset_robot(c, HEADERS)
        time.sleep(1.5)  # any earlier run's tail is over
        dash = open_page(secured_service.url)
        page = dash.page
        before = page.input_value("#recording-select")
        run_robot(c, HEADERS)
        recording_id = secured_service.wait_until(
            lambda: c.get("/api/status").json()["recording_id"], timeout=5
        )
        assert recording_id != before
        # the page lists the new recording by itself, as being written, and its size grows
        dash.wait_for(
            "(id) => document.querySelector('#recording-select').value === id"
            " && document.querySelector('#recording-info').textContent.includes('recording now')",
            arg=recording_id,
        )
        assert page.text_content("#recording-select option:first-child") == (
            f"{recording_id} (latest)"
        )
        c.post("/api/run", json={"action": "stop"}, headers=HEADERS)
    # and once it is finished: complete, with its tick count, without a click
    info = dash.wait_for(
        "() => { const t = document.querySelector('#recording-info').textContent;"
        " return t.includes('ticks') && !t.includes('recording now') && t; }",
        timeout=15,
    )
    assert "cut short" not in info
    for sel, suffix in (("#dl-mcap", ""), ("#dl-csv", "?format=csv")):
        assert page.get_attribute(sel, "href") == f"/api/recordings/{recording_id}{suffix}"
    assert page.is_hidden("#recording-warning")
    page.click("#foxglove-help summary")
    help_text = " ".join(page.inner_text("#foxglove-help").split())
    assert "Open local file" in help_text and "foxglove_port" in help_text
    layout = httpx.get(secured_service.url + page.get_attribute("#foxglove-layout", "href"))
    assert layout.status_code == 200 and "3D!scene" in layout.json()["configById"]
    dash.assert_clean()


def test_the_card_warns_when_a_run_is_not_recorded(
    open_page: Any, tmp_path: Path, tiny_tmpfs: Path, installed_hd2ctl: Path
) -> None:
    with service(
        tmp_path,
        "--period",
        "0.01",
        "--record-dir",
        str(tiny_tmpfs),
        "--log-level",
        "warning",
        env={"HD2CTL_ROBOT_WATCHDOG": "0.5"},
        hd2ctl=installed_hd2ctl,
    ) as svc:
        dash = open_page(svc.url)
        page = dash.page
        assert page.is_hidden("#recording-warning")
        with svc.client() as c:
            run_robot(c)
            warning = dash.wait_for(
                "() => { const w = document.querySelector('#recording-warning');"
                " return !w.hidden && w.textContent; }"
            )
            c.post("/api/run", json={"action": "stop"})
        assert warning.startswith("Recording failed: not recorded:")
        assert "record_min_free_mb" in warning
        assert "Nothing recorded yet" in (page.text_content("#recording-info") or "")
        dash.assert_clean()
