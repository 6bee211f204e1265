"""The dead-man holds when the API process is starved: a driver holds (v, omega) over
/ws/teleop, the API process is stopped (SIGSTOP) mid-drive, and the emulator's true pose
(ground truth no packet carries) shows the robot slowing to zero within the dead-man's timeout
and the reference's ramp, the control process alone deciding; the backlog of commands the
stopped process finds on waking is dropped, so the robot stays at rest."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from support import TeleopPage, emulator, emulator_truth, service, start_running

pytestmark = pytest.mark.integration

V, TIMEOUT, A_MAX = 0.3, 0.25, 1.0
RAMP = V / A_MAX  # 0.3 s from 0.3 m/s to rest at the reference's a_max
STALL_S = 2.0


def true_speed(truth: np.ndarray, span: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(t, |velocity|) of the true pose, by differences over ``span`` samples (30 ms)."""
    t, xy = truth[:, 0], truth[:, 1:3]
    d = np.linalg.norm(xy[span:] - xy[:-span], axis=1) / (t[span:] - t[:-span])
    return 0.5 * (t[span:] + t[:-span]), d


def test_a_stopped_api_process_cannot_keep_the_robot_moving(tmp_path: Path) -> None:
    with (
        emulator("--watchdog", "0.5") as emu,
        service(
            tmp_path, "--robot", f"127.0.0.1:{emu.port}", "--no-record",
            env={"HD2CTL_ROBOT_WATCHDOG": "0.5"},
        ) as svc,
        svc.client() as c,
    ):  # fmt: skip
        start_running(c)
        assert c.put("/api/reference", json={"mode": "teleop"}).status_code == 200
        page = TeleopPage(svc.url)
        page.claim()
        page.recv("holder")
        sending = threading.Event()
        sending.set()

        def send() -> None:  # a page at 20 Hz that goes on sending: only the API stalls
            while sending.is_set():
                page.drive(V, t=time.monotonic())
                time.sleep(0.05)

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        time.sleep(2.0)  # up to speed
        api_pid = svc.proc.pid  # `hd2ctl serve`: the API process (the control one its child)
        t_stop = time.monotonic()
        os.kill(api_pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S - 0.2)
            sending.clear()  # what it sent meanwhile waits in the socket: a backlog
            sender.join()
            time.sleep(0.2)
        finally:
            os.kill(api_pid, signal.SIGCONT)
        t_cont = time.monotonic()
        time.sleep(1.0)  # the backlog arrives; nothing new is sent
        teleop = c.get("/api/teleop").json()
        events = c.get("/api/events", params={"limit": 100}).json()
        status = c.get("/api/status").json()
        page.close()
        c.post("/api/run", json={"action": "stop"})
        truth, emu_origin = emulator_truth(emu)
    assert status["state"] == "RUNNING", status["reason"]
    truth[:, 0] += emu_origin  # robot time -> the machine's monotonic clock
    t, speed = true_speed(truth)
    before = speed[(t > t_stop - 0.5) & (t < t_stop)]
    assert before.min() > 0.9 * V, before.min()  # it was driving at 0.3 m/s
    # at rest (under 5 mm/s) once the dead-man's timeout and the ramp have passed, with 0.2 s
    # for the robot to follow its reference down
    after = t > t_stop + TIMEOUT + RAMP + 0.2
    stalled = after & (t < t_cont)
    t_rest = t[(t > t_stop) & (speed < 0.005)][0] - t_stop
    print(
        f"API process stopped {STALL_S:.1f} s: the robot at rest {t_rest:.3f} s after the stop "
        f"(timeout {TIMEOUT} s + ramp {RAMP:.2f} s); peak speed after the bound "
        f"{speed[stalled].max() * 1e3:.2f} mm/s; {teleop['late']} late commands dropped on "
        f"waking; after waking peak {speed[t > t_cont].max() * 1e3:.2f} mm/s"
    )
    assert speed[stalled].max() < 0.005
    assert t_rest < TIMEOUT + RAMP + 0.2
    # the backlog (about 36 commands at 20 Hz) was dropped, so the robot stayed at rest
    assert teleop["late"] >= 20
    assert speed[t > t_cont].max() < 0.005
    trip = [e for e in events if e["kind"] == "teleop" and e.get("trip") == "timeout"]
    assert len(trip) == 1 and trip[0]["v"] == V
    assert teleop["dead_man"]["trips"]["timeout"] == 1
