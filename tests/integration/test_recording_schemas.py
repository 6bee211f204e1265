"""A live recording's channels carry the message set's schemas, and every message matches its
channel's schema: read with the reference MCAP reader (mcap.reader) and checked with
jsonschema (draft 2020-12), neither of them ours.

The run covers every kind of event: state transitions (start, e-stop, reset, start, stop), a
reference change, a gains change, an identifier reset.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from hd2ctl.messages import Frame
from support import emulator, service, start_running

pytestmark = pytest.mark.integration


def test_every_message_of_a_live_recording_validates_against_its_channels_schema(
    tmp_path: Path,
) -> None:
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
                if channel.topic == "/event":
                    kinds.add(data["kind"])
                elif channel.topic == "/tick":
                    tick = data
    assert checked["/tick"] > 100 and checked["/config"] == len({first, path})
    assert kinds == {"state", "reference", "gains", "identifier_reset"}, kinds
    # the /tick schema names every field of a frame, and refuses any other
    tick_schema = validators["/tick"].schema
    tick_check = validators["/tick"]
    assert not list(tick_check.iter_errors(tick))
    assert list(tick_check.iter_errors({**tick, "extra": 1}))  # strict: not any object
    assert list(tick_check.iter_errors({**tick, "x_used": tick["x_used"][:6]}))
    assert set(tick_schema["properties"]) == set(Frame.__struct_fields__)
    assert tick_schema["additionalProperties"] is False
    assert set(tick_schema["required"]) == set(Frame.__struct_fields__)
