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
    "TeleopError",
    "TeleopEvent",
    "TeleopFigures",
    "TeleopHello",
    "TeleopHolder",
    "TeleopInfo",
    "TeleopLimits",
    "TeleopLost",
    "TeleopToPage",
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


# --- /ws/teleop: what the API process tells a page (api/teleop.py; docs/api.md, "Teleop") ----
class TeleopLimits(Struct, frozen=True, forbid_unknown_fields=True):
    """What a driver may ask: |v| <= v_max m/s, |omega| <= omega_max rad/s."""

    v_max: float
    omega_max: float


class _ToPage(Struct, frozen=True, forbid_unknown_fields=True, tag_field="type"):
    pass


class TeleopHello(_ToPage, frozen=True, tag="hello", kw_only=True):
    """The first message on a socket: its session name, the rate to send at, the dead-man's
    timeout, the limits, whether claiming needs the token, and who holds the teleop."""

    session: str
    rate_hz: int
    timeout_s: float
    limits: TeleopLimits
    token_required: bool
    holder: str | None
    you: bool


class TeleopHolder(_ToPage, frozen=True, tag="holder", kw_only=True):
    """Who holds the teleop now (None: nobody), and whether it is this page."""

    holder: str | None
    you: bool


class TeleopLost(_ToPage, frozen=True, tag="lost", kw_only=True):
    """This page held the teleop and ``by`` took it over."""

    by: str


class TeleopError(_ToPage, frozen=True, tag="error", kw_only=True):
    """A message refused: ``loc`` names the field, ``msg`` the bound; ``seq`` the message's."""

    loc: tuple[str | int, ...]
    msg: str
    seq: int | None = None


TeleopToPage = TeleopHello | TeleopHolder | TeleopLost | TeleopError


class TeleopInfo(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """GET /api/teleop: who holds the teleop (None: nobody), the pages connected, the rate
    pages send at, the dead-man's timeout, the backlog commands dropped, and the dead-man's
    figures from the control process."""

    holder: str | None
    pages: int
    rate_hz: int
    timeout_s: float
    late: int
    dead_man: TeleopFigures
