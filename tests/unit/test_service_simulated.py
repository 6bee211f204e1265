"""The control service's tick, guards and requests, in process and deterministic: the service
as `hd2ctl serve` builds it, given a SimulatedRobot (robot/simulated.py: the firmware model,
the link's impairments, a virtual clock) instead of a UDP link (tests/sim.py drives it).

Each test starts a run, provokes one thing on the robot's side or through a request, and
asserts the state the service reaches and the zero volts that follow: in the commands it
sends (the frames' ``u``) and at the robot's motors (the firmware's applied voltages). The
period is 10 ms so that a test runs a couple of seconds of service time in a fraction of a
second of wall time (pytest --durations shows it).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from hd2ctl.config import ServiceConfig
from hd2ctl.link.monitor import LinkState
from hd2ctl.link.protocol import StatusFlags
from hd2ctl.messages import (
    Estop,
    RequestFailedError,
    RequestRefusedError,
    Reset,
    RunAction,
    SetGains,
    SetReference,
)
from hd2ctl.robot.impairments import ImpairmentConfig
from sim import SimulatedService

T = 0.01


def _config(**control: object) -> ServiceConfig:
    return ServiceConfig.model_validate(
        {"service": {"period": T, "record": False}, "control": control}
    )


def _running(config: ServiceConfig | None = None, **kw: object) -> SimulatedService:
    """A service whose run has started and tracks a 0.3 m/s reference for half a second."""
    sim = SimulatedService(config or _config(), **kw)  # type: ignore[arg-type]
    sim.run_until(lambda: sim.service.link.monitor.state is LinkState.OK, timeout_s=2.0)
    assert sim.apply(RunAction("start")).state == "RUNNING"  # type: ignore[union-attr]
    sim.apply(SetReference(mode="constant", v=0.3))
    sim.run(0.5)
    assert sim.state == "RUNNING" and any(abs(u) > 0.5 for u in sim.frames[-1].u)  # driving
    return sim


def _assert_zero_volts(sim: SimulatedService) -> None:
    """From the next tick on every command sent is 0 V, and the motors get 0 V (once the
    command has reached the robot and a sample boundary has passed)."""
    first = len(sim.frames)
    sim.run(3 * T)
    sent = [f.u for f in sim.frames[first:]]
    assert all(u == (0.0, 0.0) for u in sent), sent
    fw = sim.robot.firmware.status()
    assert fw.u_applied == (0.0, 0.0), fw


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    SimulatedService(_config())  # loads the compiled kernels once for the module


def test_a_lost_uplink_trips_the_robots_watchdog_and_the_service_faults_to_zero_volts() -> None:
    sim = _running()
    sim.robot.uplink.set_blackout(True)  # no command reaches the robot any more
    took = sim.run_until(lambda: sim.state == "FAULT", timeout_s=1.0)
    assert sim.service.machine.reason == (
        "robot watchdog tripped: no command reached the robot (uplink lost)"
    )
    assert sim.robot.link.status is not None
    assert StatusFlags.WATCHDOG_TRIPPED in sim.robot.link.status
    assert 0.1 <= took <= 0.2  # the robot's 0.1 s watchdog, then one sample back
    _assert_zero_volts(sim)


def test_a_lost_downlink_is_link_lost_and_the_service_faults_to_zero_volts() -> None:
    sim = _running()
    sim.robot.downlink.set_blackout(True)  # no telemetry reaches the service any more
    took = sim.run_until(lambda: sim.state == "FAULT", timeout_s=1.0)
    assert sim.service.machine.reason == (
        "link LOST: no valid telemetry within the monitor's timeout"
    )
    assert sim.service.link.monitor.state is LinkState.LOST
    assert 0.1 <= took <= 0.12  # robot.watchdog = lost_after_s = 0.1 s
    _assert_zero_volts(sim)


def test_estop_latches_in_the_service_and_the_robot_until_reset() -> None:
    sim = _running()
    fut = sim.submit(Estop("button"))
    frame = sim.tick()
    assert fut.result(timeout=0).state == "STOPPED_BY_ESTOP"  # type: ignore[union-attr]
    assert frame.state == "STOPPED_BY_ESTOP" and frame.u == (0.0, 0.0)  # the same tick
    _assert_zero_volts(sim)
    assert sim.robot.firmware.status().estop_latched
    with pytest.raises(RequestRefusedError, match="reset first"):
        sim.apply(RunAction("start"))
    sim.apply(RunAction("stop"))  # not RUNNING: nothing to do, still latched
    sim.run(0.3)
    assert sim.state == "STOPPED_BY_ESTOP" and sim.robot.firmware.status().estop_latched
    assert all(f.u == (0.0, 0.0) for f in sim.frames if f.k >= frame.k)
    assert sim.apply(Reset()).state == "IDLE"  # type: ignore[union-attr]
    sim.run(0.1)
    assert not sim.robot.firmware.status().estop_latched  # the robot released its latch
    assert sim.robot.link.status is not None
    assert StatusFlags.ESTOP_LATCHED not in sim.robot.link.status


def test_heavy_downlink_loss_is_decided_by_the_loss_test_and_faults_to_zero_volts() -> None:
    sim = _running()
    sim.set_impairments(downlink=ImpairmentConfig(loss=0.6))
    sim.run_until(lambda: sim.state == "FAULT", timeout_s=3.0)
    reason = sim.service.machine.reason
    assert reason.startswith(
        "link loss: the downlink (telemetry) is losing about 50% or more, not 20%"
    ), reason
    assert sim.service.link.monitor.down_loss_test.decided
    assert sim.service.link.monitor.state is not LinkState.LOST  # not a silence: the loss
    _assert_zero_volts(sim)


def test_an_identifier_reset_storm_is_a_numeric_fault_to_zero_volts() -> None:
    sim = _running()
    faults = sim.service.counters.faults
    # a weight bound nothing can stay within: every training step resets neurons
    sim.apply(SetGains(blocks={"ekf": {**sim.service.gains().block("ekf"), "w_max": 1e-9}}))
    sim.run_until(lambda: sim.state == "FAULT", timeout_s=1.0)
    reason = sim.service.machine.reason
    assert reason.startswith("numeric fault: identifier diverging ("), reason
    assert sim.service.counters.faults == faults + 1
    _assert_zero_volts(sim)


def test_a_controller_switch_is_taken_at_the_next_tick_without_a_bump() -> None:
    sim = _running()
    sim.run(1.5)  # past the start's saturated commands: the switch-in is not clipped
    before = sim.frames[-1]
    assert before.controller == "inverse_optimal"
    gains = sim.apply(SetGains(controller="super_twisting"))
    assert gains.controller == "super_twisting"  # type: ignore[union-attr]
    after = sim.frames[-1]
    assert after.controller == "super_twisting" and after.k == before.k + 1
    # bumpless: the first command of the new controller starts where the old one ended
    jump = max(abs(a - b) for a, b in zip(after.u, before.u, strict=True))  # type: ignore[operator]
    assert jump < 0.5, (before.u, after.u)
    sim.run(0.3)
    assert sim.state == "RUNNING" and sim.service.status().controller == "super_twisting"
    stopped = sim.apply(RunAction("stop"))
    assert stopped.state == "IDLE"  # type: ignore[union-attr]
    _assert_zero_volts(sim)


def test_a_request_that_raises_is_a_failed_request_logged_and_the_loop_goes_on(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = _running()

    def broken(*_: object) -> None:
        raise KeyError("a bug")

    monkeypatch.setattr(sim.service.reference, "apply", broken)
    with (
        caplog.at_level("ERROR", logger="hd2ctl.runtime.service"),
        pytest.raises(RequestFailedError, match="KeyError: 'a bug'"),
    ):
        sim.apply(SetReference(mode="constant", v=0.1))
    assert any("failed" in r.getMessage() for r in caplog.records)
    sim.run(0.1)
    assert sim.state == "RUNNING"  # the loop went on, the run too


def test_the_api_answers_500_for_a_failed_request_409_refused_422_invalid(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fastapi.testclient import TestClient

    from hd2ctl.api.app import create_app
    from sim import LocalHandle

    sim = _running()
    client = TestClient(create_app(LocalHandle(sim)))

    def call(method: str, path: str, body: object | None = None) -> tuple[int, object]:
        """The HTTP call in a thread, the loop ticking here until it is answered."""
        with ThreadPoolExecutor(1) as pool:
            fut = pool.submit(client.request, method, path, json=body)
            while not fut.done():
                sim.tick()
            r = fut.result()
        return r.status_code, r.json()

    assert call("PUT", "/api/reference", {"mode": "constant", "v": 0.2})[0] == 200
    assert call("POST", "/api/run", {"action": "start"}) == (
        409,
        {"detail": "cannot start: already RUNNING"},
    )
    status, body = call("PUT", "/api/gains", {"controller": "nope"})
    assert status == 422 and body["detail"][0]["loc"] == ["body", "controller"]  # type: ignore[index]

    def broken(*_: object) -> None:
        raise KeyError("a bug")

    monkeypatch.setattr(sim.service.reference, "apply", broken)
    with caplog.at_level("ERROR"):
        status, body = call("PUT", "/api/reference", {"mode": "constant", "v": 0.1})
    assert status == 500 and "KeyError" in body["detail"], body  # type: ignore[index]
    logged = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert any("SetReference failed in the control process" in m for m in logged), logged
