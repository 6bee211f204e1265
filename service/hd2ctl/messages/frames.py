"""The telemetry frame: one per control tick (docs/api.md, "Telemetry frame"). The loop
builds it (runtime/frames.py), the control process encodes it once, and the same bytes go to
the recording's /tick channel and, through the API process, to every WebSocket client."""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta, Struct

__all__ = ["Frame", "FrameLink", "FrameLoop", "FramesBatch", "WsAck", "WsFrames", "WsHello"]


_Vec = tuple[float | None, ...]
State = Annotated[
    _Vec,
    Meta(
        min_length=7,
        max_length=7,
        description="[x m, y m, theta rad, v1 rad/s, v2 rad/s, i1 A, i2 A]",
    ),
]
Pose = Annotated[_Vec, Meta(min_length=3, max_length=3, description="[x m, y m, theta rad]")]
Ref = Annotated[
    _Vec,
    Meta(
        min_length=5,
        max_length=5,
        description="[x_r m, y_r m, theta_r rad, v_r m/s, omega_r rad/s]",
    ),
]
Pair = Annotated[_Vec, Meta(min_length=2, max_length=2, description="[right, left]")]


class FrameLink(Struct, frozen=True, forbid_unknown_fields=True):
    """The link as of the newest 10 Hz capture (docs/link.md)."""

    state: Annotated[str, Meta(description="OK | DEGRADED | LOST")]
    rtt_s: float | None
    loss_down: float | None
    loss_up: float | None
    jitter_s: float | None
    age_s: float | None


class FrameLoop(Struct, frozen=True, forbid_unknown_fields=True):
    lateness_s: Annotated[float, Meta(description="this tick's start minus its deadline, s")]
    missed: Annotated[int, Meta(description="deadlines missed since the start")]


class Frame(Struct, frozen=True, forbid_unknown_fields=True):
    """One tick. Vectors are rounded to 9 decimals; a non-finite value is null."""

    k: Annotated[int, Meta(description="tick number")]
    t: Annotated[float, Meta(description="service time, s")]
    state: Annotated[str, Meta(description="IDLE | RUNNING | STOPPED_BY_ESTOP | FAULT")]
    controller: str
    x: State | None
    x_used: State
    xhat: State
    e_ident: State
    ref: Ref
    e_track: Pose
    ref_used: Ref
    t_used: Annotated[float | None, Meta(description="x_used's instant minus now, s")]
    chi2_ref: Annotated[
        tuple[float | None, ...], Meta(description="desired sprocket speeds, rad/s")
    ]
    u: Pair
    saturated: bool
    lost: Annotated[bool, Meta(description="no new sample this tick")]
    horizon: Annotated[int, Meta(description="periods x_used was advanced over")]
    delay_ticks: int
    action_lag_s: float | None
    link: FrameLink
    loop: FrameLoop


class FramesBatch(Struct, frozen=True, tag="frames", tag_field="type"):
    """control -> API: the frames queued since the last batch, each already encoded."""

    frames: list[msgspec.Raw]


class WsHello(Struct, frozen=True, tag="hello", tag_field="type"):
    """The first WebSocket message (docs/api.md, "Live telemetry")."""

    period_s: float
    every: int
    window: int | None
    schema: int
    version: str


class WsFrames(Struct, frozen=True, tag="frames", tag_field="type"):
    """A WebSocket message: the frames due since the last one, each the control process's
    own bytes (never decoded and encoded again here)."""

    seq: int
    frames: list[msgspec.Raw]
    dropped: int


class WsAck(Struct, frozen=True, tag="ack", tag_field="type"):
    """browser -> API: every message up to ``seq`` has been read (with ?window=N)."""

    seq: int
