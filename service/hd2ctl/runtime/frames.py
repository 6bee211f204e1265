"""What the loop publishes, from its parts: one telemetry record per tick into the telemetry
ring (:func:`write_frame`, messages/ring.py: the frame's layout, no message built in the
tick) and the status (:func:`build_status`, a message of the message set)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any

from hd2ctl.control.kinematic import wrap_angle
from hd2ctl.link.monitor import LinkCapture
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.messages import (
    Geometry,
    PathProgress,
    Status,
    TeleopFigures,
)
from hd2ctl.messages.ring import FrameRing
from hd2ctl.runtime.counters import Counters
from hd2ctl.runtime.engine import TickOutput
from hd2ctl.types import Command, Reference

__all__ = ["address_text", "build_status", "status_flags", "write_frame"]

_NO_LINK: Mapping[str, Any] = MappingProxyType({})


_NAN7 = (math.nan,) * 7
_ASCII: dict[str, bytes] = {}  # the state, controller and link-state names, encoded once


def _ascii(name: str) -> bytes:
    b = _ASCII.get(name)
    if b is None:
        b = _ASCII[name] = name.encode("ascii")
    return b


def _opt(v: float | None) -> float:
    return math.nan if v is None else v


def write_frame(
    ring: FrameRing,
    *,
    k: int,
    t: float,
    state: str,
    out: TickOutput,
    reference: Reference,
    command: Command,
    now: float,
    chi2_ref: Any,
    link_state: str,
    capture: LinkCapture | None,
    lateness_s: float,
    missed: int,
) -> int:
    """Tick ``k`` at service time ``t`` into the telemetry ring (messages/ring.py): the
    engine's output, the reference of now, the command sent; ``now``: the tick's instant on
    the link's clock (``t_used`` is relative to it); ``capture``: the newest 10 Hz link
    capture (its scalars), None before the first. One struct.pack_into of the record, no
    message built; its index. The readers round and null (ring.frame_of) as the frame
    always has."""
    x = out.x_used
    # the tracking error the controller acts on: the reference and the state estimate of
    # the same instant (t_used: the sample's, or the command's action instant) in the
    # timed schemes, the reference of now against x_used otherwise
    r = out.ref_used or reference
    link = _NO_LINK if capture is None else capture.scalars
    lag = out.action_lag_s
    u = command.u
    return ring.write(
        k,
        t,
        _ascii(state),
        _ascii(out.controller),
        out.sample is None,
        command.saturated,
        *(_NAN7 if out.sample is None else out.sample.tolist()),
        *x.tolist(),
        *out.xhat_sample.tolist(),
        *out.ident_error.tolist(),
        reference.x_r, reference.y_r, reference.theta_r, reference.v_r, reference.omega_r,
        r.x_r - x[0], r.y_r - x[1], wrap_angle(r.theta_r - x[2]),
        r.x_r, r.y_r, r.theta_r, r.v_r, r.omega_r,
        out.t_used - now,  # NaN when the scheme does not place it: null
        float(chi2_ref[0]), float(chi2_ref[1]),
        float(u[0]), float(u[1]),
        out.horizon,
        out.delay_ticks,
        math.nan if lag is None else lag,
        _ascii(link_state),
        _opt(link.get("rtt_last_s")),
        _opt(link.get("down_loss_window")),
        _opt(link.get("up_loss_window")),
        _opt(link.get("jitter_s")),
        _opt(link.get("age_last_s")),
        lateness_s,
        missed,
    )  # fmt: skip


def address_text(addr: tuple[str, int] | None) -> str | None:
    return None if addr is None else f"{addr[0]}:{addr[1]}"


def status_flags(status: StatusFlags | None) -> tuple[str, ...]:
    """The names of the robot's status flags set in its newest telemetry."""
    if status is None:
        return ()
    return tuple(f.name for f in StatusFlags if f in status and f.name)


def build_status(
    *,
    state: str,
    reason: str,
    controller: str,
    scheme: str,
    link_state: str,
    link_address: tuple[str, int] | None,
    robot_address: tuple[str, int] | None,
    period_s: float,
    uptime_s: float,
    clock_origin_s: float,
    ticks: int,
    counters: Counters,
    identifier_resets: Iterable[int],
    robot_status: StatusFlags | None,
    phase_lead_s: float | None,
    geometry: tuple[float, float],
    start_refusal: str | None,
    teleop: TeleopFigures,
    path: PathProgress,
) -> Status:
    """GET /api/status as the loop knows it (the worker stamps the rest)."""
    return Status(
        state=state,
        reason=reason,
        controller=controller,
        scheme=scheme,
        link_state=link_state,
        link_address=address_text(link_address),
        robot_address=address_text(robot_address),
        period_s=period_s,
        uptime_s=uptime_s,
        clock_origin_s=clock_origin_s,
        ticks=ticks,
        samples=counters.samples,
        predicted_samples=counters.predicted_samples,
        ticks_without_sample=counters.ticks_without_sample,
        trained=counters.trained,
        faults=counters.faults,
        identifier_resets=tuple(identifier_resets),
        robot_status=status_flags(robot_status),
        phase_lead_s=phase_lead_s,
        geometry=Geometry(*geometry),
        start_refusal=start_refusal,
        teleop=teleop,
        path=path,
    )
