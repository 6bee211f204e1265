"""The API process's cache of the control process's figures: read your writes."""

from __future__ import annotations

from hd2ctl.api.client import merge_snapshot


def _snapshot(applied: int, v: float, state: str, ticks: int) -> dict[str, object]:
    return {
        "type": "snapshot",
        "applied": applied,
        "status": {"state": state},
        "gains": {"controller": "inverse_optimal"},
        "reference": {"mode": "constant", "v": v},
        "loop": {"ticks": ticks},
    }


def test_a_snapshot_built_before_a_seen_change_keeps_the_changed_parts_and_takes_the_rest() -> None:
    cache = _snapshot(4, 0.1, "IDLE", 100)
    cache = {**cache, "reference": {"mode": "constant", "v": 0.2}}  # the reply of change 5
    merged = merge_snapshot(cache, _snapshot(4, 0.1, "IDLE", 130), applied_seen=5)
    assert merged["reference"] == {"mode": "constant", "v": 0.2}
    assert merged["loop"] == {"ticks": 130}  # figures no request changes are taken


def test_a_snapshot_as_new_as_the_last_reply_replaces_everything() -> None:
    cache = {**_snapshot(4, 0.1, "IDLE", 100), "reference": {"mode": "constant", "v": 0.2}}
    newer = _snapshot(5, 0.2, "FAULT", 140)  # the loop faulted by itself after change 5
    assert merge_snapshot(cache, newer, applied_seen=5) == newer
    assert merge_snapshot(cache, _snapshot(9, 0.3, "IDLE", 150), applied_seen=5)["reference"] == {
        "mode": "constant",
        "v": 0.3,
    }


def test_without_any_reply_seen_every_snapshot_is_taken() -> None:
    first = _snapshot(0, 0.0, "IDLE", 1)
    assert merge_snapshot({}, first, applied_seen=0) == first
