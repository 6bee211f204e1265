import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/support.py

import time

import pytest

from retries import RETRIES
from support import install_as_deploy_doc_says, tmpfs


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


@pytest.fixture(scope="session")
def installed_hd2ctl(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The console script of the wheel docs/deploy.md's commands build and install, in a
    fresh venv in a temporary prefix (once per test session: about a minute)."""
    t0 = time.monotonic()
    script = install_as_deploy_doc_says(tmp_path_factory.mktemp("installed"))
    print(f"\nwheel built and installed as docs/deploy.md says in {time.monotonic() - t0:.0f} s")
    return script


@pytest.fixture
def tiny_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 600 KB tmpfs (the size issue 14's report used) for a record directory, unmounted
    after the test."""
    with tmpfs(tmp_path / "tiny") as mnt:
        yield mnt
