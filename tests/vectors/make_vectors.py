"""Generate tests/vectors/protocol_vectors.json, the shared test vectors of the link protocol.

Run from the repository root:

    python tests/vectors/make_vectors.py            # rewrite the file
    python tests/vectors/make_vectors.py --check    # exit 1 if the file is out of date

The output is deterministic (fixed values, no clock, no randomness). Valid vectors are made
by the Python codec (hd2ctl.link.protocol.encode); invalid ones are valid packets damaged on
purpose, re-sealed here with an independent CRC / HMAC so that each fails exactly the check
it is named after. Both codecs (Python and deploy/firmware/hd2/hd2_codec.c) must decode every
valid vector to its fields, encode the fields back to the same bytes, reject every invalid
vector with its reason, and give the listed verdicts on the replay-window sequences.

File layout (see docs/protocol.md, "Test vectors"):
    test_key_hex       the public test key (never use it on a real robot)
    valid[]            name, type, signed, hex, header{...}, payload{...}
                       payload fields are in wire order, floats are the exact float32 values
    invalid[]          name, hex, decode_with_key, replay_seen[], reason (a DropReason name)
    replay[]           name, size, seqs[], accepted[]
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import struct
import sys
import zlib
from pathlib import Path
from typing import Any

from hd2ctl.link.protocol import (
    HEADER_SIZE,
    NO_SEQ,
    PROTOCOL_VERSION,
    SIGNATURE_SIZE,
    Capabilities,
    CommandFlags,
    CommandPayload,
    Header,
    HelloAckPayload,
    HelloPayload,
    Packet,
    ReplayWindow,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
    make_command,
    make_hello,
    make_hello_ack,
    make_telemetry,
)

OUT = Path(__file__).with_name("protocol_vectors.json")
TEST_KEY = b"hd2ctl-test-key-0123456789abcdef"  # 32 bytes, public: tests only
F32_MAX = struct.unpack("<f", bytes.fromhex("ffff7f7f"))[0]
F32_MIN_SUBNORMAL = struct.unpack("<f", bytes.fromhex("01000000"))[0]
SESSION = 0x5EED1234


def _f32(value: float) -> float:
    """The float32 nearest ``value``, as the decoder will return it."""
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


def _packets() -> list[tuple[str, Packet]]:
    hello = make_hello(
        0, nonce=0xC0FFEE01, sample_period_us=10_000, watchdog_timeout_us=100_000,
        timestamp_us=1_000_000,
    )  # fmt: skip
    hello_keep = make_hello(
        41, nonce=0xFFFFFFFF, sample_period_us=0, watchdog_timeout_us=0, timestamp_us=2**40
    )
    ack = make_hello_ack(
        0, nonce=0xC0FFEE01, firmware_version=(1, 0, 0),
        capabilities=Capabilities.SIGNING | Capabilities.ENCODERS | Capabilities.CURRENT_SENSORS
        | Capabilities.BATTERY_SENSE | Capabilities.ODOMETRY,
        sample_period_us=10_000, watchdog_timeout_us=100_000, u_max=24.0,
        last_command_seq=NO_SEQ, session=SESSION, timestamp_us=5_123_456,
        echo_seq=0, echo_timestamp_us=1_000_000, echo_hold_us=250,
    )  # fmt: skip
    ack_resume = make_hello_ack(
        7, nonce=0x00000001, firmware_version=(1, 2, 255), capabilities=Capabilities.ENCODERS,
        sample_period_us=5_000, watchdog_timeout_us=20_000, u_max=_f32(11.1),
        last_command_seq=123_456, session=0xFFFFFFFF, timestamp_us=99, echo_seq=200,
        echo_timestamp_us=8_000_000, echo_hold_us=0,
    )  # fmt: skip
    cmd = make_command(
        1, _f32(3.5), _f32(-3.25), flags=CommandFlags.ENABLE, timestamp_us=1_010_000,
        echo_seq=0, echo_timestamp_us=5_123_456, echo_hold_us=1_234, session=SESSION,
    )  # fmt: skip
    cmd_off = make_command(2, 0.0, 0.0, flags=CommandFlags(0), timestamp_us=1_020_000)
    cmd_estop = make_command(
        3, _f32(12.0), _f32(12.0), flags=CommandFlags.ESTOP | CommandFlags.ENABLE,
        timestamp_us=1_030_000, echo_seq=2, echo_timestamp_us=5_140_000, echo_hold_us=77,
        session=SESSION,
    )  # fmt: skip
    cmd_clear = make_command(
        4, -0.0, _f32(0.1), flags=CommandFlags.CLEAR_ESTOP | CommandFlags.RESET_ODOMETRY,
        timestamp_us=1_040_000, session=SESSION,
    )  # fmt: skip
    cmd_extreme = make_command(
        0xFFFFFFFE, F32_MAX, -F32_MIN_SUBNORMAL, flags=CommandFlags.ENABLE,
        timestamp_us=2**64 - 1, echo_seq=0, echo_timestamp_us=2**64 - 1,
        echo_hold_us=2**32 - 1, session=0xFFFFFFFF,
    )  # fmt: skip
    telemetry = make_telemetry(
        1, sample_index=100, sample_period_us=10_000, sample_time_us=5_130_000,
        state=[_f32(v) for v in (1.25, -0.5, 0.785398, 12.5, 11.75, 2.5, -2.25)],
        u_applied=(_f32(3.5), _f32(-3.25)), battery_v=_f32(24.3),
        status=StatusFlags.MOTORS_ENABLED, commands_received=1, commands_missed=0,
        commands_rejected=0, applied_command_seq=1, timestamp_us=5_130_200,
        echo_seq=1, echo_timestamp_us=1_010_000, echo_hold_us=1_500, session=SESSION,
    )  # fmt: skip
    telemetry_watchdog = make_telemetry(
        2, sample_index=111, sample_period_us=10_000, sample_time_us=5_240_000,
        state=[_f32(v) for v in (1.3, -0.52, 0.8, 0.0, 0.0, 0.01, -0.02)],
        u_applied=(0.0, 0.0), battery_v=_f32(24.9),
        status=StatusFlags.WATCHDOG_TRIPPED, commands_received=1, commands_missed=0,
        commands_rejected=3, applied_command_seq=NO_SEQ, timestamp_us=5_240_180,
        echo_seq=1, echo_timestamp_us=1_010_000, echo_hold_us=111_680, session=SESSION,
    )  # fmt: skip
    telemetry_extreme = make_telemetry(
        0xFFFFFFFE, sample_index=0xFFFFFFFF, sample_period_us=0xFFFFFFFF,
        sample_time_us=2**64 - 1,
        state=(F32_MAX, -F32_MAX, 1e-45, -1e-45, 3.4e38, -0.0, _f32(6.283185307)),
        u_applied=(_f32(-24.0), _f32(24.0)), battery_v=0.0,
        status=StatusFlags.SATURATED | StatusFlags.ESTOP_LATCHED | StatusFlags.LOW_BATTERY
        | StatusFlags.OVERCURRENT | StatusFlags.ODOMETRY_RESET | StatusFlags.MOTORS_ENABLED,
        commands_received=0xFFFFFFFF, commands_missed=0xFFFFFFFE,
        commands_rejected=0xFFFFFFFD, applied_command_seq=0xFFFFFFFE,
        timestamp_us=0, echo_seq=NO_SEQ, echo_timestamp_us=0, echo_hold_us=0, session=0,
    )  # fmt: skip
    return [
        ("hello", hello),
        ("hello_keep_defaults", hello_keep),
        ("hello_ack", ack),
        ("hello_ack_resume", ack_resume),
        ("command_enable", cmd),
        ("command_disabled", cmd_off),
        ("command_estop", cmd_estop),
        ("command_clear_estop_reset_odometry", cmd_clear),
        ("command_extremes", cmd_extreme),
        ("telemetry", telemetry),
        ("telemetry_watchdog_tripped", telemetry_watchdog),
        ("telemetry_extremes", telemetry_extreme),
    ]


def _header_fields(header: Header) -> dict[str, int]:
    return {
        "seq": header.seq,
        "timestamp_us": header.timestamp_us,
        "echo_seq": header.echo_seq,
        "echo_timestamp_us": header.echo_timestamp_us,
        "echo_hold_us": header.echo_hold_us,
        "session": header.session,
        "flags": int(header.flags),
    }


def payload_fields(payload: Any) -> dict[str, Any]:
    """The payload's fields flat and in wire order (the JSON and the C harness use these)."""
    if isinstance(payload, HelloPayload):
        return {
            "nonce": payload.nonce,
            "sample_period_us": payload.sample_period_us,
            "watchdog_timeout_us": payload.watchdog_timeout_us,
        }
    if isinstance(payload, HelloAckPayload):
        return {
            "nonce": payload.nonce,
            "firmware_major": payload.firmware_major,
            "firmware_minor": payload.firmware_minor,
            "firmware_patch": payload.firmware_patch,
            "capabilities": int(payload.capabilities),
            "sample_period_us": payload.sample_period_us,
            "watchdog_timeout_us": payload.watchdog_timeout_us,
            "u_max": payload.u_max,
            "last_command_seq": payload.last_command_seq,
        }
    if isinstance(payload, CommandPayload):
        return {"u1": payload.u1, "u2": payload.u2, "flags": int(payload.flags)}
    if isinstance(payload, TelemetryPayload):
        x, y, theta, v1, v2, i1, i2 = payload.state
        return {
            "sample_index": payload.sample_index,
            "sample_period_us": payload.sample_period_us,
            "sample_time_us": payload.sample_time_us,
            "x": x,
            "y": y,
            "theta": theta,
            "v1": v1,
            "v2": v2,
            "i1": i1,
            "i2": i2,
            "u1": payload.u1,
            "u2": payload.u2,
            "battery_v": payload.battery_v,
            "status": int(payload.status),
            "commands_received": payload.commands_received,
            "commands_missed": payload.commands_missed,
            "commands_rejected": payload.commands_rejected,
            "applied_command_seq": payload.applied_command_seq,
        }
    raise TypeError(type(payload).__name__)


def _valid(packets: list[tuple[str, Packet]]) -> list[dict[str, Any]]:
    out = []
    for name, packet in packets:
        for key in (None, TEST_KEY):
            data = encode(packet, key=key)
            decoded = decode(data, key=key)  # the vector records what the decoder returns
            out.append(
                {
                    "name": f"{name}_{'signed' if key else 'unsigned'}",
                    "type": packet.type.name,
                    "signed": key is not None,
                    "hex": data.hex(),
                    "header": _header_fields(decoded.header),
                    "payload": payload_fields(decoded.payload),
                }
            )
    return out


def _reseal(body: bytes, key: bytes | None) -> bytes:
    """Header + payload -> a packet with a correct CRC (and tag), whatever the body says."""
    data = body + struct.pack("<I", zlib.crc32(body))
    if key is not None:
        data += hmac.new(key, data, hashlib.sha256).digest()[:SIGNATURE_SIZE]
    return data


def _body(data: bytes, signed: bool) -> bytearray:
    end = len(data) - 4 - (SIGNATURE_SIZE if signed else 0)
    return bytearray(data[:end])


def _invalid(packets: dict[str, Packet]) -> list[dict[str, Any]]:
    cmd = encode(packets["command_enable"])
    cmd_signed = encode(packets["command_enable"], key=TEST_KEY)
    tel = encode(packets["telemetry"])
    tel_signed = encode(packets["telemetry"], key=TEST_KEY)
    ack = encode(packets["hello_ack"])
    cases: list[tuple[str, bytes, bool, list[int], str]] = []

    def add(name: str, data: bytes, reason: str, *, key: bool = False, seen: Any = ()) -> None:
        cases.append((name, data, key, list(seen), reason))

    def patched(data: bytes, offset: int, new: bytes, *, signed: bool = False) -> bytes:
        body = _body(data, signed)
        body[offset : offset + len(new)] = new
        return _reseal(bytes(body), TEST_KEY if signed else None)

    nan = struct.pack("<f", float("nan"))
    inf = struct.pack("<f", float("inf"))
    ninf = struct.pack("<f", float("-inf"))

    add("empty", b"", "TRUNCATED")
    add("three_bytes", cmd[:3], "TRUNCATED")
    add("header_only", cmd[:HEADER_SIZE], "TRUNCATED")
    add("short_header", cmd[: HEADER_SIZE - 1], "TRUNCATED")
    add("command_missing_last_byte", cmd[:-1], "TRUNCATED")
    add("signed_command_without_tag", cmd_signed[:-SIGNATURE_SIZE], "TRUNCATED")
    add("telemetry_missing_crc", tel[:-4], "TRUNCATED")
    add("oversized_257", tel + bytes(257 - len(tel)), "OVERSIZED")
    add("oversized_1500", bytes(1500), "OVERSIZED")
    add("bad_magic", b"HD" + cmd[2:], "BAD_MAGIC")
    add("bad_magic_swapped", b"2H" + cmd[2:], "BAD_MAGIC")
    add("zero_bytes", bytes(60), "BAD_MAGIC")
    add("version_0", patched(cmd, 2, bytes([0])), "BAD_VERSION")
    add("version_2", patched(cmd, 2, bytes([PROTOCOL_VERSION + 1])), "BAD_VERSION")
    add("version_2_short", b"H2\x02", "TRUNCATED")
    add("version_2_four_bytes", b"H2\x02\x03", "BAD_VERSION")
    add("type_0", patched(cmd, 3, bytes([0])), "BAD_TYPE")
    add("type_5", patched(cmd, 3, bytes([5])), "BAD_TYPE")
    add("type_255", patched(cmd, 3, bytes([255])), "BAD_TYPE")
    add("command_as_telemetry_type", patched(cmd, 3, bytes([4])), "BAD_LENGTH")
    add("payload_len_off_by_one", patched(cmd, 6, struct.pack("<H", 13)), "BAD_LENGTH")
    add("payload_len_huge", patched(tel, 6, struct.pack("<H", 0xFFFF)), "BAD_LENGTH")
    add("trailing_byte", cmd + b"\x00", "BAD_LENGTH")
    add("unsigned_with_16_extra_bytes", cmd + bytes(SIGNATURE_SIZE), "BAD_LENGTH")
    add("signed_with_trailing_byte", cmd_signed + b"\x00", "BAD_LENGTH")
    add("crc_flipped", cmd[:-4] + bytes([cmd[-4] ^ 0x01]) + cmd[-3:], "BAD_CRC")
    add("payload_bit_flip", cmd[:HEADER_SIZE] + bytes([cmd[40] ^ 0x80]) + cmd[41:], "BAD_CRC")
    add("header_seq_bit_flip", cmd[:8] + bytes([cmd[8] ^ 0x04]) + cmd[9:], "BAD_CRC")
    add("signed_flag_cleared", cmd_signed[:4] + b"\x00" + cmd_signed[5:], "BAD_LENGTH")
    add("telemetry_crc_zero", tel[:-4] + bytes(4), "BAD_CRC")
    add("unsigned_command_with_key", cmd, "UNSIGNED", key=True)
    add("unsigned_telemetry_with_key", tel, "UNSIGNED", key=True)
    add("tag_bit_flip", cmd_signed[:-1] + bytes([cmd_signed[-1] ^ 0x01]), "BAD_SIGNATURE", key=True)
    add("tag_zeroed", tel_signed[:-SIGNATURE_SIZE] + bytes(SIGNATURE_SIZE), "BAD_SIGNATURE",
        key=True)  # fmt: skip
    wrong_key = _reseal(bytes(_body(cmd_signed, True)), b"not the test key")
    add("signed_with_other_key", wrong_key, "BAD_SIGNATURE", key=True)
    forged = _body(cmd_signed, True)
    forged[40:44] = struct.pack("<f", 24.0)  # new u1, CRC recomputed, old tag kept
    forged_bytes = bytes(forged) + struct.pack("<I", zlib.crc32(forged))
    add("payload_changed_crc_fixed_tag_stale", forged_bytes + cmd_signed[-SIGNATURE_SIZE:],
        "BAD_SIGNATURE", key=True)  # fmt: skip
    add("command_u1_nan", patched(cmd, 40, nan), "NON_FINITE")
    add("command_u2_inf", patched(cmd, 44, inf), "NON_FINITE")
    add("command_u1_neg_inf_signed", patched(cmd_signed, 40, ninf, signed=True), "NON_FINITE",
        key=True)  # fmt: skip
    add("command_nan_signalling", patched(cmd, 40, bytes.fromhex("0100807f")), "NON_FINITE")
    add("telemetry_theta_nan", patched(tel, 56 + 8, nan), "NON_FINITE")
    add("telemetry_battery_inf", patched(tel, 40 + 52, inf), "NON_FINITE")
    add("telemetry_i2_neg_nan", patched(tel, 40 + 40, bytes.fromhex("0000c0ff")), "NON_FINITE")
    add("hello_ack_u_max_nan", patched(ack, 40 + 20, nan), "NON_FINITE")
    add("replay_same_seq", cmd, "REPLAYED", seen=[1])
    add("replay_signed", cmd_signed, "REPLAYED", key=True, seen=[0, 1, 2])
    add("replay_too_old", cmd, "REPLAYED", seen=[65])
    add("replay_across_wrap", cmd, "REPLAYED", seen=[0xFFFFFFF0, 1])
    return [
        {"name": name, "hex": data.hex(), "decode_with_key": key, "replay_seen": seen,
         "reason": reason}
        for name, data, key, seen, reason in cases
    ]  # fmt: skip


def _replay_sequences() -> list[dict[str, Any]]:
    sequences = {
        "in_order": [0, 1, 2, 3, 4],
        "duplicates": [5, 5, 6, 5, 6, 7, 7],
        "reordered_inside_window": [10, 12, 11, 14, 13, 12, 9, 8],
        "edge_of_window": [100, 100 - 63, 100 - 64, 100 - 63, 37, 36],
        "jump_clears_window": [1, 2, 1000, 2, 999, 936, 937, 1000],
        "jump_exactly_window": [0, 64, 0, 1, 63],
        "first_seq_anything": [0xFFFFFFF0, 0xFFFFFFEF, 0xFFFFFFF0],
        "wraparound": [0xFFFFFFFC, 0xFFFFFFFD, 0xFFFFFFFE, 0, 1, 0xFFFFFFFE, 0xFFFFFFFF, 2, 0],
        "wrap_reordered": [0xFFFFFFFE, 1, 0, 0xFFFFFFFD, 0xFFFFFFC3, 0xFFFFFFC2, 0xFFFFFFC1],
        "half_space_is_old": [0, 0x80000000, 0x7FFFFFFF, 0xFFFFFFFF, 0x80000000],
    }
    out = []
    for name, seqs in sequences.items():
        window = ReplayWindow(64)
        out.append(
            {"name": name, "size": 64, "seqs": seqs, "accepted": [window.accept(s) for s in seqs]}
        )
    return out


def build() -> str:
    """The JSON text of the vector file."""
    packets = _packets()
    document = {
        "about": (
            "HD2 link protocol v1 test vectors; generated by tests/vectors/make_vectors.py, "
            "do not edit. Spec: docs/protocol.md."
        ),
        "protocol_version": PROTOCOL_VERSION,
        "test_key_hex": TEST_KEY.hex(),
        "test_key_ascii": TEST_KEY.decode("ascii"),
        "valid": _valid(packets),
        "invalid": _invalid(dict(packets)),
        "replay": _replay_sequences(),
    }
    return json.dumps(document, indent=1) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description="generate the protocol test vectors")
    parser.add_argument("--check", action="store_true", help="fail if the file is out of date")
    args = parser.parse_args()
    text = build()
    if args.check:
        if not OUT.exists() or OUT.read_text() != text:
            print(f"{OUT} is out of date: run python {Path(__file__).name}", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
