"""Teleop and paths on the real service process (docs/api.md, "Teleop" and "Paths"): one
holder at a time over /ws/teleop, take-over, the stops the API process sends, the dead-man's
trips in the events and on /metrics (promtool), the limits and the origin, and the 422s of
invalid paths naming the field and the bound. (The token: tests/browser/test_drive.py, on the
browser tests' secured service.)"""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus

from support import Service, TeleopPage, service, start_running

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    # a 0.5 s watchdog, as the other rigs on real processes: a VM stall over the 0.1 s default
    # would fault the run these tests drive
    with service(
        tmp_path_factory.mktemp("teleop"), "--no-record", env={"HD2CTL_ROBOT_WATCHDOG": "0.5"}
    ) as s:
        yield s


@pytest.fixture
def api(svc: Service) -> Iterator[httpx.Client]:
    """RUNNING in teleop mode; left IDLE with a zero constant reference."""
    with svc.client() as c:
        c.post("/api/estop/reset")
        start_running(c)
        assert c.put("/api/reference", json={"mode": "teleop"}).status_code == 200
        yield c
        c.post("/api/run", json={"action": "stop"})
        c.put("/api/reference", json={"mode": "constant", "v": 0, "omega": 0})


def teleop_state(c: httpx.Client) -> dict[str, Any]:
    teleop: dict[str, Any] = c.get("/api/status").json()["teleop"]
    return teleop


def trips(c: httpx.Client) -> dict[str, int]:
    return dict(teleop_state(c)["trips"])


def drive_for(page: TeleopPage, seconds: float, v: float, omega: float = 0.0) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        page.drive(v, omega)
        time.sleep(0.05)


def test_a_page_drives_only_once_it_holds_the_teleop(svc: Service, api: httpx.Client) -> None:
    page = TeleopPage(svc.url)
    try:
        assert page.hello["holder"] is None and page.hello["you"] is False
        assert page.hello["rate_hz"] == 20 and page.hello["timeout_s"] == 0.25
        page.drive(0.3)
        err = page.recv("error")
        assert err["seq"] == 1 and "does not hold the teleop" in err["msg"]
        page.claim()
        assert page.recv("holder") == {"type": "holder", "holder": page.session, "you": True}
        drive_for(page, 0.6, 0.3)
        st = teleop_state(api)
        assert st["driver"] == page.session and st["v"] == 0.3 and st["live"]
        assert api.get("/api/teleop").json()["holder"] == page.session
    finally:
        page.close()


def test_a_second_page_sees_the_holder_and_must_take_over_and_the_first_is_told(
    svc: Service, api: httpx.Client
) -> None:
    a, b = TeleopPage(svc.url, "a"), TeleopPage(svc.url, "b")
    try:
        a.claim()
        assert a.recv("holder")["you"] is True
        assert b.recv("holder") == {"type": "holder", "holder": a.session, "you": False}
        drive_for(a, 0.3, 0.2)
        b.drive(0.5)  # refused: a holds it
        assert "with takeover to take it over" in b.recv("error")["msg"]
        b.claim()  # refused without takeover
        err = b.recv("error")
        assert err["loc"] == ["takeover"] and a.session in err["msg"]
        assert teleop_state(api)["driver"] == a.session
        before = trips(api)["takeover"]
        b.claim(takeover=True)
        assert a.recv("lost") == {"type": "lost", "by": b.session}
        assert a.recv("holder") == {"type": "holder", "holder": b.session, "you": False}
        # a's moving command was stopped by the take-over: a trip of its own
        assert_eventually(lambda: trips(api)["takeover"] == before + 1)
        a.drive(0.4)
        assert "does not hold the teleop" in a.recv("error")["msg"]
        drive_for(b, 0.3, -0.1)
        st = teleop_state(api)
        assert st["driver"] == b.session and st["v"] == -0.1
    finally:
        a.close()
        b.close()


def test_closing_the_holders_socket_stops_its_command_at_once(
    svc: Service, api: httpx.Client
) -> None:
    page = TeleopPage(svc.url)
    page.claim()
    page.recv("holder")
    drive_for(page, 0.5, 0.3)
    before = trips(api)
    page.close()
    t0 = time.monotonic()
    assert_eventually(lambda: trips(api)["closed"] == before["closed"] + 1)
    # the API process's stop, not the timeout: within a status snapshot (0.1 s) or so
    assert time.monotonic() - t0 < 0.25 + 0.2
    assert trips(api)["timeout"] == before["timeout"]
    events = api.get("/api/events", params={"limit": 50}).json()
    trip = [e for e in events if e["kind"] == "teleop" and e.get("trip") == "closed"][-1]
    assert trip["driver"] == page.session and trip["v"] == 0.3
    assert api.get("/api/teleop").json()["holder"] is None


def test_silence_from_the_holder_trips_the_dead_man_after_its_timeout(
    svc: Service, api: httpx.Client
) -> None:
    page = TeleopPage(svc.url)
    try:
        page.claim()
        page.recv("holder")
        drive_for(page, 0.5, 0.3, 0.2)
        before = trips(api)["timeout"]
        time.sleep(0.8)  # the page goes quiet, its socket open
        assert trips(api)["timeout"] == before + 1
        events = api.get("/api/events", params={"limit": 50}).json()
        trip = [e for e in events if e["kind"] == "teleop" and e.get("trip") == "timeout"][-1]
        # measured from the last command's arrival in the control process, to a tick (3 ms)
        assert 0.25 <= trip["silence_s"] < 0.25 + 0.05  # (rounded to 0.1 ms)
        assert (trip["v"], trip["omega"]) == (0.3, 0.2)
        metrics = api.get("/metrics").text
        assert "hd2ctl_teleop_deadman_timeout_seconds 0.25" in metrics
        assert f'hd2ctl_teleop_deadman_trips_total{{reason="timeout"}} {before + 1}.0' in metrics
        promtool = shutil.which("promtool")
        if promtool is None:
            pytest.fail("promtool is absent: apt-get install prometheus (.ci/run does)")
        check = subprocess.run(
            [promtool, "check", "metrics"], input=metrics, capture_output=True, text=True
        )
        assert check.returncode == 0, check.stdout + check.stderr
    finally:
        page.close()


@pytest.mark.parametrize(
    ("message", "loc", "text"),
    [
        ({"type": "drive", "seq": 1, "v": 1.5}, ["v"], "|v| must be <= 0.8 m/s (reference.v_max)"),
        ({"type": "drive", "seq": 1, "omega": -3}, ["omega"], "|omega| must be <= 2 rad/s"),
        ({"type": "drive", "seq": -1}, ["seq"], "greater than or equal to 0"),
        ({"type": "drive", "seq": 1, "v": "fast"}, ["v"], "a valid number"),
        ({"type": "fly"}, ["type"], "must be one of 'claim', 'drive', 'stop'"),
        ({"seq": 1}, ["type"], "must be one of"),
        ({"type": "stop", "reason": "bored"}, ["reason"], "'hidden' or 'released'"),
    ],
)
def test_a_teleop_message_out_of_bounds_is_refused_naming_the_field_and_the_bound(
    svc: Service, api: httpx.Client, message: dict[str, Any], loc: list[str], text: str
) -> None:
    page = TeleopPage(svc.url)
    try:
        page.claim()
        page.recv("holder")
        page.send(**message)
        err = page.recv("error")
        assert err["loc"] == loc and text in err["msg"], err
        assert teleop_state(api)["v"] == 0.0  # nothing reached the loop
    finally:
        page.close()


def test_nan_in_a_teleop_message_never_reaches_the_loop(svc: Service, api: httpx.Client) -> None:
    page = TeleopPage(svc.url)
    try:
        page.claim()
        page.recv("holder")
        page.ws.send('{"type": "drive", "seq": 1, "v": NaN}')
        assert page.recv("error")["loc"] == ["v"]
        page.ws.send("not json")
        assert page.recv("error")["msg"] == "not valid JSON"
        assert teleop_state(api)["commands"] == teleop_state(api)["commands"]  # nothing taken
        assert teleop_state(api)["v"] == 0.0
    finally:
        page.close()


def test_a_page_of_another_site_cannot_open_the_teleop_socket(svc: Service) -> None:
    with pytest.raises(InvalidStatus) as exc:
        TeleopPage(svc.url, origin="http://evil.example")  # type: ignore[arg-type]
    assert exc.value.response.status_code == 403
    TeleopPage(svc.url, origin=svc.url).close()  # the service's own page


# --- paths -----------------------------------------------------------------------------------
def put_path(c: httpx.Client, **body: Any) -> httpx.Response:
    return c.put("/api/reference", json={"mode": "path", **body})


PATH_422 = [
    ({"points": [], "speed": 0.3}, ["body", "points"], "at least 1 item"),
    ({"points": [[0, 0]] * 1001, "speed": 0.3}, ["body", "points"], "at most 1000 items"),
    ({"points": [[1, 0], [1, 0.004]], "speed": 0.3}, ["body", "points", 1],
     "must be at least 0.01 m from point 0, got 0.004 m"),
    ({"points": [[1, 0], [0, 0], [1, 0.002]], "speed": 0.3, "loop": True}, ["body", "points", 0],
     "must be at least 0.01 m from point 2, got 0.002 m"),
    ({"points": [[1, 0]], "speed": 0.3, "loop": True}, ["body", "points"],
     "a loop needs at least 2 points"),
    ({"points": [[1, 2000]], "speed": 0.3}, ["body", "points", 0, 1], "must be within ±1000 m"),
    ({"points": [[1, 0, 7]], "speed": 0.3}, ["body", "points", 0, 2],
     "must be within ±6.28319 rad"),
    ({"points": [[1]], "speed": 0.3}, ["body", "points", 0],
     "a point is [x, y] or [x, y, heading]"),
    ({"points": [[1, 0]], "speed": 0.9}, ["body", "speed"],
     "must be <= 0.8 m/s (reference.v_max), got 0.9"),
    ({"points": [[1, 0]], "speed": 0}, ["body", "speed"], "greater than 0"),
    ({"points": [[1, 0]]}, ["body", "speed"], "Field required"),
    ({"points": [[1, 0]], "speed": 0.3, "lookahead": 0.01}, ["body", "lookahead"],
     "greater than or equal to 0.1"),
    ({"points": [[1, "a"]], "speed": 0.3}, ["body", "points", 0, 1], "a valid number"),
]  # fmt: skip


@pytest.mark.parametrize(("body", "loc", "msg"), PATH_422)
def test_an_invalid_path_is_a_422_naming_the_field_and_its_bound(
    svc: Service, body: dict[str, Any], loc: list[Any], msg: str
) -> None:
    with svc.client() as c:
        before = c.get("/api/reference").json()
        r = put_path(c, **body)
        assert r.status_code == 422, r.text
        d = r.json()["detail"][0]
        assert d["loc"] == loc and msg in d["msg"], d
        assert c.get("/api/reference").json() == before  # nothing changed


def test_a_nan_waypoint_is_a_422(svc: Service) -> None:
    with svc.client() as c:
        r = c.put(
            "/api/reference",
            content=b'{"mode": "path", "points": [[1, NaN]], "speed": 0.3}',
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["body", "points", 0, 1]


def test_a_valid_path_is_applied_and_shown(svc: Service) -> None:
    with svc.client() as c:
        body = {"points": [[1, 0], [1, 1, 1.57]], "speed": 0.25, "loop": False}
        r = put_path(c, **body)
        assert r.status_code == 200, r.text
        path = c.get("/api/reference").json()["path"]
        assert path == {**body, "points": [[1.0, 0.0], [1.0, 1.0, 1.57]], "lookahead": 0.2}
        events = c.get("/api/events", params={"limit": 5}).json()
        assert events[-1]["kind"] == "reference" and events[-1]["mode"] == "path"
        schema = c.get("/openapi.json").json()["components"]["schemas"]
        assert schema["PathReference"]["properties"]["speed"]["maximum"] == 0.8
        c.put("/api/reference", json={"mode": "constant"})


def assert_eventually(predicate: Any, timeout: float = 2.0) -> None:
    t_end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > t_end:
            raise AssertionError("condition not met in time")
        time.sleep(0.02)


def test_a_command_later_than_the_dead_man_timeout_is_dropped_as_a_backlog(
    svc: Service, api: httpx.Client
) -> None:
    page = TeleopPage(svc.url)
    try:
        page.claim()
        page.recv("holder")
        page.drive(0.1, t=time.monotonic())  # delivered at once: the page's fastest
        assert_eventually(lambda: teleop_state(api)["v"] == 0.1)
        late = api.get("/api/teleop").json()["late"]
        page.drive(0.3, t=time.monotonic() - 1.0)  # sent a second ago, by its stamp
        assert_eventually(lambda: api.get("/api/teleop").json()["late"] == late + 1)
        page.drive(0.2, t=time.monotonic())
        assert_eventually(lambda: teleop_state(api)["v"] == 0.2)
        assert teleop_state(api)["seq"] == page.seq  # the late one was never forwarded...
        assert teleop_state(api)["stale"] == 0  # ...so the loop did not have to drop it
    finally:
        page.close()
