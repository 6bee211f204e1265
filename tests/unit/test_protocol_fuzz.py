"""Property tests of the link codec: arbitrary bytes and mutations never get past decode."""

from __future__ import annotations

from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hd2ctl.link.protocol import (
    MAGIC,
    NO_SEQ,
    PROTOCOL_VERSION,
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
    ReplayWindow,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
)

KEY = b"fuzz-key-fuzz-key-fuzz-key-32byt"
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
u64 = st.integers(0, 2**64 - 1)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)

headers = st.builds(
    Header,
    seq=st.integers(0, NO_SEQ - 1),
    timestamp_us=u64,
    echo_seq=u32,
    echo_timestamp_us=u64,
    echo_hold_us=u32,
    session=u32,
)
payloads: st.SearchStrategy[Any] = st.one_of(
    st.builds(CommandPayload, f32, f32, st.builds(CommandFlags, u16)),
    st.builds(
        TelemetryPayload,
        u32,
        u32,
        u64,
        st.tuples(f32, f32, f32, f32, f32, f32, f32),
        st.tuples(f32, f32),
        f32,
        st.builds(StatusFlags, u16),
        u32,
        u32,
        u32,
        u32,
    ),
    st.builds(HelloPayload, u32, u32, u32),
    st.builds(HelloAckPayload, u32, u8, u8, u8, st.builds(Capabilities, u32), u32, u32, f32, u32),
)
packets = st.builds(Packet, headers, payloads)


def _decode_or_reason(data: bytes, **kw: Any) -> Packet | DropReason:
    try:
        return decode(data, **kw)
    except DecodeError as exc:
        assert isinstance(exc.reason, DropReason)
        return exc.reason


@FUZZ
@given(st.binary(max_size=300), st.sampled_from([None, KEY]))
def test_random_bytes_only_ever_raise_decode_error(data: bytes, key: bytes | None) -> None:
    _decode_or_reason(data, key=key, replay=ReplayWindow())


@FUZZ
@given(st.integers(1, 4), u8, st.integers(0, 0xFFFF), st.binary(min_size=0, max_size=200))
def test_random_bytes_behind_a_plausible_header_only_raise_decode_error(
    packet_type: int, flags: int, length: int, rest: bytes
) -> None:
    prefix = MAGIC + bytes([PROTOCOL_VERSION, packet_type, flags, 0]) + length.to_bytes(2, "little")
    _decode_or_reason(prefix + rest, key=KEY if flags & 1 else None)


@FUZZ
@given(packets, st.sampled_from([None, KEY]))
def test_any_packet_round_trips(packet: Packet, key: bytes | None) -> None:
    decoded = decode(encode(packet, key=key), key=key)
    assert decoded.payload == packet.payload
    assert decoded.header.seq == packet.header.seq
    assert decoded.header.signed == (key is not None)


@st.composite
def _mutations(draw: st.DrawFn) -> tuple[bytes, bytes]:
    """A valid signed packet and a different byte string derived from it."""
    original = encode(draw(packets), key=KEY)
    data = bytearray(original)
    kind = draw(st.sampled_from(["bit", "byte", "truncate", "extend", "delete", "insert"]))
    i = draw(st.integers(0, len(data) - 1))
    if kind == "bit":
        data[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "byte":
        data[i] = draw(u8.filter(lambda b: b != original[i]))
    elif kind == "truncate":
        del data[i:]
    elif kind == "extend":
        data += draw(st.binary(min_size=1, max_size=40))
    elif kind == "delete":
        del data[i]
    else:
        data.insert(i, draw(u8))
    return original, bytes(data)


@FUZZ
@given(_mutations())
def test_mutated_signed_packet_never_decodes(case: tuple[bytes, bytes]) -> None:
    original, mutated = case
    assert mutated != original
    assert isinstance(_decode_or_reason(mutated, key=KEY), DropReason)


@FUZZ
@given(packets, st.integers(0, 10_000), u8)
def test_single_byte_change_of_unsigned_packet_is_detected(
    packet: Packet, where: int, xor: int
) -> None:
    data = bytearray(encode(packet))
    data[where % len(data)] ^= xor or 1
    assert isinstance(_decode_or_reason(bytes(data)), DropReason)


@FUZZ
@given(packets)
def test_signed_flag_cannot_be_stripped(packet: Packet) -> None:
    data = bytearray(encode(packet, key=KEY))
    data[4] &= ~int(HeaderFlags.SIGNED)
    assert _decode_or_reason(bytes(data[:-16]), key=KEY) is DropReason.BAD_CRC  # CRC covers it


class _ReferenceWindow:
    """The replay window's definition, written the slow obvious way."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.newest: int | None = None
        self.seen: set[int] = set()

    def accept(self, seq: int) -> bool:
        if self.newest is None or 0 < (seq - self.newest) % 2**32 < 2**31:
            self.newest = seq
            self.seen = {s for s in self.seen if (seq - s) % 2**32 < self.size} | {seq}
            return True
        if (self.newest - seq) % 2**32 >= self.size or seq in self.seen:
            return False
        self.seen.add(seq)
        return True


@FUZZ
@given(
    st.integers(1, 80),
    u32,
    st.lists(st.integers(-100, 100) | st.integers(-(2**32), 2**32), max_size=60),
)
def test_replay_window_matches_its_definition(size: int, start: int, steps: list[int]) -> None:
    window, reference = ReplayWindow(size), _ReferenceWindow(size)
    seq = start
    for step in steps:
        seq = (seq + step) % 2**32
        assert window.accept(seq) == reference.accept(seq), seq
        assert window.newest == reference.newest
