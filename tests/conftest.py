import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/support.py


def pytest_terminal_summary(terminalreporter: object, exitstatus: int, config: object) -> None:
    from support import DOC_EXAMPLES_SUMMARY

    for line in config.stash.get(DOC_EXAMPLES_SUMMARY, []):  # type: ignore[attr-defined]
        terminalreporter.write_line(line)  # type: ignore[attr-defined]
