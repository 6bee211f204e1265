"""The one retry a test on real processes may take, counted and reported.

A case on the shared 2-core VM can be faulted by the machine rather than by what it tests:
the control process not scheduled for longer than the link's LOST timeout (a gap of 50 ms or
more between two ticks right before the fault, read from the run's own frames) faults the
run, correctly. Such a run may be run again ONCE: :func:`allow_one` records the retry with
its cause (tests/conftest.py prints every retry of the session in the summary, and the fault
suite's record keeps its attempts for docs/reliability.md) and fails the test when it has
already retried. A run that failed for any other reason is not retried at all.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from itertools import pairwise

STALL_S = 0.05  # a tick this late after the one before: the control process was not running


@dataclass(frozen=True)
class Retry:
    test: str
    cause: str


RETRIES: list[Retry] = []


def current_test() -> str:
    return os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" (", 1)[0]


def allow_one(cause: str, test: str | None = None) -> None:
    """Record a retry of the current test for ``cause``; fail if it is its second."""
    name = test or current_test()
    if any(r.test == name for r in RETRIES):
        raise AssertionError(f"a second retry of {name} ({cause}): not allowed")
    RETRIES.append(Retry(name, cause))
    print(f"\nretry (once) of {name}: {cause}")


def stall_before(times: list[float], t_fault: float, window: float = 0.15) -> float | None:
    """The longest gap between consecutive tick times (up to ``t_fault``) that ends in the
    ``window`` before ``t_fault``, if it is STALL_S or more (the control process was not
    running: a VM stall), else None."""
    upto = [t for t in times if t <= t_fault]
    gaps = [b - a for a, b in pairwise(upto) if b >= t_fault - window]
    worst = max(gaps, default=0.0)
    return worst if worst >= STALL_S else None
