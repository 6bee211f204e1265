"""RobotLink against the emulator in its own process, over real UDP on loopback.

Each test starts ``python -m hd2ctl.robot.emulator_cli --port 0 --control-port 0 ...`` and
reads the ports it bound from its "ready" line; a laptop-side driver sends one command every
3 ms through :class:`RobotLink` and reads the telemetry, as the control loop would.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import select
import socket
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import bounds
from hd2ctl.link.monitor import LinkState, MonitorConfig
from hd2ctl.link.protocol import (
    HEADER_SIZE,
    NO_SEQ,
    Capabilities,
    CommandFlags,
    CommandPayload,
    HelloPayload,
    Packet,
    StatusFlags,
    decode,
    encode,
    make_hello_ack,
    make_telemetry,
)
from hd2ctl.link.udp import LinkConfig, RobotLink
from hd2ctl.robot.emulator import EmulatorConfig, RobotEmulator
from hd2ctl.robot.emulator_cli import add_emulate_parser, config_from_args, run_emulate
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
    assert abs(snap.down_loss - 0.05) <= 0.01  # the channels' Bernoulli 5 %, ~3300 draws
    assert abs(snap.up_loss - 0.05) <= 0.01
    # the monitor's one-way delay against the emulator's 20 ms, and the loss it counts
    # against what the channels really dropped (not just something near 5 %)
    bounds.check(
        "link_monitor_accuracy",
        {
            "one_way_error_s": abs(snap.one_way_s - 0.020),
            "down_loss_error": abs(snap.down_loss - real_down),
            "up_loss_error": abs(snap.up_loss - real_up),
        },
    )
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
            await drive(link, 10.0, out=seen, until=lambda lk: (
                time.monotonic() > t_end and lk.monitor.state is LinkState.OK))  # fmt: skip
            history = list(link.monitor.history)
            trips = link.status_counts[StatusFlags.WATCHDOG_TRIPPED] - trips_before
        finally:
            await link.close()
    lost = [c.t for c in history if c.new is LinkState.LOST and c.t > t_blackout]
    assert lost, history
    latency = lost[0] - t_blackout
    # LOST is declared when the newest telemetry is older than lost_after_s: measured from the
    # last telemetry the driver read before it (a stall of the shared VM just before the
    # blackout request would otherwise move the start; CI once saw LOST 3 ms "after" it).
    last_rx = max(t for t, _ in seen.flags if t <= lost[0])
    silence = lost[0] - last_rx
    print(f"LOST {latency * 1e3:.1f} ms after the blackout started, {silence * 1e3:.1f} ms "
          f"after the last telemetry; history {history}")  # fmt: skip
    # Not before the watchdog time (less the tick by which a read can follow the arrival),
    # and at the first tick after it: at the driver's tick before, it was not yet due. (The
    # driver itself can be late on this VM, so "within n ms" would test the VM, not the link.)
    t_prev = max(t for t, _ in seen.states if t < lost[0])
    print(f"the tick before: {(t_prev - last_rx) * 1e3:.1f} ms of silence")
    assert silence >= WATCHDOG - TICK, history
    assert t_prev - last_rx < WATCHDOG, history
    assert during["motors_stopped"] and during["watchdog_tripped"], during
    assert during["firmware"]["u_applied"] == [0.0, 0.0]
    # The telemetry after the blackout reports the stopped interval, then motors running.
    assert trips >= 1
    after = [f for t, f in seen.flags if t > t_end]
    assert after and not after[-1] & StatusFlags.WATCHDOG_TRIPPED
    assert after[-1] & StatusFlags.MOTORS_ENABLED
    assert seen.states[-1][1] is LinkState.OK, history  # back to OK by itself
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
    # Not from its peer: the robot drops them unread.
    assert robot["wrong_source"] == 3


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
    rejected = status["firmware"]["rejected"]
    assert rejected["unsigned"] >= 1  # its HELLO: so it never became the peer ...
    assert rejected["wrong_source"] >= 10  # ... and its commands are not heard
    assert status["firmware"]["u_applied"][0] < 7.0  # never the unsigned 24 V


def _with_nan_x(datagram: bytes) -> bytes:
    """The TELEMETRY with x = NaN and a correct CRC."""
    body = bytearray(datagram[:-4])
    struct.pack_into("<f", body, HEADER_SIZE + 16, math.nan)
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


async def test_link_keeps_the_newest_telemetry_echoes_it_and_follows_the_hello_ack() -> None:
    """Against a hand-driven 'robot' socket: the transport's own rules, packet by packet."""
    loop = asyncio.get_running_loop()
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.setblocking(False)
    link = RobotLink(LinkConfig(robot=robot.getsockname(), local=("127.0.0.1", 0)))
    await link.start()

    async def recv() -> Packet:
        data, _ = await asyncio.wait_for(loop.sock_recvfrom(robot, 512), 2.0)
        return decode(data)

    def telemetry(seq: int, session: int = 77, applied: int = NO_SEQ) -> bytes:
        return encode(
            make_telemetry(
                seq, sample_index=seq, sample_period_us=3000, sample_time_us=3000 * seq,
                state=[float(seq)] * 7, u_applied=[1.0, 2.0], battery_v=24.0,
                applied_command_seq=applied, session=session,
            )
        )  # fmt: skip

    try:
        hello = await recv()
        assert isinstance(hello.payload, HelloPayload)
        ack = make_hello_ack(
            0, nonce=hello.payload.nonce, firmware_version=(0, 1, 0),
            capabilities=Capabilities(0), sample_period_us=3000, watchdog_timeout_us=100_000,
            u_max=24.0, last_command_seq=1000, session=77,
        )  # fmt: skip
        to_link = link.local_address
        for data in (encode(ack), telemetry(1, applied=998), telemetry(3), telemetry(2),
                     telemetry(3), _with_nan_x(telemetry(4))):  # fmt: skip
            robot.sendto(data, to_link)
        await asyncio.sleep(0.1)
        m = link.read()
        assert m is not None
        assert (m.seq, m.applied_command_seq, m.t) == (3, -1, pytest.approx(0.009))
        assert m.x.tolist() == [3.0] * 7 and m.u_applied.tolist() == [1.0, 2.0]
        assert link.read() is None  # read once; the late 2 and the duplicate 3 never show
        snap = link.monitor.snapshot(time.monotonic())
        assert (snap.telemetry_reordered, snap.telemetry_duplicates, snap.down_lost) == (1, 1, 0)
        assert snap.drops["non_finite"] == 1

        link.write(Command(np.array([3.0, -3.0])))
        cmd = await recv()
        while not isinstance(cmd.payload, CommandPayload):  # skip a repeated HELLO
            cmd = await recv()
        assert cmd.header.seq > 1000  # continues after the robot's last_command_seq
        assert (cmd.header.session, cmd.header.echo_seq) == (77, 3)
        assert 0 < cmd.header.echo_hold_us < 200_000
        assert cmd.payload.flags & CommandFlags.ENABLE
        assert (cmd.payload.u1, cmd.payload.u2) == (3.0, -3.0)

        # The robot restarted: new session, seqs from 0. Tracking starts again.
        for seq in range(5):
            robot.sendto(telemetry(seq, session=78), to_link)
        await asyncio.sleep(0.1)
        m = link.read()
        assert m is not None and m.seq == 4
        assert link.session == 78
        assert link.monitor.snapshot(time.monotonic()).sequence_resets == 1
    finally:
        await link.close()
        robot.close()


async def test_embedded_emulator_thread_serves_a_link_and_its_control_channel() -> None:
    """RobotEmulator as a class in a background thread, as the service embeds it."""
    cfg = EmulatorConfig(port=0, control_port=0)
    emu = RobotEmulator(cfg)
    emu.start()
    try:
        link = RobotLink(LinkConfig(robot=emu.address, local=("127.0.0.1", 0)))
        await link.start()
        try:
            seen = await drive(link, 0.5)
        finally:
            await link.close()
        assert seen.fresh > 50
        assert not emu.status()["motors_stopped"]
        with pytest.raises(ValueError, match="unknown cmd"):
            emu.control({"cmd": "fly"})
        ctl = emu.control_address
        assert ctl is not None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(1.0)
            for bad in (b"{not json", b"[1, 2]", b'{"cmd": "impair", "set": {"loss": 2}}'):
                s.sendto(bad, ctl)
                reply = json.loads(s.recvfrom(65536)[0])
                assert reply["ok"] is False and reply["error"]
            s.sendto(b'{"cmd": "impair", "direction": "down", "set": {"loss": 0.5}, "id": 7}', ctl)
            reply = json.loads(s.recvfrom(65536)[0])
        assert reply["ok"] and reply["id"] == 7
        assert reply["impairments"]["down"]["loss"] == 0.5
        assert reply["impairments"]["up"]["loss"] == 0.0
        assert emu.status()["loop_errors"] == 0
    finally:
        t = time.monotonic()
        emu.stop()
        assert time.monotonic() - t < 1.0  # stop() is prompt


def test_emulate_flags_build_the_emulator_config(tmp_path: Path) -> None:
    plant = tmp_path / "heavy.toml"
    plant.write_text("[plant]\nm = 40.0\n", encoding="utf-8")
    keyfile = tmp_path / "key"
    keyfile.write_text("00ff" * 8 + "\n", encoding="utf-8")
    parser = argparse.ArgumentParser()
    add_emulate_parser(parser.add_subparsers())
    args = parser.parse_args(
        ["emulate", "--port", "0", "--period", "1ms", "--watchdog", "0.2", "--plant",
         str(plant), "--key", str(keyfile), "--down-burst", "0.01,0.25", "--up-delay-ms", "20",
         "--up-jitter-ms", "2", "--down-dup", "0.01", "--blackout", "5:0.5",
         "--blackout", "10:1"]
    )  # fmt: skip
    cfg = config_from_args(args)
    assert cfg.firmware.period_s == pytest.approx(0.001)
    assert cfg.firmware.watchdog_s == pytest.approx(0.2)
    assert cfg.params.m == 40.0
    assert cfg.key == bytes.fromhex("00ff" * 8)
    assert (cfg.downlink.burst_p, cfg.downlink.burst_r) == (0.01, 0.25)
    assert cfg.uplink.delay_s == pytest.approx(0.020)
    assert cfg.uplink.jitter_s == pytest.approx(0.002)
    assert cfg.downlink.duplicate == 0.01
    assert cfg.uplink.blackouts == cfg.downlink.blackouts == ((5.0, 0.5), (10.0, 1.0))
    assert args.func is run_emulate
    for bad in (["--down-loss", "1.5"], ["--blackout", "5"], ["--key", "xyz"],
                ["--period", "fast"]):  # fmt: skip
        with pytest.raises(SystemExit):
            parser.parse_args(["emulate", *bad])
