"""Access: the bearer token on write endpoints (e-stop always open), the loopback bind and its
log line, CORS closed by default, the link signed with the configured key (the embedded
emulator gets the same key), the key and the token never logged, returned or on a command
line, and a robot with another key (or none) never moving.

The service runs as deployed without a robot configured: ``hd2ctl serve`` with HD2CTL_TOKEN
and HD2CTL_KEY in its environment and the embedded emulator as its child.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets
from faultrig import (
    REF,
    Case,
    RunData,
    Svc,
    emulator,
    faulted,
    reference,
    run_attempts,
    service,
    start_running,
    stop_run,
    to_idle,
    wait_until,
)

from hd2ctl.recordings.reader import read_config, read_ticks

pytestmark = pytest.mark.integration

TOKEN = "tok-" + "7" * 28
KEY = "9e" * 32  # 32 bytes, for these tests only
OTHER_KEY = "42" * 32


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Svc]:
    tmp = tmp_path_factory.mktemp("access")
    with service(tmp, env={"HD2CTL_KEY": KEY}, token=TOKEN) as svc:
        yield svc


WRITES: list[tuple[str, str, Any]] = [
    ("PUT", "/api/reference", {"mode": "constant", "v": 0.3, "omega": 0.0}),
    ("PUT", "/api/gains", {"delay": 7}),
    ("POST", "/api/run", {"action": "start"}),
    ("POST", "/api/estop/reset", None),
]
BAD_AUTH: list[dict[str, str]] = [
    {},
    {"Authorization": "Bearer wrong"},
    {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": f"Bearer {TOKEN}x"},
    {"Authorization": f"Bearer {TOKEN[:-1]}"},
    {"Authorization": "Bearer"},
]


def _state(c: httpx.Client) -> tuple[Any, ...]:
    st = c.get("/api/status").json()
    return (
        st["state"],
        c.get("/api/gains").json(),
        c.get("/api/reference").json(),
        len(c.get("/api/events", params={"limit": 500}).json()),
    )


def test_writes_without_a_valid_token_get_401_and_change_nothing_while_estop_stays_open(
    secure: Svc,
) -> None:
    case = Case(
        "auth_token",
        "access",
        f"{len(WRITES)} write endpoints x {len(BAD_AUTH)} missing or wrong Authorization headers",
    )
    answers: dict[str, list[int]] = {}
    with secure.client(auth=False) as c:
        wait_until(lambda: c.get("/api/status").json()["link_state"] != "lost", 10)
        before = _state(c)
        for method, path, body in WRITES:
            for headers in BAD_AUTH:
                r = c.request(method, path, json=body, headers=headers)
                answers.setdefault(f"{method} {path}", []).append(r.status_code)
                if r.status_code == 401:
                    case.check(
                        f"www_authenticate {method} {path}",
                        r.headers.get("www-authenticate") == "Bearer",
                        dict(r.headers),
                    )
        time.sleep(0.3)  # a change would be in the next snapshot
        after = _state(c)
        case["answers"] = answers
        case.check(
            "every_unauthenticated_write_got_401",
            all(code == 401 for codes in answers.values() for code in codes),
            answers,
        )
        case.check("nothing_changed", after == before, {"before": before[0], "after": after[0]})
        # e-stop needs no token; leaving it does
        r = c.post("/api/estop")
        case.check("estop_without_token", r.status_code == 200, r.status_code)
        case.check(
            "estop_latched", c.get("/api/status").json()["state"] == "STOPPED_BY_ESTOP", None
        )
        r = c.post("/api/estop/reset")
        case.check("reset_needs_the_token", r.status_code == 401, r.status_code)
        ok = c.post("/api/estop/reset", headers={"Authorization": f"Bearer {TOKEN}"})
        case.check("reset_with_the_token", ok.json().get("state") == "IDLE", ok.text)
        r = c.put("/api/gains", json={"delay": 7}, headers={"Authorization": f"Bearer {TOKEN}"})
        case.check("write_with_the_token", r.status_code == 200 and r.json()["delay"] == 7, r.text)
        case["did"] = (
            f"401 to all {sum(len(v) for v in answers.values())}, nothing changed; e-stop "
            "without a token: STOPPED_BY_ESTOP; reset: 401 without, IDLE with the token"
        )
        c.put(
            "/api/gains",
            json={"delay": before[1]["delay"]},
            headers={"Authorization": f"Bearer {TOKEN}"},
        )
    case.finish()


def _primary_address() -> str | None:
    """This machine's address on its default route (no packet is sent), if it has one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            addr: str = s.getsockname()[0]
        except OSError:
            return None
    return None if addr.startswith("127.") else addr


def _tcp_listeners(port: int) -> list[str]:
    """Local addresses (hex, as /proc/net/tcp writes them) listening on ``port``."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(name) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                    out.append(local.rsplit(":", 1)[0])
    return out


def test_http_listens_on_loopback_only_says_so_at_start_and_keeps_cors_closed(
    secure: Svc,
) -> None:
    case = Case("bind_and_cors", "access", "default host; a request from another origin")
    port = int(secure.url.rsplit(":", 1)[1])
    log = secure.log.read_text()
    case.check(
        "log_says_loopback",
        "HTTP bound to 127.0.0.1 (this machine only" in log,
        [line for line in log.splitlines() if "HTTP bound" in line],
    )
    listeners = _tcp_listeners(port)
    case["listeners"] = listeners
    case.check("listens_on_127_0_0_1_only", listeners == ["0100007F"], listeners)
    other = _primary_address()
    if other is not None:
        refused = False
        try:
            socket.create_connection((other, port), timeout=2).close()
        except OSError:
            refused = True
        case.check("not_reachable_on_the_lan_address", refused, other)
    with secure.client(auth=False) as c:
        origin = {"Origin": "http://evil.example"}
        simple = c.get("/api/status", headers=origin)
        pre = c.options(
            "/api/reference",
            headers={**origin, "Access-Control-Request-Method": "PUT"},
        )
        case["cors"] = {
            "get": dict(simple.headers),
            "preflight": [pre.status_code, dict(pre.headers)],
        }
        case.check(
            "no_access_control_allow_origin",
            "access-control-allow-origin" not in simple.headers
            and "access-control-allow-origin" not in pre.headers
            and pre.status_code != 200,
            case["cors"],
        )
    case.finish()


def _children(pid: int) -> list[int]:
    kids: list[int] = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(p.name))
    return kids


def _ws_frames(url: str, n: int = 5) -> str:
    async def run() -> str:
        async with websockets.connect(url.replace("http://", "ws://") + "/ws/telemetry") as ws:
            return "".join([str(await ws.recv()) for _ in range(n)])

    return asyncio.run(run())


def test_the_link_is_signed_with_the_key_and_the_key_is_never_logged_returned_or_shown(
    secure: Svc,
) -> None:
    case = Case(
        "key_secrecy",
        "access",
        "robot.key and service.token set from the environment; the embedded emulator",
    )
    # the link works, so the embedded emulator signs with the same key (a keyed service
    # drops unsigned telemetry) and checks ours
    to_idle(secure)
    rid = start_running(secure)
    reference(secure, REF)
    time.sleep(2.0)
    link = secure.link()
    run = RunData.read(stop_run(secure, rid))
    case.run_figures(run)
    case["link_drops"] = {k: v for k, v in link["dropped_total"].items() if v}
    case.check(
        "signed_link_runs",
        run.running() != []
        and link["dropped_total"]["unsigned"] == 0
        and link["dropped_total"]["bad_signature"] == 0,
        case["link_drops"],
    )
    # every GET the API offers, a recording in both formats, WebSocket frames, the log
    with secure.client(auth=False) as c:
        spec = c.get("/openapi.json").json()
        bodies = {"/openapi.json": json.dumps(spec), "/docs": c.get("/docs").text}
        for path, ops in spec["paths"].items():
            if "get" not in ops:
                continue
            if "{recording_id}" in path:
                for rec in c.get("/api/recordings").json():
                    for fmt in ("mcap", "csv"):
                        r = c.get(path.replace("{recording_id}", rec["id"]), params={"format": fmt})
                        bodies[f"{path}?{rec['id']}&{fmt}"] = r.content.decode("latin-1")
            else:
                bodies[path] = c.get(path).text
        bodies["/"] = c.get("/").text
    bodies["ws"] = _ws_frames(secure.url)
    secrets = {
        "key": re.compile(re.escape(KEY), re.I),
        "key_bytes": re.compile(re.escape(bytes.fromhex(KEY).decode("latin-1"))),
        "token": re.compile(re.escape(TOKEN)),
    }
    found = {
        f"{what} in {where}": True
        for where, text in bodies.items()
        for what, rx in secrets.items()
        if rx.search(text)
    }
    log = secure.log.read_text()
    found |= {f"{what} in the log": True for what, rx in secrets.items() if rx.search(log)}
    # the command lines of serve, its control process, the embedded emulator and the
    # resource tracker that multiprocessing starts for the telemetry ring's shared memory
    pids = [secure.proc.pid, *_children(secure.proc.pid)]
    cmdlines = {pid: Path(f"/proc/{pid}/cmdline").read_bytes().decode("latin-1") for pid in pids}
    found |= {
        f"{what} on the command line of pid {pid}": True
        for pid, text in cmdlines.items()
        for what, rx in secrets.items()
        if rx.search(text)
    }
    case["searched"] = {"responses": len(bodies), "log_bytes": len(log), "processes": len(pids)}
    roles = sorted(
        "tracker" if "multiprocessing.resource_tracker" in c
        else "control" if "hd2ctl.runtime.worker" in c
        else "emulator" if "hd2ctl.cli emulate" in c.replace("\0", " ")
        else "serve" if pid == secure.proc.pid
        else c.replace("\0", " ")[:80]
        for pid, c in cmdlines.items()
    )  # fmt: skip
    case.check("the_four_processes", roles == ["control", "emulator", "serve", "tracker"], roles)
    case.check("secrets_nowhere", not found, sorted(found))
    case["secrets_found"] = sorted(found)
    case["did"] = (
        f"ran signed; key and token in none of {len(bodies)} GET responses (MCAP and CSV "
        f"included), the log, the {len(pids)} command lines"
    )
    recorded = read_config(run.path) or {}
    masked = recorded.get("config", {})
    case.check(
        "recording_config_masks_them",
        masked.get("robot", {}).get("key") == "<set>"
        and masked.get("service", {}).get("token") == "<set>",
        {"robot.key": masked.get("robot", {}).get("key")},
    )
    case.finish()


# --- a robot with another key, or a service without one -----------------------------------------
@pytest.mark.parametrize(
    ("name", "service_key"), [("wrong_key", OTHER_KEY), ("unsigned_service", "")]
)
def test_a_robot_with_another_key_never_moves(tmp_path: Path, name: str, service_key: str) -> None:
    case = Case(
        name,
        "access",
        "robot keyed with key B, service with key A"
        if service_key
        else "robot keyed with key B, service without a key",
    )
    with emulator("--key", KEY) as emu:
        env = {"HD2CTL_KEY": service_key} if service_key else {}
        with service(tmp_path, "--robot", f"127.0.0.1:{emu.port}", env=env, token=TOKEN) as svc:
            time.sleep(1.0)
            first = emu.status()
            with svc.client() as c:
                starts = [
                    c.post("/api/run", json={"action": "start"}).status_code for _ in range(5)
                ]
                c.put("/api/reference", json={"mode": "constant", "v": 0.5, "omega": 1.0})
            time.sleep(2.0)
            last = emu.status()
            link = svc.link()
    fw0, fw1 = first["firmware"], last["firmware"]
    case["robot"] = {
        "commands_received": fw1["commands_received"],
        "rejected_growth": {
            k: fw1["rejected"][k] - fw0["rejected"][k]
            for k in fw1["rejected"]
            if fw1["rejected"][k]
        },
        "true_state": last["true_state"],
        "motors_stopped": last["motors_stopped"],
    }
    case["service"] = {"start_answers": starts, "link_state": link["state"]}
    case["did"] = f"start refused {starts}; link {link['state']}"
    case.check("start_refused", all(s == 409 for s in starts), starts)
    case.check(
        "robot_never_moved",
        fw1["commands_received"] == 0
        and last["motors_stopped"]
        and all(v == 0.0 for v in last["true_state"]),
        case["robot"],
    )
    reason = "bad_signature" if service_key else "unsigned"
    case.check(
        f"robot_rejects_{reason}",
        fw1["rejected"][reason] > fw0["rejected"][reason],
        case["robot"]["rejected_growth"],
    )
    case.check("link_lost", link["state"] == "lost", link["state"])
    case.finish()


def test_a_recording_downloaded_while_it_is_written_arrives_whole_and_opens(
    secure: Svc, tmp_path: Path
) -> None:
    """schemathesis found it: the file grew (a chunk is flushed every 0.2 s) between the
    length declared and the last byte sent, and the response broke (IncompleteRead). Read
    slowly, 40 downloads of the growing file overlap a flush many times over."""
    case = Case("growing_download", "api", "GET /api/recordings/{id} of the run being recorded")

    def attempt() -> tuple[RunData, dict[str, Any]]:
        to_idle(secure)
        rid = start_running(secure)
        reference(secure, REF)
        time.sleep(2.5)  # some 100 kB: several 64 kB chunks to send
        downloads: list[Any] = []
        body = b""
        try:
            with secure.client(auth=False) as c:
                for _ in range(40):
                    with c.stream("GET", f"/api/recordings/{rid}") as r:
                        declared = int(r.headers["content-length"])
                        body = b""
                        for chunk in r.iter_bytes(16384):
                            body += chunk
                            time.sleep(0.002)
                    downloads.append((declared, len(body)))
        except httpx.HTTPError as exc:
            downloads.append(repr(exc))
        path = stop_run(secure, rid)
        last = tmp_path / "last.mcap"
        last.write_bytes(body)
        return RunData.read(path), {"downloads": downloads, "last": last}

    run, extra = run_attempts(case, attempt)
    downloads = extra["downloads"]
    ticks = read_ticks(extra["last"])
    case.run_figures(run)
    case["downloads"] = {"n": len(downloads), "first": downloads[0], "last": downloads[-1]}
    case["ticks_in_the_last"] = len(ticks.messages)
    whole = all(isinstance(d, tuple) and d[0] == d[1] for d in downloads)
    case.check("every_download_whole", whole and len(downloads) == 40, downloads[-3:])
    case.check(
        "the_file_grew_meanwhile",
        whole and downloads[-1][0] > downloads[0][0] and not faulted(run),
        [downloads[0], downloads[-1], run.states()],
    )
    case.check("the_last_opens", len(ticks.messages) > 0, len(ticks.messages))
    case.finish()
