"""A live recording's channels carry the message set's schemas and Foxglove's well-known ones,
and every message matches its channel's schema: read with the reference MCAP readers (the
Python mcap.reader; the TypeScript @mcap/core, run by node) and checked with jsonschema
(draft 2020-12), none of them ours.

The run covers every kind of event: state transitions (start, e-stop, reset, start, stop), a
reference change, a gains change, an identifier reset.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from hd2ctl.messages import Frame
from hd2ctl.recordings import foxglove
from support import emulator, missing, service, start_running

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
WELL_KNOWN = {
    "/tf": "foxglove.FrameTransform",
    "/pose/real": "foxglove.PoseInFrame",
    "/pose/identified": "foxglove.PoseInFrame",
    "/pose/reference": "foxglove.PoseInFrame",
    "/scene": "foxglove.SceneUpdate",
    "/log": "foxglove.Log",
}


@pytest.fixture(scope="module")
def live_recordings(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """Two finished recordings of a live service: the first run covers every kind of
    event."""
    tmp_path = tmp_path_factory.mktemp("live")
    with (
        emulator() as emu,
        service(tmp_path, "--robot", f"127.0.0.1:{emu.port}") as svc,
        svc.client() as c,
    ):
        start_running(c)
        assert c.put("/api/reference", json={"mode": "constant", "v": 0.2}).status_code == 200
        assert c.put("/api/gains", json={"kinematic": {"k_x": 4.0}}).status_code == 200
        assert c.post("/api/run", json={"action": "reset_identifier"}).status_code == 200
        time.sleep(0.5)
        assert c.post("/api/estop").status_code == 200
        assert c.post("/api/estop/reset").status_code == 200
        time.sleep(1.2)  # the first run closes one second after leaving RUNNING
        start_running(c)
        time.sleep(0.3)
        c.post("/api/run", json={"action": "stop"})
        listed = svc.wait_until(
            lambda: [r for r in c.get("/api/recordings").json() if r["complete"]], timeout=8
        )
        path = tmp_path / "recordings" / f"{listed[-1]['id']}.mcap"
        first = tmp_path / "recordings" / f"{listed[0]['id']}.mcap"
    yield first, path


def test_every_message_of_a_live_recording_validates_against_its_channels_schema(
    live_recordings: tuple[Path, Path],
) -> None:
    first, path = live_recordings
    checked: dict[str, int] = {}
    kinds: set[str] = set()
    tick: dict[str, object] = {}
    for recording in {first, path}:
        with recording.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None
            validators = {
                ch.topic: jsonschema.Draft202012Validator(
                    json.loads(summary.schemas[ch.schema_id].data),
                    format_checker=jsonschema.FormatChecker(),
                )
                for ch in summary.channels.values()
            }
            for v in validators.values():
                jsonschema.Draft202012Validator.check_schema(v.schema)
            for _, channel, message in reader.iter_messages():
                data = json.loads(message.data)
                errors = list(validators[channel.topic].iter_errors(data))
                assert not errors, (channel.topic, data, [e.message for e in errors])
                checked[channel.topic] = checked.get(channel.topic, 0) + 1
                assert summary.schemas[channel.schema_id].name == WELL_KNOWN.get(
                    channel.topic, summary.schemas[channel.schema_id].name
                )
                if channel.topic == "/event":
                    kinds.add(data["kind"])
                elif channel.topic == "/tick":
                    tick = data
    assert checked["/tick"] > 100 and checked["/config"] == len({first, path})
    assert kinds == {"state", "reference", "gains", "identifier_reset", "recording"}, kinds
    # the /tick schema names every field of a frame, and refuses any other
    tick_schema = validators["/tick"].schema
    tick_check = validators["/tick"]
    assert not list(tick_check.iter_errors(tick))
    assert list(tick_check.iter_errors({**tick, "extra": 1}))  # strict: not any object
    assert list(tick_check.iter_errors({**tick, "x_used": tick["x_used"][:6]}))
    assert set(tick_schema["properties"]) == set(Frame.__struct_fields__)
    assert tick_schema["additionalProperties"] is False
    assert set(tick_schema["required"]) == set(Frame.__struct_fields__)
    # Foxglove's channels: poses at 50 Hz (of 333 ticks a second), a scene a second, a log
    # line per event; their schemas are the ones Foxglove publishes, as copied
    for topic, name in foxglove.CHANNELS:
        assert validators[topic].schema == foxglove.schema(name), topic
    assert 0.1 * checked["/tick"] < checked["/pose/real"] < 0.25 * checked["/tick"]
    # one transform per pose (the identified one only once the identifier's is finite)
    assert checked["/tf"] == sum(checked[t] for t in foxglove.POSE_TOPICS.values())
    assert checked["/pose/identified"] > 0
    assert checked["/scene"] >= 2 and checked["/log"] == checked["/event"]


def test_the_typescript_reference_reader_opens_a_live_recording_and_decodes_every_message(
    live_recordings: tuple[Path, Path],
) -> None:
    node = shutil.which("node")
    script = ROOT / "web" / "scripts" / "read-mcap.mjs"
    if node is None or not (ROOT / "web" / "node_modules" / "@mcap" / "core").is_dir():
        missing(
            "node with web/node_modules (@mcap/core)", "apt install nodejs npm; cd web && npm ci"
        )
    for recording in live_recordings:
        done = subprocess.run(
            [node, str(script), str(recording)], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 0, done.stderr
        seen = json.loads(done.stdout)
        with recording.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[i].topic: n
            for i, n in summary.statistics.channel_message_counts.items()
        }
        for topic, name in WELL_KNOWN.items():  # found by name
            assert seen["schemas"][name]["encoding"] == "jsonschema"
            assert seen["topics"][topic]["schema"] == name
        assert seen["topics"]["/tick"]["schema"] == "hd2ctl.Tick"
        for topic, got in seen["topics"].items():
            assert got["message_encoding"] == "json"
            assert got["undecodable"] == 0, topic
            assert got["messages"] == counts.get(topic, 0), topic  # every message
        assert seen["log_time_ordered"]
        assert seen["stream"]["done"] and seen["stream"]["messages"] == sum(counts.values())
        assert set(seen["topics"]["/pose/real"]["first"]) == {"timestamp", "frame_id", "pose"}
