"""The emulated firmware's exact answers: what each reception returns, what the status and the
telemetry carry at boot and while driving, the e-stop's interval average to the bit, the
configuration's bounds at their edges (the mutation campaign, docs/testing.md §5, found these
unpinned by test_firmware_behaviour.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.link.protocol import (
    NO_SEQ,
    Capabilities,
    CommandFlags,
    CommandPayload,
    DropReason,
    HeaderFlags,
    HelloAckPayload,
    Packet,
    PacketType,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
    make_command,
    make_hello,
    make_telemetry,
)
from hd2ctl.robot.firmware import Firmware, FirmwareConfig, Reception, pwm_voltage
from hd2ctl.robot.plant import PlantParams, SensorModel, TrackedRobotPlant

ENABLE = CommandFlags.ENABLE
U32 = 0xFFFFFFFF
KEY = b"k" * 32


def _fw(key: bytes | None = None, **kw: object) -> Firmware:
    cfg = FirmwareConfig(sensors=SensorModel(), **kw)  # type: ignore[arg-type]
    return Firmware(cfg, rng=0, key=key)


def _cmd(seq: int, u1: float = 6.0, u2: float = 3.0, flags: CommandFlags = ENABLE) -> bytes:
    return encode(make_command(seq, u1, u2, flags=flags, timestamp_us=seq * 11))


def _close(fw: Firmware, late_us: int = 0) -> TelemetryPayload:
    """End the interval at the next boundary (unencoded: float64 voltages) and begin the next."""
    now = fw.next_sample_us + late_us
    packet = fw.end_interval(now)  # emit defaults to True
    assert packet is not None
    fw.begin_interval(now)
    assert isinstance(packet.payload, TelemetryPayload)
    return packet.payload


def _q(u: float, battery: float = 24.0) -> float:
    return pwm_voltage(u, battery, 8)[0]


# --------------------------------------------------------------- pwm_voltage


def test_ideal_drivers_clip_at_the_battery_on_both_sides_and_flag_only_beyond_it() -> None:
    assert pwm_voltage(30.0, 24.0, None) == (24.0, True)
    assert pwm_voltage(-30.0, 24.0, None) == (-24.0, True)
    assert pwm_voltage(-5.5, 24.0, None) == (-5.5, False)
    assert pwm_voltage(24.0, 24.0, None) == (24.0, False)  # at the battery: not clipped
    assert pwm_voltage(-24.0, 24.0, None) == (-24.0, False)


def test_a_pwm_request_of_exactly_the_battery_is_full_duty_not_clipped() -> None:
    assert pwm_voltage(24.0, 24.0, 8) == (24.0, False)
    assert pwm_voltage(-24.0, 24.0, 8) == (-24.0, False)


def test_a_request_below_half_a_duty_step_is_positive_zero_volts_whatever_its_sign() -> None:
    u, clipped = pwm_voltage(-0.01, 24.0, 8)
    assert u == 0.0 and math.copysign(1.0, u) == 1.0 and not clipped  # not -0.0


# ------------------------------------------------------------ FirmwareConfig


@pytest.mark.parametrize(
    "field, ok, bad",
    [
        ("period_s", [0.0005, 0.1], [0.000499, 0.1001, 0.2, math.nan, math.inf]),
        ("watchdog_s", [0.01, 10.0], [0.0099, 10.001, 20.0, math.nan]),
        ("pwm_bits", [1, 16, None], [0, 17, True]),
        ("battery_v", [0.5, 1e-3, None], [0.0, -1.0, math.nan, math.inf]),
        ("fine_step_s", [0.003, 1e-6], [0.0, -1e-4, 0.0031, math.nan]),
    ],
)
def test_the_config_accepts_its_bounds_and_refuses_beyond_them(
    field: str, ok: list[object], bad: list[object]
) -> None:
    for value in ok:
        assert getattr(FirmwareConfig(**{field: value}), field) == value  # type: ignore[arg-type]
    for value in bad:
        with pytest.raises(ValueError, match=field):
            FirmwareConfig(**{field: value})  # type: ignore[arg-type]


# --------------------------------------------------------------- construction


def test_the_firmware_builds_its_plant_from_the_params_and_the_fine_step() -> None:
    params = PlantParams(u_max=12.0)
    fw = Firmware(FirmwareConfig(fine_step_s=5e-4, sensors=SensorModel()), params=params, rng=0)
    assert fw.plant.params is params
    assert fw.plant._h == 5e-4  # the step the plant was built with
    plant = TrackedRobotPlant(fine_step=1e-4)
    assert Firmware(FirmwareConfig(), plant=plant, rng=0).plant is plant
    assert Firmware(rng=0).config == FirmwareConfig()


def test_the_battery_is_the_configured_one_else_the_plants_u_max() -> None:
    fw = Firmware(FirmwareConfig(battery_v=10.0, sensors=SensorModel()), rng=0)
    assert _close(fw).battery_v == 10.0
    fw = Firmware(FirmwareConfig(sensors=SensorModel()), params=PlantParams(u_max=12.0), rng=0)
    assert _close(fw).battery_v == 12.0


def test_the_session_is_drawn_from_the_generator_given_or_taken_as_given() -> None:
    gen = np.random.default_rng(5)
    expected = int(np.random.default_rng(5).integers(1, U32))
    assert Firmware(rng=gen).session == expected  # the very generator, not a copy of it
    assert Firmware(rng=7).session == int(np.random.default_rng(7).integers(1, U32))
    assert Firmware(rng=7, session=42).session == 42
    sessions = {Firmware(rng=seed).session for seed in range(200)}
    assert all(1 <= s < U32 for s in sessions) and len(sessions) == 200


def test_a_seeded_firmware_measures_the_same_noise_every_time() -> None:
    def first_state(rng: int | None) -> tuple[float, ...]:
        fw = Firmware(FirmwareConfig(), rng=rng)
        fw.receive(_cmd(1), 0)
        _close(fw)
        return _close(fw).state

    assert first_state(3) == first_state(3)
    assert first_state(None) != first_state(None)


def test_times_are_kept_in_whole_microseconds() -> None:
    fw = _fw(period_s=0.0015, watchdog_s=2.0)
    assert (fw.period_us, fw.watchdog_us, fw.next_sample_us) == (1500, 2_000_000, 1500)
    assert _fw(watchdog_s=9.5).watchdog_us == 9_500_000
    assert Firmware(FirmwareConfig(), rng=0, first_boundary_us=0).next_sample_us == 0


# ------------------------------------------------------------------ at boot


def test_a_fresh_firmware_reports_tripped_stopped_and_nothing_received() -> None:
    fw = _fw()
    st = fw.status()
    assert st.watchdog_tripped is True and st.tripped_at_t_s is None
    assert st.motors_enabled is False and st.estop_latched is False
    assert st.u_applied == (0.0, 0.0) and st.applied_command_seq is None
    assert st.as_dict() == {
        "t_s": 0.0,
        "sample_index": 0,
        "period_s": 0.003,
        "watchdog_s": 0.1,
        "motors_enabled": False,
        "motors_stopped": True,
        "watchdog_tripped": True,
        "last_command_t_s": None,
        "tripped_at_t_s": None,
        "estop_latched": False,
        "u_applied": [0.0, 0.0],
        "applied_command_seq": None,
        "true_state": [0.0] * 7,
        "odometry": [0.0, 0.0, 0.0],
        "commands_received": 0,
        "commands_missed": 0,
        "commands_late": 0,
        "commands_repeated": 0,
        "commands_rejected": 0,
        "rejected": {str(r): 0 for r in DropReason},
        "telemetry_sent": 0,
        "session": fw.session,
    }


def test_the_watchdog_tripped_at_boot_is_not_a_trip_at_a_boundary() -> None:
    fw = _fw()
    for _ in range(3):
        t = _close(fw)
        assert t.status == StatusFlags.WATCHDOG_TRIPPED  # exactly: no reset, no estop flag
    assert fw.status().tripped_at_t_s is None


def test_the_first_telemetry_has_seq_0_no_echo_and_a_plant_at_rest() -> None:
    fw = _fw()
    t = decode(fw.sample(fw.next_sample_us) or b"")
    assert t.header.seq == 0
    assert (t.header.echo_seq, t.header.echo_timestamp_us, t.header.echo_hold_us) == (NO_SEQ, 0, 0)
    assert isinstance(t.payload, TelemetryPayload)
    assert t.payload.state == (0.0,) * 7 and t.payload.u_applied == (0.0, 0.0)
    assert fw.true_state.tolist() == [0.0] * 7


def test_a_boundary_at_boot_reports_zero_volts_over_an_empty_interval() -> None:
    fw = Firmware(FirmwareConfig(sensors=SensorModel()), rng=0, first_boundary_us=0)
    t = _close(fw)
    assert (t.sample_period_us, t.u_applied, t.sample_time_us) == (0, (0.0, 0.0), 0)


# ------------------------------------------------------------ status, driving


def test_the_status_while_driving_is_the_interval_just_begun() -> None:
    fw = _fw(watchdog_s=0.5)
    fw.receive(_cmd(5, 6.0, 3.0), 100)
    _close(fw)
    st = fw.status()
    assert st.motors_enabled is True and st.watchdog_tripped is False
    assert st.applied_command_seq == 5 and st.u_applied == (_q(6.0), _q(3.0))
    assert st.t_s == 3000 * 1e-6 and st.sample_index == 1
    assert (st.period_s, st.watchdog_s) == (0.003, 0.5)
    assert st.last_command_t_s == 100 * 1e-6 and st.session == fw.session
    assert st.true_state == tuple(float(v) for v in fw.true_state)
    _close(fw)
    st = fw.status()
    assert st.odometry == fw.odometry and st.odometry != (0.0, 0.0, 0.0)
    assert st.as_dict()["odometry"] == list(fw.odometry)
    assert st.as_dict()["true_state"] == list(st.true_state)
    assert st.as_dict()["u_applied"] == [_q(6.0), _q(3.0)]
    assert st.as_dict()["applied_command_seq"] == 5 and st.as_dict()["t_s"] == st.t_s


def test_each_motor_gets_its_own_quantised_voltage_and_saturation_keeps_enabled() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 6.1, -3.3), 0)
    _close(fw)
    t = _close(fw)
    assert t.u_applied == (_q(6.1), _q(-3.3))
    assert _q(6.1) != 6.1 and _q(-3.3) != -3.3  # quantised, not ideal
    assert t.status == StatusFlags.MOTORS_ENABLED
    fw.receive(_cmd(2, 30.0, 1.0), fw.next_sample_us - 10)
    _close(fw)
    t = _close(fw)
    assert t.status == StatusFlags.MOTORS_ENABLED | StatusFlags.SATURATED


def test_the_plant_runs_the_applied_voltages_for_exactly_each_interval() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 6.0, 3.0), 0)
    ref = TrackedRobotPlant(fine_step=1e-4)
    ref.step((0.0, 0.0), 0.003)  # boot to the first boundary: no command applied yet
    for _ in range(4):
        _close(fw)  # the plant run to the boundary; the command drives the next interval
        assert fw.true_state.tolist() == ref.x.tolist()
        ref.step((_q(6.0), _q(3.0)), 0.003)
    assert fw.true_state[3] > 0.0


def test_a_constant_interval_reports_its_voltages_not_an_average_of_them() -> None:
    # u * span / span is not u for every u: the interval that ran one voltage reports it
    u = next(
        v for v in (_q(x / 10) for x in range(1, 240)) if v * 3000 / 3000 != v
    )  # a quantised voltage that the round trip through the integral changes
    fw = _fw()
    fw.receive(_cmd(1, u, u), 0)
    _close(fw)
    assert _close(fw).u_applied == (u, u)


# ------------------------------------------------------------------- e-stop


@pytest.mark.parametrize("u1, u2, bits", [(6.0, 3.0, 8), (1.0, 0.0, None), (0.0, 1.0, None)])
def test_an_estop_mid_interval_reports_the_exact_time_average_per_motor(
    u1: float, u2: float, bits: int | None
) -> None:
    fw = _fw(pwm_bits=bits)
    fw.receive(_cmd(1, u1, u2), 0)
    _close(fw)
    start = fw.next_sample_us - 3000
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.ESTOP), start + 1000)
    st = fw.status()
    assert st.motors_enabled is False and st.u_applied == (0.0, 0.0) and st.estop_latched
    t = _close(fw)
    a1, a2 = (pwm_voltage(u, 24.0, bits)[0] for u in (u1, u2))
    assert t.u_applied == (a1 * 1000 / 3000, a2 * 1000 / 3000)
    assert t.applied_command_seq == NO_SEQ
    assert t.status == StatusFlags.MOTORS_ENABLED | StatusFlags.ESTOP_LATCHED


def test_an_estop_while_enabled_at_zero_volts_still_ends_the_commands_interval() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 0.0, 0.0), 0)
    _close(fw)
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.ESTOP), fw.next_sample_us - 1000)
    assert _close(fw).applied_command_seq == NO_SEQ


def test_an_estop_while_disabled_leaves_the_interval_to_the_command_that_ran_it() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 6.0, 6.0, CommandFlags(0)), 0)  # ENABLE clear: 0 V, still applied
    _close(fw)
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.ESTOP), fw.next_sample_us - 1000)
    assert fw.status().t_s == 3000 * 1e-6  # the plant was not advanced: nothing changed
    assert _close(fw).applied_command_seq == 1


def test_an_estop_one_microsecond_before_the_boundary_still_runs_the_plant_to_it() -> None:
    fw = _fw()
    fw.receive(_cmd(1), 0)
    _close(fw)
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.ESTOP), fw.next_sample_us - 1)
    boundary = fw.next_sample_us
    _close(fw)
    assert fw.status().t_s == boundary * 1e-6


def test_a_latched_estop_with_a_tripped_watchdog_reports_both() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 0.0, 0.0, CommandFlags.ESTOP), 0)  # in the boot interval
    assert _close(fw).status == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ESTOP_LATCHED
    assert _close(fw).status == StatusFlags.ESTOP_LATCHED  # fed, but latched


def test_only_a_command_carrying_clear_estop_releases_the_latch() -> None:
    fw = _fw()
    fw.receive(_cmd(1, 0.0, 0.0, CommandFlags.ESTOP), 0)
    fw.receive(_cmd(2, 0.0, 0.0, CommandFlags.RESET_ODOMETRY), 10)  # fresh, no CLEAR_ESTOP
    assert fw.status().estop_latched is True
    fw.receive(_cmd(3, 0.0, 0.0, CommandFlags.CLEAR_ESTOP), 20)
    assert fw.status().estop_latched is False


# ----------------------------------------------------------------- odometry


def test_reset_odometry_flags_one_boundary_and_keeps_the_drive_flags() -> None:
    fw = _fw()
    fw.receive(_cmd(1), 0)
    for _ in range(3):
        _close(fw)
    fw.receive(_cmd(2, 6.0, 3.0, ENABLE | CommandFlags.RESET_ODOMETRY), fw.next_sample_us - 10)
    t = _close(fw)
    assert t.status == StatusFlags.MOTORS_ENABLED | StatusFlags.ODOMETRY_RESET
    assert t.state[:3] == (0.0, 0.0, 0.0)
    t = _close(fw)
    assert t.status == StatusFlags.MOTORS_ENABLED and t.state[0] != 0.0


# ------------------------------------------------------------------ receiving


def test_an_accepted_command_is_received_as_a_command() -> None:
    fw = _fw()
    assert fw.receive(_cmd(1), 0) == Reception(True, None, PacketType.COMMAND)


def test_a_decoded_command_handed_over_is_from_the_peer_unless_told_otherwise() -> None:
    fw = _fw()
    packet = make_command(1, 1.0, 1.0, timestamp_us=0)
    assert fw.receive_packet(packet, 0) == Reception(True, None, PacketType.COMMAND)
    other = make_command(2, 1.0, 1.0, timestamp_us=0)
    for n in (1, 2):
        assert fw.receive_packet(other, 0, from_peer=False) == Reception(
            False, DropReason.WRONG_SOURCE
        )
        assert fw.status().rejected["wrong_source"] == n


def test_a_non_finite_command_handed_over_is_dropped_and_counted_once_each() -> None:
    fw = _fw()
    good = make_command(1, 1.0, 1.0, timestamp_us=0)
    for n, (u1, u2) in enumerate([(math.nan, 1.0), (1.0, math.inf)], start=1):
        bad = Packet(good.header, CommandPayload(u1, u2, ENABLE))
        rx = fw.receive_packet(bad, 0)
        assert rx == Reception(False, DropReason.NON_FINITE, PacketType.COMMAND)
        assert fw.status().rejected["non_finite"] == n


def test_repeats_and_old_commands_are_dropped_as_replayed_and_counted() -> None:
    fw = _fw()
    fw.receive(_cmd(5), 0)
    for n in (1, 2, 3):
        rx = fw.receive(_cmd(5), 10)
        assert rx == Reception(False, DropReason.REPLAYED, PacketType.COMMAND)
        st = fw.status()
        assert (st.commands_repeated, st.rejected["replayed"], st.commands_rejected) == (n, n, n)


def test_a_signed_command_of_another_session_is_replayed_counted_each_time() -> None:
    fw = _fw(key=KEY)
    for n in (1, 2):
        other = make_command(n, 1.0, 1.0, timestamp_us=0, session=(fw.session + 1) & U32)
        rx = fw.receive(encode(other, key=KEY), 0)
        assert rx == Reception(False, DropReason.REPLAYED, PacketType.COMMAND)
        assert fw.status().rejected["replayed"] == n


def test_late_commands_are_counted_each_and_never_make_missed_negative() -> None:
    fw = _fw()
    fw.receive(_cmd(10), 0)
    fw.receive(_cmd(9), 10)  # late, before any gap was counted
    assert (fw.status().commands_late, fw.status().commands_missed) == (1, 0)
    fw.receive(_cmd(13), 20)  # 11 and 12 missed
    fw.receive(_cmd(11), 30)
    fw.receive(_cmd(12), 40)
    assert (fw.status().commands_late, fw.status().commands_missed) == (3, 0)


def test_from_a_stranger_a_four_byte_datagram_typed_hello_is_decoded_not_refused() -> None:
    fw = _fw()
    hello_type = _cmd(1)[:3] + bytes([PacketType.HELLO])  # magic, version, type: no more
    rx = fw.receive(hello_type, 0, from_peer=False)
    assert rx == Reception(False, DropReason.TRUNCATED)
    rx = fw.receive(_cmd(1)[:3], 0, from_peer=False)  # too short to have a type byte
    assert rx == Reception(False, DropReason.WRONG_SOURCE)
    rx = fw.receive(_cmd(1), 0, from_peer=False)
    assert rx == Reception(False, DropReason.WRONG_SOURCE)
    assert fw.receive(b"", 0) == Reception(False, DropReason.TRUNCATED)
    assert fw.status().rejected["wrong_source"] == 2


def test_telemetry_sent_to_the_robot_is_a_bad_type_counted_each_time() -> None:
    fw = _fw()
    telemetry = make_telemetry(
        1, sample_index=0, sample_period_us=3000, sample_time_us=0,
        state=[0.0] * 7, u_applied=[0.0, 0.0], battery_v=24.0,
    )  # fmt: skip
    for n in (1, 2):
        rx = fw.receive(encode(telemetry), 0)
        assert rx == Reception(False, DropReason.BAD_TYPE, PacketType.TELEMETRY)
        assert fw.status().rejected["bad_type"] == n


def test_datagrams_dropped_before_the_firmware_are_counted_in_the_telemetry() -> None:
    fw = _fw()
    fw.reject(DropReason.OVERSIZED)
    fw.reject(DropReason.OVERSIZED)
    fw.reject(DropReason.BAD_CRC)
    st = fw.status()
    assert st.rejected["oversized"] == 2 and st.rejected["bad_crc"] == 1
    assert st.commands_rejected == 3 and _close(fw).commands_rejected == 3


def test_the_hold_time_is_zero_for_a_command_taken_at_the_boundary() -> None:
    fw = _fw()
    fw.receive(_cmd(3), fw.next_sample_us)
    t = decode(fw.sample(fw.next_sample_us) or b"")
    assert (t.header.echo_seq, t.header.echo_timestamp_us, t.header.echo_hold_us) == (3, 33, 0)


# ------------------------------------------------------------------- HELLO


def _hello(fw: Firmware, seq: int, now: int, key: bytes | None = None) -> HelloAckPayload:
    rx = fw.receive(encode(make_hello(seq, nonce=99, timestamp_us=500 + seq), key=key), now)
    assert (rx.accepted, rx.reason, rx.kind) == (True, None, PacketType.HELLO)
    assert rx.reply is not None
    ack = decode(rx.reply, key=key)
    assert ack.header.timestamp_us == now
    assert (ack.header.echo_seq, ack.header.echo_timestamp_us, ack.header.echo_hold_us) == (
        seq, 500 + seq, 0,
    )  # fmt: skip
    assert isinstance(ack.payload, HelloAckPayload)
    return ack.payload


def test_hello_ack_lists_exactly_the_robots_sensors_and_signing_only_with_a_key() -> None:
    sensors = (
        Capabilities.ENCODERS
        | Capabilities.CURRENT_SENSORS
        | Capabilities.BATTERY_SENSE
        | Capabilities.ODOMETRY
    )
    assert _hello(_fw(), 1, 700).capabilities == sensors
    assert _hello(_fw(key=KEY), 1, 700, key=KEY).capabilities == sensors | Capabilities.SIGNING
    signed = _fw(key=KEY).receive(encode(make_hello(1, nonce=1), key=KEY), 0).reply
    assert decode(signed or b"", key=KEY).header.flags & HeaderFlags.SIGNED
    unsigned = _fw().receive(encode(make_hello(1, nonce=1)), 0).reply
    assert not decode(unsigned or b"").header.flags & HeaderFlags.SIGNED


def test_the_hello_echo_is_what_the_next_telemetry_echoes() -> None:
    fw = _fw()
    _hello(fw, 4, 1000)
    t = decode(fw.sample(fw.next_sample_us) or b"")
    assert (t.header.echo_seq, t.header.echo_timestamp_us, t.header.echo_hold_us) == (
        4, 504, 3000 - 1000,
    )  # fmt: skip


def test_hello_seqs_fill_the_command_gap_they_take_and_a_far_one_is_ignored() -> None:
    fw = _fw()
    fw.receive(_cmd(10), 0)
    _hello(fw, 13, 10)  # 11 and 12 missed before it
    assert fw.status().commands_missed == 2
    _hello(fw, 14, 20)  # next seq: nothing missed
    assert fw.status().commands_missed == 2
    fw.receive(_cmd(15), 30)
    assert fw.status().commands_missed == 2
    _hello(fw, 15 + 1024, 40)  # a restarted laptop: not counted
    assert fw.status().commands_missed == 2
    _hello(fw, 15 + 1023, 50)  # inside the window: 1022 missed
    assert fw.status().commands_missed == 2 + 1022
    _hello(fw, 15 + 1023, 60)  # the same seq again: nothing more
    assert fw.status().commands_missed == 2 + 1022


def test_a_hello_from_a_robot_that_has_seen_no_command_counts_nothing_missed() -> None:
    fw = _fw()
    _hello(fw, 40, 0)
    fw.receive(_cmd(41), 10)
    assert fw.status().commands_missed == 0
    fw.receive(_cmd(43), 20)
    assert fw.status().commands_missed == 1


def test_a_signed_robot_refuses_a_command_older_than_its_64_seq_replay_window() -> None:
    signed = _fw(key=KEY)
    plain = _fw()
    for fw, key in ((signed, KEY), (plain, None)):
        for seq in (200, 100):  # 100 is unseen, 100 behind: outside 64, inside 1024
            packet = make_command(seq, 1.0, 1.0, timestamp_us=0, session=fw.session)
            last = fw.receive(encode(packet, key=key), seq)
        if fw is signed:
            assert last == Reception(False, DropReason.REPLAYED, PacketType.COMMAND)
        else:  # unsigned: only the 1024-seq gap window, a late command fills its gap
            assert last == Reception(True, None, PacketType.COMMAND)
            assert fw.status().commands_late == 1


def test_a_tripped_interval_reports_the_motors_disabled_not_unknown() -> None:
    fw = _fw()
    _close(fw)
    assert fw.status().motors_enabled is False and fw.status().watchdog_tripped is True
