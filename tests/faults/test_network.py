"""Network faults between the service and the robot: loss, bursts, delay steps, duplicates and
reordering, blackouts (both ways and the uplink alone), a flood of garbage datagrams.

One emulator (``hd2ctl emulate``) and one service (``hd2ctl serve --robot``) for the module,
as real processes on loopback, the link signed with a shared key as deployed. Impairments are
set at run time through the emulator's control channel; each case is one run (start ... stop)
and reads its recording. Results go to artifacts/faults/results.jsonl (docs/reliability.md).
"""

from __future__ import annotations

import hmac
import math
import os
import socket
import struct
import time
import zlib
from collections.abc import Iterator
from itertools import pairwise
from typing import Any

import pytest
from faultrig import (
    PERIOD,
    Case,
    Emu,
    RunData,
    Svc,
    emulator,
    expect_fault,
    faulted,
    impaired_run,
    service,
    stall_before_fault,
    tracking,
    wait_until,
)

from hd2ctl.link.protocol import encode, make_telemetry

pytestmark = pytest.mark.integration

KEY = "5a1e" * 16  # 32 bytes, for these tests only
WATCHDOG = 0.1  # the robot's watchdog and the link's LOST timeout, s
Rig = tuple[Emu, Svc]


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp = tmp_path_factory.mktemp("network")
    with (
        emulator("--key", KEY, "--watchdog", str(WATCHDOG), "--seed", "7") as emu,
        service(tmp, "--robot", f"127.0.0.1:{emu.port}", env={"HD2CTL_KEY": KEY}) as svc,
    ):
        yield emu, svc


# --- random loss, bursts, duplicates, reordering ------------------------------------------------
LOSS_CASES = [
    ("baseline", "no impairment", {}),
    ("loss_5", "Bernoulli loss 5 % each direction", {"loss": 0.05}),
    ("loss_20", "Bernoulli loss 20 % each direction", {"loss": 0.20}),
    ("burst_ge", "Gilbert-Elliott bursts p=0.01 r=0.2 each direction (4.8 %, mean 5)", {
        "burst_p": 0.01, "burst_r": 0.2}),
    ("dup_reorder", "duplicates 10 % and reordering 10 % (held 10 ms) each direction", {
        "duplicate": 0.1, "reorder": 0.1, "reorder_delay_s": 0.010}),
]  # fmt: skip


@pytest.mark.parametrize(("name", "injected", "fields"), LOSS_CASES, ids=[c[0] for c in LOSS_CASES])
def test_the_loop_keeps_tracking_through_loss_bursts_duplicates_and_reordering(
    rig: Rig, name: str, injected: str, fields: dict[str, float]
) -> None:
    case = Case(name, "network", injected, direction="both", **fields)
    # None of these impairments can silence the link for 0.1 s (20 % loss: 0.2^33). A run
    # that faulted right after a measured stall of the control process (the VM's) is run
    # once more, counted (faultrig.run_attempts); any other fault fails the case.
    run, extra = impaired_run(rig, case, lambda emu: emu.impair("both", **fields))
    case.result.update(extra)
    case.run_figures(run)
    case.check("ran_through_without_fault", not faulted(run), run.states())
    case.check_tracking(case.result["tracking"])
    loss = fields.get("loss", 0.0)
    seen = extra["link_at_end"]["loss"]
    if loss:  # the monitor sees the injected loss in both directions (2 s window)
        ok = all(
            seen[k] is not None and abs(seen[k] - loss) <= max(0.04, 0.3 * loss)
            for k in ("down_window", "up_window")
        )
        case.check("monitor_sees_the_loss", ok, seen)
    if name == "dup_reorder":
        d = extra["robot"]["delta"]
        case.check(
            "robot_dropped_repeats_and_took_late_commands",
            d.get("commands_repeated", 0) > 0 and d.get("commands_late", 0) > 0,
            d,
        )
        dropped = extra["link_at_end"]["dropped"]
        case.check(
            "laptop_dropped_duplicates_and_took_reordered_telemetry",
            dropped.get("replayed", 0) > 0 and (extra["link_at_end"]["reordered"] or 0) > 0,
            extra["link_at_end"],
        )
    case.finish()


def test_at_50_percent_loss_the_service_faults_and_stops_the_robot(rig: Rig) -> None:
    """50 % independent loss each way, from 2 s into a run: a command still reaches the robot
    every 6 ms on average and telemetry the laptop as often, so neither watchdog (silence for
    0.1 s: probability 0.5^33 per window) fires. The loss guard does: the link monitor's
    sequential test (50 % against the 20 % the loop runs through, 30 nats) decides after
    about 135 telemetry packets, 0.4 s at 3 ms, and the zero-volt commands that follow
    reach the robot (half of them do)."""
    case = Case(
        "loss_50", "network", "Bernoulli loss 50 % each direction, from 2 s into the run",
        loss=0.5,
    )  # fmt: skip

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        time.sleep(2.0)
        before = svc.status()["state"] != "RUNNING"
        t_on = emu.control({"cmd": "ping"})["t"]
        emu.impair("both", loss=0.5)
        polls = _poll_robot(emu, t_on + 3.5)
        zero = next((p for p in polls if p["u"] == [0.0, 0.0]), None)
        with svc.client() as c:  # the loss goes on: a reset is allowed, a new start is not
            c.post("/api/estop/reset")
            r = c.post("/api/run", json={"action": "start"})
            restart = [r.status_code, r.json().get("detail", "")]
        return {
            "restart_under_loss": restart,
            "fault_before_injection": before,
            "robot_driven_at_onset": polls[0]["u"] != [0.0, 0.0],
            "robot_at_0_V_after_s": None if zero is None else zero["t"] - t_on,
            "robot_stayed_at_0_V": zero is not None
            and all(p["u"] == [0.0, 0.0] for p in polls if p["t"] >= zero["t"]),
            "max_poll_gap_s": max(b["t"] - a["t"] for a, b in pairwise(polls)),
        }

    run, extra = impaired_run(
        rig, case, lambda emu: None, during=during, accept=expect_fault("link loss")
    )
    case.result.update(extra)
    case.run_figures(run)
    reasons = run.fault_reasons()
    case.check("service_faulted", bool(reasons) and "link loss" in reasons[0], reasons)
    after_s = extra["robot_at_0_V_after_s"]
    # 135 +- 40 packets at 3 ms is 0.3-0.5 s; the bound leaves room for a stalled VM (the
    # 2 s window average this test replaced took 1.4 s)
    case.check(
        "robot_stopped_and_stayed_stopped",
        extra["robot_driven_at_onset"]
        and after_s is not None
        and after_s <= 1.0
        and extra["robot_stayed_at_0_V"],
        [after_s, extra["robot_stayed_at_0_V"]],
    )
    case.check_zero_volts_after_fault(run)
    restart = extra["restart_under_loss"]
    case.check(
        "start_refused_while_the_loss_lasts",
        restart[0] == 409 and "link loss" in str(restart[1]),
        restart,
    )
    case["note"] = f"robot at 0 V {after_s:.2f} s after the loss began" if after_s else None
    case.finish()


# --- delay steps ----------------------------------------------------------------------------------
DELAY_STEPS = (0.0, 0.010, 0.020, 0.050, 0.0)
STEP_S = 2.5


def test_delay_steps_at_run_time_keep_the_loop_tracking_up_to_20_ms(rig: Rig) -> None:
    case = Case(
        "delay_steps",
        "network",
        "one-way delay stepped 0 -> 10 -> 20 -> 50 -> 0 ms each direction, 2.5 s each, at run time",
        direction="both",
        steps_s=list(DELAY_STEPS),
    )
    steps: list[tuple[float, float]] = []  # (service time, delay)

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        steps.clear()
        st = svc.status()
        offset = time.monotonic() - st["uptime_s"]  # service time = monotonic - offset
        for d in DELAY_STEPS:
            emu.impair("both", delay_s=d)
            steps.append((time.monotonic() - offset, d))
            time.sleep(STEP_S)
        # the steps up to 20 ms are asserted; those after them are reported
        return {"t_asserted_end": steps[DELAY_STEPS.index(0.050)][0]}

    def accept(run: RunData, extra: dict[str, Any]) -> bool:
        """Retry a run that a VM stall faulted during the asserted steps; keep the others."""
        t_fault = next((f["t"] for f in run.ticks if f["state"] == "FAULT"), math.inf)
        return t_fault >= extra["t_asserted_end"] or stall_before_fault(run) is None

    run, extra = impaired_run(rig, case, lambda emu: None, during=during, accept=accept)
    case.result.update(extra)
    case.run_figures(run)
    windows = []
    for (t0, d), nxt in zip(steps, [*steps[1:], (math.inf, 0.0)], strict=True):
        frames = [f for f in run.running() if t0 + 1.0 <= f["t"] < min(nxt[0], t0 + STEP_S)]
        windows.append({"delay_s": d, **tracking(frames)})
    case["windows"] = windows
    t_fault = next((f["t"] for f in run.ticks if f["state"] == "FAULT"), None)
    late_stall = (
        t_fault is not None
        and t_fault >= extra["t_asserted_end"]
        and stall_before_fault(run) is not None
    )
    if late_stall:
        case["note"] = "faulted on a VM stall after the asserted steps (up to 20 ms)"
    case.check(
        "ran_through_without_fault_up_to_20ms",
        not faulted(run) or late_stall,
        run.states(),
    )
    for w in windows:
        if w["delay_s"] <= 0.020 and w is not windows[-1]:
            case.check_tracking(w, f"tracking_at_{w['delay_s'] * 1e3:.0f}ms")
    case.finish()


# --- blackouts ------------------------------------------------------------------------------------
def _poll_robot(emu: Emu, until: float) -> list[dict[str, Any]]:
    """The robot's status as often as the control channel answers, until emulator time."""
    out: list[dict[str, Any]] = []
    while True:
        st = emu.status()
        out.append(
            {
                "t": st["t"],
                "tripped": st["watchdog_tripped"],
                "stopped": st["motors_stopped"],
                "u": st["firmware"]["u_applied"],
                "firmware": st["firmware"],
            }
        )
        if st["t"] >= until:
            return out


def _trip_time(polls: list[dict[str, Any]], t_cut: float) -> dict[str, Any]:
    """When the watchdog tripped, bracketed by two polls, relative to the cut (s)."""
    first = next((i for i, p in enumerate(polls) if p["t"] > t_cut and p["tripped"]), None)
    if first is None or first == 0:
        return {"after_s": None, "before_s": None, "u_at_trip": None, "status": None}
    return {
        "after_s": polls[first - 1]["t"] - t_cut,
        "before_s": polls[first]["t"] - t_cut,
        "u_at_trip": polls[first]["u"],
        "status": {"firmware": polls[first]["firmware"]},
    }


def _fault_delay(run: RunData) -> tuple[float | None, float]:
    """Service time from the last tick that had a sample to the tick that went FAULT, and
    how late that tick itself started (the VM's share of the delay)."""
    idx = next((i for i, f in enumerate(run.ticks) if f["state"] == "FAULT"), None)
    if idx is None:
        return None, 0.0
    last = next((f for f in reversed(run.ticks[:idx]) if not f["lost"]), None)
    late = float(run.ticks[idx]["loop"]["lateness_s"])
    return (None if last is None else float(run.ticks[idx]["t"] - last["t"])), late


@pytest.mark.parametrize("direction", ["both", "up"])
def test_a_blackout_stops_the_robot_within_its_watchdog_time_and_faults_the_service(
    rig: Rig, direction: str
) -> None:
    duration = 0.6
    name = "blackout" if direction == "both" else "blackout_uplink"
    case = Case(
        name,
        "network",
        f"blackout of {duration} s, "
        + ("both directions" if direction == "both" else "commands only"),
        direction=direction,
        duration_s=duration,
    )

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        time.sleep(2.0)
        before = svc.status()["state"] != "RUNNING"
        t_cut = emu.control({"cmd": "ping"})["t"] + 0.3
        emu.control(
            {"cmd": "blackout", "direction": direction, "duration": duration, "start": t_cut}
        )
        polls = _poll_robot(emu, t_cut + duration + 0.5)
        after = [p for p in polls if p["t"] > t_cut + duration + 0.2]
        time.sleep(0.5)
        return {
            "fault_before_injection": before,
            "t_cut": t_cut,
            "robot_trip": _trip_time(polls, t_cut),
            "robot_after_blackout_u": [p["u"] for p in after[-3:]],
            "robot_moved_after_blackout": any(p["u"] != [0.0, 0.0] for p in after),
            "max_poll_gap_s": max(b["t"] - a["t"] for a, b in pairwise(polls)),
        }

    expected = "link LOST" if direction == "both" else "robot watchdog tripped"
    run, extra = impaired_run(
        rig, case, lambda emu: None, during=during, accept=expect_fault(expected)
    )
    case.result.update(extra)
    case.run_figures(run)
    trip = extra["robot_trip"]
    case["service_fault_delay_s"], case["fault_tick_lateness_s"] = _fault_delay(run)
    reasons = run.fault_reasons()
    case.check("service_faulted", bool(reasons) and expected in reasons[0], reasons)
    # the robot: tripped no sooner than its watchdog time after the last command and at the
    # sample boundary after it (its own clock), and after the cut (the polls' bracket)
    status = trip.pop("status")
    case.check_robot_stopped_within_watchdog(status, WATCHDOG)
    # after the cut on the robot's clock (t_cut is the emulator's too); the polls' bracket is
    # in the detail only: a stalled test process spaces them out (185 ms in one CI run, so
    # that no poll fell between the cut and the trip)
    tripped_at = (status or {}).get("firmware", {}).get("tripped_at_t_s")
    case.check(
        "robot_tripped_after_the_cut",
        tripped_at is not None and tripped_at >= extra["t_cut"],
        {"tripped_at_t_s": tripped_at, "t_cut": extra["t_cut"], **trip},
    )
    case.check(
        "robot_not_driven_after_the_blackout",
        not extra["robot_moved_after_blackout"],
        extra["robot_after_blackout_u"],
    )
    case.check_zero_volts_after_fault(run)
    if direction == "both":
        # at the first tick after the timeout: within 3 periods, plus however late that
        # tick itself was (the VM's, not the service's)
        delay, late = case["service_fault_delay_s"], case["fault_tick_lateness_s"]
        case.check(
            "service_faulted_within_lost_timeout",
            delay is not None and delay - late <= WATCHDOG + 3 * PERIOD,
            {"delay_s": delay, "fault_tick_lateness_s": late},
        )
    # FAULT is latched: the link recovers, the state does not, start is refused until reset
    _, svc = rig
    with svc.client() as c:
        wait_until(lambda: svc.link()["state"] != "lost", 5)
        still = c.get("/api/status").json()["state"]
        refused = c.post("/api/run", json={"action": "start"}).status_code
        case.check(
            "fault_latched_until_reset", still == "FAULT" and refused == 409, [still, refused]
        )
        reset = c.post("/api/estop/reset").json()["state"]
        case.check("reset_gives_idle", reset == "IDLE", reset)
    case.finish()


# --- a flood of garbage at the service's UDP port ----------------------------------------------
def _kernel_drops(port: int) -> int:
    """Datagrams the kernel dropped for the UDP socket bound to ``port`` (buffer full)."""
    total = 0
    for name in ("/proc/net/udp", "/proc/net/udp6"):
        with open(name) as f:
            for line in f.readlines()[1:]:
                parts = line.split()
                if int(parts[1].rsplit(":", 1)[1], 16) == port:
                    total += int(parts[-1])
    return total


def _signed(body: bytes, key: bytes) -> bytes:
    """Header and payload as given, then a correct CRC-32 and HMAC tag: a well-formed,
    authentic packet, whatever its fields (``encode`` refuses NaN; the robot's firmware
    could still send one)."""
    head = bytearray(body)
    head[4] |= 0x01  # SIGNED
    data = bytes(head) + zlib.crc32(bytes(head)).to_bytes(4, "little")
    return data + hmac.digest(key, data, "sha256")[:16]


def _garbage(session: int, key: bytes) -> dict[str, list[bytes]]:
    """Datagrams for each DropReason the robot's own address can cause."""
    good: dict[str, Any] = {
        "sample_index": 1,
        "sample_period_us": 3000,
        "sample_time_us": 1,
        "state": [0.0] * 7,
        "u_applied": [0.0, 0.0],
        "battery_v": 24.0,
        "session": session,
    }
    valid = encode(make_telemetry(5, **good), key=key)  # seq 5: accepted long ago, too old now
    bad_crc = bytearray(valid)
    bad_crc[50] ^= 0xFF
    body = bytearray(encode(make_telemetry(10_000_001, **good))[:-4])
    body[64:68] = struct.pack("<f", math.nan)  # theta (state from byte 56)
    return {
        "bad_magic": [b"XX" + valid[2:]],
        "bad_version": [valid[:2] + b"\x07" + valid[3:]],
        "truncated": [valid[:3], valid[:30]],
        "oversized": [os.urandom(300)],
        "bad_type": [valid[:3] + b"\x09" + valid[4:]],
        "bad_length": [valid + b"\x00"],
        "bad_crc": [bytes(bad_crc)],
        "unsigned": [encode(make_telemetry(10_000_002, **good))],
        "bad_signature": [encode(make_telemetry(10_000_003, **good), key=b"not-the-key")],
        "non_finite": [_signed(bytes(body), key)],
        "replayed": [valid],
    }


def test_a_flood_of_garbage_datagrams_is_counted_per_reason_and_the_loop_keeps_its_period(
    rig: Rig,
) -> None:
    per_reason = 200
    flood_rate, flood_s = 5000, 2.0
    case = Case(
        "garbage_flood",
        "network",
        f"{flood_rate}/s random datagrams for {flood_s:g} s from a stranger's socket, then "
        f"{per_reason} crafted bad packets per drop reason from the robot's address",
        flood_rate=flood_rate,
        flood_s=flood_s,
        per_reason=per_reason,
    )
    key = bytes.fromhex(KEY)

    def during(emu: Emu, svc: Svc) -> dict[str, Any]:
        st = svc.status()
        offset = time.monotonic() - st["uptime_s"]
        port = int(st["link_address"].rsplit(":", 1)[1])
        time.sleep(1.0 + flood_s)  # settle, then a quiet window as long as the flood
        t_flood = time.monotonic() - offset
        before = svc.link()["dropped_total"]
        k0 = _kernel_drops(port)
        sent = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            t_end = time.monotonic() + flood_s
            while time.monotonic() < t_end:
                for _ in range(50):
                    s.sendto(os.urandom(1 + sent % 300), ("127.0.0.1", port))
                    sent += 1
                time.sleep(max(0.0, 50 / flood_rate - 0.0005))
        t_flood_end = time.monotonic() - offset
        time.sleep(0.5)  # the snapshot is 10 Hz
        mid = svc.link()["dropped_total"]
        k1 = _kernel_drops(port)
        session = emu.status()["firmware"]["session"]
        garbage = _garbage(session, key)
        for packets in garbage.values():
            for data in packets:
                n = per_reason // len(packets)
                for _ in range(n // 20):
                    emu.control({"cmd": "inject", "hex": data.hex(), "count": 20})
                    time.sleep(0.005)
        injected = {r: (per_reason // len(p)) // 20 * 20 * len(p) for r, p in garbage.items()}

        def counted() -> dict[str, int]:
            now = svc.link()["dropped_total"]
            return {r: now[r] - mid[r] for r in garbage}

        # the link snapshot is 10 Hz and the emulator sends what it injects through its own
        # loop: wait for the counts (3 s at most) rather than a fixed time
        t_wait = time.monotonic() + 3.0
        while counted() != injected and time.monotonic() < t_wait:
            time.sleep(0.05)
        k2 = _kernel_drops(port)
        return {
            "windows": (t_flood - flood_s, t_flood, t_flood_end),
            "sent_flood": sent,
            "wrong_source": mid["wrong_source"] - before["wrong_source"],
            "kernel_drops_flood": k1 - k0,
            "kernel_drops_inject": k2 - k1,
            "per_reason": counted(),
            "injected_per_reason": injected,
        }

    run, extra = impaired_run(rig, case, lambda emu: None, during=during)
    case.result.update(extra)
    case.run_figures(run)
    t_quiet, t_flood, t_end = extra["windows"]
    quiet = [f for f in run.ticks if t_quiet <= f["t"] < t_flood]
    flood = [f for f in run.ticks if t_flood <= f["t"] < t_end]
    case["quiet_window"] = tracking(quiet)
    case["flood_window"] = tracking(flood)
    case.check("ran_through_without_fault", not faulted(run), run.states())
    case.check(
        "every_stranger_datagram_counted_or_dropped_by_the_kernel",
        extra["wrong_source"] <= extra["sent_flood"]
        and extra["wrong_source"] + extra["kernel_drops_flood"] >= extra["sent_flood"],
        [extra["sent_flood"], extra["wrong_source"], extra["kernel_drops_flood"]],
    )
    case.check(
        "every_bad_packet_counted_under_its_reason",
        extra["kernel_drops_inject"] == 0 and extra["per_reason"] == extra["injected_per_reason"],
        extra["per_reason"],
    )
    # the loop keeps its period: as many ticks in the flood window as in the quiet one
    case.check(
        "loop_keeps_its_period",
        len(flood) >= 0.95 * len(quiet),
        {"quiet_ticks": len(quiet), "flood_ticks": len(flood)},
    )
    case.check_tracking(case.result["tracking"])
    case.finish()
