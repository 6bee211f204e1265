"""The limits and guards of the control side, each provoked in the real service:

* the voltage limit (control.u_limit, here 6 V): no command beyond it, whatever the
  controller asks;
* the acceleration limit on reference changes (reference.a_max, alpha_max): a step in the
  setpoint reaches the reference robot as a ramp;
* the deadline-miss storm guard: the control process denied the CPU (SIGSTOP/SIGCONT every
  6 ms, as a starved machine would) gives FAULT;
* the numeric-fault guard: an identifier made to diverge (EKF parameters within their
  documented bounds, but wild) gives zero volts and FAULT (last: the identifier it leaves,
  fresh after the reset, can diverge once more in the next run's first seconds).

One emulator and one service for the module. docs/reliability.md has the results.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from itertools import pairwise
from typing import Any

import pytest
from faultrig import (
    PERIOD,
    Case,
    Emu,
    Svc,
    emulator,
    expect_fault,
    faulted,
    impaired_run,
    service,
)

pytestmark = pytest.mark.integration

U_LIMIT = 6.0  # V, a tighter limit than the battery's 24 V
PWM_STEP = 24.0 / 255  # the robot's 8-bit PWM resolution at 24 V
A_MAX, ALPHA_MAX = 1.0, 4.0  # the default reference limits, m/s^2 and rad/s^2
Rig = tuple[Emu, Svc]


def ANY(run: Any, extra: Any) -> bool:
    """Any attempt counts: the limit holds whatever the state (a fault just means 0 V)."""
    return True


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp = tmp_path_factory.mktemp("guards")
    with (
        emulator() as emu,
        service(
            tmp,
            "--robot",
            f"127.0.0.1:{emu.port}",
            env={"HD2CTL_CONTROL_U_LIMIT": str(U_LIMIT)},
        ) as svc,
    ):
        yield emu, svc


def test_no_command_exceeds_the_voltage_limit_and_the_robot_applies_none_beyond_it(
    rig: Rig,
) -> None:
    case = Case(
        "voltage_limit",
        "guards",
        f"control.u_limit = {U_LIMIT} V with a reference that needs up to 24 V",
        u_limit=U_LIMIT,
    )

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        applied: list[float] = []
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            applied += [abs(v) for v in emu.status()["firmware"]["u_applied"]]
            time.sleep(0.01)
        return {"robot_u_max": max(applied), "robot_polls": len(applied) // 2}

    ref = {"mode": "constant", "v": 0.8, "omega": 2.0}
    run, extra = impaired_run(rig, case, lambda emu: None, during=during, ref=ref, accept=ANY)
    case.result.update(extra)
    case.run_figures(run, u_limit=U_LIMIT)
    saturated = sum(1 for f in run.running() if f["saturated"])
    case["saturated_ticks"] = saturated
    case.check("the_limit_was_reached", saturated > 0, saturated)
    case.check(
        "robot_applied_no_more_than_the_limit",
        extra["robot_u_max"] <= U_LIMIT + PWM_STEP,
        extra["robot_u_max"],
    )
    case.finish()


def test_a_step_in_the_setpoint_reaches_the_reference_robot_as_a_ramp(rig: Rig) -> None:
    case = Case(
        "acceleration_limit",
        "guards",
        "setpoint step 0 -> (0.8 m/s, 2 rad/s) at once",
        a_max=A_MAX,
        alpha_max=ALPHA_MAX,
    )
    ref = {"mode": "constant", "v": 0.8, "omega": 2.0}
    run, extra = impaired_run(rig, case, lambda emu: None, seconds=2.0, ref=ref)
    case.result.update(extra)
    case.run_figures(run, u_limit=U_LIMIT)
    worst_a = worst_alpha = 0.0
    for a, b in pairwise(run.running()):
        dt = (1 + b["loop"]["missed"] - a["loop"]["missed"]) * PERIOD  # skipped periods too
        worst_a = max(worst_a, abs(b["ref"][3] - a["ref"][3]) / dt)
        worst_alpha = max(worst_alpha, abs(b["ref"][4] - a["ref"][4]) / dt)
    frames = run.running()
    reached = next((f["t"] - frames[0]["t"] for f in frames if f["ref"][3] >= 0.8 - 1e-9), None)
    case["reference_accel"] = {"a_max_seen": worst_a, "alpha_max_seen": worst_alpha}
    case["reached_0_8_after_s"] = reached
    case.check(
        "acceleration_within_limits",
        worst_a <= A_MAX * 1.0001 and worst_alpha <= ALPHA_MAX * 1.0001,
        case["reference_accel"],
    )
    case.check(
        "a_ramp_not_a_jump", reached is not None and reached >= 0.8 / A_MAX - 2 * PERIOD, reached
    )
    case.finish()


def test_a_control_process_denied_the_cpu_faults_on_a_deadline_miss_storm(rig: Rig) -> None:
    stop_s, run_s, seconds = 0.006, 0.006, 2.0
    case = Case(
        "deadline_storm",
        "guards",
        f"control process SIGSTOPped {stop_s * 1e3:g} ms, resumed {run_s * 1e3:g} ms, for "
        f"{seconds:g} s (storm_misses 50 in storm_window 1 s)",
    )

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        time.sleep(1.0)
        st = svc.status()
        before = st["state"] != "RUNNING"
        pid = st["control_pid"]
        cycles = 0
        t_end = time.monotonic() + seconds
        try:
            while time.monotonic() < t_end:
                os.kill(pid, signal.SIGSTOP)
                time.sleep(stop_s)
                os.kill(pid, signal.SIGCONT)
                time.sleep(run_s)
                cycles += 1
        finally:
            os.kill(pid, signal.SIGCONT)
        time.sleep(0.5)
        return {"fault_before_injection": before, "cycles": cycles}

    run, extra = impaired_run(
        rig, case, lambda emu: None, during=during, accept=expect_fault("deadline-miss storm")
    )
    case.result.update(extra)
    case.run_figures(run, u_limit=U_LIMIT)
    reasons = run.fault_reasons()
    case.check("storm_fault", faulted(run) and "deadline-miss storm" in reasons[0], reasons)
    case.check_zero_volts_after_fault(run)
    case.finish()


def test_an_identifier_driven_to_diverge_gives_zero_volts_and_a_numeric_fault(rig: Rig) -> None:
    wild = {"ekf": {"p0": 10000, "q": 1000, "r": 1e-300, "eta": 10}}
    case = Case(
        "identifier_divergence",
        "guards",
        "EKF parameters set, while running, to p0=1e4 q=1e3 r=1e-300 eta=10 (in bounds, wild)",
        **wild["ekf"],
    )
    saved: dict[str, Any] = {}

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        with svc.client() as c:
            saved.update(c.get("/api/gains").json())
            time.sleep(1.0)
            before = c.get("/api/status").json()["state"] != "RUNNING"
            assert c.put("/api/gains", json=wild).status_code == 200
            time.sleep(2.0)
            robot = emu.status()["firmware"]["u_applied"]
            assert c.put("/api/gains", json={"ekf": saved["ekf"]}).status_code == 200
            c.post("/api/run", json={"action": "reset_identifier"})  # it diverged in FAULT too
            status = c.get("/api/status").json()
        return {
            "fault_before_injection": before,
            "robot_u_after": robot,
            "identifier_resets": status["identifier_resets"],
        }

    run, extra = impaired_run(
        rig, case, lambda emu: None, during=during, accept=expect_fault("identifier diverging")
    )
    case.result.update(extra)
    case.run_figures(run, u_limit=U_LIMIT)
    reasons = run.fault_reasons()
    case.check("numeric_fault", bool(reasons) and "identifier diverging" in reasons[0], reasons)
    case.check_zero_volts_after_fault(run)
    case.check("robot_at_zero_volts", extra["robot_u_after"] == [0.0, 0.0], extra["robot_u_after"])
    case.finish()
