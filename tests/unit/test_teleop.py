"""The teleop dead-man (runtime/teleop.py) in the reference generator, on a clock the test
turns: commands drive the reference through its rate limits; silence, a stop or a new driver
bring it to zero; trips are counted and reported."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import pytest

from hd2ctl.messages import TeleopCommand, TeleopEvent, decode, encode
from hd2ctl.messages.teleop import STOP_REASONS
from hd2ctl.messages.wire import DecodeError
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceLimits, ReferenceSetting
from hd2ctl.runtime.teleop import DeadMan

T = 0.003
TIMEOUT = 0.25


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@dataclass
class Rig:
    gen: ReferenceGenerator
    clock: Clock
    events: list[TeleopEvent]

    def __iter__(self) -> Any:
        return iter((self.gen, self.clock, self.events))


@pytest.fixture
def rig() -> Rig:
    clock = Clock()
    gen = ReferenceGenerator(T, ReferenceLimits())
    gen.teleop = DeadMan(TIMEOUT, clock)
    events: list[TeleopEvent] = []
    gen.teleop.on_event = events.append
    gen.apply(ReferenceSetting(mode="teleop"))
    return Rig(gen, clock, events)


SEQ = itertools.count(1)  # one numbering for every command of a session: always newer


def ticks(gen: ReferenceGenerator, clock: Clock, seconds: float) -> list[tuple[float, float]]:
    out = []
    for _ in range(round(seconds / T)):
        r = gen.next()
        out.append((r.v_r, r.omega_r))
        clock.t += T
    return out


def drive(gen: ReferenceGenerator, clock: Clock, seconds: float, v: float, w: float = 0.0,
          session: str = "page#1", every: float = 0.05) -> list[tuple[float, float]]:  # fmt: skip
    """Commands every ``every`` s (a page at 20 Hz) for ``seconds``."""
    out: list[tuple[float, float]] = []
    for _ in range(round(seconds / every)):
        gen.teleop.offer(TeleopCommand(session, next(SEQ), v, w))
        out += ticks(gen, clock, every)
    return out


def test_commands_drive_the_reference_through_its_rate_limits(rig: Rig) -> None:
    gen, clock, events = rig
    out = drive(gen, clock, 1.0, 0.3, 0.5)
    # a_max 1 m/s^2: 0.3 m/s after 0.3 s (100 ticks); alpha_max 4: 0.5 rad/s after 0.125 s
    assert out[0] == pytest.approx((1.0 * T, 4.0 * T))
    assert out[99][0] == pytest.approx(0.3)
    assert out[-1] == pytest.approx((0.3, 0.5))
    assert events == [TeleopEvent(driver="page#1")]
    assert gen.teleop.trips == dict.fromkeys(("timeout", *STOP_REASONS), 0)


def test_silence_for_the_timeout_trips_the_dead_man_and_the_ramp_brings_it_to_zero(
    rig: Rig,
) -> None:
    gen, clock, events = rig
    drive(gen, clock, 1.0, 0.3)
    t_last = clock.t - 0.05  # the last command's arrival
    out = ticks(gen, clock, 1.0)  # nothing more comes
    zero = next(i for i, (v, _) in enumerate(out) if v == 0.0)
    t_zero = clock.t - 1.0 + zero * T
    # the trip at the first tick more than 0.25 s after the last command, then 0.3 s of ramp
    # (0.3 m/s at 1 m/s^2): zero 0.55 s after the last command, to a tick
    assert t_zero - t_last == pytest.approx(TIMEOUT + 0.3, abs=2 * T)
    assert gen.teleop.trips["timeout"] == 1
    (trip,) = [e for e in events if e.trip is not None]
    assert trip.trip == "timeout" and trip.v == 0.3 and trip.driver == "page#1"
    assert trip.silence_s is not None and TIMEOUT < trip.silence_s <= TIMEOUT + T


def test_commands_closer_than_the_timeout_never_trip_it(rig: Rig) -> None:
    gen, clock, _ = rig
    out = drive(gen, clock, 5.0, 0.3, every=0.24)
    assert min(v for v, _ in out[200:]) == pytest.approx(0.3)
    assert sum(gen.teleop.trips.values()) == 0


@pytest.mark.parametrize("reason", STOP_REASONS)
def test_a_stop_zeroes_the_command_at_once_and_counts_as_a_trip_when_it_was_moving(
    rig: Rig, reason: str
) -> None:
    gen, clock, events = rig
    drive(gen, clock, 0.5, 0.3)
    gen.teleop.offer(TeleopCommand("page#1", 0, stop=reason))
    out = ticks(gen, clock, 0.4)
    assert out[0][0] == pytest.approx(0.3 - T)  # ramping down from the first tick
    assert out[-1] == (0.0, 0.0)
    assert gen.teleop.trips[reason] == 1
    assert events[-1].trip == reason
    gen.teleop.offer(TeleopCommand("page#1", 0, stop=reason))  # at rest: not a trip
    ticks(gen, clock, 0.1)
    assert gen.teleop.trips[reason] == 1


def test_a_zero_command_going_quiet_is_no_trip(rig: Rig) -> None:
    gen, clock, events = rig
    drive(gen, clock, 0.5, 0.0)
    ticks(gen, clock, 1.0)
    assert gen.teleop.trips["timeout"] == 0 and not gen.teleop.live
    assert [e for e in events if e.trip is not None] == []


def test_an_old_sequence_number_is_dropped_and_a_new_driver_starts_its_own(rig: Rig) -> None:
    gen, _, events = rig
    dm = gen.teleop
    dm.offer(TeleopCommand("page#1", 5, 0.3))
    dm.offer(TeleopCommand("page#1", 4, 0.1))  # older: dropped
    dm.offer(TeleopCommand("page#1", 5, 0.1))  # the same: dropped
    assert dm.update() == (0.3, 0.0)
    assert dm.stale == 2
    dm.offer(TeleopCommand("page#2", 1, 0.2))  # a new driver numbers from wherever it likes
    assert dm.update() == (0.2, 0.0)
    assert dm.session == "page#2" and events[-1] == TeleopEvent(driver="page#2")
    # the old driver's stop (its socket closing late) does not stop the new one
    dm.offer(TeleopCommand("page#1", 0, stop="closed"))
    assert dm.update() == (0.2, 0.0)


def test_outside_teleop_mode_commands_do_not_move_the_reference(rig: Rig) -> None:
    gen, clock, _ = rig
    gen.apply(ReferenceSetting(mode="constant", v=0.0, omega=0.0))
    out = drive(gen, clock, 0.5, 0.3)
    assert max(v for v, _ in out) == 0.0


def test_teleop_commands_beyond_the_limits_are_held_to_them(rig: Rig) -> None:
    gen, clock, _ = rig
    out = drive(gen, clock, 2.0, 5.0, -9.0)  # the API refuses these; the loop clamps anyway
    assert out[-1] == pytest.approx((0.8, -2.0))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"v": math.nan}, "must be finite"),
        ({"omega": math.inf}, "must be finite"),
        ({"seq": -1}, "seq must be"),
        ({"stop": "bored"}, "stop reason must be one of"),
        ({"stop": "closed", "v": 0.1}, "carries v = omega = 0"),
    ],
)
def test_a_malformed_command_is_refused(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TeleopCommand(**{"session": "p", "seq": 1, **kwargs})


def test_a_command_goes_through_the_codec_unchanged() -> None:
    for c in (TeleopCommand("p#1", 7, 0.25, -0.5), TeleopCommand("p#1", 0, stop="hidden")):
        assert decode(encode(c), TeleopCommand) == c


@pytest.mark.parametrize(
    ("wire", "message"),
    [
        (b'{"session": "p", "seq": -1}', "seq must be"),
        (b'{"session": "p", "seq": 1, "stop": "bored"}', "stop reason must be one of"),
        (b'{"session": "p", "seq": 1, "v": null}', "Expected `float`"),
        (b'{"session": "p", "seq": 1, "speed": 1}', "unknown field"),
    ],
)
def test_a_malformed_command_on_the_wire_is_refused_by_the_decoder(
    wire: bytes, message: str
) -> None:
    with pytest.raises(DecodeError, match=message):
        decode(wire, TeleopCommand)


def test_the_dead_man_goes_on_while_the_robot_is_not_running(rig: Rig) -> None:
    gen, clock, _ = rig
    drive(gen, clock, 0.2, 0.3)
    seq = next(SEQ)
    gen.teleop.offer(TeleopCommand("page#1", seq, 0.3))
    gen.hold()  # IDLE: the reference is held, the commands are still taken
    assert gen.teleop.seq == seq
    clock.t += 1.0
    gen.hold()
    assert gen.teleop.trips["timeout"] == 1
