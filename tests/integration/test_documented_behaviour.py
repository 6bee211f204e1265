"""What the documents say is what the service does: one test per row of issue 19's table (the
rows this branch fixed), each against a real ``hd2ctl serve`` with its embedded emulator.

The rows left to issue 18 (partial PUT /api/gains, the 422 ``loc`` of model-level checks, the
lateness histogram's _sum/_count) are tested there.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from hd2ctl.recordings.reader import read_config, read_events, read_ticks
from markdown_docs import ROOT, section
from support import (
    Service,
    child_env,
    emulator,
    free_port,
    serve_argv,
    service,
    start_running,
    stop,
)

pytestmark = pytest.mark.integration

# a geometry other than the defaults (0.065, 0.25) and near the emulated plant's, from the
# two variables that differ only by case
GEOMETRY_ENV = {"HD2CTL_ROBOT_r": "0.066", "HD2CTL_ROBOT_R": "0.26"}
# the 0.5 s watchdog of the other rigs: a VM stall over 0.1 s would fault a run midway
STALL_TOLERANT = {"HD2CTL_ROBOT_WATCHDOG": "0.5"}


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    tmp = tmp_path_factory.mktemp("rows")
    with service(tmp, env={**GEOMETRY_ENV, **STALL_TOLERANT}) as s:
        s.wait_until(lambda: "ready in" in s.log.read_text(), 60)
        yield s


def _record_dir(svc: Service) -> Path:
    return svc.log.parent / "recordings"


def _to_idle(c: httpx.Client) -> None:
    c.post("/api/run", json={"action": "stop"})
    c.post("/api/estop/reset")
    assert c.get("/api/status").json()["state"] == "IDLE"


def _newest_recording(c: httpx.Client, after: set[str]) -> str:
    def new() -> str | None:
        ids = [r["id"] for r in c.get("/api/recordings").json() if r["id"] not in after]
        return ids[0] if ids else None

    t_end = time.monotonic() + 5
    while (rid := new()) is None:
        assert time.monotonic() < t_end, "no recording appeared"
        time.sleep(0.02)
    return rid


def _wait_complete(c: httpx.Client, rid: str, timeout: float = 10) -> dict[str, Any]:
    t_end = time.monotonic() + timeout
    while True:
        rec = next(r for r in c.get("/api/recordings").json() if r["id"] == rid)
        if rec["complete"]:
            return rec
        assert time.monotonic() < t_end, rec
        time.sleep(0.05)


# --- deploy/hd2ctl.example.toml: HD2CTL_<SECTION>_<KEY> -----------------------------------


def test_robot_r_and_R_from_the_environment_reach_the_status_and_the_recording(
    svc: Service,
) -> None:
    # issue 19: both variables set R; the recording's config showed it
    with svc.client() as c:
        assert c.get("/api/status").json()["geometry"] == {"r": 0.066, "R": 0.26}
        _to_idle(c)
        before = {r["id"] for r in c.get("/api/recordings").json()}
        start_running(c)
        rid = _newest_recording(c, before)
        c.post("/api/run", json={"action": "stop"})
        _wait_complete(c, rid)
    config = read_config(_record_dir(svc) / f"{rid}.mcap")
    assert config is not None
    assert (config["config"]["robot"]["r"], config["config"]["robot"]["R"]) == (0.066, 0.26)
    assert "HD2CTL_ROBOT_R sets robot.R = 0.26" in svc.log.read_text()


# --- docs/method.md: the gains a fresh service starts with ---------------------------------


def test_a_fresh_service_starts_with_the_gains_of_method_md_and_the_example_toml(
    svc: Service,
) -> None:
    # issue 19: method.md said serve starts with 3, 20, 5; k1 6, k2 400
    with svc.client() as c:
        gains = c.get("/api/gains").json()
    example = tomllib.loads((ROOT / "deploy" / "hd2ctl.example.toml").read_text())["gains"]
    assert gains["kinematic"] == example["kinematic"] == {"k_x": 5.0, "k_y": 40.0, "k_theta": 8.0}
    assert gains["super_twisting"] == example["super_twisting"] == {"k1": 2.0, "k2": 50.0}
    for key in ("P_v", "R_v", "P_i", "R_i", "i_max"):
        assert gains["inverse_optimal"][key] == example["inverse_optimal"][key], key
    assert gains["inverse_optimal"]["P_v"] == [[1e7, 0.0], [0.0, 1e7]]
    method = section("docs/method.md", "5.4")
    assert "| `KinematicGains` | `k_x` | 5.0 |" in method and "| | `k2` | 50.0 |" in method


# --- docs/api.md: an applied change is an event at once -----------------------------------


def test_an_applied_change_is_in_the_events_when_its_answer_arrives(svc: Service) -> None:
    # issue 19: the start event appeared about 0.5 s after its 200
    with svc.client() as c:
        _to_idle(c)
        for i in range(5):
            v = 0.01 * (i + 1)
            r = c.put("/api/reference", json={"mode": "constant", "v": v, "omega": 0.0})
            assert r.status_code == 200, r.text
            last = c.get("/api/events", params={"limit": 1}).json()[-1]
            assert (last["kind"], last["v"]) == ("reference", v), last
        start_running(c)
        last = c.get("/api/events", params={"limit": 1}).json()[-1]
        assert (last["kind"], last["to"]) == ("state", "RUNNING"), last
        c.post("/api/run", json={"action": "stop"})
        last = c.get("/api/events", params={"limit": 1}).json()[-1]
        assert (last["kind"], last["to"]) == ("state", "IDLE"), last


# --- docs/api.md: refused transitions are 409, no-ops change nothing -----------------------


def test_run_control_answers_what_it_does_in_each_state(svc: Service) -> None:
    # issue 19: start while RUNNING said "reset first"; estop/reset from RUNNING and stop from
    # IDLE answered 200 and did nothing, unannounced
    with svc.client() as c:
        _to_idle(c)
        events = len(c.get("/api/events", params={"limit": 500}).json())
        for path, body in (("/api/run", {"action": "stop"}), ("/api/estop/reset", None)):
            r = c.post(path, json=body)
            assert (r.status_code, r.json()["state"]) == (200, "IDLE"), (path, r.text)
        assert len(c.get("/api/events", params={"limit": 500}).json()) == events  # no event
        start_running(c)
        assert c.get("/api/status").json()["start_refusal"] == "cannot start: already RUNNING"
        r = c.post("/api/run", json={"action": "start"})
        assert (r.status_code, r.json()["detail"]) == (409, "cannot start: already RUNNING")
        r = c.post("/api/estop/reset")
        assert r.status_code == 409 and "nothing to reset" in r.json()["detail"], r.text
        assert c.get("/api/status").json()["state"] == "RUNNING"
        r = c.post("/api/estop")
        assert r.json()["state"] == "STOPPED_BY_ESTOP"
        r = c.post("/api/run", json={"action": "start"})
        assert r.status_code == 409 and "reset first" in r.json()["detail"], r.text
        assert c.post("/api/estop").json()["state"] == "STOPPED_BY_ESTOP"  # already: 200
        assert c.post("/api/estop/reset").json()["state"] == "IDLE"
        status = c.get("/api/status").json()
        assert status["state"] == "IDLE" and "recording_id" in status  # the full status


# --- docs/api.md: a client that falls behind gets the newest frame ------------------------


def test_a_websocket_client_that_stalls_gets_the_newest_frame_next(svc: Service) -> None:
    # issue 19: after a 5 s read stall the next 40 messages were the frames from before it,
    # dropped 0. This client opens with window=2, acks what it reads, and stops reading (and
    # acking) for 5 s.
    stall_s, window = 5.0, 2
    url = svc.url.replace("http://", "ws://") + f"/ws/telemetry?rate=50&window={window}"
    with connect(url, max_size=None) as ws:
        hello = json.loads(ws.recv())
        assert hello["window"] == window
        every, T = hello["every"], hello["period_s"]

        def read() -> dict[str, Any]:
            msg: dict[str, Any] = json.loads(ws.recv(timeout=5))
            ws.send(json.dumps({"type": "ack", "seq": msg["seq"]}))
            return msg

        before = [read() for _ in range(25)]
        time.sleep(stall_s)
        with svc.client() as c:
            ticks_at_resume = c.get("/api/status").json()["ticks"]
        after = [read() for _ in range(window + 3)]
    k_last_before = before[-1]["frames"][-1]["k"]
    stale = [m for m in after if m["frames"][0]["k"] < ticks_at_resume - 200]
    fresh = after[len(stale)]
    # what was in flight when the client stopped: at most the window
    assert len(stale) <= window, [m["frames"][0]["k"] for m in after]
    assert all(m["frames"][0]["k"] > k_last_before for m in stale)
    # then the newest frame: the status's tick count is a 10 Hz snapshot (up to 34 ticks
    # old at 3 ms) and the message leaves within one interval (7 ticks) of the first ack
    assert fresh["frames"][-1]["k"] >= ticks_at_resume - 40, (fresh, ticks_at_resume)
    # and dropped grew by the frames of the stall: 5 s / (7 x 3 ms) = 238
    grown = fresh["dropped"] - before[-1]["dropped"]
    assert 0.8 * stall_s / (every * T) <= grown <= 1.2 * (stall_s + 1) / (every * T), grown


# --- /api/recordings: complete and recording say what the file is --------------------------


@dataclass
class _Poll:
    t: float
    complete: bool
    recording: bool
    size: int


def _poll_listing(c: httpx.Client, rid: str, stop_at: threading.Event, into: list[_Poll]) -> None:
    """Look at the listing entry of ``rid`` every 10 ms until ``stop_at``."""
    t0 = time.monotonic()
    while not stop_at.is_set():
        for r in c.get("/api/recordings").json():
            if r["id"] == rid:
                t = time.monotonic() - t0
                into.append(_Poll(t, r["complete"], r["recording"], r["size_bytes"]))
        time.sleep(0.01)


def test_recording_flags_are_truthful_through_estop_reset_and_stop(svc: Service) -> None:
    # issue 19: after an e-stop and reset the listing said complete false, recording false
    # while 52 more ticks went into the file; one second after a stop it said complete true,
    # recording true
    with svc.client() as c:
        for how in ("estop+reset", "stop"):
            _to_idle(c)
            before = {r["id"] for r in c.get("/api/recordings").json()}
            start_running(c)
            rid = _newest_recording(c, before)
            done = threading.Event()
            polls: list[_Poll] = []
            with httpx.Client(base_url=svc.url, timeout=5) as c2:
                poller = threading.Thread(target=_poll_listing, args=(c2, rid, done, polls))
                poller.start()
                time.sleep(0.5)
                if how == "stop":
                    c.post("/api/run", json={"action": "stop"})
                else:
                    c.post("/api/estop")
                    c.post("/api/estop/reset")
                _wait_complete(c, rid)
                time.sleep(1.5)  # past the 1 s tail, and past any snapshot lag
                done.set()
                poller.join()
            path = _record_dir(svc) / f"{rid}.mcap"
            final_size, final_ticks = path.stat().st_size, len(read_ticks(path).messages)
            assert len(polls) > 50, how
            for p in polls:  # exactly one of the two, at every look
                assert p.complete != p.recording, (how, p)
            first_done = next(p for p in polls if not p.recording)
            assert first_done.size == final_size, (how, first_done, final_size)  # nothing after
            assert final_ticks > 0


# --- docs/recordings.md: Unix-epoch times and the documented plot paths -------------------


def _path_value(frame: dict[str, Any], path: str) -> Any:
    """A Foxglove message path after the topic (``.ref[2]``, ``.link.rtt_s``) in a frame."""
    value: Any = frame
    for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", path):
        value = value[name] if name else value[int(index)]
    return value


def test_recordings_have_unix_epoch_times_and_the_plot_paths_of_recordings_md(
    svc: Service,
) -> None:
    # issue 19: log times were the service's uptime (1970 in Foxglove); the documented paths
    # /tick.x.x0 and /tick.x_ref[2] are not in the frames (x is a list; the reference is ref)
    with svc.client() as c:
        _to_idle(c)
        before = {r["id"] for r in c.get("/api/recordings").json()}
        wall_before = time.time_ns()
        start_running(c)
        rid = _newest_recording(c, before)
        time.sleep(1.0)
        c.post("/api/run", json={"action": "stop"})
        wall_after = time.time_ns()
        _wait_complete(c, rid)
    path = _record_dir(svc) / f"{rid}.mcap"
    ticks = read_ticks(path).messages
    assert ticks
    for m in ticks:  # the run's real time (the 1 s tail ends after wall_after)
        assert wall_before - 10**9 < m.t_ns < wall_after + 3 * 10**9, m.t_ns
    t0 = ticks[0].t_ns - round(ticks[0].data["t"] * 1e9)  # Unix ns of service time 0
    assert all(abs(m.t_ns - t0 - m.data["t"] * 1e9) < 2e3 for m in ticks)  # to the frame's us
    events = read_events(path).messages
    assert events and all(abs(e.t_ns - t0 - e.data["t"] * 1e9) < 2e3 for e in events)
    text = section("docs/recordings.md", "Opening in Foxglove")
    paths = re.findall(r"`/tick((?:\.\w+|\[\d+\])+)`", text)
    assert len(paths) >= 4, paths
    for p in paths:  # each resolves in every frame, to a number (Foxglove skips a null)
        values = [_path_value(m.data, p) for m in ticks]
        numbers = [v for v in values if isinstance(v, float | int) and not isinstance(v, bool)]
        assert len(numbers) >= 0.95 * len(values), (p, values[:3])


# --- docs/deploy.md: the ready line ---------------------------------------------------------


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_log(log: Path, text: str, proc: subprocess.Popen[str], timeout: float) -> float:
    t_end = time.monotonic() + timeout
    while text not in log.read_text():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < t_end, f"no {text!r} in {timeout} s: {log.read_text()}"
        time.sleep(0.005)
    return time.monotonic()


def test_the_ready_line_waits_for_the_robot_and_a_start_right_after_it_is_accepted(
    tmp_path: Path,
) -> None:
    # issue 19: a start right after "ready in 2.2 s" got 409 "link ... not OK". Here the
    # robot (an emulator on a port chosen beforehand) comes up only after the service.
    robot, port, log = _udp_port(), free_port(), tmp_path / "service.log"
    argv = serve_argv(port, tmp_path / "recordings", "--robot", f"127.0.0.1:{robot}")
    with log.open("w") as out:
        proc = subprocess.Popen(
            argv,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env={**child_env(), **STALL_TOLERANT},
        )
    try:
        _wait_log(log, "HTTP is up, but a start would be refused", proc, 60)
        text = log.read_text()
        assert "ready in" not in text, text
        assert "cannot start: the link to the robot is not OK" in text
        with emulator("--port", str(robot), "--watchdog", "0.5"):
            _wait_log(log, "ready in", proc, 30)
            r = httpx.post(f"http://127.0.0.1:{port}/api/run", json={"action": "start"}, timeout=5)
            assert r.status_code == 200 and r.json()["state"] == "RUNNING", r.text
            httpx.post(f"http://127.0.0.1:{port}/api/run", json={"action": "stop"}, timeout=5)
    finally:
        stop(proc)


# --- docs/dashboard.md: a loopback host -----------------------------------------------------


def test_a_loopback_host_keeps_the_viewer_on_it_and_the_log_says_this_machine_only(
    tmp_path: Path,
) -> None:
    # issue 19: dashboard.md said the viewer stays on 127.0.0.1; with --host 127.0.0.2 it
    # bound 127.0.0.2 (as it now documents), and the log warned "reachable from the network"
    port, viewer, log = free_port(), free_port(), tmp_path / "service.log"
    argv = serve_argv(port, tmp_path / "recordings", "--host", "127.0.0.2")
    argv[argv.index("--viewer-port") + 1] = str(viewer)
    with log.open("w") as out:
        proc = subprocess.Popen(
            argv,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env={**child_env(), **STALL_TOLERANT},
        )
    try:
        _wait_log(log, "ready in", proc, 60)
        status = httpx.get(f"http://127.0.0.2:{port}/api/status", timeout=5).json()
        viewer_url = status["viewer_url"]
        assert viewer_url == f"http://127.0.0.2:{viewer}", viewer_url
        assert httpx.get(viewer_url, timeout=10).status_code == 200  # viser answers there
    finally:
        stop(proc)
    text = log.read_text()
    assert "HTTP and the 3D viewer bound to 127.0.0.2 (this machine only" in text, text
    assert "reachable from the network" not in text
