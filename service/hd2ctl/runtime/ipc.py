"""Messages between the control process and the API process (docs/architecture.md).

One AF_UNIX datagram socket pair. Every datagram is one JSON object with a ``"type"``:

control -> API
    ``frames``    every tick's frame, batched every 5 ms off the loop thread:
                  ``{"type": "frames", "frames": [{...}, ...]}`` (docs/api.md)
    ``snapshot``  10 Hz: status, link, loop, gains, reference and the last 100 events
    ``reply``     ``{"type": "reply", "id": n, "ok": true, "result": ..., "events": [...]}``
                  or ``{"type": "reply", "id": n, "ok": false, "error": "...", "kind": "...",
                  "events": [...]}``; ``events`` are those after the request's
                  ``events_after`` (the request's own among them)
API -> control
    ``request``   ``{"type": "request", "id": n, "request": {...}, "events_after": seq}``
                  (encode_request; ``seq`` the newest event the API process has)
    ``teleop``    ``{"type": "teleop", "command": {...}}``: a driver's command, no reply
                  (runtime/teleop.py, TeleopCommand.to_json)

An event is ``{"t": s, "kind": str, "seq": n, "detail": {...}}``; ``seq`` numbers the events
from 0.

The control side sends without blocking: when the API process falls behind and the socket's
buffer is full, the datagram is dropped and counted, and the loop goes on.
"""

from __future__ import annotations

import dataclasses
import json
import math
import socket
from typing import Any

from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains
from hd2ctl.control.path import PathSpec
from hd2ctl.identification.ekf import EkfParams
from hd2ctl.runtime.references import ReferenceSetting
from hd2ctl.runtime.service import (
    Estop,
    Request,
    Reset,
    RunAction,
    SetGains,
    SetReference,
)

MAX_DATAGRAM = 1 << 20


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def dumps(message: dict[str, Any]) -> bytes:
    """Compact JSON; NaN and infinities (in snapshots) become null."""
    try:
        return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_finite(message), separators=(",", ":"), allow_nan=False).encode()


def encode_request(request: Request) -> dict[str, Any]:
    if isinstance(request, SetReference):
        s = request.setting
        return {
            "kind": "reference",
            "mode": s.mode,
            "v": s.v,
            "omega": s.omega,
            "profile": s.profile,
            "points": [list(p) for p in s.points],
            "path": None if s.path is None else s.path.to_json(),
        }
    if isinstance(request, SetGains):
        io = request.inverse_optimal
        return {
            "kind": "gains",
            "controller": request.controller,
            "kinematic": None
            if request.kinematic is None
            else dataclasses.asdict(request.kinematic),
            "inverse_optimal": None
            if io is None
            else {
                "P_v": io.P_v.tolist(),
                "R_v": io.R_v.tolist(),
                "P_i": io.P_i.tolist(),
                "R_i": io.R_i.tolist(),
                "i_max": io.i_max,
            },
            "super_twisting": None
            if request.super_twisting is None
            else dataclasses.asdict(request.super_twisting),
            "ekf": None if request.ekf is None else dataclasses.asdict(request.ekf),
            "delay": request.delay,
        }
    if isinstance(request, RunAction):
        return {"kind": "run", "action": request.action}
    if isinstance(request, Estop):
        return {"kind": "estop", "reason": request.reason}
    if isinstance(request, Reset):
        return {"kind": "reset"}
    raise TypeError(f"not a request: {request!r}")


def decode_request(d: dict[str, Any]) -> Request:
    """The request again, through the same validating constructors (ValueError if bad)."""
    kind = d.get("kind")
    if kind == "reference":
        return SetReference(
            ReferenceSetting(
                mode=str(d["mode"]),
                v=float(d["v"]),
                omega=float(d["omega"]),
                profile=d.get("profile"),
                points=tuple((float(a), float(b), float(c)) for a, b, c in d.get("points", [])),
                path=None if d.get("path") is None else PathSpec.from_json(d["path"]),
            )
        )
    if kind == "gains":
        io = d.get("inverse_optimal")
        return SetGains(
            controller=d.get("controller"),
            kinematic=None if d.get("kinematic") is None else KinematicGains(**d["kinematic"]),
            inverse_optimal=None if io is None else InverseOptimalGains(**io),
            super_twisting=None
            if d.get("super_twisting") is None
            else SuperTwistingGains(**d["super_twisting"]),
            ekf=None if d.get("ekf") is None else EkfParams(**d["ekf"]),
            delay=d.get("delay"),
        )
    if kind == "run":
        return RunAction(str(d["action"]))
    if kind == "estop":
        return Estop(str(d.get("reason", "e-stop requested")))
    if kind == "reset":
        return Reset()
    raise ValueError(f"unknown request kind {kind!r}")


class DatagramSender:
    """Non-blocking sends on one end of the socket pair; drops (and counts) when full."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.sent = 0
        self.dropped = 0

    def send(self, message: dict[str, Any]) -> bool:
        return self.send_bytes(dumps(message))

    def send_bytes(self, data: bytes) -> bool:
        """Send one datagram already encoded (a JSON object with a "type")."""
        try:
            self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
            return False
        except OSError:  # the peer went away: the service is stopping
            self.dropped += 1
            return False
        self.sent += 1
        return True
