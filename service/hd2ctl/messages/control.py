"""Requests, replies and the datagrams between the API process and the control process
(runtime/ipc.py, docs/architecture.md).

API -> control: :class:`RequestMessage` (one request, tagged by ``kind``), :class:`Teleop`
(a driver's command, no reply) and :class:`Shutdown`. control -> API: :class:`Ready` (with
the name of the telemetry ring, messages/ring.py, through which every tick's frame goes),
:class:`Snapshot` (10 Hz), :class:`Applied` and :class:`Rejected` (the answer to one
request).

A request the loop cannot take is rejected with one of three kinds, each its own exception
here and its own HTTP status in the API: ``refused`` (the state does not allow it: 409),
``invalid`` (a value out of bounds: 422), ``failed`` (anything else, a bug: 500, logged).
"""

from __future__ import annotations

from typing import ClassVar, Literal

from msgspec import Struct

from hd2ctl.bounds import GainBlock
from hd2ctl.messages.events import Event, RecordingNotice
from hd2ctl.messages.gains import GainsState
from hd2ctl.messages.state import LinkStats, LoopFigures, PathSetting, ReferenceState, Status
from hd2ctl.messages.teleop import TeleopCommand

__all__ = [
    "Applied",
    "Estop",
    "FromControl",
    "Ready",
    "RecordingNote",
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
    "Teleop",
    "ToControl",
]


class _Request(Struct, frozen=True, forbid_unknown_fields=True, tag_field="kind"):
    pass


# --- the requests ---------------------------------------------------------------------------
class SetReference(_Request, frozen=True, tag="reference"):
    """The velocity reference: constant (v, omega), a named profile, or (t, v, omega) points
    (validated by the API's schema)."""

    mode: str = "constant"
    v: float = 0.0
    omega: float = 0.0
    profile: str | None = None
    points: tuple[tuple[float, float, float], ...] = ()
    path: PathSetting | None = None  # mode "path"


class SetGains(_Request, frozen=True, tag="gains"):
    """Whole gains blocks to put in force (the API merged each patch onto the block in
    force), the controller to switch to, the RHONN delay; None or absent keeps it."""

    controller: str | None = None
    blocks: dict[str, GainBlock] = {}
    delay: int | None = None


class RunAction(_Request, frozen=True, tag="run"):
    action: str  # start | stop | reset_identifier


class Estop(_Request, frozen=True, tag="estop"):
    reason: str = "e-stop requested"


class Reset(_Request, frozen=True, tag="reset"):
    """Leave STOPPED_BY_ESTOP or FAULT for IDLE."""


class RecordingNote(_Request, frozen=True, tag="recording"):
    """control process -> its own loop: the recorder's news, published as a ``recording``
    event (runtime/recording.py; never sent by the API process)."""

    notice: RecordingNotice


Request = SetReference | SetGains | RunAction | Estop | Reset | RecordingNote

RejectionKind = Literal["refused", "invalid", "failed"]


# --- why a request was not applied ------------------------------------------------------------
class RequestError(Exception):
    """A request the loop did not apply; ``kind`` says why (and which HTTP status)."""

    kind: ClassVar[RejectionKind] = "failed"


class RequestRefusedError(RequestError):
    """Not allowed in the current state (HTTP 409)."""

    kind: ClassVar[RejectionKind] = "refused"


class RequestInvalidError(RequestError, ValueError):
    """A value the loop does not accept (HTTP 422)."""

    kind: ClassVar[RejectionKind] = "invalid"


class RequestFailedError(RequestError):
    """Applying it raised something else: a bug (HTTP 500, logged on both sides)."""

    kind: ClassVar[RejectionKind] = "failed"


ERRORS: dict[str, type[RequestError]] = {
    "refused": RequestRefusedError,
    "invalid": RequestInvalidError,
    "failed": RequestFailedError,
}


# --- the datagrams ----------------------------------------------------------------------------
class _Datagram(Struct, frozen=True, forbid_unknown_fields=True, tag_field="type"):
    pass


class RequestMessage(_Datagram, frozen=True, tag="request"):
    """One request; ``events_after``: the newest event seq the API process has."""

    id: int
    request: Request
    events_after: int = -1


class Teleop(_Datagram, frozen=True, tag="teleop"):
    """A driver's command for the dead-man (no reply: the dead-man answers for it)."""

    command: TeleopCommand


class Shutdown(_Datagram, frozen=True, tag="shutdown"):
    pass


class Ready(_Datagram, frozen=True, tag="ready"):
    """The loop runs; ``frames_ring``: the shared memory of its telemetry ring
    (messages/ring.py), which the API process attaches to read the frames."""

    link_address: str | None
    frames_ring: str | None = None


class Applied(_Datagram, frozen=True, tag="applied", kw_only=True):
    """A request applied: the part it changed (status, reference or gains), the count of
    requests applied so far, the events after the request's ``events_after``."""

    id: int
    applied: int
    status: Status | None = None
    reference: ReferenceState | None = None
    gains: GainsState | None = None
    events: tuple[Event, ...] = ()


class Rejected(_Datagram, frozen=True, tag="rejected", kw_only=True):
    id: int
    kind: RejectionKind
    error: str
    events: tuple[Event, ...] = ()


class Snapshot(_Datagram, frozen=True, tag="snapshot", kw_only=True):
    """10 Hz: ``applied`` is the count of applied requests when the parts began to be read."""

    applied: int
    status: Status
    link: LinkStats | None
    loop: LoopFigures
    gains: GainsState
    reference: ReferenceState
    events: tuple[Event, ...] = ()


ToControl = RequestMessage | Teleop | Shutdown
FromControl = Ready | Applied | Rejected | Snapshot
