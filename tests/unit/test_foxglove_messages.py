"""The Foxglove messages of the recordings and the live bridge (recordings/foxglove.py) match
the JSON Schemas Foxglove publishes (checked with jsonschema, the copy checked against the
npm package @foxglove/schemas), and the layout in the repository names only fields and
topics that exist."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from hd2ctl.messages import Frame, FrameLink, FrameLoop
from hd2ctl.recordings import foxglove
from support import missing

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "service" / "hd2ctl" / "web" / "foxglove-layout.json"
T_NS = 1_797_000_000_123_456_789


def make_frame(t: float = 1.0, **kw: Any) -> Frame:
    state = (0.5, -0.25, math.pi / 2, 1.0, 1.1, 0.2, 0.3)
    fields: dict[str, Any] = {
        "k": 10,
        "t": t,
        "state": "RUNNING",
        "controller": "inverse_optimal",
        "x": state,
        "x_used": state,
        "xhat": (0.51, -0.24, math.pi / 2 + 0.01, 1.0, 1.1, 0.2, 0.3),
        "e_ident": (0.0,) * 7,
        "ref": (0.6, -0.2, math.pi / 2, 0.2, 0.0),
        "e_track": (0.1, 0.05, 0.0),
        "ref_used": (0.6, -0.2, math.pi / 2, 0.2, 0.0),
        "t_used": -0.004,
        "chi2_ref": (3.0, 3.0),
        "u": (1.0, 1.2),
        "saturated": False,
        "lost": False,
        "horizon": 1,
        "delay_ticks": 0,
        "action_lag_s": 0.002,
        "link": FrameLink("OK", 0.002, 0.0, 0.0, 0.0001, 0.001),
        "loop": FrameLoop(0.0001, 0),
    }
    fields.update(kw)
    return Frame(**fields)


def validator(name: str) -> jsonschema.Draft202012Validator:
    schema = foxglove.schema(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def check(topic: str, message: dict[str, Any]) -> None:
    name = dict(foxglove.CHANNELS)[topic]
    errors = [e.message for e in validator(name).iter_errors(json.loads(json.dumps(message)))]
    assert not errors, (topic, errors)


def test_each_pose_is_a_frame_transform_and_a_pose_in_frame_in_world() -> None:
    messages = foxglove.pose_messages(make_frame(), T_NS)
    assert [t for t, _ in messages] == [
        "/tf", "/pose/real", "/tf", "/pose/identified", "/tf", "/pose/reference",
    ]  # fmt: skip
    for topic, message in messages:
        check(topic, message)
    tf = messages[0][1]
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "base_link"
    assert tf["timestamp"] == {"sec": 1_797_000_000, "nsec": 123_456_789}
    assert tf["translation"] == {"x": 0.5, "y": -0.25, "z": 0.0}
    q = tf["rotation"]  # a yaw of pi/2 about z
    assert q["x"] == q["y"] == 0.0
    assert q["z"] == pytest.approx(math.sqrt(0.5)) and q["w"] == pytest.approx(math.sqrt(0.5))


def test_a_pose_with_a_null_or_non_finite_part_is_left_out() -> None:
    frame = make_frame(x=None, xhat=(math.nan,) * 7, ref=(None, 0.0, 0.0, 0.0, 0.0))
    messages = foxglove.pose_messages(frame, T_NS)
    # no sample: the real pose is x_used's; the identified and reference ones are left out
    assert [t for t, _ in messages] == ["/tf", "/pose/real"]


def test_the_scene_has_the_robot_the_ghost_the_reference_and_the_paths() -> None:
    scene = foxglove.Scene(0.25)
    for i in range(20):
        scene.add(make_frame(t=i * 0.02, x_used=(0.1 * i, 0.0, 0.0, 0, 0, 0, 0), x=None))
    update = scene.update(T_NS)
    check("/scene", update)
    by_id = {e["id"]: e for e in update["entities"]}
    assert set(by_id) == {
        "robot", "identified_ghost", "reference_robot", "reference_path", "real_path",
    }  # fmt: skip
    assert by_id["robot"]["frame_id"] == "base_link" and len(by_id["robot"]["cubes"]) == 4
    tracks = by_id["robot"]["cubes"][1:3]
    assert [c["pose"]["position"]["y"] for c in tracks] == [0.25, -0.25]  # at +-R
    assert by_id["identified_ghost"]["frame_id"] == "identified"
    assert by_id["identified_ghost"]["cubes"][0]["color"]["a"] < 1
    (line,) = by_id["real_path"]["lines"]
    assert len(line["points"]) == 20 and line["points"][-1]["x"] == pytest.approx(1.9)


def test_the_scene_path_keeps_one_point_per_step() -> None:
    scene = foxglove.Scene(0.25, trail_step_m=0.05)
    for i in range(100):  # 1 mm apart: 0.099 m in all
        scene.add(make_frame(x_used=(0.001 * i, 0.0, 0.0, 0, 0, 0, 0), x=None))
    assert len(scene.trails["base_link"]) == 2


@pytest.mark.parametrize(
    ("record", "level"),
    [
        ({"t": 1.0, "kind": "state", "from": "RUNNING", "to": "FAULT", "reason": "link LOST"}, 4),
        ({"t": 1.0, "kind": "state", "from": "IDLE", "to": "RUNNING", "reason": "start"}, 2),
        ({"t": 1.0, "kind": "recording", "action": "failed", "id": "a", "reason": "ENOSPC"}, 4),
        ({"t": 1.0, "kind": "recording", "action": "stopped", "id": "a", "reason": "run ended"}, 2),
        ({"t": 1.0, "kind": "identifier_reset"}, 2),
    ],
)
def test_events_are_foxglove_logs_with_a_level(record: dict[str, Any], level: int) -> None:
    topic, message = foxglove.log_message(record, T_NS)
    check(topic, message)
    assert topic == "/log" and message["level"] == level
    assert message["name"] == f"hd2ctl.{record['kind']}"


def test_the_feed_gives_poses_at_50_hz_and_a_scene_a_second() -> None:
    feed = foxglove.FoxgloveFeed(0.25)
    topics: list[str] = []
    for k in range(int(2.0 / 0.003)):  # 2 s of 3 ms ticks
        topics += [t for t, _ in feed.frame(make_frame(t=k * 0.003), T_NS + k * 3_000_000)]
    assert 96 <= topics.count("/pose/real") <= 101  # every 7th tick: 21 ms
    assert topics.count("/scene") == 2


def test_the_copied_schemas_are_foxglove_s() -> None:
    node = shutil.which("node")
    package = ROOT / "web" / "node_modules" / "@foxglove" / "schemas"
    if node is None or not package.is_dir():
        missing("node with web/node_modules (@foxglove/schemas)", "cd web; npm ci")
    names = [name for _, name in foxglove.CHANNELS]
    script = (
        "const s = require('@foxglove/schemas/jsonschema');"
        f"const names = {json.dumps(names)};"
        "console.log(JSON.stringify(Object.fromEntries(names.map("
        "(n) => [n, s[n.slice('foxglove.'.length)]]))));"
    )
    done = subprocess.run(
        [node, "-e", script], cwd=ROOT / "web", capture_output=True, text=True, check=True
    )
    theirs = json.loads(done.stdout)
    for name in names:
        assert foxglove.schema(name) == theirs[name], name


def _frame_path_ok(path: str) -> bool:
    """``/tick.field[i]`` or ``/tick.link.rtt_s`` names a field (and an index) of a Frame."""
    m = re.fullmatch(r"/tick\.(\w+)(?:\[(\d+)\]|\.(\w+))?", path)
    if not m:
        return False
    field, index, sub = m.groups()
    value = getattr(make_frame(), field, None)
    if index is not None:
        return isinstance(value, tuple) and int(index) < len(value)
    if sub is not None:
        return hasattr(value, sub)
    return value is not None


def test_the_layout_plots_fields_of_the_frame_and_shows_the_recorded_topics() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    config = layout["configById"]
    plots = [c for k, c in config.items() if k.startswith("Plot!")]
    assert len(plots) == 12  # the dashboard's charts
    for plot in plots:
        for p in plot["paths"]:
            assert _frame_path_ok(p["value"]), p["value"]
    topics = {t for t, _ in foxglove.CHANNELS} | {"/tick", "/event", "/config"}
    three_d = config["3D!scene"]
    assert set(three_d["topics"]) <= topics and three_d["followTf"] == "base_link"
    assert config["Log!events"]["topicToRender"] == "/log"
    assert config["RawMessages!status"]["topicPath"] in topics

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(config)  # every panel placed once
