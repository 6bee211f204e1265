"""The HD2 WiFi link protocol, version 1: binary UDP packets and their codec.

docs/protocol.md is the specification (byte offsets, units, ranges, the HELLO exchange, the
replay window, RTT from echo fields); this module and deploy/firmware/hd2/hd2_codec.c are its
two implementations, held together by tests/vectors/protocol_vectors.json.

Every packet is ``header (40 B) | payload | CRC-32 (4 B) | [HMAC-SHA256/128 tag (16 B)]``,
little-endian, fixed size per packet type::

    pkt = make_command(seq=7, u1=3.0, u2=-3.0, timestamp_us=now_us)
    data = encode(pkt, key=KEY)
    pkt2 = decode(data, key=KEY, replay=window)   # raises DecodeError(reason=DropReason...)

``decode`` raises nothing but :class:`DecodeError` for any input bytes. ``encode`` raises
``ValueError`` for a packet it cannot represent (a field out of range, a NaN or infinite
float, the reserved sequence number ``NO_SEQ``): a NaN is stopped before it is ever sent.
"""

from __future__ import annotations

import hmac
import math
import struct
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag, StrEnum
from typing import Any, ClassVar, Final, TypeAlias, TypeVar

__all__ = [
    "CRC_SIZE",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_PACKET_SIZE",
    "NO_SEQ",
    "PROTOCOL_VERSION",
    "REPLAY_WINDOW_SIZE",
    "SIGNATURE_SIZE",
    "Capabilities",
    "CommandEncoder",
    "CommandFlags",
    "CommandPayload",
    "DecodeError",
    "DropReason",
    "Header",
    "HeaderFlags",
    "HelloAckPayload",
    "HelloPayload",
    "Packet",
    "PacketType",
    "Payload",
    "ReplayWindow",
    "StatusFlags",
    "TelemetryPayload",
    "decode",
    "encode",
    "make_command",
    "make_hello",
    "make_hello_ack",
    "make_telemetry",
    "monotonic_us",
    "next_seq",
    "packet_size",
    "round_trip_us",
]

PROTOCOL_VERSION: Final = 1
MAGIC: Final = b"H2"
HEADER_SIZE: Final = 40
CRC_SIZE: Final = 4
SIGNATURE_SIZE: Final = 16  # HMAC-SHA256 truncated to its first 16 bytes
MAX_PACKET_SIZE: Final = 256  # larger datagrams are dropped unread (OVERSIZED)
NO_SEQ: Final = 0xFFFFFFFF  # "no sequence number": never sent as a packet's own seq
REPLAY_WINDOW_SIZE: Final = 64

_U32_MASK: Final = 0xFFFFFFFF
_HALF_SEQ_SPACE: Final = 0x80000000


class PacketType(IntEnum):
    """Byte 3 of the header."""

    HELLO = 1  # laptop -> robot: propose sample period and watchdog timeout
    HELLO_ACK = 2  # robot -> laptop: firmware version, capabilities, accepted values
    COMMAND = 3  # laptop -> robot, once per control tick
    TELEMETRY = 4  # robot -> laptop, once per robot sample


class HeaderFlags(IntFlag):
    """Byte 4 of the header. Unknown bits are sent as 0 and ignored on receipt."""

    SIGNED = 0x01  # a 16-byte HMAC tag follows the CRC


class CommandFlags(IntFlag):
    """COMMAND payload flags (u16)."""

    ENABLE = 0x0001  # apply u1, u2; without it the robot holds PWM at zero
    ESTOP = 0x0002  # stop now and latch ESTOP_LATCHED
    CLEAR_ESTOP = 0x0004  # release the latch; honoured only with ESTOP and ENABLE clear
    RESET_ODOMETRY = 0x0008  # set x = y = theta = 0 at the next sample boundary


class StatusFlags(IntFlag):
    """TELEMETRY payload status flags (u16)."""

    WATCHDOG_TRIPPED = 0x0001  # no valid command within the watchdog timeout: PWM is zero
    SATURATED = 0x0002  # a commanded voltage was clipped during the interval
    ESTOP_LATCHED = 0x0004  # an ESTOP was received and not yet cleared
    MOTORS_ENABLED = 0x0008  # the drivers were powered during the interval
    LOW_BATTERY = 0x0010  # battery below the firmware's low-voltage threshold
    OVERCURRENT = 0x0020  # a motor current exceeded the firmware's limit (PWM cut)
    ODOMETRY_RESET = 0x0040  # the pose was reset at the start of this interval


class Capabilities(IntFlag):
    """HELLO_ACK capabilities (u32): what this robot's firmware has."""

    SIGNING = 0x0001  # a key is configured: the robot drops unsigned packets
    ENCODERS = 0x0002
    CURRENT_SENSORS = 0x0004
    BATTERY_SENSE = 0x0008
    ODOMETRY = 0x0010


_NO_HEADER_FLAGS: Final = HeaderFlags(0)
_NO_STATUS: Final = StatusFlags(0)


class DropReason(StrEnum):
    """Why a received datagram was dropped; the values are metric label values."""

    TRUNCATED = "truncated"
    OVERSIZED = "oversized"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_TYPE = "bad_type"
    BAD_LENGTH = "bad_length"
    BAD_CRC = "bad_crc"
    BAD_SIGNATURE = "bad_signature"
    UNSIGNED = "unsigned"  # a key is configured but the packet carries no signature
    REPLAYED = "replayed"  # seq already seen, or older than the replay window
    NON_FINITE = "non_finite"  # a NaN or infinite float in the payload
    WRONG_SOURCE = "wrong_source"  # from an address other than the peer's (transport only)


class DecodeError(ValueError):
    """A datagram that is not a valid packet; ``reason`` says which check failed."""

    def __init__(self, reason: DropReason, detail: str = "") -> None:
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True, slots=True)
class Header:
    """The fields of the 40-byte header that vary per packet (magic, version, type, length
    are implied).

    seq: u32, the sender's packet counter; never ``NO_SEQ`` (see :func:`next_seq`).
    timestamp_us: u64, the sender's monotonic clock at sending, microseconds.
    echo_seq: u32, seq of the newest packet accepted from the peer, ``NO_SEQ`` when none.
    echo_timestamp_us: u64, that packet's ``timestamp_us`` (the peer's clock), 0 when none.
    echo_hold_us: u32, microseconds between receiving that packet and sending this one.
    session: u32, the robot's boot session id (from HELLO_ACK; 0 in a HELLO).
    flags: on decode, the flags as received; on encode SIGNED is set from ``key``.
    """

    seq: int
    timestamp_us: int
    echo_seq: int = NO_SEQ
    echo_timestamp_us: int = 0
    echo_hold_us: int = 0
    session: int = 0
    flags: HeaderFlags = _NO_HEADER_FLAGS

    @property
    def signed(self) -> bool:
        return bool(self.flags & HeaderFlags.SIGNED)


@dataclass(frozen=True, slots=True)
class CommandPayload:
    """COMMAND (12 bytes): motor voltages for the next sample interval.

    u1, u2: right and left motor voltages, V, float32, finite; the robot clips them to its
    supply. flags: :class:`CommandFlags`.
    """

    packet_type: ClassVar[PacketType] = PacketType.COMMAND
    u1: float
    u2: float
    flags: CommandFlags


State7: TypeAlias = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class TelemetryPayload:
    """TELEMETRY (76 bytes): one robot sample. docs/protocol.md has the table.

    ``state`` = (x, y, theta, v1, v2, i1, i2) in m, m, rad, rad/s, rad/s, A, A (the order of
    hd2ctl.types; the pose is the robot's odometry), measured at ``sample_time_us`` (u64,
    robot clock), the end of sample interval ``sample_index`` (u32). ``u_applied`` = (u1, u2),
    V: the saturated voltages applied during that interval, which came from command
    ``applied_command_seq`` (``NO_SEQ`` when no single command drove the whole interval,
    e.g. the watchdog or an e-stop stopped the motors). Counters are u32 since boot.
    """

    packet_type: ClassVar[PacketType] = PacketType.TELEMETRY
    sample_index: int
    sample_period_us: int  # u32
    sample_time_us: int
    state: State7
    u_applied: tuple[float, float]
    battery_v: float  # V
    status: StatusFlags
    commands_received: int  # valid COMMAND packets accepted
    commands_missed: int  # gaps in accepted command seqs (uplink loss)
    commands_rejected: int  # datagrams the robot dropped (any DropReason)
    applied_command_seq: int

    @property
    def x(self) -> float:
        return self.state[0]

    @property
    def y(self) -> float:
        return self.state[1]

    @property
    def theta(self) -> float:
        return self.state[2]

    @property
    def v1(self) -> float:
        return self.state[3]

    @property
    def v2(self) -> float:
        return self.state[4]

    @property
    def i1(self) -> float:
        return self.state[5]

    @property
    def i2(self) -> float:
        return self.state[6]

    @property
    def u1(self) -> float:
        return self.u_applied[0]

    @property
    def u2(self) -> float:
        return self.u_applied[1]


@dataclass(frozen=True, slots=True)
class HelloPayload:
    """HELLO (12 bytes): the laptop proposes a configuration.

    nonce: u32, random per attempt; the HELLO_ACK echoes it. sample_period_us and
    watchdog_timeout_us: u32, proposed values, 0 = keep the robot's current value.
    """

    packet_type: ClassVar[PacketType] = PacketType.HELLO
    nonce: int
    sample_period_us: int
    watchdog_timeout_us: int


@dataclass(frozen=True, slots=True)
class HelloAckPayload:
    """HELLO_ACK (28 bytes): the robot's answer to a HELLO.

    nonce: the HELLO's nonce. firmware_major/minor/patch: u8. capabilities: u32 flags.
    sample_period_us, watchdog_timeout_us: the values now in force (after clamping).
    u_max: float32 V, the largest voltage magnitude the robot will apply.
    last_command_seq: u32, the newest command seq accepted in this session (``NO_SEQ`` when
    none); the laptop continues from ``next_seq(last_command_seq)``.
    """

    packet_type: ClassVar[PacketType] = PacketType.HELLO_ACK
    nonce: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    capabilities: Capabilities
    sample_period_us: int
    watchdog_timeout_us: int
    u_max: float
    last_command_seq: int


Payload: TypeAlias = CommandPayload | TelemetryPayload | HelloPayload | HelloAckPayload


@dataclass(frozen=True, slots=True)
class Packet:
    header: Header
    payload: Payload

    @property
    def type(self) -> PacketType:
        return self.payload.packet_type


class ReplayWindow:
    """Anti-replay sliding window over u32 sequence numbers (RFC 4303 §3.4.3 style).

    ``accept(seq)`` returns True exactly once per seq: for a seq newer than any seen (the
    window slides) or for an unseen seq at most ``size - 1`` behind the newest. It returns
    False for a repeat or for a seq that fell out of the window. "Newer" is serial-number
    arithmetic (RFC 1982): seq is newer when ``(seq - newest) mod 2**32`` is in
    ``[1, 2**31)``, so the window slides across the 0xFFFFFFFF -> 0 wrap. A seq that is
    2**31 or more ahead counts as old; a sender must not jump that far. The first seq after
    construction or :meth:`reset` is always accepted.
    """

    __slots__ = ("_bitmap", "_empty", "_full", "_newest", "_size")

    def __init__(self, size: int = REPLAY_WINDOW_SIZE) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or not 1 <= size <= 4096:
            raise ValueError(f"replay window size must be an int in [1, 4096], got {size!r}")
        self._size = size
        self._full = (1 << size) - 1
        self._empty = True
        self._newest = 0
        self._bitmap = 0  # bit k set: seq (newest - k) mod 2**32 was accepted

    @property
    def size(self) -> int:
        return self._size

    @property
    def newest(self) -> int | None:
        """The newest accepted seq, None before the first."""
        return None if self._empty else self._newest

    def reset(self) -> None:
        """Forget every seq (a new session)."""
        self._empty = True
        self._newest = 0
        self._bitmap = 0

    def check(self, seq: int) -> bool:
        """Whether :meth:`accept` would take ``seq``, without changing the window."""
        return self._shift(seq) is not None

    def accept(self, seq: int) -> bool:
        """Record ``seq`` and return True, or return False for a replayed or too-old seq."""
        shift = self._shift(seq)
        if shift is None:
            return False
        if shift > 0:  # newer than the newest: slide the window by shift
            self._bitmap = ((self._bitmap << shift) | 1) & self._full if shift < self._size else 1
            self._newest = seq
            self._empty = False
        else:  # an unseen seq inside the window: mark it
            self._bitmap |= 1 << ((self._newest - seq) & _U32_MASK)
        return True

    def _shift(self, seq: int) -> int | None:
        """How far ``seq`` slides the window (> 0), 0 for an unseen seq inside it, None to drop."""
        if not 0 <= seq <= _U32_MASK:
            raise ValueError(f"sequence number must be a u32, got {seq!r}")
        if self._empty:
            return 1
        ahead = (seq - self._newest) & _U32_MASK
        if 0 < ahead < _HALF_SEQ_SPACE:
            return ahead
        behind = (self._newest - seq) & _U32_MASK  # 0 for a repeat of the newest
        if behind >= self._size or self._bitmap >> behind & 1:
            return None
        return 0


# ---------------------------------------------------------------------------------------
# Layouts. One precompiled struct per packet type covers header + payload + CRC.

_HEADER_FMT: Final = "2sBBBBHIIQQII"  # magic ver type flags rsvd len seq session ts ets eseq hold
_U32 = struct.Struct("<I")
_SIGNED_BIT: Final = 0x01

_F = TypeVar("_F", bound=IntFlag)


def _flag_table(cls: type[_F]) -> dict[int, _F]:
    """Every combination of the known bits, built once (IntFlag() is slow)."""
    bits = sum(flag.value for flag in cls)
    table: dict[int, _F] = {}
    value = 0
    while True:  # enumerate the subsets of bits
        table[value] = cls(value)
        value = (value - bits) & bits
        if value == 0:
            return table


_HEADER_FLAG_TABLE: Final = {v: HeaderFlags(v) for v in range(256)}
_COMMAND_FLAG_TABLE: Final = _flag_table(CommandFlags)
_STATUS_FLAG_TABLE: Final = _flag_table(StatusFlags)


def _command_flags(value: int) -> CommandFlags:
    flags = _COMMAND_FLAG_TABLE.get(value)
    return CommandFlags(value) if flags is None else flags


def _status_flags(value: int) -> StatusFlags:
    flags = _STATUS_FLAG_TABLE.get(value)
    return StatusFlags(value) if flags is None else flags


def _require_finite(packet_type: PacketType, names: Sequence[str], values: Sequence[float]) -> None:
    for name, value in zip(names, values, strict=True):
        if not math.isfinite(value):
            raise ValueError(f"{packet_type.name}.{name} must be finite, got {value!r}")


_T = TypeVar("_T")


def _builder(cls: type[_T]) -> Callable[..., _T]:
    """A positional constructor for a frozen slotted dataclass that skips its ``__init__``.

    A frozen dataclass's ``__init__`` goes through ``object.__setattr__`` for every field,
    which costs decode about half its time. This writes the slots directly, in straight-line
    code generated the way ``dataclasses`` generates ``__init__``; the object is the same
    (tests/unit/test_protocol.py checks equality with the normal constructor). Only for
    values the decoder has already validated.
    """
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    args = ", ".join(f"v{i}" for i in range(len(names)))
    sets = "".join(f"    set{i}(obj, v{i})\n" for i in range(len(names)))
    source = f"def build({args}):\n    obj = new(cls)\n{sets}    return obj\n"
    namespace: dict[str, Any] = {"new": object.__new__, "cls": cls}
    namespace.update({f"set{i}": getattr(cls, name).__set__ for i, name in enumerate(names)})
    exec(source, namespace)
    build: Callable[..., _T] = namespace["build"]
    return build


def _command_fields(p: CommandPayload) -> tuple[float | int, ...]:
    u1, u2 = p.u1, p.u2
    if not math.isfinite(u1 + u2):
        _require_finite(PacketType.COMMAND, ("u1", "u2"), (u1, u2))
    return (u1, u2, p.flags, 0)


def _command_payload(f: tuple[Any, ...]) -> CommandPayload:
    return _build_command(f[12], f[13], _command_flags(f[14]))


_TELEMETRY_FLOATS: Final = ("x", "y", "theta", "v1", "v2", "i1", "i2", "u1", "u2", "battery_v")


def _telemetry_fields(p: TelemetryPayload) -> tuple[float | int, ...]:
    floats = (*p.state, *p.u_applied, p.battery_v)
    if len(floats) != 10:
        raise ValueError(
            f"TELEMETRY needs 7 states and 2 voltages, got {len(p.state)} and {len(p.u_applied)}"
        )
    if not math.isfinite(sum(floats)):
        _require_finite(PacketType.TELEMETRY, _TELEMETRY_FLOATS, floats)
    return (
        p.sample_index,
        p.sample_period_us,
        p.sample_time_us,
        *floats,
        p.status,
        0,
        p.commands_received,
        p.commands_missed,
        p.commands_rejected,
        p.applied_command_seq,
    )


def _telemetry_payload(f: tuple[Any, ...]) -> TelemetryPayload:
    # f[12:15] index, period, time; f[15:22] state; f[22:24] u; f[24] battery; f[25] status;
    # f[26] reserved; f[27:31] received, missed, rejected, applied_command_seq
    return _build_telemetry(
        f[12], f[13], f[14], f[15:22], f[22:24], f[24], _status_flags(f[25]),
        f[27], f[28], f[29], f[30],
    )  # fmt: skip


def _hello_fields(p: HelloPayload) -> tuple[float | int, ...]:
    return (p.nonce, p.sample_period_us, p.watchdog_timeout_us)


def _hello_payload(f: tuple[Any, ...]) -> HelloPayload:
    return _build_hello(f[12], f[13], f[14])


def _hello_ack_fields(p: HelloAckPayload) -> tuple[float | int, ...]:
    if not math.isfinite(p.u_max):
        _require_finite(PacketType.HELLO_ACK, ("u_max",), (p.u_max,))
    return (
        p.nonce,
        p.firmware_major,
        p.firmware_minor,
        p.firmware_patch,
        0,
        p.capabilities,
        p.sample_period_us,
        p.watchdog_timeout_us,
        p.u_max,
        p.last_command_seq,
    )


def _hello_ack_payload(f: tuple[Any, ...]) -> HelloAckPayload:
    nonce, major, minor, patch, _reserved, caps, period, watchdog, u_max, last = f[12:22]
    return _build_hello_ack(
        nonce,
        major,
        minor,
        patch,
        Capabilities(caps),
        period,
        watchdog,
        u_max,
        last,
    )


class _Layout:
    """One packet type's wire layout; the sizes are precomputed for the decoder."""

    __slots__ = (
        "body", "crc_at", "float_fields", "from_fields", "packet_type",
        "payload_size", "signed_size", "size", "to_fields", "whole",
    )  # fmt: skip

    def __init__(
        self,
        packet_type: PacketType,
        payload_fmt: str,
        float_fields: slice,
        to_fields: Callable[..., tuple[float | int, ...]],
        from_fields: Callable[[tuple[Any, ...]], Payload],
    ) -> None:
        self.packet_type = packet_type
        self.float_fields = float_fields  # where the payload's floats sit in the unpacked tuple
        self.to_fields = to_fields
        self.from_fields = from_fields
        self.body = struct.Struct("<" + _HEADER_FMT + payload_fmt)  # header + payload
        self.whole = struct.Struct("<" + _HEADER_FMT + payload_fmt + "I")  # ... + CRC
        self.payload_size = self.body.size - HEADER_SIZE
        self.crc_at = self.body.size
        self.size = self.whole.size  # an unsigned packet
        self.signed_size = self.size + SIGNATURE_SIZE


_build_header = _builder(Header)
_build_packet = _builder(Packet)
_build_command = _builder(CommandPayload)
_build_telemetry = _builder(TelemetryPayload)
_build_hello = _builder(HelloPayload)
_build_hello_ack = _builder(HelloAckPayload)

_LAYOUTS: Final = {
    PacketType.HELLO: _Layout(PacketType.HELLO, "III", slice(0, 0), _hello_fields, _hello_payload),
    PacketType.HELLO_ACK: _Layout(
        PacketType.HELLO_ACK, "IBBBBIIIfI", slice(20, 21), _hello_ack_fields, _hello_ack_payload
    ),
    PacketType.COMMAND: _Layout(
        PacketType.COMMAND, "ffHH", slice(12, 14), _command_fields, _command_payload
    ),
    PacketType.TELEMETRY: _Layout(
        PacketType.TELEMETRY,
        "IIQ" + "f" * 10 + "HHIIII",
        slice(15, 25),
        _telemetry_fields,
        _telemetry_payload,
    ),
}
_LAYOUT_BY_CODE: Final = {int(t): layout for t, layout in _LAYOUTS.items()}
_LAYOUT_BY_PAYLOAD: Final[dict[type, _Layout]] = {
    CommandPayload: _LAYOUTS[PacketType.COMMAND],
    TelemetryPayload: _LAYOUTS[PacketType.TELEMETRY],
    HelloPayload: _LAYOUTS[PacketType.HELLO],
    HelloAckPayload: _LAYOUTS[PacketType.HELLO_ACK],
}


def packet_size(packet_type: PacketType, *, signed: bool = False) -> int:
    """The exact datagram size of a packet of this type."""
    layout = _LAYOUTS[packet_type]
    return layout.signed_size if signed else layout.size


def _check_key(key: bytes | None) -> None:
    if key is not None and (not isinstance(key, bytes | bytearray) or len(key) == 0):
        raise ValueError("an HMAC key must be non-empty bytes")


def _sign(key: bytes, data: bytes | memoryview) -> bytes:
    return hmac.digest(key, data, "sha256")[:SIGNATURE_SIZE]


# ---------------------------------------------------------------------------------------
# The codec.


def encode(packet: Packet, *, key: bytes | None = None) -> bytes:
    """The datagram for ``packet``; signed (HMAC-SHA256/128) when ``key`` is given.

    Raises ValueError for a field out of its range, a non-finite float, ``seq == NO_SEQ``
    or an empty key.
    """
    header = packet.header
    payload = packet.payload
    layout = _LAYOUT_BY_PAYLOAD.get(type(payload))
    if layout is None:
        raise ValueError(f"not a protocol payload: {type(payload).__name__}")
    if header.seq == NO_SEQ:
        raise ValueError("seq 0xFFFFFFFF is reserved (NO_SEQ); use next_seq() to advance")
    _check_key(key)
    flags = int(header.flags) & ~_SIGNED_BIT
    if key is not None:
        flags |= _SIGNED_BIT
    payload_fields = layout.to_fields(payload)
    try:
        body = layout.body.pack(
            MAGIC,
            PROTOCOL_VERSION,
            layout.packet_type,
            flags,
            0,
            layout.payload_size,
            header.seq,
            header.session,
            header.timestamp_us,
            header.echo_timestamp_us,
            header.echo_seq,
            header.echo_hold_us,
            *payload_fields,
        )
    except (struct.error, OverflowError, TypeError) as exc:
        raise ValueError(f"cannot encode {layout.packet_type.name}: {exc}") from None
    data = body + _U32.pack(zlib.crc32(body))
    if key is not None:
        data += _sign(key, data)
    return data


def decode(
    data: bytes | bytearray | memoryview,
    *,
    key: bytes | None = None,
    replay: ReplayWindow | None = None,
) -> Packet:
    """Parse and verify one datagram; raise :class:`DecodeError` on the first failed check.

    The checks run in this order (docs/protocol.md, "Receiving"): size cap, magic, version,
    header size, type, payload length, datagram length, CRC, signature (when ``key`` is
    given: an unsigned packet is UNSIGNED; without a key a tag is not checked), finite
    floats, and last the replay window (so only a fully valid packet consumes its seq).
    """
    if type(data) is not bytes:
        data = bytes(data)
    if key is not None:
        _check_key(key)
    n = len(data)
    if n > MAX_PACKET_SIZE:
        raise DecodeError(DropReason.OVERSIZED, f"{n} bytes > {MAX_PACKET_SIZE}")
    if n < 4:
        raise DecodeError(DropReason.TRUNCATED, f"{n} bytes")
    if data[:2] != MAGIC:
        raise DecodeError(DropReason.BAD_MAGIC, data[:2].hex())
    if data[2] != PROTOCOL_VERSION:
        raise DecodeError(DropReason.BAD_VERSION, f"version {data[2]}")
    if n < HEADER_SIZE:
        raise DecodeError(DropReason.TRUNCATED, f"{n} bytes < header {HEADER_SIZE}")
    layout = _LAYOUT_BY_CODE.get(data[3])
    if layout is None:
        raise DecodeError(DropReason.BAD_TYPE, f"type {data[3]}")
    payload_len = data[6] | data[7] << 8
    if payload_len != layout.payload_size:
        raise DecodeError(
            DropReason.BAD_LENGTH,
            f"{layout.packet_type.name} payload length {payload_len} != {layout.payload_size}",
        )
    flags = data[4]
    signed = flags & _SIGNED_BIT
    expected = layout.signed_size if signed else layout.size
    if n != expected:
        reason = DropReason.TRUNCATED if n < expected else DropReason.BAD_LENGTH
        raise DecodeError(reason, f"{n} bytes, {layout.packet_type.name} needs {expected}")
    values = layout.whole.unpack_from(data)
    if zlib.crc32(data[: layout.crc_at]) != values[-1]:
        raise DecodeError(DropReason.BAD_CRC)
    if key is not None:
        if not signed:
            raise DecodeError(DropReason.UNSIGNED)
        tag_at = layout.size
        if not hmac.compare_digest(_sign(key, data[:tag_at]), data[tag_at:]):
            raise DecodeError(DropReason.BAD_SIGNATURE)
    floats = values[layout.float_fields]
    if floats and not math.isfinite(sum(floats)):
        raise DecodeError(DropReason.NON_FINITE, f"{layout.packet_type.name} {floats}")
    seq = values[6]
    if replay is not None and not replay.accept(seq):
        raise DecodeError(DropReason.REPLAYED, f"seq {seq}")
    header = _build_header(
        seq, values[8], values[10], values[9], values[11], values[7], _HEADER_FLAG_TABLE[flags]
    )
    return _build_packet(header, layout.from_fields(values))


class CommandEncoder:
    """COMMAND packets encoded in place: one preallocated datagram buffer that every
    :meth:`encode` overwrites (header, payload, CRC and, with a key, the signature: one
    ``struct.pack_into``, no Header, payload or Packet object). The bytes are those of
    :func:`encode` of the same :func:`make_command` (tests/unit/test_protocol.py checks it).
    The buffer is reused: the caller sends it before the next :meth:`encode` (an asyncio
    datagram transport copies what it cannot send at once; the simulated one copies too).
    """

    __slots__ = (
        "_body", "_buf", "_crc_at", "_crc_view", "_key", "_payload_size", "_signed",
        "_signed_view", "_size",
    )  # fmt: skip

    def __init__(self, key: bytes | None = None) -> None:
        _check_key(key)
        layout = _LAYOUTS[PacketType.COMMAND]
        self._key = key
        self._size = layout.size
        self._crc_at = layout.crc_at
        self._payload_size = layout.payload_size
        self._signed = _SIGNED_BIT if key is not None else 0
        self._buf = bytearray(layout.signed_size if key is not None else layout.size)
        self._body = layout.body
        # views made once: what the CRC covers, what the signature covers
        self._crc_view = memoryview(self._buf)[: self._crc_at]
        self._signed_view = memoryview(self._buf)[: self._size]

    def encode(
        self,
        seq: int,
        u1: float,
        u2: float,
        flags: int,
        *,
        timestamp_us: int,
        echo_seq: int = NO_SEQ,
        echo_timestamp_us: int = 0,
        echo_hold_us: int = 0,
        session: int = 0,
    ) -> bytearray:
        """The datagram of one COMMAND (the encoder's own buffer, valid until the next call).
        Raises ValueError as :func:`encode` does (a non-finite voltage, a field out of range,
        ``seq == NO_SEQ``)."""
        if seq == NO_SEQ:
            raise ValueError("seq 0xFFFFFFFF is reserved (NO_SEQ); use next_seq() to advance")
        if not math.isfinite(u1 + u2):
            _require_finite(PacketType.COMMAND, ("u1", "u2"), (u1, u2))
        buf = self._buf
        try:
            self._body.pack_into(
                buf, 0, MAGIC, PROTOCOL_VERSION, PacketType.COMMAND, self._signed, 0,
                self._payload_size, seq, session, timestamp_us, echo_timestamp_us, echo_seq,
                echo_hold_us, u1, u2, flags, 0,
            )  # fmt: skip
        except (struct.error, OverflowError, TypeError) as exc:
            raise ValueError(f"cannot encode COMMAND: {exc}") from None
        _U32.pack_into(buf, self._crc_at, zlib.crc32(self._crc_view))
        if self._key is not None:
            buf[self._size :] = _sign(self._key, self._signed_view)
        return buf


# ---------------------------------------------------------------------------------------
# Helpers.


def monotonic_us() -> int:
    """This process's monotonic clock in microseconds (for ``timestamp_us``)."""
    return time.monotonic_ns() // 1000


def next_seq(seq: int) -> int:
    """The seq after ``seq``: +1 modulo 2**32, skipping the reserved ``NO_SEQ``."""
    nxt = (seq + 1) & _U32_MASK
    return 0 if nxt == NO_SEQ else nxt


def round_trip_us(header: Header, received_at_us: int) -> int | None:
    """RTT = now - echo_timestamp - hold (docs/protocol.md, "Round-trip time").

    ``header`` is from a packet the peer sent, ``received_at_us`` is this side's monotonic
    clock at its reception (the same clock that stamped the echoed packet). None when the
    packet echoes nothing.
    """
    if header.echo_seq == NO_SEQ:
        return None
    return received_at_us - header.echo_timestamp_us - header.echo_hold_us


def make_command(
    seq: int,
    u1: float,
    u2: float,
    *,
    flags: CommandFlags = CommandFlags.ENABLE,
    timestamp_us: int | None = None,
    echo_seq: int = NO_SEQ,
    echo_timestamp_us: int = 0,
    echo_hold_us: int = 0,
    session: int = 0,
) -> Packet:
    """A COMMAND packet; ``timestamp_us`` defaults to :func:`monotonic_us`."""
    ts = monotonic_us() if timestamp_us is None else timestamp_us
    header = Header(seq, ts, echo_seq, echo_timestamp_us, echo_hold_us, session)
    return Packet(header, CommandPayload(float(u1), float(u2), CommandFlags(flags)))


def make_telemetry(
    seq: int,
    *,
    sample_index: int,
    sample_period_us: int,
    sample_time_us: int,
    state: Sequence[float],
    u_applied: Sequence[float],
    battery_v: float,
    status: StatusFlags = _NO_STATUS,
    commands_received: int = 0,
    commands_missed: int = 0,
    commands_rejected: int = 0,
    applied_command_seq: int = NO_SEQ,
    timestamp_us: int | None = None,
    echo_seq: int = NO_SEQ,
    echo_timestamp_us: int = 0,
    echo_hold_us: int = 0,
    session: int = 0,
) -> Packet:
    """A TELEMETRY packet; ``state`` is (x, y, theta, v1, v2, i1, i2), ``u_applied`` (u1, u2)."""
    if len(state) != 7 or len(u_applied) != 2:
        raise ValueError(
            f"state needs 7 values and u_applied 2, got {len(state)} and {len(u_applied)}"
        )
    ts = monotonic_us() if timestamp_us is None else timestamp_us
    header = Header(seq, ts, echo_seq, echo_timestamp_us, echo_hold_us, session)
    x, y, theta, v1, v2, i1, i2 = (float(v) for v in state)
    payload = TelemetryPayload(
        sample_index,
        sample_period_us,
        sample_time_us,
        (x, y, theta, v1, v2, i1, i2),
        (float(u_applied[0]), float(u_applied[1])),
        float(battery_v),
        StatusFlags(status),
        commands_received,
        commands_missed,
        commands_rejected,
        applied_command_seq,
    )
    return Packet(header, payload)


def make_hello(
    seq: int,
    *,
    nonce: int,
    sample_period_us: int = 0,
    watchdog_timeout_us: int = 0,
    timestamp_us: int | None = None,
    session: int = 0,
) -> Packet:
    """A HELLO packet; 0 for a period or timeout keeps the robot's current value."""
    ts = monotonic_us() if timestamp_us is None else timestamp_us
    header = Header(seq, ts, session=session)
    return Packet(header, HelloPayload(nonce, sample_period_us, watchdog_timeout_us))


def make_hello_ack(
    seq: int,
    *,
    nonce: int,
    firmware_version: tuple[int, int, int],
    capabilities: Capabilities,
    sample_period_us: int,
    watchdog_timeout_us: int,
    u_max: float,
    last_command_seq: int = NO_SEQ,
    session: int,
    timestamp_us: int | None = None,
    echo_seq: int = NO_SEQ,
    echo_timestamp_us: int = 0,
    echo_hold_us: int = 0,
) -> Packet:
    """A HELLO_ACK packet (what the robot, or the emulator, answers to a HELLO)."""
    ts = monotonic_us() if timestamp_us is None else timestamp_us
    header = Header(seq, ts, echo_seq, echo_timestamp_us, echo_hold_us, session)
    major, minor, patch = firmware_version
    payload = HelloAckPayload(
        nonce,
        major,
        minor,
        patch,
        Capabilities(capabilities),
        sample_period_us,
        watchdog_timeout_us,
        float(u_max),
        last_command_seq,
    )
    return Packet(header, payload)
