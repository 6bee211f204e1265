"""The live Foxglove bridge, spoken to by Foxglove's own protocol client (@foxglove/ws-protocol
run by node): the subprotocol, the advertisements with the recording's channels and schemas,
a subscription to the pose channel, its messages at the configured rate; the counters on
/metrics. The 20-client load on the loop is tests/bench/bench_foxglove_bridge.py's to
report (a benchmark, not a timed test)."""

from __future__ import annotations

import itertools
import json
import re
import shutil
import statistics
import subprocess
import time
from pathlib import Path

import pytest
from websockets.exceptions import InvalidHandshake, InvalidStatus
from websockets.sync.client import connect

from hd2ctl.config import ServiceConfig
from hd2ctl.recordings import foxglove
from support import emulator, free_port, missing, service, start_running

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 20


def _node_client(url: str, topic: str, seconds: float) -> dict[str, object]:
    node = shutil.which("node")
    if node is None or not (ROOT / "web" / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        missing("node with web/node_modules (@foxglove/ws-protocol)", "cd web; npm ci")
    done = subprocess.run(
        [node, str(ROOT / "web" / "scripts" / "foxglove-client.mjs"), url, topic, str(seconds)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    out: dict[str, object] = json.loads(done.stdout)
    return out


def test_the_bridge_is_off_unless_configured() -> None:
    assert ServiceConfig().service.foxglove_port == 0


def test_foxglove_s_client_subscribes_to_the_pose_and_gets_it_at_the_configured_rate(
    tmp_path: Path,
) -> None:
    port = free_port()
    with (
        emulator() as emu,
        service(
            tmp_path,
            "--robot",
            f"127.0.0.1:{emu.port}",
            "--foxglove-port",
            str(port),
            env={"HD2CTL_SERVICE_FOXGLOVE_RATE_HZ": str(RATE_HZ)},
        ) as svc,
        svc.client() as c,
    ):
        assert c.get("/api/status").json()["foxglove_url"] == f"ws://127.0.0.1:{port}"
        start_running(c)
        got = _node_client(f"ws://127.0.0.1:{port}", "/pose/real", 3.0)
        # a client without the subprotocol is turned away
        with (
            pytest.raises((InvalidHandshake, InvalidStatus, OSError)),
            connect(f"ws://127.0.0.1:{port}", open_timeout=5) as ws,
        ):
            ws.recv(timeout=5)
            ws.recv(timeout=5)
        metrics = c.get("/metrics").text
        c.post("/api/run", json={"action": "stop"})

    assert got["subprotocol"] == "foxglove.websocket.v1"
    info = got["serverInfo"]
    assert isinstance(info, dict) and info["name"] == "hd2ctl"
    channels = {ch["topic"]: ch for ch in got["channels"]}  # type: ignore[attr-defined]
    expected = {"/tick": "hd2ctl.Tick", "/event": "hd2ctl.Event", **dict(foxglove.CHANNELS)}
    assert {t: ch["schemaName"] for t, ch in channels.items()} == expected
    for topic, name in foxglove.CHANNELS:
        assert channels[topic]["encoding"] == "json"
        assert json.loads(channels[topic]["schema"]) == foxglove.schema(name)
    assert got["undecodable"] == 0 and got["status"] == []
    # the configured rate: 20 a second, the newest frame each time
    window = float(got["window_s"])  # type: ignore[arg-type]
    n = int(got["messages"])  # type: ignore[call-overload]
    assert 0.75 * RATE_HZ * window <= n <= RATE_HZ * window + 2, (n, window)
    times = got["times_ms"]
    assert isinstance(times, list)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert 0.8 * 1000 / RATE_HZ <= statistics.median(gaps) <= 1.25 * 1000 / RATE_HZ, gaps
    first = got["first"]
    assert isinstance(first, dict)
    msg = first["msg"]
    assert msg["frame_id"] == "world" and set(msg["pose"]) == {"position", "orientation"}
    assert abs(int(first["timestamp"]) / 1e9 - time.time()) < 60  # Unix time, as recorded
    # latest wins: the frames in between are counted, not queued
    skipped = re.search(r"^hd2ctl_foxglove_frames_skipped_total (\S+)$", metrics, re.M)
    assert skipped and float(skipped.group(1)) > 0
    dropped = re.search(r"^hd2ctl_foxglove_messages_dropped_total (\S+)$", metrics, re.M)
    assert dropped and float(dropped.group(1)) == 0.0
