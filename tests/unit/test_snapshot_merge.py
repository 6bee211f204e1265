"""The API process's cache of the control process's figures: read your writes."""

from __future__ import annotations

import msgspec

from hd2ctl.api.client import merge_snapshot
from hd2ctl.messages import (
    GainsState,
    Geometry,
    LoopFigures,
    PathProgress,
    ReferenceLimits,
    ReferenceState,
    Snapshot,
    Status,
)
from hd2ctl.runtime.teleop import DeadMan


def _snapshot(applied: int, v: float, state: str, ticks: int) -> Snapshot:
    status = Status(
        state=state,
        reason="",
        controller="inverse_optimal",
        scheme="action_time",
        link_state="OK",
        link_address=None,
        robot_address=None,
        period_s=0.003,
        uptime_s=1.0,
        clock_origin_s=0.0,
        ticks=ticks,
        samples=0,
        predicted_samples=0,
        ticks_without_sample=0,
        trained=0,
        faults=0,
        identifier_resets=(),
        robot_status=(),
        phase_lead_s=None,
        geometry=Geometry(0.065, 0.25),
        start_refusal=None,
        teleop=DeadMan().snapshot(),
        path=PathProgress(),
    )
    reference = ReferenceState(
        mode="constant",
        v=v,
        omega=0.0,
        profile=None,
        points=(),
        limits=ReferenceLimits(0.8, 2.0, 1.0, 4.0),
    )
    return Snapshot(
        applied=applied,
        status=status,
        link=None,
        loop=LoopFigures(period_s=0.003, ticks=ticks),
        gains=GainsState("inverse_optimal", 0, {}),
        reference=reference,
    )


def _with_v(s: Snapshot, v: float) -> Snapshot:
    return msgspec.structs.replace(s, reference=msgspec.structs.replace(s.reference, v=v))


def test_a_snapshot_built_before_a_seen_change_keeps_the_changed_parts_and_takes_the_rest() -> None:
    cache = _with_v(_snapshot(4, 0.1, "IDLE", 100), 0.2)  # the reply of change 5
    merged = merge_snapshot(cache, _snapshot(4, 0.1, "IDLE", 130), applied_seen=5)
    assert merged.reference.v == 0.2
    assert merged.loop.ticks == 130  # figures no request changes are taken


def test_a_snapshot_as_new_as_the_last_reply_replaces_everything() -> None:
    cache = _with_v(_snapshot(4, 0.1, "IDLE", 100), 0.2)
    newer = _snapshot(5, 0.2, "FAULT", 140)  # the loop faulted by itself after change 5
    assert merge_snapshot(cache, newer, applied_seen=5) == newer
    assert merge_snapshot(cache, _snapshot(9, 0.3, "IDLE", 150), applied_seen=5).reference.v == 0.3


def test_without_any_reply_seen_every_snapshot_is_taken() -> None:
    first = _snapshot(0, 0.0, "IDLE", 1)
    assert merge_snapshot(None, first, applied_seen=0) == first
