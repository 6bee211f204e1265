"""What the loop publishes, built from its parts: one telemetry frame per tick
(:func:`build_frame`) and the status (:func:`build_status`), as messages of the message set
(hd2ctl/messages)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from hd2ctl.control.kinematic import wrap_angle
from hd2ctl.link.monitor import LinkCapture
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.messages import (
    Frame,
    FrameLink,
    FrameLoop,
    Geometry,
    PathProgress,
    Status,
    TeleopFigures,
)
from hd2ctl.runtime.counters import Counters
from hd2ctl.runtime.engine import TickOutput
from hd2ctl.types import Command, Reference

__all__ = ["address_text", "build_frame", "build_status", "status_flags", "wire_vector"]

_NO_LINK: Mapping[str, Any] = MappingProxyType({})


def wire_vector(values: Any) -> tuple[float, ...]:
    """A vector for a frame: floats rounded to 9 decimals (a non-finite one stays so, and is
    null on the wire: the NaN rule, messages/wire.py)."""
    return tuple([round(v, 9) for v in np.asarray(values, dtype=np.float64).tolist()])


def _reference(r: Reference) -> tuple[float, ...]:
    return wire_vector((r.x_r, r.y_r, r.theta_r, r.v_r, r.omega_r))


def build_frame(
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
) -> Frame:
    """Tick ``k`` at service time ``t``: the engine's output, the reference of now, the command
    sent; ``now``: the tick's instant on the link's clock (``t_used`` is relative to it);
    ``capture``: the newest 10 Hz link capture (its scalars), None before the first."""
    x = out.x_used
    # the tracking error the controller acts on: the reference and the state estimate of
    # the same instant (t_used: the sample's, or the command's action instant) in the
    # timed schemes, the reference of now against x_used otherwise
    r = out.ref_used or reference
    e_track = (r.x_r - x[0], r.y_r - x[1], wrap_angle(r.theta_r - x[2]))
    link = _NO_LINK if capture is None else capture.scalars
    return Frame(
        k=k,
        t=round(t, 6),
        state=state,
        controller=out.controller,
        x=None if out.sample is None else wire_vector(out.sample),
        x_used=wire_vector(x),
        xhat=wire_vector(out.xhat_sample),
        e_ident=wire_vector(out.ident_error),
        ref=_reference(reference),
        e_track=wire_vector(e_track),
        ref_used=_reference(r),
        t_used=round(out.t_used - now, 6),  # NaN when the scheme does not place it: null
        chi2_ref=wire_vector(chi2_ref),
        u=wire_vector(command.u),
        saturated=command.saturated,
        lost=out.sample is None,
        horizon=out.horizon,
        delay_ticks=out.delay_ticks,
        action_lag_s=None if out.action_lag_s is None else round(out.action_lag_s, 6),
        link=FrameLink(
            state=link_state,
            rtt_s=link.get("rtt_last_s"),
            loss_down=link.get("down_loss_window"),
            loss_up=link.get("up_loss_window"),
            jitter_s=link.get("jitter_s"),
            age_s=link.get("age_last_s"),
        ),
        loop=FrameLoop(round(lateness_s, 7), missed),
    )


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
