"""Teleoperation's messages: a driver's command on its way from the API process to the
dead-man in the control process (runtime/teleop.py), the dead-man's figures in the status,
and its events (docs/api.md, "Teleop").

The constants here are the protocol's: both processes read them, so they live in the message
set, not in either process's modules.
"""

from __future__ import annotations

import math
from typing import Annotated, Final

from msgspec import Meta, Struct

__all__ = [
    "DEFAULT_TIMEOUT",
    "MAX_SEQ",
    "SEND_RATE_HZ",
    "STOP_REASONS",
    "TRIP_REASONS",
    "TeleopCommand",
    "TeleopEvent",
    "TeleopFigures",
    "TeleopTrips",
]

STOP_REASONS: Final = ("closed", "hidden", "takeover", "released")
TRIP_REASONS: Final = ("timeout", *STOP_REASONS)
DEFAULT_TIMEOUT: Final = 0.25  # s
SEND_RATE_HZ: Final = 20  # how often a page sends while it holds the teleop
MAX_SEQ: Final = 2**53  # a JSON number stays exact below it


class TeleopCommand(Struct, frozen=True, forbid_unknown_fields=True):
    """One message of the driver: (v m/s, omega rad/s) numbered ``seq`` within ``session``
    (the page's socket), or a stop with its reason (v = omega = 0). Checked when built and
    when decoded (``__post_init__``): a ValueError (msgspec's ValidationError on decode)."""

    session: str
    seq: int
    v: float = 0.0
    omega: float = 0.0
    stop: str | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.v) and math.isfinite(self.omega)):
            raise ValueError(f"teleop (v, omega) must be finite, got ({self.v}, {self.omega})")
        if not 0 <= self.seq < MAX_SEQ:
            raise ValueError(f"teleop seq must be in [0, 2^53), got {self.seq}")
        if self.stop is not None:
            if self.stop not in STOP_REASONS:
                raise ValueError(f"teleop stop reason must be one of {STOP_REASONS}")
            if self.v or self.omega:
                raise ValueError("a teleop stop carries v = omega = 0")


class TeleopTrips(Struct, frozen=True, forbid_unknown_fields=True):
    """Times the dead-man set a moving command to zero, by reason."""

    timeout: int = 0
    closed: int = 0
    hidden: int = 0
    takeover: int = 0
    released: int = 0


class TeleopFigures(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The dead-man's state (the status's ``teleop``; GET /api/teleop's ``dead_man``)."""

    timeout_s: Annotated[float, Meta(description="no command for this long zeroes it, s")]
    driver: Annotated[str | None, Meta(description="the session whose commands count")]
    seq: int
    live: bool
    v: float
    omega: float
    commands: int
    stale: Annotated[int, Meta(description="dropped: seq not newer than the one in force")]
    trips: TeleopTrips


class TeleopEvent(Struct, frozen=True, kw_only=True, omit_defaults=True):
    """An event ``teleop``: a new driver (``driver`` alone) or a trip of the dead-man
    (``trip`` with the command it zeroed; ``silence_s`` for a timeout)."""

    driver: str | None
    trip: str | None = None
    seq: int | None = None
    v: float | None = None
    omega: float | None = None
    silence_s: float | None = None
