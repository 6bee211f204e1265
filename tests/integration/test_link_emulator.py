"""RobotLink against the emulator in its own process, over real UDP on loopback.

Each test starts ``python -m hd2ctl.robot.emulator_cli --port 0 --control-port 0 ...`` and
reads the ports it bound from its "ready" line; a laptop-side driver sends one command every
3 ms through :class:`RobotLink` and reads the telemetry, as the control loop would.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hd2ctl.link.monitor import LinkState, MonitorConfig
from hd2ctl.link.protocol import StatusFlags, encode, make_telemetry
from hd2ctl.link.udp import LinkConfig, RobotLink
from hd2ctl.types import Command

pytestmark = pytest.mark.integration

SERVICE = Path(__file__).resolve().parents[2] / "service"
TICK = 0.003
WATCHDOG = 0.100


@dataclass
class Emulator:
    proc: subprocess.Popen[str]
    port: int
    control_port: int

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """One request on the JSON control channel (UDP), retried on a lost reply."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(1.0)
            for _ in range(3):
                s.sendto(json.dumps(request).encode(), ("127.0.0.1", self.control_port))
                try:
                    reply: dict[str, Any] = json.loads(s.recvfrom(65536)[0])
                except TimeoutError:
                    continue
                assert reply["ok"], reply
                return reply
        raise AssertionError(f"no reply to {request}")

    def status(self) -> dict[str, Any]:
        status: dict[str, Any] = self.control({"cmd": "status"})["status"]
        return status


@contextmanager
def emulator(*flags: str) -> Iterator[Emulator]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SERVICE), env.get("PYTHONPATH")) if p)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hd2ctl.robot.emulator_cli",
            "--port",
            "0",
            "--control-port",
            "0",
            *flags,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        line = proc.stdout.readline() if ready else ""
        if not line:
            proc.kill()
            _, err = proc.communicate(timeout=5)
            raise AssertionError(f"the emulator did not start: {err}")
        event = json.loads(line)
        assert event["event"] == "ready"
        yield Emulator(proc, event["port"], event["control_port"])
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class Drive:
    """What the driver saw, tick by tick."""

    ticks: int = 0
    fresh: int = 0
    states: list[tuple[float, LinkState]] = field(default_factory=list)
    flags: list[tuple[float, StatusFlags]] = field(default_factory=list)


async def drive(
    link: RobotLink,
    seconds: float,
    *,
    until: Callable[[RobotLink], bool] | None = None,
    out: Drive | None = None,
) -> Drive:
    """One tick every 3 ms on absolute deadlines: read, then write a constant command."""
    out = out if out is not None else Drive()
    command = Command(np.array([6.0, 5.0]))
    start = time.monotonic()
    deadline = start
    while time.monotonic() - start < seconds:
        m = link.read()
        now = time.monotonic()
        out.ticks += 1
        if m is not None:
            out.fresh += 1
            status = link.status
            if status is not None:
                out.flags.append((now, status))
        out.states.append((now, link.monitor.state))
        link.write(command)
        if until is not None and until(link):
            break
        deadline += TICK
        await asyncio.sleep(max(0.0, deadline - time.monotonic()))
    return out


def _link(emu: Emulator, **kw: Any) -> RobotLink:
    return RobotLink(LinkConfig(robot=("127.0.0.1", emu.port), local=("127.0.0.1", 0), **kw))


async def test_monitor_measures_the_configured_delay_and_loss_in_each_direction() -> None:
    flags = ["--seed", "3", "--up-delay-ms", "20", "--down-delay-ms", "20",
             "--up-loss", "0.05", "--down-loss", "0.05"]  # fmt: skip
    with emulator(*flags) as emu:
        link = _link(emu)
        await link.start()
        try:
            seen = await drive(link, 10.0)
            snap = link.monitor.snapshot(time.monotonic())
        finally:
            await link.close()
        status = emu.status()
    up, down = status["channels"]["up"], status["channels"]["down"]
    real_up = up["dropped"] / up["submitted"]
    real_down = down["dropped"] / down["submitted"]
    print(  # the figures, for the record (pytest -s)
        f"one-way {snap.one_way_s * 1e3:.3f} ms (rtt median {snap.rtt_median_s * 1e3:.3f}, "
        f"p95 {snap.rtt_p95_s * 1e3:.3f}); down loss {snap.down_loss:.4f} (channel "
        f"{real_down:.4f}), up loss {snap.up_loss:.4f} (channel {real_up:.4f}); "
        f"{seen.ticks} ticks, {seen.fresh} fresh; emulator {status['timing']}"
    )
    assert snap.one_way_s is not None and snap.down_loss is not None and snap.up_loss is not None
    assert snap.one_way_s == pytest.approx(0.020, rel=0.10)
    assert abs(snap.down_loss - 0.05) <= 0.01
    assert abs(snap.up_loss - 0.05) <= 0.01
    # The monitor counts what the channels really dropped (not just something near 5 %).
    assert abs(snap.down_loss - real_down) <= 0.003
    assert abs(snap.up_loss - real_up) <= 0.003
    assert snap.drops_total == 0
    assert seen.ticks > 3000


async def test_blackout_longer_than_the_watchdog_loses_the_link_stops_the_motors_and_recovers() -> (
    None
):
    with emulator("--watchdog", "100ms") as emu:
        link = _link(emu, monitor=MonitorConfig(lost_after_s=WATCHDOG))
        await link.start()
        try:
            seen = await drive(link, 5.0, until=lambda lk: lk.monitor.state is LinkState.OK)
            assert link.monitor.state is LinkState.OK
            assert not emu.status()["motors_stopped"]

            trips_before = link.status_counts[StatusFlags.WATCHDOG_TRIPPED]
            t_blackout = time.monotonic()
            emu.control({"cmd": "blackout", "duration": 0.5})
            await drive(link, 0.3, out=seen)
            during = emu.status()  # the control channel is not blacked out
            t_end = t_blackout + 0.5
            await drive(link, 6.0, out=seen, until=lambda lk: (
                time.monotonic() > t_end and lk.monitor.state is LinkState.OK))  # fmt: skip
            history = list(link.monitor.history)
            trips = link.status_counts[StatusFlags.WATCHDOG_TRIPPED] - trips_before
        finally:
            await link.close()
    lost = [c.t for c in history if c.new is LinkState.LOST and c.t > t_blackout]
    assert lost, history
    latency = lost[0] - t_blackout
    print(f"LOST {latency * 1e3:.1f} ms after the blackout started; history {history}")
    # Not before the watchdog time (less the tick or so by which the last telemetry can
    # precede the request), and within 3 ticks after it.
    assert WATCHDOG - 4 * TICK <= latency <= WATCHDOG + 3 * TICK
    assert during["motors_stopped"] and during["watchdog_tripped"]
    assert during["firmware"]["u_applied"] == [0.0, 0.0]
    # The telemetry after the blackout reports the stopped interval, then motors running.
    assert trips >= 1
    after = [f for t, f in seen.flags if t > t_end]
    assert after and not after[-1] & StatusFlags.WATCHDOG_TRIPPED
    assert after[-1] & StatusFlags.MOTORS_ENABLED
    assert seen.states[-1][1] is LinkState.OK  # back to OK by itself
    assert history[-1].new is LinkState.OK


async def test_transport_counts_and_drops_bad_packets_and_never_raises() -> None:
    with emulator() as emu:
        link = _link(emu)
        await link.start()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        try:
            await drive(link, 1.0, until=lambda lk: lk.monitor.state is LinkState.OK)
            target = link.local_address
            good = encode(
                make_telemetry(
                    123, sample_index=1, sample_period_us=3000, sample_time_us=3000,
                    state=[0.0] * 7, u_applied=[0.0, 0.0], battery_v=24.0,
                )
            )  # fmt: skip
            bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
            bad_magic = b"XY" + good[2:]
            truncated = good[:25]
            # From another address: every one of them is WRONG_SOURCE, even a valid packet.
            for data in (good, bad_crc, bad_magic, truncated, b""):
                stranger.sendto(data, target)
            # From the robot's own address (the emulator sends the bytes it is given).
            for data, n in ((bad_crc, 3), (bad_magic, 4), (truncated, 5)):
                emu.control({"cmd": "inject", "hex": data.hex(), "count": n})
            # Garbage to the robot, from the second socket: the firmware drops it too.
            for data in (bad_crc, bad_magic, truncated):
                stranger.sendto(data, ("127.0.0.1", emu.port))
            seen = await drive(link, 1.0)
            snap = link.monitor.snapshot(time.monotonic())
            robot = emu.status()["firmware"]["rejected"]
        finally:
            stranger.close()
            await link.close()
    assert snap.drops["wrong_source"] == 5
    assert snap.drops["bad_crc"] == 3
    assert snap.drops["bad_magic"] == 4
    assert snap.drops["truncated"] == 5
    assert link.internal_errors == 0
    assert seen.fresh > 100  # the link kept working throughout
    # From another address the robot's answer is the codec's: counted by reason.
    assert (robot["bad_crc"], robot["bad_magic"], robot["truncated"]) == (1, 1, 1)


async def test_signed_link_works_and_the_robot_drops_unsigned_commands() -> None:
    key = "00112233445566778899aabbccddeeff"
    with emulator("--key", key) as emu:
        signed = _link(emu, key=bytes.fromhex(key))
        unsigned = _link(emu)
        await signed.start()
        await unsigned.start()
        try:
            seen = await drive(signed, 1.0)
            for _ in range(10):
                unsigned.write(Command(np.array([24.0, 24.0])))
            await asyncio.sleep(0.05)
            status = emu.status()
        finally:
            await signed.close()
            await unsigned.close()
    assert signed.hello_ack is not None
    assert seen.fresh > 100
    assert status["firmware"]["rejected"]["unsigned"] >= 10  # the HELLO too
    assert status["firmware"]["u_applied"][0] < 7.0  # never the unsigned 24 V
