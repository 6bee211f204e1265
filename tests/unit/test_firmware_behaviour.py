"""The emulated firmware, clocked by hand: watchdog, PWM, e-stop, counters, odometry, HELLO."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest

from hd2ctl.link.protocol import (
    HEADER_SIZE,
    NO_SEQ,
    CommandFlags,
    DropReason,
    HelloAckPayload,
    Packet,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
    make_command,
    make_hello,
    make_telemetry,
)
from hd2ctl.robot.firmware import Firmware, FirmwareConfig, pwm_voltage
from hd2ctl.robot.plant import SensorModel

PERIOD_US = 3000
ENABLE = CommandFlags.ENABLE


def _fw(**kw: object) -> Firmware:
    cfg = FirmwareConfig(sensors=SensorModel(), **kw)  # type: ignore[arg-type]
    return Firmware(cfg, rng=0)


def _cmd(
    seq: int,
    u1: float = 6.0,
    u2: float = 6.0,
    flags: CommandFlags = ENABLE,
    ts: int = 0,
    key: bytes | None = None,
    session: int = 0,
) -> bytes:
    packet = make_command(seq, u1, u2, flags=flags, timestamp_us=ts, session=session)
    return encode(packet, key=key)


def _tick(fw: Firmware) -> TelemetryPayload:
    """Run the next boundary exactly on time; return the telemetry payload."""
    data = fw.sample(fw.next_sample_us)
    assert data is not None
    payload = decode(data).payload
    assert isinstance(payload, TelemetryPayload)
    return payload


def _packet(fw: Firmware) -> Packet:
    data = fw.sample(fw.next_sample_us)
    assert data is not None
    return decode(data)


def test_watchdog_is_tripped_at_boot_and_motors_get_no_voltage() -> None:
    fw = _fw()
    t = _tick(fw)
    assert t.status & StatusFlags.WATCHDOG_TRIPPED
    assert not t.status & StatusFlags.MOTORS_ENABLED
    assert (t.u1, t.u2) == (0.0, 0.0)
    assert t.applied_command_seq == NO_SEQ


def test_command_is_applied_from_the_next_boundary_and_reported_with_its_seq() -> None:
    fw = _fw()
    _tick(fw)  # boundary at 3 ms
    fw.receive(_cmd(7, 6.0, -3.0), fw.next_sample_us - 1000)
    t = _tick(fw)  # interval [3, 6] ms started before the command: still 0 V
    assert (t.u1, t.u2) == (0.0, 0.0)
    assert t.applied_command_seq == NO_SEQ
    t = _tick(fw)  # interval [6, 9] ms ran on command 7
    assert t.applied_command_seq == 7
    assert t.u1 == pytest.approx(6.0, abs=24 / 255)
    assert t.u2 == pytest.approx(-3.0, abs=24 / 255)
    assert t.status & StatusFlags.MOTORS_ENABLED
    assert not t.status & StatusFlags.WATCHDOG_TRIPPED


def test_watchdog_zeroes_the_motors_when_commands_stop() -> None:
    fw = _fw(watchdog_s=0.1)
    fw.receive(_cmd(1), 100)
    t = _tick(fw)
    t = _tick(fw)
    assert t.status & StatusFlags.MOTORS_ENABLED
    while fw.next_sample_us <= 100 + 100_000:  # boundaries within the watchdog time
        t = _tick(fw)
        assert not t.status & StatusFlags.WATCHDOG_TRIPPED
    _tick(fw)  # the first boundary past the watchdog time starts a stopped interval
    t = _tick(fw)
    assert t.status & StatusFlags.WATCHDOG_TRIPPED
    assert (t.u1, t.u2) == (0.0, 0.0)
    assert t.applied_command_seq == NO_SEQ
    assert fw.status().motors_stopped


def test_status_reports_the_last_command_time_and_the_boundary_where_the_watchdog_tripped() -> None:
    fw = _fw(watchdog_s=0.1)
    assert fw.status().last_command_t_s is None and fw.status().tripped_at_t_s is None
    fw.receive(_cmd(1), 4200)
    while not fw.status().watchdog_tripped or fw.status().tripped_at_t_s is None:
        _tick(fw)
    st = fw.status()
    assert st.last_command_t_s == pytest.approx(0.0042)
    assert st.tripped_at_t_s is not None and st.tripped_at_t_s * 1e6 % PERIOD_US == 0
    silence = st.tripped_at_t_s - st.last_command_t_s
    assert 0.1 < silence <= 0.1 + PERIOD_US * 1e-6  # the first boundary past the watchdog time
    _tick(fw)
    assert fw.status().tripped_at_t_s == st.tripped_at_t_s  # stays at the trip, not each tick


def test_the_watchdog_trips_after_its_time_not_at_it() -> None:
    """Silence of exactly the watchdog time is not yet too long (the firmware compares
    ``now - last > watchdog``): a command taken at a boundary, with a watchdog of a whole
    number of periods, keeps the motors driven over the interval that starts that time later
    and stops them from the next boundary on (fw.status() is the interval just started)."""
    fw = _fw(watchdog_s=0.099)  # 33 periods of 3 ms
    _tick(fw)
    t_cmd = fw.next_sample_us
    fw.receive(_cmd(1), t_cmd)  # taken at the boundary itself
    while fw.next_sample_us <= t_cmd + 99_000:  # up to the boundary at silence == watchdog
        _tick(fw)
        assert not fw.status().watchdog_tripped, fw.next_sample_us - t_cmd
    assert fw.status().u_applied[0] > 0.0
    _tick(fw)  # silence == watchdog + T
    st = fw.status()
    assert st.watchdog_tripped and tuple(st.u_applied) == (0.0, 0.0)
    assert st.tripped_at_t_s == pytest.approx((t_cmd + 102_000) * 1e-6)


def test_tripped_watchdog_is_not_cleared_by_a_stale_command_only_by_a_fresh_one() -> None:
    fw = _fw(watchdog_s=0.01)
    fw.receive(_cmd(5), 0)
    for _ in range(6):
        _tick(fw)
    assert fw.status().watchdog_tripped
    fw.receive(_cmd(4), fw.next_sample_us - 10)  # older than 5: fills no motor
    _tick(fw)
    assert fw.status().watchdog_tripped
    fw.receive(_cmd(6), fw.next_sample_us - 10)
    _tick(fw)
    t = _tick(fw)
    assert not fw.status().watchdog_tripped
    assert t.applied_command_seq == 6


def test_pwm_quantises_to_8_bit_duty_of_the_battery_and_saturates() -> None:
    assert pwm_voltage(6.0, 24.0, 8) == (round(6.0 / 24 * 255) * 24 / 255, False)
    assert pwm_voltage(-30.0, 24.0, 8) == (-24.0, True)
    assert pwm_voltage(0.04, 24.0, 8) == (0.0, False)  # below half a duty step
    assert pwm_voltage(math.nan, 24.0, 8) == (0.0, False)
    fw = _fw()
    fw.receive(_cmd(1, 50.0, 1.0), 0)
    _tick(fw)
    t = _tick(fw)
    assert t.status & StatusFlags.SATURATED
    assert t.u1 == pytest.approx(24.0)
    assert t.u2 == pytest.approx(round(1.0 / 24 * 255) * 24 / 255, rel=1e-6)


def _with_nan_u1(datagram: bytes) -> bytes:
    """A COMMAND whose u1 is NaN with a correct CRC (what a corrupt sender could emit)."""
    body = bytearray(datagram[:-4])
    struct.pack_into("<f", body, HEADER_SIZE, math.nan)
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


def test_nan_command_is_dropped_and_never_reaches_a_motor() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 3.0, 3.0), 0)
    _tick(fw)
    rx = fw.receive(_with_nan_u1(_cmd(2, 1.0, 1.0)), 10)
    assert not rx.accepted
    assert rx.reason is DropReason.NON_FINITE
    t = _tick(fw)
    assert t.applied_command_seq == 1
    assert math.isfinite(t.u1) and t.u1 == pytest.approx(3.0, abs=0.1)
    assert fw.status().rejected["non_finite"] == 1
    assert t.commands_rejected == 1


def test_garbage_is_counted_per_reason_and_never_raises() -> None:
    fw = _fw()
    good = _cmd(1)
    for data, reason in [
        (b"", DropReason.TRUNCATED),
        (b"XX" + good[2:], DropReason.BAD_MAGIC),
        (good[:-1] + bytes([good[-1] ^ 1]), DropReason.BAD_CRC),
        (good[:30], DropReason.TRUNCATED),
    ]:
        assert fw.receive(data, 0).reason is reason
    telemetry = make_telemetry(
        1,
        sample_index=0,
        sample_period_us=3000,
        sample_time_us=0,
        state=[0.0] * 7,
        u_applied=[0.0, 0.0],
        battery_v=24.0,
    )
    assert fw.receive(encode(telemetry), 0).reason is DropReason.BAD_TYPE
    assert fw.status().commands_rejected == 5


def test_estop_cuts_the_motors_mid_interval_and_latches() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 12.0, 12.0), 0)
    _tick(fw)
    start = fw.next_sample_us - PERIOD_US
    fw.receive(_cmd(2, 12.0, 12.0, CommandFlags.ESTOP), start + PERIOD_US // 3)
    t = _tick(fw)
    assert t.applied_command_seq == NO_SEQ  # no single command drove the interval
    assert t.u1 == pytest.approx(12.0 * 255 // 255 / 3, rel=0.02)  # on for a third of it
    assert t.status & StatusFlags.ESTOP_LATCHED
    fw.receive(_cmd(3, 12.0, 12.0), fw.next_sample_us - 10)  # ENABLE does not resume
    _tick(fw)
    t = _tick(fw)
    assert (t.u1, t.u2) == (0.0, 0.0)
    assert t.status & StatusFlags.ESTOP_LATCHED
    assert fw.status().motors_stopped


def test_estop_is_released_only_by_clear_without_enable_then_enable_resumes() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 6.0, 6.0, CommandFlags.ESTOP), 0)
    _tick(fw)
    fw.receive(_cmd(2, 6.0, 6.0, CommandFlags.CLEAR_ESTOP | ENABLE), fw.next_sample_us - 10)
    _tick(fw)
    assert fw.status().estop_latched  # CLEAR with ENABLE is refused
    fw.receive(_cmd(3, 0.0, 0.0, CommandFlags.CLEAR_ESTOP), fw.next_sample_us - 10)
    _tick(fw)
    assert not fw.status().estop_latched
    assert not fw.status().motors_enabled
    fw.receive(_cmd(4, 6.0, 6.0), fw.next_sample_us - 10)
    _tick(fw)
    t = _tick(fw)
    assert t.applied_command_seq == 4
    assert t.u1 > 5.0


def test_an_old_or_repeated_estop_still_stops() -> None:
    fw = _fw()
    fw.receive(_cmd(10, 6.0, 6.0), 0)
    _tick(fw)
    fw.receive(_cmd(9, 0.0, 0.0, CommandFlags.ESTOP), 10)  # reordered, older seq
    assert fw.status().estop_latched


def test_missed_commands_count_sequence_gaps_and_late_ones_fill_them() -> None:
    fw = _fw()
    for seq in [0, 1, 2, 5, 6]:
        fw.receive(_cmd(seq), 0)
    s = fw.status()
    assert (s.commands_received, s.commands_missed) == (5, 2)
    fw.receive(_cmd(3), 0)  # late: fills one gap
    fw.receive(_cmd(3), 0)  # repeat: ignored
    s = fw.status()
    assert (s.commands_received, s.commands_missed, s.commands_late, s.commands_repeated) == (
        6,
        1,
        1,
        1,
    )
    t = _tick(fw)
    assert (t.commands_received, t.commands_missed) == (6, 1)
    t = _tick(fw)
    assert t.applied_command_seq == 6  # the late command 3 was never applied


def test_signed_firmware_drops_unsigned_and_replayed_commands() -> None:
    key = b"k" * 16
    fw = Firmware(FirmwareConfig(sensors=SensorModel()), key=key, rng=0)
    sid = fw.session
    assert fw.receive(_cmd(1, session=sid), 0).reason is DropReason.UNSIGNED
    assert fw.receive(_cmd(1, key=b"x" * 16, session=sid), 0).reason is DropReason.BAD_SIGNATURE
    assert fw.receive(_cmd(1, key=key, session=sid), 0).accepted
    assert fw.receive(_cmd(1, key=key, session=sid), 0).reason is DropReason.REPLAYED
    data = fw.sample(fw.next_sample_us)
    assert data is not None
    assert decode(data, key=key).header.signed  # its telemetry is signed too


def test_hello_is_answered_with_its_nonce_and_clamped_settings() -> None:
    fw = _fw()
    fw.receive(_cmd(41), 0)
    hello = make_hello(
        42, nonce=0xABCD, sample_period_us=1000, watchdog_timeout_us=1, timestamp_us=5
    )
    rx = fw.receive(encode(hello), 500)
    assert rx.accepted and rx.reply is not None
    ack = decode(rx.reply)
    assert isinstance(ack.payload, HelloAckPayload)
    assert ack.payload.nonce == 0xABCD
    assert ack.payload.watchdog_timeout_us == 10_000  # clamped up to the minimum
    assert ack.payload.sample_period_us == 1000
    assert ack.payload.last_command_seq == 41
    assert ack.payload.u_max == pytest.approx(24.0)
    assert ack.header.session == fw.session
    first = _tick(fw)
    assert first.sample_period_us == PERIOD_US  # the interval in progress keeps its period
    assert _tick(fw).sample_period_us == 1000


def test_telemetry_echoes_the_last_command_and_the_hold_time() -> None:
    fw = _fw()
    fw.receive(_cmd(3, ts=123_456), 1000)
    packet = _packet(fw)  # sent at 3000 µs
    h = packet.header
    assert (h.echo_seq, h.echo_timestamp_us, h.echo_hold_us) == (3, 123_456, 2000)
    assert h.timestamp_us == 3000
    assert h.session == fw.session


def test_odometry_integrates_measured_speeds_not_the_true_pose() -> None:
    fw = Firmware(FirmwareConfig(), rng=1)  # HD2 noise and quantisation
    ideal = _fw()
    for f in (fw, ideal):
        f.receive(_cmd(1, 12.0, 8.0), 0)
    for k in range(1000):  # 3 s on an arc (right track faster)
        for f in (fw, ideal):
            f.receive(_cmd(k + 2, 12.0, 8.0), f.next_sample_us - 100)
            t = _tick(f)
            assert np.allclose((t.x, t.y, t.theta), f.odometry, atol=1e-5)  # float32
    true = fw.true_state[:3]
    odo = np.array(fw.odometry)
    assert np.abs(odo - true).max() < 0.01  # close after 3 s and ~1 m ...
    assert np.abs(odo - true).max() > 1e-4  # ... but the drift of noisy encoders shows
    assert np.allclose(ideal.odometry, ideal.true_state[:3], atol=1e-5)  # the method is exact


def test_measurements_carry_encoder_quantisation_and_current_noise() -> None:
    fw = Firmware(FirmwareConfig(), rng=2)
    fw.receive(_cmd(1, 6.0, 6.0), 0)
    speeds, currents, true_i = [], [], []
    for k in range(400):
        fw.receive(_cmd(k + 2, 6.0, 6.0), fw.next_sample_us - 100)
        t = _tick(fw)
        if k > 300:  # steady state
            speeds.append(t.v1)
            currents.append(t.i1)
            true_i.append(fw.true_state[5])
    q = np.array(speeds) / 0.01
    assert np.allclose(q, np.round(q), atol=1e-3)  # float32 of a multiple of 0.01 rad/s
    err = np.array(currents) - np.array(true_i)
    assert 0.03 < err.std() < 0.08  # sigma 0.05 A plus a 0.02 A quantum


def test_reset_odometry_zeroes_the_pose_and_flags_it() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 12.0, 12.0), 0)
    for k in range(100):
        fw.receive(_cmd(k + 2, 12.0, 12.0), fw.next_sample_us - 100)
        _tick(fw)
    assert fw.odometry[0] > 0.01
    fw.receive(_cmd(200, 12.0, 12.0, ENABLE | CommandFlags.RESET_ODOMETRY), fw.next_sample_us - 1)
    t = _tick(fw)
    assert t.status & StatusFlags.ODOMETRY_RESET
    assert (t.x, t.y, t.theta) == (0.0, 0.0, 0.0)


def test_skipped_boundary_advances_the_plant_without_telemetry() -> None:
    fw = _fw()
    fw.receive(_cmd(1), 0)
    _tick(fw)
    assert fw.sample(fw.next_sample_us, emit=False) is None
    t = _tick(fw)
    assert t.sample_index == 2
    assert fw.status().telemetry_sent == 2
    assert fw.plant.t == pytest.approx(0.009)


def test_config_rejects_out_of_range_settings() -> None:
    with pytest.raises(ValueError, match="period_s"):
        FirmwareConfig(period_s=0.0)
    with pytest.raises(ValueError, match="watchdog_s"):
        FirmwareConfig(watchdog_s=-1.0)
    with pytest.raises(ValueError, match="pwm_bits"):
        FirmwareConfig(pwm_bits=0)


def test_only_the_peer_is_heard_but_anyone_may_say_hello() -> None:
    fw = _fw()
    rx = fw.receive(_cmd(1), 0, from_peer=False)
    assert rx.reason is DropReason.WRONG_SOURCE
    assert fw.receive(b"\x00", 0, from_peer=False).reason is DropReason.WRONG_SOURCE
    hello = fw.receive(encode(make_hello(0, nonce=1, timestamp_us=0)), 0, from_peer=False)
    assert hello.accepted and hello.reply is not None
    assert fw.status().rejected["wrong_source"] == 2
    assert fw.status().commands_received == 0


def test_hello_seq_does_not_count_as_a_missed_command() -> None:
    fw = _fw()
    fw.receive(encode(make_hello(0, nonce=1, timestamp_us=0)), 0)
    for seq in range(1, 10):
        fw.receive(_cmd(seq), 0)
    fw.receive(encode(make_hello(10, nonce=2, timestamp_us=0)), 0)
    fw.receive(_cmd(11), 0)
    s = fw.status()
    assert (s.commands_received, s.commands_missed) == (10, 0)


def test_replayed_estop_still_stops_a_signed_robot() -> None:
    key = b"k" * 16
    fw = Firmware(FirmwareConfig(sensors=SensorModel()), key=key, rng=0)
    stop = _cmd(1, 0.0, 0.0, CommandFlags.ESTOP, key=key, session=fw.session)
    assert fw.receive(stop, 0).accepted
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.CLEAR_ESTOP, key=key, session=fw.session), 10)
    assert not fw.status().estop_latched
    assert fw.receive(stop, 20).reason is DropReason.REPLAYED
    assert fw.status().estop_latched


def test_signed_command_of_another_session_is_dropped_but_its_estop_obeyed() -> None:
    key = b"k" * 16
    fw = Firmware(FirmwareConfig(sensors=SensorModel()), key=key, rng=0)

    def keyed(seq: int, session: int, flags: CommandFlags = ENABLE) -> bytes:
        packet = make_command(seq, 6.0, 6.0, flags=flags, timestamp_us=0, session=session)
        return encode(packet, key=key)

    assert fw.receive(keyed(1, fw.session ^ 1), 0).reason is DropReason.REPLAYED
    assert fw.status().commands_received == 0
    assert fw.receive(keyed(2, fw.session), 0).accepted
    fw.receive(keyed(3, fw.session ^ 1, CommandFlags.ESTOP), 10)
    assert fw.status().estop_latched
