"""Benchmark of the link codec: encode and decode time per packet (not a test).

Run: python tests/bench/bench_protocol.py [--packets N]

Prints the median and 99th percentile, in microseconds, of encode and decode for COMMAND and
TELEMETRY packets, unsigned and signed (HMAC-SHA256/128). Each packet is timed on its own
with perf_counter_ns over N distinct packets (default 20000), after a warm-up; the timer's
own overhead (an empty timed section) is measured the same way and subtracted. Target:
under 5 us median without HMAC (docs/protocol.md, "Performance").
"""

from __future__ import annotations

import argparse
import platform
import random
import statistics
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

from hd2ctl.link.protocol import (
    CommandFlags,
    Packet,
    ReplayWindow,
    StatusFlags,
    decode,
    encode,
    make_command,
    make_telemetry,
)

KEY = bytes(range(32))
T = TypeVar("T")


def _commands(n: int, rng: random.Random) -> list[Packet]:
    return [
        make_command(
            seq,
            rng.uniform(-24, 24),
            rng.uniform(-24, 24),
            flags=CommandFlags.ENABLE,
            timestamp_us=1_000_000 + 10_000 * seq,
            echo_seq=seq,
            echo_timestamp_us=999_000 + 10_000 * seq,
            echo_hold_us=rng.randrange(5000),
            session=0x1234ABCD,
        )
        for seq in range(n)
    ]


def _telemetry(n: int, rng: random.Random) -> list[Packet]:
    return [
        make_telemetry(
            seq,
            sample_index=seq,
            sample_period_us=10_000,
            sample_time_us=5_000_000 + 10_000 * seq,
            state=[rng.uniform(-5, 5) for _ in range(7)],
            u_applied=(rng.uniform(-24, 24), rng.uniform(-24, 24)),
            battery_v=rng.uniform(22, 25),
            status=StatusFlags.MOTORS_ENABLED,
            commands_received=seq,
            commands_missed=seq // 100,
            applied_command_seq=seq,
            timestamp_us=5_000_100 + 10_000 * seq,
            echo_seq=seq,
            echo_timestamp_us=1_000_000 + 10_000 * seq,
            echo_hold_us=rng.randrange(5000),
            session=0x1234ABCD,
        )
        for seq in range(n)
    ]


def _time_each(fn: Callable[[T], object], items: Sequence[T]) -> list[int]:
    clock = time.perf_counter_ns
    out: list[int] = []
    for item in items:
        t0 = clock()
        fn(item)
        out.append(clock() - t0)
    return out


def _stats(samples_ns: list[int]) -> tuple[float, float]:
    us = sorted(s / 1000 for s in samples_ns)
    return statistics.median(us), us[min(len(us) - 1, int(0.99 * len(us)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packets", type=int, default=20_000, help="packets per case (>= 20000)")
    args = parser.parse_args()
    n = max(20_000, args.packets)
    rng = random.Random(1)
    print(f"python {platform.python_version()} on {platform.machine()}, {n} packets per case")
    oh = statistics.median(_time_each(lambda _: None, range(n))) / 1000
    print(f"timer overhead {oh:.3f} us (subtracted)")
    print(f"{'case':<26}{'encode med':>11}{'p99':>8}{'decode med':>12}{'p99':>8}   (us)")
    for name, packets in (("COMMAND", _commands(n, rng)), ("TELEMETRY", _telemetry(n, rng))):
        for key in (None, KEY):
            e_med, e_p99, d_med, d_p99 = (v - oh for v in _bench_case(packets, key))
            label = f"{name} {'HMAC' if key else 'no HMAC'}"
            print(f"{label:<26}{e_med:>11.2f}{e_p99:>8.2f}{d_med:>12.2f}{d_p99:>8.2f}")


def _bench_case(packets: list[Packet], key: bytes | None) -> tuple[float, float, float, float]:
    """Median and p99 of encode, then of decode (with a replay window, as the link uses)."""

    def enc(packet: Packet) -> bytes:
        return encode(packet, key=key)

    window = ReplayWindow()

    def dec(data: bytes) -> Packet:
        return decode(data, key=key, replay=window)

    _time_each(enc, packets[:2000])  # warm-up
    enc_ns = _time_each(enc, packets)
    datagrams = [enc(p) for p in packets]
    _time_each(lambda d: decode(d, key=key), datagrams[:2000])
    dec_ns = _time_each(dec, datagrams)
    return (*_stats(enc_ns), *_stats(dec_ns))


if __name__ == "__main__":
    main()
