"""A control process whose API process died while it was still starting stops by itself.

Found while testing issue 19: a test's ``hd2ctl serve`` stopped during a slow start left its
control process running for half an hour (it took getppid() as its parent after the start-up,
when the dead API process had already made init the parent). It now compares with the pid
the API process passes (``--api-pid``).
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from support import child_env, free_port, serve_argv

pytestmark = pytest.mark.integration


def _children_of(pid: int) -> list[int]:
    """The processes ``pid`` started (the control process and the embedded emulator), read
    at once from /proc (the kill must come while the control process is still starting)."""
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return False
    return state != "Z"


def test_a_control_process_stops_when_the_api_process_dies_during_its_start_up(
    tmp_path: Path,
) -> None:
    log = tmp_path / "service.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            serve_argv(free_port(), tmp_path / "recordings"),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env=child_env(),
        )
    try:
        t_end = time.monotonic() + 60
        while "control process starting" not in log.read_text():  # the worker's first line
            assert proc.poll() is None and time.monotonic() < t_end, log.read_text()
            time.sleep(0.005)
        children = _children_of(proc.pid)
        assert children, "no control process found"
    finally:
        proc.kill()  # SIGKILL: no shutdown message reaches the control process
        proc.wait()
    # it finishes its start-up (a second or two here; up to ~15 s on a loaded 2-core VM), then
    # sees within 0.2 s that its parent is gone
    t_end = time.monotonic() + 30
    while any(_alive(pid) for pid in children):
        if time.monotonic() > t_end:
            left = [pid for pid in children if _alive(pid)]
            for pid in left:  # do not leave them running
                subprocess.run(["kill", "-9", str(pid)], check=False)
            raise AssertionError(f"still running 30 s after the API process died: {left}")
        time.sleep(0.1)
    assert "the API process" in log.read_text() and "is gone: stopping" in log.read_text()
