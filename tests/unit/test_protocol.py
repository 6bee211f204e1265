"""The link protocol codec (hd2ctl.link.protocol) against docs/protocol.md and the vectors."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import struct
import zlib
from collections import Counter
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from hd2ctl.link.protocol import (
    HEADER_SIZE,
    MAGIC,
    MAX_PACKET_SIZE,
    NO_SEQ,
    PROTOCOL_VERSION,
    SIGNATURE_SIZE,
    Capabilities,
    CommandFlags,
    CommandPayload,
    DecodeError,
    DropReason,
    Header,
    HeaderFlags,
    HelloAckPayload,
    HelloPayload,
    Packet,
    PacketType,
    ReplayWindow,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
    make_command,
    make_hello,
    make_hello_ack,
    make_telemetry,
    monotonic_us,
    next_seq,
    packet_size,
    round_trip_us,
)

VECTORS_DIR = Path(__file__).resolve().parents[1] / "vectors"
KEY = b"k" * 32


def _load_make_vectors() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_vectors", VECTORS_DIR / "make_vectors.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_vectors = _load_make_vectors()
VECTORS: dict[str, Any] = json.loads((VECTORS_DIR / "protocol_vectors.json").read_text())
VECTOR_KEY = bytes.fromhex(VECTORS["test_key_hex"])


def _command(seq: int = 1, **kw: Any) -> Packet:
    return make_command(seq, 1.5, -2.0, timestamp_us=1_000, **kw)


def _telemetry(seq: int = 1, **kw: Any) -> Packet:
    args: dict[str, Any] = {
        "sample_index": 3,
        "sample_period_us": 10_000,
        "sample_time_us": 30_000,
        "state": (1.0, 2.0, 0.5, 10.0, 9.5, 1.25, -1.5),
        "u_applied": (3.0, -3.0),
        "battery_v": 24.0,
        "status": StatusFlags.MOTORS_ENABLED,
        "commands_received": 7,
        "commands_missed": 1,
        "commands_rejected": 2,
        "applied_command_seq": 6,
        "timestamp_us": 31_000,
        "echo_seq": 6,
        "echo_timestamp_us": 12_345,
        "echo_hold_us": 800,
        "session": 0xABCD,
    }
    args.update(kw)
    return make_telemetry(seq, **args)


def _hello() -> Packet:
    return make_hello(0, nonce=77, sample_period_us=10_000, watchdog_timeout_us=100_000,
                      timestamp_us=5)  # fmt: skip


def _hello_ack() -> Packet:
    return make_hello_ack(
        0, nonce=77, firmware_version=(1, 2, 3), capabilities=Capabilities.ENCODERS,
        sample_period_us=10_000, watchdog_timeout_us=100_000, u_max=24.0, session=9,
        timestamp_us=6, echo_seq=0, echo_timestamp_us=5, echo_hold_us=40,
    )  # fmt: skip


ALL_PACKETS = [_command(), _telemetry(), _hello(), _hello_ack()]


def _reseal(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def _reason(data: bytes, **kw: Any) -> DropReason:
    with pytest.raises(DecodeError) as info:
        decode(data, **kw)
    return info.value.reason


# --- round trips -------------------------------------------------------------------------


@pytest.mark.parametrize("packet", ALL_PACKETS, ids=lambda p: p.type.name)
@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_round_trip_preserves_every_field(packet: Packet, key: bytes | None) -> None:
    decoded = decode(encode(packet, key=key), key=key)
    assert decoded.payload == packet.payload
    expected_flags = HeaderFlags.SIGNED if key else HeaderFlags(0)
    assert decoded.header == dataclasses.replace(packet.header, flags=expected_flags)
    assert decoded.type is packet.type


@pytest.mark.parametrize(
    ("packet_type", "unsigned"),
    [(PacketType.HELLO, 56), (PacketType.HELLO_ACK, 72), (PacketType.COMMAND, 56),
     (PacketType.TELEMETRY, 120)],
)  # fmt: skip
def test_packet_sizes_match_the_spec(packet_type: PacketType, unsigned: int) -> None:
    assert packet_size(packet_type) == unsigned
    assert packet_size(packet_type, signed=True) == unsigned + SIGNATURE_SIZE
    packet = next(p for p in ALL_PACKETS if p.type is packet_type)
    assert len(encode(packet)) == unsigned
    assert len(encode(packet, key=KEY)) == unsigned + SIGNATURE_SIZE
    assert unsigned + SIGNATURE_SIZE <= MAX_PACKET_SIZE


def test_header_starts_with_magic_version_type_and_is_little_endian() -> None:
    data = encode(_command(seq=0x01020304))
    assert data[:2] == MAGIC
    assert data[2] == PROTOCOL_VERSION
    assert data[3] == PacketType.COMMAND
    assert data[6:8] == (12).to_bytes(2, "little")
    assert data[8:12] == bytes([4, 3, 2, 1])
    assert int.from_bytes(data[-4:], "little") == zlib.crc32(data[:-4])


def test_decode_returns_float32_values() -> None:
    decoded = decode(encode(make_command(1, 0.1, 1 / 3, timestamp_us=0)))
    assert isinstance(decoded.payload, CommandPayload)
    assert decoded.payload.u1 == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert decoded.payload.u1 != 0.1


def test_decoded_objects_equal_normally_constructed_ones_and_are_frozen() -> None:
    decoded = decode(encode(_telemetry()))
    payload = decoded.payload
    assert isinstance(payload, TelemetryPayload)
    rebuilt = TelemetryPayload(**{f.name: getattr(payload, f.name) for f in
                                  dataclasses.fields(payload)})  # fmt: skip
    assert rebuilt == payload and hash(rebuilt) == hash(payload)
    assert type(decoded.header) is Header and type(decoded) is Packet
    with pytest.raises(dataclasses.FrozenInstanceError):
        decoded.header.seq = 5  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        payload.battery_v = 0.0  # type: ignore[misc]


def test_telemetry_named_accessors_follow_types_order() -> None:
    payload = _telemetry().payload
    assert isinstance(payload, TelemetryPayload)
    named = (payload.x, payload.y, payload.theta, payload.v1, payload.v2, payload.i1, payload.i2)
    assert named == payload.state
    assert (payload.u1, payload.u2) == payload.u_applied


def test_encode_sets_signed_flag_from_key_only() -> None:
    stale = dataclasses.replace(_command(), header=dataclasses.replace(
        _command().header, flags=HeaderFlags.SIGNED))  # fmt: skip
    assert decode(encode(stale)).header.flags == HeaderFlags(0)
    assert decode(encode(_command(), key=KEY)).header.signed


def test_signed_packet_decodes_without_a_key() -> None:
    decoded = decode(encode(_command(), key=KEY))
    assert decoded.header.signed and decoded.payload == _command().payload


def test_decode_accepts_bytearray_and_memoryview() -> None:
    data = encode(_telemetry(), key=KEY)
    assert decode(bytearray(data), key=KEY) == decode(memoryview(data), key=KEY)


def test_unknown_flag_bits_are_kept() -> None:
    packet = make_command(1, 0.0, 0.0, flags=CommandFlags(0x8001), timestamp_us=0)
    payload = decode(encode(packet)).payload
    assert isinstance(payload, CommandPayload)
    assert int(payload.flags) == 0x8001 and CommandFlags.ENABLE in payload.flags


# --- encode refuses what it cannot represent ------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_encode_refuses_non_finite_command(bad: float) -> None:
    with pytest.raises(ValueError, match="u2 must be finite"):
        encode(make_command(1, 0.0, bad, timestamp_us=0))


@pytest.mark.parametrize("index", range(7))
def test_encode_refuses_non_finite_telemetry_state(index: int) -> None:
    state = [0.0] * 7
    state[index] = math.nan
    with pytest.raises(ValueError, match="must be finite"):
        encode(_telemetry(state=state))


def test_encode_refuses_non_finite_battery_and_u_max() -> None:
    with pytest.raises(ValueError, match="battery_v"):
        encode(_telemetry(battery_v=math.inf))
    ack = _hello_ack()
    assert isinstance(ack.payload, HelloAckPayload)
    bad = Packet(ack.header, dataclasses.replace(ack.payload, u_max=math.nan))
    with pytest.raises(ValueError, match="u_max"):
        encode(bad)


@pytest.mark.parametrize(
    "packet",
    [
        _command(seq=NO_SEQ),
        _command(seq=-1),
        _command(seq=2**32),
        make_command(1, 0.0, 0.0, timestamp_us=-1),
        make_command(1, 0.0, 0.0, timestamp_us=2**64),
        make_command(1, 0.0, 0.0, timestamp_us=0, echo_hold_us=2**32),
        make_command(1, 1e39, 0.0, timestamp_us=0),
        _telemetry(status=StatusFlags(0x10000)),
        _telemetry(commands_missed=-1),
        _telemetry(sample_time_us=1.5),
    ],
    ids=["no_seq", "negative_seq", "seq_2_32", "negative_ts", "ts_2_64", "hold_2_32",
         "u1_beyond_float32", "status_17_bits", "negative_counter", "float_time"],
)  # fmt: skip
def test_encode_refuses_out_of_range_fields(packet: Packet) -> None:
    with pytest.raises(ValueError):
        encode(packet)


def test_encode_refuses_wrong_state_length() -> None:
    good = _telemetry().payload
    assert isinstance(good, TelemetryPayload)
    short = Packet(_telemetry().header, dataclasses.replace(good, state=(1.0,) * 6))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="7 states"):
        encode(short)
    with pytest.raises(ValueError, match="7 values"):
        make_telemetry(1, sample_index=0, sample_period_us=1, sample_time_us=0, state=[0.0] * 6,
                       u_applied=(0.0, 0.0), battery_v=1.0)  # fmt: skip


def test_encode_and_decode_refuse_an_empty_key() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        encode(_command(), key=b"")
    with pytest.raises(ValueError, match="non-empty"):
        decode(encode(_command()), key=b"")


def test_encode_refuses_a_foreign_payload() -> None:
    with pytest.raises(ValueError, match="not a protocol payload"):
        encode(Packet(_command().header, object()))  # type: ignore[arg-type]


# --- the shared vectors ---------------------------------------------------------------


def test_vector_file_is_regenerated_from_the_codec() -> None:
    assert (VECTORS_DIR / "protocol_vectors.json").read_text() == make_vectors.build()


def _packet_from_vector(vector: dict[str, Any]) -> Packet:
    h = vector["header"]
    header = Header(h["seq"], h["timestamp_us"], h["echo_seq"], h["echo_timestamp_us"],
                    h["echo_hold_us"], h["session"], HeaderFlags(h["flags"]))  # fmt: skip
    p = vector["payload"]
    payload: Any
    if vector["type"] == "COMMAND":
        payload = CommandPayload(p["u1"], p["u2"], CommandFlags(p["flags"]))
    elif vector["type"] == "TELEMETRY":
        payload = TelemetryPayload(
            p["sample_index"], p["sample_period_us"], p["sample_time_us"],
            tuple(p[k] for k in ("x", "y", "theta", "v1", "v2", "i1", "i2")),
            (p["u1"], p["u2"]), p["battery_v"], StatusFlags(p["status"]),
            p["commands_received"], p["commands_missed"], p["commands_rejected"],
            p["applied_command_seq"],
        )  # fmt: skip
    elif vector["type"] == "HELLO":
        payload = HelloPayload(**p)
    else:
        payload = HelloAckPayload(**(p | {"capabilities": Capabilities(p["capabilities"])}))
    return Packet(header, payload)


@pytest.mark.parametrize("vector", VECTORS["valid"], ids=lambda v: v["name"])
def test_valid_vector_decodes_to_its_fields(vector: dict[str, Any]) -> None:
    key = VECTOR_KEY if vector["signed"] else None
    decoded = decode(bytes.fromhex(vector["hex"]), key=key, replay=ReplayWindow())
    assert decoded.type.name == vector["type"]
    assert decoded == _packet_from_vector(vector)
    assert make_vectors.payload_fields(decoded.payload) == vector["payload"]


@pytest.mark.parametrize("vector", VECTORS["valid"], ids=lambda v: v["name"])
def test_valid_vector_fields_encode_to_its_bytes(vector: dict[str, Any]) -> None:
    key = VECTOR_KEY if vector["signed"] else None
    assert encode(_packet_from_vector(vector), key=key).hex() == vector["hex"]


@pytest.mark.parametrize("vector", VECTORS["invalid"], ids=lambda v: v["name"])
def test_invalid_vector_is_dropped_with_its_reason(vector: dict[str, Any]) -> None:
    window = ReplayWindow()
    for seq in vector["replay_seen"]:
        assert window.accept(seq)
    key = VECTOR_KEY if vector["decode_with_key"] else None
    assert _reason(bytes.fromhex(vector["hex"]), key=key, replay=window).name == vector["reason"]


def test_every_decoder_drop_reason_is_reachable_and_counted() -> None:
    counts: Counter[DropReason] = Counter()
    for vector in VECTORS["invalid"]:
        window = ReplayWindow()
        for seq in vector["replay_seen"]:
            window.accept(seq)
        key = VECTOR_KEY if vector["decode_with_key"] else None
        try:
            decode(bytes.fromhex(vector["hex"]), key=key, replay=window)
        except DecodeError as exc:
            counts[exc.reason] += 1
    assert sum(counts.values()) == len(VECTORS["invalid"])
    decoder_reasons = set(DropReason) - {DropReason.WRONG_SOURCE}  # the transport's alone
    assert set(counts) == decoder_reasons
    assert all(counts[reason] >= 2 for reason in decoder_reasons)


@pytest.mark.parametrize("sequence", VECTORS["replay"], ids=lambda v: v["name"])
def test_replay_vector_verdicts(sequence: dict[str, Any]) -> None:
    window = ReplayWindow(sequence["size"])
    assert [window.accept(seq) for seq in sequence["seqs"]] == sequence["accepted"]


# --- the decoder's checks --------------------------------------------------------------


@pytest.mark.parametrize("packet", ALL_PACKETS, ids=lambda p: p.type.name)
@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_every_prefix_is_truncated(packet: Packet, key: bytes | None) -> None:
    data = encode(packet, key=key)
    for n in range(len(data)):
        assert _reason(data[:n], key=key) is DropReason.TRUNCATED, n


def test_oversized_is_checked_first() -> None:
    assert _reason(bytes(MAX_PACKET_SIZE + 1)) is DropReason.OVERSIZED
    assert _reason(bytes(MAX_PACKET_SIZE)) is DropReason.BAD_MAGIC


@pytest.mark.parametrize("packet", ALL_PACKETS, ids=lambda p: p.type.name)
def test_every_single_byte_change_is_detected(packet: Packet) -> None:
    data = encode(packet)
    for i in range(len(data)):
        for xor in (0x01, 0x80, 0xFF):
            mutated = bytearray(data)
            mutated[i] ^= xor
            with pytest.raises(DecodeError):
                decode(bytes(mutated))


@pytest.mark.parametrize("packet", ALL_PACKETS, ids=lambda p: p.type.name)
def test_every_single_byte_change_of_a_signed_packet_fails_with_key(packet: Packet) -> None:
    data = encode(packet, key=KEY)
    for i in range(len(data)):
        mutated = bytearray(data)
        mutated[i] ^= 0x5A
        with pytest.raises(DecodeError):
            decode(bytes(mutated), key=KEY)


def test_crc_failure_is_reported_before_signature() -> None:
    data = bytearray(encode(_command(), key=KEY))
    data[HEADER_SIZE] ^= 1
    assert _reason(bytes(data), key=KEY) is DropReason.BAD_CRC


def test_unsigned_is_reported_when_a_key_is_configured() -> None:
    assert _reason(encode(_telemetry()), key=KEY) is DropReason.UNSIGNED


def test_wrong_key_is_a_bad_signature() -> None:
    assert _reason(encode(_telemetry(), key=KEY), key=b"other") is DropReason.BAD_SIGNATURE


def test_non_finite_payload_is_dropped_even_with_valid_crc() -> None:
    body = bytearray(encode(_command())[:-4])
    body[HEADER_SIZE : HEADER_SIZE + 4] = struct.pack("<f", math.nan)
    assert _reason(_reseal(bytes(body))) is DropReason.NON_FINITE


def test_decode_error_is_a_value_error_with_reason_and_detail() -> None:
    with pytest.raises(ValueError, match="bad_magic") as info:
        decode(b"XX" + encode(_command())[2:])
    assert isinstance(info.value, DecodeError)
    assert info.value.reason is DropReason.BAD_MAGIC and info.value.detail


def test_drop_reason_values_are_metric_labels() -> None:
    assert all(reason.value == reason.name.lower() for reason in DropReason)
    assert DropReason.WRONG_SOURCE in set(DropReason)


# --- replay window ---------------------------------------------------------------------


def test_replay_window_accepts_each_seq_once() -> None:
    window = ReplayWindow()
    assert [window.accept(s) for s in (1, 2, 3, 2, 3, 4)] == [True, True, True, False, False, True]
    assert window.newest == 4


def test_replay_window_takes_late_packets_inside_the_window_only() -> None:
    window = ReplayWindow(64)
    assert window.accept(1000)
    assert window.accept(1000 - 63)  # the oldest slot
    assert not window.accept(1000 - 64)  # fell out
    assert window.accept(999) and not window.accept(999)


def test_replay_window_big_jump_forgets_the_past() -> None:
    window = ReplayWindow(8)
    for seq in range(10):
        window.accept(seq)
    assert window.accept(10_000)
    assert not window.accept(9)
    assert window.accept(9_999)


def test_replay_window_slides_across_the_u32_wrap() -> None:
    window = ReplayWindow()
    seqs = [0xFFFFFFFD, 0xFFFFFFFE]
    seq = 0xFFFFFFFE
    for _ in range(3):
        seq = next_seq(seq)
        seqs.append(seq)
    assert seqs == [0xFFFFFFFD, 0xFFFFFFFE, 0, 1, 2]  # NO_SEQ skipped by senders
    assert all(window.accept(s) for s in seqs)
    assert window.newest == 2
    assert not window.accept(0xFFFFFFFE)  # replay from before the wrap
    assert window.accept(0xFFFFFFFC)  # late but new, 6 behind


def test_replay_window_treats_half_the_space_ahead_as_old() -> None:
    window = ReplayWindow()
    window.accept(0)
    assert not window.accept(0x80000000)
    assert window.accept(0x7FFFFFFF)


def test_replay_window_check_does_not_consume() -> None:
    window = ReplayWindow()
    assert window.check(5) and window.check(5)
    window.accept(5)
    assert not window.check(5)


def test_replay_window_reset_starts_a_new_session() -> None:
    window = ReplayWindow()
    window.accept(100)
    window.reset()
    assert window.newest is None
    assert window.accept(3)


def test_replay_window_validates_arguments() -> None:
    for size in (0, 4097, True, 2.5):
        with pytest.raises(ValueError):
            ReplayWindow(size)  # type: ignore[arg-type]
    window = ReplayWindow()
    for seq in (-1, 2**32):
        with pytest.raises(ValueError):
            window.accept(seq)


def test_decode_consumes_a_seq_only_for_a_valid_packet() -> None:
    window = ReplayWindow()
    good = encode(_command(seq=9))
    corrupt = bytearray(good)
    corrupt[HEADER_SIZE] ^= 1
    assert _reason(bytes(corrupt), replay=window) is DropReason.BAD_CRC
    body = bytearray(good[:-4])
    body[HEADER_SIZE : HEADER_SIZE + 4] = struct.pack("<f", math.inf)
    assert _reason(_reseal(bytes(body)), replay=window) is DropReason.NON_FINITE
    assert _reason(good, key=KEY, replay=window) is DropReason.UNSIGNED
    assert window.newest is None
    assert decode(good, replay=window).header.seq == 9
    assert _reason(good, replay=window) is DropReason.REPLAYED


# --- helpers ---------------------------------------------------------------------------


def test_next_seq_wraps_and_skips_no_seq() -> None:
    assert next_seq(0) == 1
    assert next_seq(0xFFFFFFFD) == 0xFFFFFFFE
    assert next_seq(0xFFFFFFFE) == 0
    assert next_seq(NO_SEQ) == 0


def test_round_trip_time_from_echo_and_hold() -> None:
    # laptop sends a command at 1_000 us; robot holds it 300 us; telemetry arrives at 2_500 us
    header = Header(seq=5, timestamp_us=777_777, echo_seq=1, echo_timestamp_us=1_000,
                    echo_hold_us=300)  # fmt: skip
    assert round_trip_us(header, 2_500) == 1_200
    assert round_trip_us(Header(seq=5, timestamp_us=0), 2_500) is None


def test_monotonic_us_increases() -> None:
    a = monotonic_us()
    assert monotonic_us() >= a > 0


def test_hello_ack_carries_version_and_capabilities() -> None:
    payload = decode(encode(_hello_ack())).payload
    assert isinstance(payload, HelloAckPayload)
    assert (payload.firmware_major, payload.firmware_minor, payload.firmware_patch) == (1, 2, 3)
    assert payload.capabilities == Capabilities.ENCODERS
    assert payload.last_command_seq == NO_SEQ


# --- the tables and layouts built at import (called again here, so that a test reaches them)


def test_the_flag_tables_hold_every_combination_of_the_known_bits_once() -> None:
    from hd2ctl.link.protocol import _flag_table

    commands = _flag_table(CommandFlags)
    assert sorted(commands) == list(range(16))  # 4 bits, every subset
    assert all(type(v) is CommandFlags and int(v) == k for k, v in commands.items())
    status = _flag_table(StatusFlags)
    assert sorted(status) == list(range(128))  # 7 bits
    assert status[0x41] == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ODOMETRY_RESET
    caps = _flag_table(Capabilities)
    assert sorted(caps) == list(range(32))


def test_status_and_command_flags_beyond_the_known_bits_are_kept() -> None:
    from hd2ctl.link.protocol import _command_flags, _status_flags

    assert _status_flags(0x41) is _status_flags(0x41)  # from the table: one object
    assert _status_flags(0x41) == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ODOMETRY_RESET
    unknown = _status_flags(0x8001)
    assert type(unknown) is StatusFlags and int(unknown) == 0x8001
    assert StatusFlags.WATCHDOG_TRIPPED in unknown
    assert int(_command_flags(0x100)) == 0x100 and type(_command_flags(0x100)) is CommandFlags
    packet = _telemetry(status=StatusFlags(0x0180))
    payload = decode(encode(packet)).payload
    assert isinstance(payload, TelemetryPayload) and int(payload.status) == 0x180


def test_the_builder_makes_the_same_object_as_the_constructor() -> None:
    from hd2ctl.link.protocol import _builder

    build = _builder(Header)
    built = build(1, 2, 3, 4, 5, 6, HeaderFlags.SIGNED)
    assert built == Header(1, 2, 3, 4, 5, 6, HeaderFlags.SIGNED)
    assert type(built) is Header and (built.seq, built.flags) == (1, HeaderFlags.SIGNED)
    assert (built.echo_seq, built.echo_timestamp_us, built.echo_hold_us) == (3, 4, 5)
    with pytest.raises(TypeError):
        build(1, 2, 3)  # positional, every field
    hello = _builder(HelloPayload)(7, 8, 9)
    assert hello == HelloPayload(7, 8, 9) and hash(hello) == hash(HelloPayload(7, 8, 9))


def test_a_layout_knows_its_sizes_and_where_its_floats_and_crc_are() -> None:
    from hd2ctl.link.protocol import (
        _command_fields,
        _command_payload,
        _Layout,
    )

    floats = slice(12, 14)
    layout = _Layout(PacketType.COMMAND, "ffHH", floats, _command_fields, _command_payload)
    assert layout.packet_type is PacketType.COMMAND and layout.float_fields is floats
    assert layout.to_fields is _command_fields and layout.from_fields is _command_payload
    assert (layout.body.size, layout.whole.size) == (HEADER_SIZE + 12, HEADER_SIZE + 16)
    assert (layout.payload_size, layout.crc_at) == (12, HEADER_SIZE + 12)
    assert (layout.size, layout.signed_size) == (56, 56 + SIGNATURE_SIZE)
    assert layout.body.format == "<2sBBBBHIIQQIIffHH" and layout.whole.format.endswith("ffHHI")


# --- the constructors' defaults and clock, the replay window's edges


def test_constructors_stamp_the_monotonic_clock_in_whole_microseconds_unless_given() -> None:
    import time

    before = time.monotonic_ns() // 1000
    now = monotonic_us()
    packets = [
        make_command(1, 0.0, 0.0),
        make_hello(1, nonce=1),
        make_hello_ack(
            1, nonce=1, firmware_version=(0, 1, 0), capabilities=Capabilities(0),
            sample_period_us=3000, watchdog_timeout_us=100_000, u_max=24.0, session=1,
        ),
        make_telemetry(
            1, sample_index=0, sample_period_us=3000, sample_time_us=0, state=[0.0] * 7,
            u_applied=[0.0, 0.0], battery_v=24.0,
        ),
    ]  # fmt: skip
    after = time.monotonic_ns() // 1000
    assert type(now) is int and before <= now <= after
    for packet in packets:
        ts = packet.header.timestamp_us
        assert type(ts) is int and before <= ts <= after, packet.type
    assert make_command(1, 0.0, 0.0, timestamp_us=5).header.timestamp_us == 5


def test_constructors_default_to_no_settings_no_echo_and_zero_counters() -> None:
    hello = make_hello(3, nonce=9, timestamp_us=1, session=7)
    assert hello.payload == HelloPayload(9, 0, 0)  # 0: keep the robot's period and watchdog
    assert hello.header == Header(3, 1, session=7)
    ack = make_hello_ack(
        1, nonce=1, firmware_version=(0, 1, 0), capabilities=Capabilities(0),
        sample_period_us=3000, watchdog_timeout_us=100_000, u_max=24.0, session=1,
        timestamp_us=2, echo_seq=4,
    )  # fmt: skip
    assert (ack.header.echo_seq, ack.header.echo_timestamp_us, ack.header.echo_hold_us) == (
        4, 0, 0,
    )  # fmt: skip
    t = make_telemetry(
        1, sample_index=0, sample_period_us=3000, sample_time_us=0, state=[0.0] * 7,
        u_applied=[0.0, 0.0], battery_v=24.0, timestamp_us=3,
    )  # fmt: skip
    assert isinstance(t.payload, TelemetryPayload)
    counters = (t.payload.commands_received, t.payload.commands_missed, t.payload.commands_rejected)
    assert counters == (0, 0, 0)
    assert (t.header.echo_timestamp_us, t.header.echo_hold_us, t.header.session) == (0, 0, 0)


def test_the_replay_window_takes_sizes_1_to_4096() -> None:
    assert ReplayWindow(4096).size == 4096 and ReplayWindow(1).size == 1
    for bad in (0, 4097, True, 2.0):
        with pytest.raises(ValueError):
            ReplayWindow(bad)  # type: ignore[arg-type]


def test_a_reset_window_forgets_every_seq_including_the_one_before_the_next() -> None:
    w = ReplayWindow(64)
    for seq in (20, 9, 10):
        assert w.accept(seq)
    w.reset()
    assert [w.newest] == [None]
    assert w.accept(10) and w.newest == 10
    assert w.accept(9)  # nothing is marked seen after a reset but the seq accepted
    assert not w.accept(9) and not w.accept(10)


def test_the_replay_windows_memory_stays_within_its_size() -> None:
    w = ReplayWindow(64)
    for seq in [*range(1, 200), *range(300, 5000, 3)]:
        w.accept(seq)
        assert w._bitmap < 1 << 64  # the bits beyond the window are dropped, not kept


def test_a_decode_error_says_its_reason_and_its_detail_only_when_there_is_one() -> None:
    assert str(DecodeError(DropReason.TRUNCATED)) == "truncated"
    assert DecodeError(DropReason.TRUNCATED).detail == ""
    assert str(DecodeError(DropReason.BAD_CRC, "x")) == "bad_crc: x"


def test_a_non_finite_float_is_refused_naming_its_packet_and_field() -> None:
    for u1, u2, name in [(math.nan, 0.0, "u1"), (0.0, math.inf, "u2"), (-math.inf, 1.0, "u1")]:
        with pytest.raises(ValueError, match=rf"^COMMAND\.{name} must be finite"):
            encode(make_command(1, u1, u2, timestamp_us=0))
    ack = make_hello_ack(
        1, nonce=1, firmware_version=(0, 1, 0), capabilities=Capabilities(0),
        sample_period_us=3000, watchdog_timeout_us=100_000, u_max=math.nan, session=1,
        timestamp_us=0,
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"^HELLO_ACK\.u_max must be finite"):
        encode(ack)


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_a_bare_header_of_an_unknown_type_is_a_bad_type_not_truncated() -> None:
    header = bytearray(encode(make_command(1, 0.0, 0.0, timestamp_us=0))[:HEADER_SIZE])
    header[3] = 9
    with pytest.raises(DecodeError) as err:
        decode(bytes(header))
    assert err.value.reason is DropReason.BAD_TYPE


def test_a_payload_length_with_its_high_byte_set_is_a_bad_length() -> None:
    data = bytearray(encode(make_command(1, 0.0, 0.0, timestamp_us=0))[:-4])
    data[7] = 1  # 256 + 12
    with pytest.raises(DecodeError) as err:
        decode(_with_crc(bytes(data)))
    assert err.value.reason is DropReason.BAD_LENGTH


def test_signing_changes_only_the_signed_bit_of_the_header_flags() -> None:
    header = Header(1, 0, flags=HeaderFlags(0x80))
    packet = Packet(header, CommandPayload(0.0, 0.0, CommandFlags.ENABLE))
    plain = decode(encode(packet)).header.flags
    signed = decode(encode(packet, key=KEY), key=KEY).header.flags
    assert signed == plain | HeaderFlags.SIGNED and not plain & HeaderFlags.SIGNED


@pytest.mark.parametrize("key", [None, KEY])
def test_the_in_place_command_encoder_gives_the_bytes_of_encode_and_reuses_its_buffer(
    key: bytes | None,
) -> None:
    from hd2ctl.link.protocol import CommandEncoder

    enc = CommandEncoder(key)
    cases = [
        (0, 0.0, 0.0, CommandFlags.ENABLE, 1, NO_SEQ, 0, 0, 0),
        (7, 12.5, -3.25, CommandFlags.ESTOP, 2**40, 5, 2**33, 900, 0xDEADBEEF),
        (0xFFFFFFFE, -1e6, 1e6, CommandFlags.CLEAR_ESTOP, 3, 0, 0, 2**32 - 1, 1),
    ]
    first = None
    for seq, u1, u2, flags, ts, eseq, ets, hold, session in cases:
        data = enc.encode(
            seq, u1, u2, flags, timestamp_us=ts, echo_seq=eseq, echo_timestamp_us=ets,
            echo_hold_us=hold, session=session,
        )  # fmt: skip
        packet = make_command(
            seq, u1, u2, flags=flags, timestamp_us=ts, echo_seq=eseq, echo_timestamp_us=ets,
            echo_hold_us=hold, session=session,
        )  # fmt: skip
        assert bytes(data) == encode(packet, key=key)
        assert decode(bytes(data), key=key).payload == packet.payload
        first = first or data
        assert data is first  # one buffer, overwritten
    with pytest.raises(ValueError, match="finite"):
        enc.encode(1, math.nan, 0.0, 0, timestamp_us=1)
    with pytest.raises(ValueError, match="NO_SEQ"):
        enc.encode(NO_SEQ, 0.0, 0.0, 0, timestamp_us=1)
    with pytest.raises(ValueError, match="cannot encode"):
        enc.encode(1, 0.0, 0.0, 0, timestamp_us=-1)
