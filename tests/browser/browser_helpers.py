"""What the browser tests share: the Chromium set-up, a Dashboard page wrapper that collects
console and page errors, and small service helpers (imported by conftest.py and the tests)."""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from websockets.sync.client import connect

import retries
from support import ROOT, start_running

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCREENSHOTS = ROOT / "artifacts" / "screenshots"
TOKEN = "browser-test-token"
VIEWPORT = {"width": 1600, "height": 2200}  # tall enough to show every chart at once


def reset_robot(c: httpx.Client, headers: dict[str, str] | None = None) -> None:
    """Leave any state for IDLE with a zero reference (retried: a starved loop may answer
    503 "did not answer in time")."""
    t_end = time.monotonic() + 10
    while True:
        c.post("/api/estop/reset", headers=headers)
        c.post("/api/run", json={"action": "stop"}, headers=headers)
        r = c.put("/api/reference", json={"mode": "constant", "v": 0, "omega": 0}, headers=headers)
        state = c.get("/api/status").json()["state"]
        if state == "IDLE" and r.status_code == 200:
            return
        if time.monotonic() > t_end:
            raise AssertionError(f"could not reset the robot to IDLE: {state}, {r.status_code}")
        time.sleep(0.1)


def run_robot(c: httpx.Client, headers: dict[str, str] | None = None) -> None:
    """POST start until accepted: the service refuses it (409) while the link is not OK, for a
    moment after start-up and, on a loaded machine, for some seconds after a link loss."""
    start_running(c, headers, timeout=20.0)


def ws_url(base_url: str, rate: int = 50) -> str:
    return base_url.replace("http://", "ws://") + f"/ws/telemetry?rate={rate}"


def read_frames(base_url: str, seconds: float, rate: int = 50) -> list[dict[str, Any]]:
    """Telemetry frames from /ws/telemetry for ``seconds`` (a reader independent of the page)."""
    frames: list[dict[str, Any]] = []
    with connect(ws_url(base_url, rate)) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            msg = json.loads(ws.recv(timeout=2.0))
            if msg["type"] == "frames":
                frames += msg["frames"]
    return frames


def wait_frame(base_url: str, predicate: Any, timeout: float = 3.0) -> dict[str, Any]:
    """The first telemetry frame for which ``predicate(frame)`` holds, within ``timeout``."""
    with connect(ws_url(base_url)) as ws:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for f in json.loads(ws.recv(timeout=2.0)).get("frames", []):
                if predicate(f):
                    return f
    raise AssertionError(f"no telemetry frame matched within {timeout} s")


def _moving_or_fault(f: dict[str, Any]) -> bool:
    moving = f["state"] == "RUNNING" and max(abs(u) for u in f["u"]) > 0.5
    return moving or f["state"] == "FAULT"


class RunInterruptedError(Exception):
    """The robot left RUNNING (a FAULT) while a test was measuring its motion."""


def _fault_reason(c: httpx.Client) -> str:
    events = c.get("/api/events", params={"limit": 20}).json()
    faults = [e.get("reason") for e in events if e.get("to") == "FAULT"]
    return str(faults[-1]) if faults else "?"


# what a starved machine does to a run (the control process not scheduled): the only faults
# a browser test may retry on, once
STALL_FAULTS = ("link LOST", "deadline-miss storm")


def run_until_moving(
    c: httpx.Client,
    base_url: str,
    start: Any = None,
    headers: dict[str, str] | None = None,
    measure: Any = None,
) -> Any:
    """Start the robot (``start()``, else POST start) until frames show it driven, then run
    ``measure()`` (if given) and return its value.

    On a starved machine the service may FAULT after a start (link LOST, or a deadline-miss
    storm): that is the service protecting the robot, not what these tests check, so the robot
    is reset and started again ONCE, counted (tests/retries.py: listed in the session's
    summary, a second retry fails the test); ``measure`` raises :class:`RunInterruptedError`
    when the robot faulted while it measured. A fault for any other reason fails at once.
    """
    while True:
        if start is None:
            run_robot(c, headers)
        else:
            start()
        f = wait_frame(base_url, _moving_or_fault, timeout=5.0)
        try:
            if f["state"] != "RUNNING":
                raise RunInterruptedError("FAULT right after the start")
            return measure() if measure is not None else None
        except RunInterruptedError as exc:
            reason = _fault_reason(c)
            if not any(s in reason for s in STALL_FAULTS):
                raise AssertionError(f"{exc}: {reason}") from exc
            retries.allow_one(f"{exc} ({reason})")
            c.post("/api/estop/reset", headers=headers)


# Chromium logs every HTTP error response of a fetch as a console error ("Failed to load
# resource: the server responded with a status of 422 ..."). A test that provokes one on
# purpose allows that status; anything else is a failure.
_HTTP_STATUS = re.compile(r"Failed to load resource: the server responded with a status of (\d+)")


@dataclass
class Dashboard:
    """A page on the dashboard, with every console error and page error it produced."""

    page: Any
    base_url: str
    errors: list[str] = field(default_factory=list)
    checked: bool = False  # assert_clean ran (the fixtures run it at the end otherwise)

    def eval(self, script: str, arg: Any = None) -> Any:
        return self.page.evaluate(script, arg)

    def wait_for(self, script: str, timeout: float = 10.0, arg: Any = None) -> Any:
        """Poll a page expression until it is truthy; its value."""
        t_end = time.monotonic() + timeout
        value = None
        while time.monotonic() < t_end:
            value = self.page.evaluate(script, arg)
            if value:
                return value
            self.page.wait_for_timeout(100)
        raise AssertionError(f"{script} stayed falsy for {timeout} s (last {value!r})")

    def text(self, selector: str) -> str:
        return str(self.page.text_content(selector) or "")

    def screenshot(self, name: str, *, full_page: bool = True) -> Path:
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        path = SCREENSHOTS / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=full_page)
        return path

    def assert_clean(self, *, allow_status: tuple[int, ...] = ()) -> None:
        """No console error and no page error, but HTTP errors of the allowed statuses."""
        self.checked = True
        bad = []
        for e in self.errors:
            m = _HTTP_STATUS.search(e)
            if m and int(m.group(1)) in allow_status:
                continue
            bad.append(e)
        assert not bad, "console or page errors:\n" + "\n".join(bad)


def open_dashboard(
    browser: Any, base_url: str, *, init_script: str | None = None, **context: Any
) -> Dashboard:
    """A page on the dashboard, live; ``init_script`` runs in it before the page's own (a
    stub of a browser API, say)."""
    ctx = browser.new_context(viewport=VIEWPORT, **context)
    if init_script is not None:
        ctx.add_init_script(init_script)
    page = ctx.new_page()
    dash = Dashboard(page, base_url)

    def on_console(msg: Any) -> None:
        if msg.type == "error":
            dash.errors.append(f"console.error: {msg.text} ({json.dumps(msg.location)})")

    page.on("console", on_console)
    page.on("pageerror", lambda exc: dash.errors.append(f"page error: {exc}"))
    page.goto(base_url + "/")
    # live: the first frames are in the store and the charts have drawn them
    dash.wait_for(
        "() => window.__hd2 && __hd2.store.length > 5 && __hd2.charts.get('x').data[0].length",
        timeout=15,
    )
    return dash
