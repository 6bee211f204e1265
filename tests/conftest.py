import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/support.py

from retries import RETRIES


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Every retry the session took (tests/retries.py: at most one per test, for a measured
    VM stall), so that a retry never passes unseen."""
    if not RETRIES:
        return
    terminalreporter.section(f"{len(RETRIES)} retried once (a VM stall faulted the first run)")
    for r in RETRIES:
        terminalreporter.write_line(f"{r.test}: {r.cause}")


def pytest_configure(config: Any) -> None:
    # the mutation campaign (tests/mutation/run.py): every mutant sees the same examples, and
    # a test slowed by mutmut's trampolines on a loaded machine is not failed by a deadline
    from hypothesis import settings

    settings.register_profile("mutation", deadline=None, derandomize=True, max_examples=10)
