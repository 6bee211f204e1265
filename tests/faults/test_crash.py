"""Processes dying mid-run: the robot (emulator) killed and restarted on the same port, the
service killed as a crash would (SIGKILL to its process group: the API process and its
control process at once), and the API process killed alone.

Every process is real and is killed with SIGKILL, so nothing gets to clean up. Each test
has its own emulator and service (they do not survive it). docs/reliability.md has the
results.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from faultrig import (
    PERIOD,
    REF,
    Case,
    Emu,
    FrameStream,
    RunData,
    Svc,
    emulator,
    kill_group,
    reference,
    service,
    stall_before_fault,
    start_emulator,
    start_running,
    start_service,
    stop_run,
    to_idle,
    tracking,
    wait_until,
)

import retries
from hd2ctl.recordings.listing import list_recordings
from hd2ctl.recordings.reader import read_ticks

pytestmark = pytest.mark.integration

KEY = "c0ffee" * 10 + "abcd"  # 32 bytes
WATCHDOG = 0.1


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _running_start(svc: Svc) -> str:
    """Start a run and make sure it is RUNNING 1.5 s later. A run that a VM stall faulted
    before the fault under test (stall_before_fault on its recording) is started once more,
    counted (tests/retries.py); any other early fault fails the test."""
    while True:
        to_idle(svc)
        rid = start_running(svc)
        reference(svc, REF)
        time.sleep(1.5)
        st = svc.status()
        if st["state"] == "RUNNING":
            return rid
        stall = stall_before_fault(RunData.read(stop_run(svc, rid)))
        if stall is None:
            raise AssertionError(f"the run did not stay RUNNING for 1.5 s: {st}")
        retries.allow_one(f"{st['reason']} after a {stall * 1e3:.0f} ms stall, before the case")


def _wait_trip(emu: Emu, t_from: float, timeout: float = 1.0) -> dict[str, Any] | None:
    """Poll the robot until its watchdog trips: its status then (None on timeout), with the
    bracket of the trip in emulator seconds from t_from under "bracket"."""
    prev = emu.status()
    t_end = prev["t"] + timeout
    while True:
        st = emu.status()
        if st["watchdog_tripped"]:
            st["bracket"] = {"after_s": prev["t"] - t_from, "before_s": st["t"] - t_from}
            return st
        if st["t"] > t_end:
            return None
        prev = st


def test_the_robot_killed_and_restarted_on_its_port_faults_the_run_and_is_heard_again(
    tmp_path: Path,
) -> None:
    case = Case(
        "emulator_restart",
        "crash",
        "emulator SIGKILLed mid-run, restarted 0.5 s later on the same port (same seed, so "
        "the same session id; key set)",
    )
    emu1 = start_emulator("--key", KEY, "--seed", "3")
    port = emu1.port
    emu2: Emu | None = None
    try:
        with service(tmp_path, "--robot", f"127.0.0.1:{port}", env={"HD2CTL_KEY": KEY}) as svc:
            rid = _running_start(svc)
            kill_group(emu1.proc)
            t_kill = time.monotonic()
            emu1.proc.wait()
            wait_until(lambda: svc.status()["state"] == "FAULT", 2)
            case["fault_after_s"] = round(time.monotonic() - t_kill, 3)  # upper bound (polls)
            time.sleep(0.5)
            emu2 = start_emulator("--key", KEY, "--seed", "3", port=port)
            t_up = time.monotonic()
            wait_until(lambda: svc.link()["state"] != "lost", 10)
            case["heard_again_after_s"] = round(time.monotonic() - t_up, 3)
            time.sleep(1.0)
            st = svc.status()
            robot = emu2.status()
            case["robot_while_fault"] = {
                "u_applied": robot["firmware"]["u_applied"],
                "commands_received": robot["firmware"]["commands_received"],
                "speeds": robot["true_state"][3:5],
            }
            case.check("fault_latched", st["state"] == "FAULT", st["state"])
            case.check(
                "restarted_robot_gets_zero_volts_until_reset",
                robot["firmware"]["commands_received"] > 0
                and robot["firmware"]["u_applied"] == [0.0, 0.0]
                and max(abs(v) for v in robot["true_state"][3:5]) == 0.0,
                case["robot_while_fault"],
            )
            first = RunData.read(stop_run(svc, rid))
            case.run_figures(first)
            reasons = first.fault_reasons()
            case.check("faulted_on_link_lost", bool(reasons) and "LOST" in reasons[0], reasons)
            # reset, start again: the run goes on with the new robot
            x0 = robot["true_state"][:2]
            rid2 = _running_start(svc)
            time.sleep(2.0)
            x1 = emu2.status()["true_state"][:2]
            second = RunData.read(stop_run(svc, rid2))
            case["after_restart"] = {
                "ticks": len(second.ticks),
                "contiguous": second.contiguous(),
                "u_max": second.max_abs_u(),
                "travelled_m": ((x1[0] - x0[0]) ** 2 + (x1[1] - x0[1]) ** 2) ** 0.5,
                "tracking": tracking(second.running(skip_s=1.0)),
            }
            case.check(
                "runs_again_after_reset",
                second.contiguous() and case["after_restart"]["travelled_m"] > 0.2,
                case["after_restart"],
            )
            case.check_tracking(case["after_restart"]["tracking"], "tracking_after_restart")
    finally:
        for e in (emu1, emu2):
            if e is not None:
                kill_group(e.proc)
                e.proc.wait()
    case.finish()


def test_the_service_killed_mid_run_leaves_a_readable_recording_and_a_stopped_robot(
    tmp_path: Path,
) -> None:
    case = Case(
        "service_sigkill",
        "crash",
        "hd2ctl serve SIGKILLed mid-run with its control process (SIGKILL to the process "
        "group: serve was started in a session of its own)",
    )
    with emulator("--key", KEY, "--watchdog", str(WATCHDOG)) as emu:
        svc = start_service(tmp_path, "--robot", f"127.0.0.1:{emu.port}", env={"HD2CTL_KEY": KEY})
        try:
            control_pid = svc.status()["control_pid"]
            case.check(
                "control_process_in_the_group",
                os.getpgid(control_pid) == svc.proc.pid,
                [control_pid, svc.proc.pid],
            )
            with FrameStream(svc.url) as stream:
                rid = _running_start(svc)
                time.sleep(1.5)
                t_kill = emu.control({"cmd": "ping"})["t"]
                os.killpg(svc.proc.pid, signal.SIGKILL)
                last_frame = stream.frames[-1]
                last_seen = last_frame["k"]
            svc.proc.wait()
            trip = _wait_trip(emu, t_kill)
            wait_until(lambda: not _alive(control_pid), 5)
        finally:
            kill_group(svc.proc)
    case["robot_trip"] = trip["bracket"] if trip is not None else None
    if trip is not None and trip["firmware"]["last_command_t_s"] is not None:
        # commands still in flight when the signal landed
        case["last_command_after_kill_s"] = trip["firmware"]["last_command_t_s"] - t_kill
    case["last_frame_seen"] = last_seen
    fw = trip["firmware"] if trip is not None else {}
    after = case.result.get("last_command_after_kill_s")
    case["did"] = (
        f"killed in {last_frame['state']} commanding u = {last_frame['u']} V (the last frame "
        f"seen); the last command reached the robot "
        + (
            "?"
            if after is None
            else f"{abs(after) * 1e3:.0f} ms {'after' if after >= 0 else 'before'} the kill"
        )
        + f", applied u = {fw.get('u_applied')} V when its watchdog tripped"
    )
    case.check_robot_stopped_within_watchdog(trip, WATCHDOG)
    path = svc.record_dir / f"{rid}.mcap"
    listed = {r.id: r for r in list_recordings(svc.record_dir)}
    case["listed_complete"] = listed[rid].complete if rid in listed else None
    result = read_ticks(path)
    case["ignored_bytes"] = result.ignored_bytes
    run = RunData.read(path)
    case.run_figures(run)
    one_second = round(1.0 / PERIOD)
    last_k = run.ks[-1] if run.ks else -1
    case["lost_at_the_end_ticks"] = last_seen - last_k
    case.check(
        "recording_opens_unfinished", not result.complete and bool(run.ticks), result.complete
    )
    case.check(
        "recording_holds_every_tick_up_to_the_last_second",
        run.contiguous() and last_k >= last_seen - one_second,
        {"last_recorded": last_k, "last_seen": last_seen},
    )
    case.finish()


LONG_WATCHDOG = 5.0  # s: longer than the case, so only the service's own 0 V can stop the robot


def test_the_api_process_killed_alone_stops_the_control_process_and_the_motors(
    tmp_path: Path,
) -> None:
    case = Case(
        "api_sigkill",
        "crash",
        "the API process (hd2ctl serve) SIGKILLed alone, its control process left running; "
        f"the robot's watchdog {LONG_WATCHDOG:g} s",
        watchdog_s=LONG_WATCHDOG,
    )
    env = {"HD2CTL_KEY": KEY, "HD2CTL_ROBOT_WATCHDOG": str(LONG_WATCHDOG)}
    with emulator("--key", KEY, "--watchdog", str(LONG_WATCHDOG)) as emu:
        svc = start_service(tmp_path, "--robot", f"127.0.0.1:{emu.port}", env=env)
        control_pid = svc.status()["control_pid"]
        try:
            rid = _running_start(svc)
            driven = emu.status()["firmware"]["u_applied"]
            t_kill = emu.control({"cmd": "ping"})["t"]
            os.kill(svc.proc.pid, signal.SIGKILL)
            t_kill_mono = time.monotonic()
            svc.proc.wait()
            try:
                wait_until(lambda: not _alive(control_pid), 3)
                case["control_process_exit_s"] = round(time.monotonic() - t_kill_mono, 3)
            except AssertionError:
                case["control_process_exit_s"] = None
            polls = []
            while True:  # the robot until 1.5 s after the kill, on its own clock
                st = emu.status()
                polls.append((st["t"], st["firmware"]["u_applied"]))
                if st["t"] >= t_kill + 1.5:
                    break
                time.sleep(0.01)
            robot = emu.status()
        finally:
            if _alive(control_pid):
                os.kill(control_pid, signal.SIGKILL)
            kill_group(svc.proc)
    fw = robot["firmware"]
    zero_at = next((t for t, u in polls if u == [0.0, 0.0]), None)
    stayed = zero_at is not None and all(u == [0.0, 0.0] for t, u in polls if t >= zero_at)
    case["robot_driven_at_kill_u"] = driven
    case["robot_at_0_V_after_s"] = None if zero_at is None else round(zero_at - t_kill, 3)
    case["robot_after"] = {
        "u_applied": fw["u_applied"],
        "watchdog_tripped": robot["watchdog_tripped"],
        "last_command_after_kill_s": (
            None if fw["last_command_t_s"] is None else round(fw["last_command_t_s"] - t_kill, 3)
        ),
    }
    case["did"] = (
        f"the control process stopped by itself {case['control_process_exit_s']} s after the "
        f"API process died; the robot, driven at u = {driven} V, at 0 V "
        f"{case['robot_at_0_V_after_s']} s after the kill, its {LONG_WATCHDOG:g} s watchdog "
        + ("tripped" if robot["watchdog_tripped"] else "not tripped")
    )
    case.check(
        "control_process_stopped_by_itself",
        case["control_process_exit_s"] is not None,
        case["control_process_exit_s"],
    )
    # 0 V from the service's own zero-volt commands (runtime/service.py, _shutdown): the
    # robot's watchdog is far longer than the case, so it cannot be what stopped the motors
    case.check(
        "motors_at_zero_volts_by_the_services_command",
        driven != [0.0, 0.0]
        and stayed
        and case["robot_at_0_V_after_s"] < LONG_WATCHDOG / 2
        and not robot["watchdog_tripped"]
        and (case["robot_after"]["last_command_after_kill_s"] or -1.0) > 0.0,
        {"at_0_V_after_s": case["robot_at_0_V_after_s"], "stayed": stayed, **case["robot_after"]},
    )
    run = RunData.read(svc.record_dir / f"{rid}.mcap")
    case.run_figures(run)
    case.check("recording_finished", run.complete, run.complete)
    case.finish()
