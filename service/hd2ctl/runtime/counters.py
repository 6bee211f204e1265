"""The control loop's running counts (GET /api/status, /metrics)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Counters"]


@dataclass(slots=True)
class Counters:
    """Owned by the loop thread; read by the status snapshot."""

    samples: int = 0
    ticks_without_sample: int = 0
    trained: int = 0
    predicted_samples: int = 0  # samples replaced by the prediction (lost)
    faults: int = 0  # numeric faults
    identifier_resets: int = 0  # requested ones (POST /api/run reset_identifier)
