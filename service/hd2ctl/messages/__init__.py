"""The message set: every request, reply, snapshot, telemetry frame and event exchanged by
the control process, the API process, the browser and the recordings, as frozen msgspec
structs, with one codec (:mod:`hd2ctl.messages.wire`: the NaN rule lives there) and JSON
Schemas generated from the same definitions (the MCAP channels, docs/api.md, OpenAPI).

Importing it loads no numerics: the API process needs it, not the control loop.
"""

from hd2ctl.messages.control import (
    Applied,
    Estop,
    FromControl,
    Ready,
    Rejected,
    RejectionKind,
    Request,
    RequestError,
    RequestFailedError,
    RequestInvalidError,
    RequestMessage,
    RequestRefusedError,
    Reset,
    RunAction,
    SetGains,
    SetReference,
    Shutdown,
    Snapshot,
    ToControl,
)
from hd2ctl.messages.events import Event, EventKind, StateChange, event_record
from hd2ctl.messages.frames import (
    Frame,
    FrameLink,
    FrameLoop,
    FramesBatch,
    WsAck,
    WsFrames,
    WsHello,
)
from hd2ctl.messages.gains import GainsState
from hd2ctl.messages.state import (
    Geometry,
    HistogramBucket,
    LatenessFigures,
    LinkReport,
    LinkStats,
    LoopFigures,
    RecordingEntry,
    ReferenceLimits,
    ReferenceState,
    StageFigures,
    Status,
)
from hd2ctl.messages.wire import decode, decoder, encode, json_schema

__all__ = [
    "Applied",
    "Estop",
    "Event",
    "EventKind",
    "Frame",
    "FrameLink",
    "FrameLoop",
    "FramesBatch",
    "FromControl",
    "GainsState",
    "Geometry",
    "HistogramBucket",
    "LatenessFigures",
    "LinkReport",
    "LinkStats",
    "LoopFigures",
    "Ready",
    "RecordingEntry",
    "ReferenceLimits",
    "ReferenceState",
    "Rejected",
    "RejectionKind",
    "Request",
    "RequestError",
    "RequestFailedError",
    "RequestInvalidError",
    "RequestMessage",
    "RequestRefusedError",
    "Reset",
    "RunAction",
    "SetGains",
    "SetReference",
    "Shutdown",
    "Snapshot",
    "StageFigures",
    "StateChange",
    "Status",
    "ToControl",
    "WsAck",
    "WsFrames",
    "WsHello",
    "decode",
    "decoder",
    "encode",
    "event_record",
    "json_schema",
]
