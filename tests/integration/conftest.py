"""The integration tests' summary lines: the executable-docs test leaves the count of the
documents' examples it ran (test_documented_examples.py), printed after the run."""

from __future__ import annotations

import pytest

from markdown_docs import DOC_EXAMPLES_SUMMARY


def pytest_terminal_summary(
    terminalreporter: pytest.TerminalReporter, exitstatus: int, config: pytest.Config
) -> None:
    for line in config.stash.get(DOC_EXAMPLES_SUMMARY, []):
        terminalreporter.write_line(line)
