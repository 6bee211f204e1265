"""The service and the emulator as real processes on loopback, driven over real HTTP and
WebSocket (issue: the control service)."""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import websockets

import bounds
from hd2ctl.api.schemas import MAX_REFERENCE_POINTS
from support import Emulator, Service, emulator, service, start_running

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Emulator, Service]]:
    tmp = tmp_path_factory.mktemp("rig")
    # A 0.5 s watchdog on both sides (the service proposes it and times LOST by it): these
    # tests are about references, e-stop and faults, and a stall of the shared VM over 0.1 s
    # (CI saw one) would fault a run midway. The 0.1 s default is tested over the link in
    # tests/integration/test_link_emulator.py and tests/faults/.
    with (
        emulator("--watchdog", "0.5") as emu,
        service(
            tmp, "--robot", f"127.0.0.1:{emu.port}", env={"HD2CTL_ROBOT_WATCHDOG": "0.5"}
        ) as svc,
    ):
        yield emu, svc


def frames(url: str, seconds: float, rate: float = 0) -> list[dict[str, Any]]:
    """Every frame streamed for ``seconds`` (rate 0 = every tick)."""

    async def run() -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        ws_url = url.replace("http://", "ws://") + f"/ws/telemetry?rate={rate}"
        async with websockets.connect(ws_url) as ws:
            hello = json.loads(await ws.recv())
            assert hello["type"] == "hello"
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 2))
                out.extend(msg["frames"])
        return out

    return asyncio.run(run())


def reset_to_idle(svc: Service) -> None:
    with svc.client() as c:
        c.post("/api/run", json={"action": "stop"})
        c.post("/api/estop/reset")
        c.put("/api/reference", json={"mode": "constant", "v": 0.0, "omega": 0.0})
        assert c.get("/api/status").json()["state"] == "IDLE"


def test_reference_change_is_applied_and_the_robot_follows(rig: tuple[Emulator, Service]) -> None:
    emu, svc = rig
    reset_to_idle(svc)
    with svc.client() as c:
        start_running(c)
        x0 = emu.control({"cmd": "status"})["status"]["true_state"]
        r = c.put("/api/reference", json={"mode": "constant", "v": 0.3, "omega": 0.0})
        assert r.status_code == 200, r.text
        assert c.get("/api/reference").json()["v"] == pytest.approx(0.3)
        got = frames(svc.url, 3.0, rate=50)
        x1 = emu.control({"cmd": "status"})["status"]["true_state"]
        c.post("/api/run", json={"action": "stop"})
    assert all(f["state"] == "RUNNING" for f in got[-20:])
    # the reference robot moved at 0.3 m/s, and so did the real one (the emulator's truth)
    tail = got[-50:]
    assert all(f["ref"][3] == pytest.approx(0.3, abs=1e-6) for f in tail)
    travelled = ((x1[0] - x0[0]) ** 2 + (x1[1] - x0[1]) ** 2) ** 0.5
    assert 0.6 < travelled < 1.1, travelled  # ~3 s at 0.3 m/s after a 0.3 s ramp
    # the emulator adds sensor noise, PWM steps and its own clock: millimetres, not the
    # simulation's micrometres (docs/results.md); bounds at 3x the worst of three runs
    e = np.array([f["e_track"] for f in tail])
    rmse = np.sqrt((e**2).mean(axis=0))
    bounds.check(
        "service_reference_follows",
        {f"rmse.{a}": float(v) for a, v in zip(("x", "y", "theta"), rmse, strict=True)},
    )


def test_estop_gives_zero_volts_in_the_tick_that_takes_it_within_the_measured_latency(
    rig: tuple[Emulator, Service],
) -> None:
    emu, svc = rig
    reset_to_idle(svc)
    with svc.client() as c:
        start_running(c)
        c.put("/api/reference", json={"mode": "constant", "v": 0.3, "omega": 0.3})
        time.sleep(1.0)
        timing: dict[str, float] = {}

        def estop() -> httpx.Response:
            timing["sent"] = time.monotonic()
            r = c.post("/api/estop")
            timing["answered"] = time.monotonic()
            return r

        async def stream_and_stop() -> tuple[list[dict[str, Any]], httpx.Response]:
            out: list[dict[str, Any]] = []
            async with websockets.connect(
                svc.url.replace("http", "ws") + "/ws/telemetry?rate=0"
            ) as ws:
                await ws.recv()
                loop = asyncio.get_running_loop()
                stop = loop.run_in_executor(None, estop)
                t_end = time.monotonic() + 1.0
                while time.monotonic() < t_end:
                    out.extend(json.loads(await ws.recv())["frames"])
                return out, await stop

        got, reply = asyncio.run(stream_and_stop())
        assert reply.status_code == 200, reply.text
        assert c.get("/api/status").json()["state"] == "STOPPED_BY_ESTOP"
        # latched: start is refused until a reset
        assert c.post("/api/run", json={"action": "start"}).status_code == 409
    first = next(i for i, f in enumerate(got) if f["state"] == "STOPPED_BY_ESTOP")
    assert got[first - 1]["u"] != [0.0, 0.0], "the robot was not driven before"
    assert all(f["u"] == [0.0, 0.0] for f in got[first:]), "non-zero volts after the e-stop"
    ticks = [f["k"] for f in got[first - 1 :]]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), "frames were skipped"
    # the reply is the status the loop published when it applied the e-stop: the zero-volt
    # command went out in that very tick (the flag is taken first thing in a tick)
    assert reply.json()["ticks"] == got[first]["k"], (reply.json()["ticks"], got[first]["k"])
    # and that tick came within the request's round trip (HTTP, the control process's
    # socket, the wait for the next tick, the answer back), which bounds the latency from
    # the request to the zero-volt command
    bounds.check("estop_latency", {"round_trip_s": timing["answered"] - timing["sent"]})
    st = emu.control({"cmd": "status"})["status"]
    assert st["estop_latched"] is True
    assert st["motors_stopped"] is True


def test_link_blackout_faults_stops_the_robot_and_needs_a_reset(
    rig: tuple[Emulator, Service],
) -> None:
    emu, svc = rig
    reset_to_idle(svc)
    with svc.client() as c:
        start_running(c)
        c.put("/api/reference", json={"mode": "constant", "v": 0.2, "omega": 0.0})
        time.sleep(0.8)
        emu.control({"cmd": "blackout", "direction": "both", "on": True})
        t_cut = time.monotonic()
        svc.wait_until(lambda: c.get("/api/status").json()["state"] == "FAULT", timeout=2)
        assert time.monotonic() - t_cut < 1.0
        status = c.get("/api/status").json()
        assert "LOST" in status["reason"]
        time.sleep(0.3)
        robot = emu.control({"cmd": "status"})["status"]
        assert robot["motors_stopped"] is True and robot["watchdog_tripped"] is True, robot
        emu.control({"cmd": "blackout", "direction": "both", "on": False})
        svc.wait_until(lambda: c.get("/api/link").json()["state"] == "ok", timeout=6)
        time.sleep(0.5)
        assert c.get("/api/status").json()["state"] == "FAULT", "recovered without a reset"
        assert c.post("/api/run", json={"action": "start"}).status_code == 409
        assert c.post("/api/estop/reset").json()["state"] == "IDLE"
        start_running(c)
        assert c.get("/api/status").json()["state"] == "RUNNING"
        c.post("/api/run", json={"action": "stop"})


BAD_BODIES: list[tuple[str, str, Any, list[Any]]] = [
    ("PUT", "/api/reference", {"mode": "constant", "v": 5.0}, ["body", "v"]),
    ("PUT", "/api/reference", {"mode": "constant", "v": 0.9}, ["body", "v"]),  # > v_max 0.8
    ("PUT", "/api/reference", {"mode": "constant", "omega": "fast"}, ["body", "omega"]),
    ("PUT", "/api/reference", {"mode": "warp"}, ["body", "mode"]),
    ("PUT", "/api/reference", {"mode": "profile", "profile": "nope"}, ["body"]),
    (
        "PUT",
        "/api/reference",
        {"mode": "piecewise_linear", "points": [[1, 0, 0], [0, 0, 0]]},
        ["body"],
    ),
    (
        "PUT",
        "/api/gains",
        {"kinematic": {"k_x": -1, "k_y": 1, "k_theta": 1}},
        ["body", "kinematic", "k_x"],
    ),
    (
        "PUT",
        "/api/gains",
        {"super_twisting": {"k1": 0, "k2": 10}},
        ["body", "super_twisting", "k1"],
    ),
    (
        "PUT",
        "/api/gains",
        {"inverse_optimal": {"P_v": [[1, 2], [3, 4]], "R_v": 1, "P_i": 1, "R_i": 1}},
        ["body", "inverse_optimal", "P_v"],
    ),
    (
        "PUT",
        "/api/gains",
        {"inverse_optimal": {"P_v": [[1, 0], [0, -1]], "R_v": 1, "P_i": 1, "R_i": 1}},
        ["body", "inverse_optimal", "P_v"],
    ),
    ("PUT", "/api/gains", {"delay": 51}, ["body", "delay"]),
    ("PUT", "/api/gains", {"controller": "pid"}, ["body", "controller"]),
    ("PUT", "/api/gains", {"ekf": {"q": -1}}, ["body", "ekf", "q"]),
    ("PUT", "/api/gains", {"ekf": {"p0": 100, "p_max": 10}}, ["body", "ekf"]),
    ("POST", "/api/run", {"action": "launch"}, ["body", "action"]),
]


@pytest.mark.parametrize(("method", "path", "body", "loc"), BAD_BODIES)
def test_bad_values_get_422_naming_the_field_and_change_nothing(
    rig: tuple[Emulator, Service], method: str, path: str, body: Any, loc: list[Any]
) -> None:
    _, svc = rig
    with svc.client() as c:
        before = (c.get("/api/gains").json(), c.get("/api/reference").json())
        r = c.request(method, path, json=body)
        assert r.status_code == 422, r.text
        detail = r.json()["detail"]
        assert any(d["loc"][: len(loc)] == loc for d in detail), detail
        assert all(d["msg"] for d in detail)
        assert (c.get("/api/gains").json(), c.get("/api/reference").json()) == before


def test_a_get_after_a_put_reads_what_was_put_even_across_snapshots(
    rig: tuple[Emulator, Service],
) -> None:
    """Read your writes: the API process's cache takes the reply at once and must not be
    set back by a 10 Hz snapshot the control process built before it applied the change."""
    _, svc = rig
    reset_to_idle(svc)
    stale = []
    with svc.client() as c:
        for i in range(20):
            v = 0.1 if i % 2 else 0.2
            r = c.put("/api/reference", json={"mode": "constant", "v": v, "omega": 0.0})
            assert r.status_code == 200, r.text
            t_end = time.monotonic() + 0.15  # at least one snapshot lands meanwhile
            while time.monotonic() < t_end:
                got = c.get("/api/reference").json()["v"]
                if got != v:
                    stale.append((i, v, got))
    reset_to_idle(svc)
    assert not stale, stale[:5]


def test_the_gains_read_back_are_accepted_as_they_are(rig: tuple[Emulator, Service]) -> None:
    _, svc = rig
    with svc.client() as c:
        gains = c.get("/api/gains").json()
        r = c.put("/api/gains", json=gains)
        assert r.status_code == 200, r.text
        assert c.get("/api/gains").json() == gains


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_non_finite_numbers_are_rejected(rig: tuple[Emulator, Service], token: str) -> None:
    _, svc = rig
    with svc.client() as c:
        for path, raw in (
            ("/api/reference", f'{{"mode": "constant", "v": {token}}}'),
            ("/api/gains", f'{{"super_twisting": {{"k1": {token}, "k2": 1}}}}'),
            (
                "/api/gains",
                f'{{"inverse_optimal": {{"P_v": [[{token}, 0], [0, 1]], "R_v": 1, "P_i": 1,'
                ' "R_i": 1}}',
            ),
        ):
            r = c.put(path, content=raw, headers={"content-type": "application/json"})
            assert r.status_code == 422, (path, raw, r.text)


def test_random_json_never_reaches_the_loop(rig: tuple[Emulator, Service]) -> None:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    _, svc = rig
    json_values = st.recursive(
        st.none()
        | st.booleans()
        | st.floats(allow_nan=False, allow_infinity=False)
        | st.integers()
        | st.text(max_size=8),
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
        ),
        max_leaves=12,
    )
    keys = st.sampled_from(
        [
            "mode",
            "v",
            "omega",
            "profile",
            "points",
            "controller",
            "kinematic",
            "inverse_optimal",
            "super_twisting",
            "ekf",
            "delay",
            "action",
        ]
    )
    bodies = st.dictionaries(keys, json_values, max_size=4) | json_values
    accepted = []
    with svc.client() as c:
        time.sleep(0.3)  # a snapshot newer than every event so far
        t_before = c.get("/api/status").json()["uptime_s"]

        @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
        @given(path=st.sampled_from(["/api/reference", "/api/gains"]), body=bodies)
        def fuzz(path: str, body: Any) -> None:
            before = c.get(path).json()
            r = c.put(path, json=body)
            assert r.status_code in (200, 422), r.text
            if r.status_code == 422:
                assert c.get(path).json() == before
            else:
                accepted.append(path)

        fuzz()
        # every accepted body is one applied event of its kind; nothing else reached the loop
        # (the API process holds the newest 100 events of the 10 Hz snapshot)
        assert c.get("/api/status").status_code == 200
        kinds = {"/api/reference": "reference", "/api/gains": "gains"}
        want = [kinds[p] for p in accepted][-100:]
        time.sleep(0.3)
        new = [e["kind"] for e in c.get("/api/events", params={"limit": 500}).json()
               if e["t"] > t_before]  # fmt: skip
        assert new == want, (len(new), len(want), new[:5], want[:5])


def test_status_loop_link_and_metrics_have_the_documented_shape(
    rig: tuple[Emulator, Service],
) -> None:
    _, svc = rig
    with svc.client() as c:
        st = c.get("/api/status").json()
        assert {"state", "link_address", "viewer_url"} <= st.keys()
        _host, port = st["link_address"].rsplit(":", 1)
        assert int(port) > 0
        lp = c.get("/api/loop").json()
        assert lp["period_s"] == pytest.approx(0.003)
        assert lp["ticks"] > 0
        assert {"median", "p99", "max"} <= lp["lateness_s"].keys()
        assert 0 <= lp["missed_fraction"] <= 1 and lp["missed_deadlines"] >= 0
        ln = c.get("/api/link").json()
        assert {"rtt_s", "loss", "dropped_total"} <= ln.keys()
        assert {"down", "up"} <= ln["loss"].keys()
        assert 0.0 <= ln["loss"]["down_evidence"] < 30.0  # a clean link: no heavy loss
        assert 0.0 <= ln["loss"]["up_evidence"] < 30.0
        assert "bad_crc" in ln["dropped_total"]
        m = c.get("/metrics")
        assert m.status_code == 200 and m.headers["content-type"].startswith("text/plain")
        assert "hd2ctl_ticks_total" in m.text and "hd2ctl_tick_lateness_seconds_bucket" in m.text
        assert 'hd2ctl_link_loss_evidence_nats{direction="down"}' in m.text
        assert c.get("/openapi.json").json()["paths"].keys() >= {
            "/api/status",
            "/api/reference",
            "/api/gains",
            "/api/run",
            "/api/estop",
            "/api/estop/reset",
            "/api/link",
            "/api/loop",
            "/api/recordings",
        }


def test_sigterm_commands_zero_volts_and_exits_cleanly(tmp_path: Path) -> None:
    from support import stop

    # a 2 s watchdog (proposed by the service in its HELLO): it cannot be what stopped them
    with (
        emulator("--watchdog", "2.0") as emu,
        service(
            tmp_path, "--robot", f"127.0.0.1:{emu.port}", env={"HD2CTL_ROBOT_WATCHDOG": "2.0"}
        ) as svc,
    ):
        with svc.client() as c:
            start_running(c)
            c.put("/api/reference", json={"mode": "constant", "v": 0.3, "omega": 0.0})
            time.sleep(1.0)
        assert stop(svc.proc) == 0
        # the watchdog (2 s) has not fired: the motors stopped because zero volts came
        st = emu.control({"cmd": "status"})["status"]
        assert st["watchdog_tripped"] is False, st
        assert max(abs(u) for u in st["firmware"]["u_applied"]) == 0.0, st
    assert "zero volts" in svc.log.read_text()


def test_a_run_is_recorded_tick_by_tick_and_downloadable(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    with (
        emulator() as emu,
        service(tmp_path, "--robot", f"127.0.0.1:{emu.port}") as svc,
        svc.client() as c,
    ):
        start_running(c)
        c.put("/api/reference", json={"mode": "profile", "profile": "sinusoid"})
        time.sleep(2.0)
        c.post("/api/run", json={"action": "stop"})
        listed = svc.wait_until(
            lambda: [r for r in c.get("/api/recordings").json() if r["complete"]], timeout=8
        )
        rec = listed[0]
        mcap_bytes = c.get(rec["url"]).content
        csv_text = c.get(rec["csv_url"]).text
        assert c.get("/api/recordings/not-an-id").status_code == 404
        assert c.get("/api/recordings/..%2F..%2Fetc%2Fpasswd").status_code == 404
    path = tmp_path / "dl.mcap"
    path.write_bytes(mcap_bytes)
    with path.open("rb") as f:
        reader = make_reader(f)
        ticks = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/tick"])]
        events = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/event"])]
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    ks = [t["k"] for t in ticks]
    assert len(ks) > 500  # 2 s at 3 ms, plus the 1 s tail
    assert ks == list(range(ks[0], ks[0] + len(ks))), "a tick is missing from the recording"
    # (on a loaded machine the link may fault the run before the stop: either ends it)
    assert ticks[0]["state"] == "RUNNING" and ticks[-1]["state"] in ("IDLE", "FAULT"), events
    assert any(e["kind"] == "reference" for e in events)
    assert any(e["kind"] == "state" and e["from"] == "RUNNING" for e in events)
    lines = csv_text.strip().splitlines()
    assert len(lines) == len(ticks) + 1 and lines[0].startswith("log_time_ns,k,")


def _children(pid: int) -> dict[int, str]:
    """The live child processes of ``pid`` (from /proc): pid -> command line."""
    kids = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError):
            continue  # gone meanwhile
        if int(fields[1]) == pid and fields[0] != "Z":
            kids[int(stat.parent.name)] = cmdline
    return kids


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_sigkilled_service_leaves_no_child_driving_the_robot(tmp_path: Path) -> None:
    """SIGKILL gives the service no chance to stop its children: the control process and the
    embedded emulator must notice by themselves and exit (the emulator stops its motors)."""
    with service(tmp_path, "--no-record") as svc:
        kids = _children(svc.proc.pid)
        assert any(" emulate " in c for c in kids.values()), kids
        assert len(kids) >= 2, kids  # the control process and the embedded emulator
        svc.proc.kill()
        svc.proc.wait()
        t_end = time.monotonic() + 5.0
        while any(_alive(p) for p in kids) and time.monotonic() < t_end:
            time.sleep(0.05)
        left = {p: c for p, c in kids.items() if _alive(p)}
        for p in left:
            os.kill(p, 9)
    assert not left, f"still running 5 s after the service was SIGKILLed: {left}"


def test_the_config_gains_table_is_what_the_service_starts_with(tmp_path: Path) -> None:
    cfg = tmp_path / "hd2ctl.toml"
    cfg.write_text("[gains.super_twisting]\nk1 = 3.5\nk2 = 60.0\n[gains.kinematic]\n"
                   "k_x = 4.0\nk_y = 35.0\nk_theta = 7.0\n")  # fmt: skip
    env = {"HD2CTL_GAINS_DELAY": "2"}
    with service(tmp_path, "--config", str(cfg), "--no-record", env=env) as svc:
        gains = httpx.get(svc.url + "/api/gains", timeout=5).json()
    assert gains["super_twisting"] == {"k1": 3.5, "k2": 60.0}
    assert gains["kinematic"] == {"k_x": 4.0, "k_y": 35.0, "k_theta": 7.0}
    assert gains["delay"] == 2
    assert gains["ekf"]["p0"] == 100.0  # left out: the default


def test_the_largest_reference_the_schema_allows_is_applied_and_answered(
    rig: tuple[Emulator, Service],
) -> None:
    """The schema's maximum of points: the answer carries them, and the event of the change,
    in one datagram over the socket pair."""
    _, svc = rig
    reset_to_idle(svc)
    n = MAX_REFERENCE_POINTS
    points = [[0.01 * i, 0.1, 0.0] for i in range(n)]
    with svc.client() as c:
        r = c.put("/api/reference", json={"mode": "piecewise_linear", "points": points})
        assert r.status_code == 200, r.text[:200]
        assert len(r.json()["points"]) == n
        assert len(c.get("/api/reference").json()["points"]) == n
        events = c.get("/api/events").json()
        assert events[-1]["kind"] == "reference" and len(events[-1]["points"]) == n
        too_many = c.put(
            "/api/reference", json={"mode": "piecewise_linear", "points": [*points, points[-1]]}
        )
        assert too_many.status_code == 422 and too_many.json()["detail"][0]["loc"] == [
            "body",
            "points",
        ]
    reset_to_idle(svc)


def test_websocket_frames_through_the_ring_are_the_recordings_ticks_and_the_memory_goes(
    tmp_path: Path,
) -> None:
    """The telemetry ring end to end: a WebSocket client at full rate (read by the API
    process from the shared memory) gets every tick in order, each frame equal to the
    recording's tick of the same k (read by the control process's recorder from the same
    ring); the ring's shared memory is unlinked when the service stops."""
    from mcap.reader import make_reader
    from websockets.sync.client import connect

    shm = Path("/dev/shm")
    before = set(shm.glob("hd2ctl-frames-*"))
    ws_frames: list[dict[str, Any]] = []
    dropped = 0
    with (
        emulator() as emu,
        service(tmp_path, "--robot", f"127.0.0.1:{emu.port}") as svc,
        svc.client() as c,
    ):
        assert len(set(shm.glob("hd2ctl-frames-*")) - before) == 1  # the control process's
        start_running(c)
        c.put("/api/reference", json={"mode": "profile", "profile": "sinusoid"})
        with connect(svc.url.replace("http", "ws") + "/ws/telemetry?rate=0") as ws:
            hello = json.loads(ws.recv(5))
            assert hello["every"] == 1
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                msg = json.loads(ws.recv(5))
                ws_frames += msg["frames"]
                dropped = msg["dropped"]
        c.post("/api/run", json={"action": "stop"})
        listed = svc.wait_until(
            lambda: [r for r in c.get("/api/recordings").json() if r["complete"]], timeout=8
        )
        path = tmp_path / "run.mcap"
        path.write_bytes(c.get(listed[0]["url"]).content)
    assert set(shm.glob("hd2ctl-frames-*")) - before == set()
    with path.open("rb") as f:
        ticks = {
            (t := json.loads(m.data))["k"]: t
            for _, _, m in make_reader(f).iter_messages(topics=["/tick"])
        }
    ks = [f["k"] for f in ws_frames]
    assert len(ks) > 300  # 1.5 s at 3 ms
    # in order; a gap only where the stream said it dropped frames (none on an idle machine)
    assert ks == sorted(ks) and ks[-1] - ks[0] + 1 == len(ks) + dropped, (dropped, len(ks))
    common = [k for k in ks if k in ticks]
    assert len(common) > 0.9 * len(ks)
    by_k = {f["k"]: f for f in ws_frames}
    assert all(by_k[k] == ticks[k] for k in common)
    assert any(f["state"] == "RUNNING" and f["x"] is not None for f in ws_frames)
