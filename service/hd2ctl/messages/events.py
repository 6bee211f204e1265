"""Events: what happened in the run (a state transition, an applied change), numbered from 0
by ``seq``. Between the processes an event carries its detail in the field named after its
kind; the API (GET /api/events) and the recordings (/event) show the flat record
``{"t": ..., "kind": ..., <detail fields>}`` (:func:`event_record`)."""

from __future__ import annotations

import copy
from typing import Any, Literal

import msgspec
from msgspec import Struct

from hd2ctl.messages.gains import GainsState
from hd2ctl.messages.state import ReferenceState
from hd2ctl.messages.teleop import TeleopEvent

__all__ = [
    "Event",
    "EventKind",
    "RecordingAction",
    "RecordingNotice",
    "StateChange",
    "event_record",
    "event_record_schema",
]

EventKind = Literal["state", "reference", "gains", "identifier_reset", "teleop", "recording"]

#: What happened to the recording (docs/recordings.md, "When recording fails"): a file
#: opened (``started``, or ``split`` from the file before it), closed (``stopped``), the
#: writer failed (``failed``: a full disk, an I/O error), a run not recorded (``refused``:
#: too little free space), an old file deleted by the retention limit (``removed``).
RecordingAction = Literal["started", "split", "stopped", "failed", "refused", "removed"]


class StateChange(Struct, frozen=True, forbid_unknown_fields=True):
    """A transition of the state machine (runtime/safety.py) and why."""

    from_: str = msgspec.field(name="from")
    to: str = ""
    reason: str = ""


class RecordingNotice(Struct, frozen=True, forbid_unknown_fields=True):
    """The recorder's news: ``action`` on the recording ``id`` (empty when none was
    opened), ``reason`` in words (the error, the free space, the limit)."""

    action: RecordingAction
    id: str = ""
    reason: str = ""


class Event(Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True):
    """One event; the field named ``kind`` holds its detail (identifier_reset has none)."""

    t: float
    kind: EventKind
    seq: int = -1
    state: StateChange | None = None
    reference: ReferenceState | None = None
    gains: GainsState | None = None
    teleop: TeleopEvent | None = None
    recording: RecordingNotice | None = None

    @property
    def detail(self) -> dict[str, Any]:
        """The detail's fields (the flat record without t and kind)."""
        part = {
            "state": self.state,
            "reference": self.reference,
            "gains": self.gains,
            "teleop": self.teleop,
            "recording": self.recording,
        }.get(self.kind)
        if part is None:
            return {}
        from hd2ctl.messages.wire import to_builtins

        out: dict[str, Any] = to_builtins(part)
        return out


def event_record(event: Event) -> dict[str, Any]:
    """The flat record of GET /api/events and the /event channel."""
    return {"t": event.t, "kind": event.kind, **event.detail}


def event_record_schema() -> dict[str, Any]:
    """The JSON Schema of :func:`event_record`'s records: one variant per kind."""
    from hd2ctl.messages.wire import json_schema

    def flat(kind: str, detail: object | None) -> dict[str, Any]:
        props: dict[str, Any] = {
            "t": {"type": "number", "description": "service time, s"},
            "kind": {"const": kind},
        }
        required = ["t", "kind"]
        if detail is not None:
            schema = copy.deepcopy(json_schema(detail))
            props.update(schema["properties"])
            required += schema.get("required", [])
        return {
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": False,
        }

    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "hd2ctl event",
        "description": "Something that happened in the run: a state transition, an applied "
        "change. 'kind' says which; the other fields depend on it.",
        "oneOf": [
            flat("state", StateChange),
            flat("reference", ReferenceState),
            flat("gains", GainsState),
            flat("identifier_reset", None),
            flat("teleop", TeleopEvent),
            flat("recording", RecordingNotice),
        ],
    }
