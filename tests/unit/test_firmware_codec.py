"""The firmware's C codec (deploy/firmware/hd2/hd2_codec.c) against the shared test vectors.

The codec and its host test program are compiled with gcc (-std=c99 -Wall -Wextra -Werror and
more) into a temporary directory; the program's line protocol (see test_codec.c) is then
driven with every vector of tests/vectors/protocol_vectors.json, both ways: C decodes the
Python-made bytes to the same fields, and C encodes the fields to the same bytes. Random
packets and random damage then check that C and Python agree beyond the vectors, down to
the DropReason of every mutated datagram.
"""

from __future__ import annotations

import importlib.util
import json
import random
import shutil
import struct
import subprocess
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from hd2ctl.link.protocol import (
    NO_SEQ,
    Capabilities,
    CommandFlags,
    DecodeError,
    Packet,
    ReplayWindow,
    StatusFlags,
    decode,
    encode,
    make_command,
    make_hello,
    make_hello_ack,
    make_telemetry,
)

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "deploy" / "firmware" / "hd2"
VECTORS: dict[str, Any] = json.loads(
    (ROOT / "tests" / "vectors" / "protocol_vectors.json").read_text()
)
KEY = bytes.fromhex(VECTORS["test_key_hex"])


def _load_make_vectors() -> ModuleType:
    path = ROOT / "tests" / "vectors" / "make_vectors.py"
    spec = importlib.util.spec_from_file_location("make_vectors", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_make_vectors = _load_make_vectors()
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wshadow", "-Wconversion",
          "-Wsign-conversion", "-O2"]  # fmt: skip


@pytest.fixture(scope="module")
def test_codec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.fail("gcc is needed to check the firmware codec (apt-get install gcc)")
    exe = tmp_path_factory.mktemp("firmware") / "test_codec"
    sources = [FIRMWARE / "test_codec.c", FIRMWARE / "hd2_codec.c"]
    build = subprocess.run(
        [gcc, *CFLAGS, "-o", str(exe), *map(str, sources)], capture_output=True, text=True
    )
    assert build.returncode == 0, build.stderr
    return exe


def _run_lines(exe: Path, lines: Iterable[str]) -> list[str]:
    script = [f"K {KEY.hex()}", *lines]
    result = subprocess.run(
        [str(exe), "--lines"], input="\n".join(script) + "\n", capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    out = result.stdout.splitlines()
    assert out[0] == "OK" and len(out) == len(script)
    return out[1:]


def _field(value: Any) -> str:
    if isinstance(value, float):
        return "f" + struct.pack("<f", value)[::-1].hex()
    return str(int(value))


def _fields(header: dict[str, Any], payload: dict[str, Any]) -> str:
    order = ("seq", "session", "timestamp_us", "echo_timestamp_us", "echo_seq", "echo_hold_us",
             "flags")  # fmt: skip
    return " ".join([*(_field(header[k]) for k in order), *map(_field, payload.values())])


def _decoded_line(vector: dict[str, Any]) -> str:
    return f"OK {vector['type']} {_fields(vector['header'], vector['payload'])}"


def _decode_cmd(data: bytes, *, with_key: bool, seen: list[int] | None = None) -> str:
    return f"D {int(with_key)} {','.join(map(str, seen)) if seen else '-'} {data.hex()}"


@pytest.fixture(scope="module")
def vector_results(test_codec: Path) -> dict[str, str]:
    """Runs every vector through the C program once; maps a check name to C's output."""
    checks: list[tuple[str, str]] = []
    for v in VECTORS["valid"]:
        data = bytes.fromhex(v["hex"])
        checks.append((f"decode:{v['name']}", _decode_cmd(data, with_key=v["signed"])))
        fields = _fields(v["header"], v["payload"])
        checks.append((f"encode:{v['name']}", f"E {int(v['signed'])} {v['type']} {fields}"))
    for v in VECTORS["invalid"]:
        data = bytes.fromhex(v["hex"])
        cmd = _decode_cmd(data, with_key=v["decode_with_key"], seen=v["replay_seen"])
        checks.append((f"invalid:{v['name']}", cmd))
    for r in VECTORS["replay"]:
        checks.append((f"replay:{r['name']}", "R " + " ".join(map(str, r["seqs"]))))
    outputs = _run_lines(test_codec, (cmd for _, cmd in checks))
    return {name: out for (name, _), out in zip(checks, outputs, strict=True)}


def test_c_codec_compiles_warning_free_and_passes_its_self_tests(test_codec: Path) -> None:
    result = subprocess.run([str(test_codec)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "all self-tests passed" in result.stdout


@pytest.mark.parametrize("vector", VECTORS["valid"], ids=lambda v: v["name"])
def test_c_decodes_python_vector_to_the_same_fields(
    vector: dict[str, Any], vector_results: dict[str, str]
) -> None:
    assert vector_results[f"decode:{vector['name']}"] == _decoded_line(vector)


@pytest.mark.parametrize("vector", VECTORS["valid"], ids=lambda v: v["name"])
def test_c_encodes_vector_fields_to_the_same_bytes(
    vector: dict[str, Any], vector_results: dict[str, str]
) -> None:
    assert vector_results[f"encode:{vector['name']}"] == vector["hex"]


@pytest.mark.parametrize("vector", VECTORS["invalid"], ids=lambda v: v["name"])
def test_c_drops_invalid_vector_with_the_same_reason(
    vector: dict[str, Any], vector_results: dict[str, str]
) -> None:
    assert vector_results[f"invalid:{vector['name']}"] == f"ERR {vector['reason']}"


@pytest.mark.parametrize("sequence", VECTORS["replay"], ids=lambda r: r["name"])
def test_c_replay_window_gives_the_same_verdicts(
    sequence: dict[str, Any], vector_results: dict[str, str]
) -> None:
    assert vector_results[f"replay:{sequence['name']}"] == "".join(
        "1" if ok else "0" for ok in sequence["accepted"]
    )


# --- beyond the vectors: random packets and random damage ------------------------------


def _f32(rng: random.Random) -> float:
    value: float = struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
    return value


def _random_packets(rng: random.Random, n: int) -> list[Packet]:
    """n packets of the four types in turn, every field drawn over its whole range."""

    def u32() -> int:
        return rng.randrange(2**32)

    def seq() -> int:
        return rng.randrange(NO_SEQ)

    def echo() -> dict[str, int]:
        return {"echo_seq": u32(), "echo_timestamp_us": rng.randrange(2**64),
                "echo_hold_us": u32(), "session": u32()}  # fmt: skip

    out: list[Packet] = []
    for i in range(n):
        ts = rng.randrange(2**64)
        if i % 4 == 0:
            flags = CommandFlags(rng.randrange(2**16))
            out.append(make_command(seq(), _f32(rng), _f32(rng), flags=flags, timestamp_us=ts,
                                    **echo()))  # fmt: skip
        elif i % 4 == 1:
            out.append(make_telemetry(
                seq(), sample_index=u32(), sample_period_us=u32(),
                sample_time_us=rng.randrange(2**64), state=[_f32(rng) for _ in range(7)],
                u_applied=(_f32(rng), _f32(rng)), battery_v=_f32(rng),
                status=StatusFlags(rng.randrange(2**16)), commands_received=u32(),
                commands_missed=u32(), commands_rejected=u32(), applied_command_seq=u32(),
                timestamp_us=ts, **echo(),
            ))  # fmt: skip
        elif i % 4 == 2:
            out.append(make_hello(seq(), nonce=u32(), sample_period_us=u32(),
                                  watchdog_timeout_us=u32(), timestamp_us=ts,
                                  session=u32()))  # fmt: skip
        else:
            out.append(make_hello_ack(
                seq(), nonce=u32(),
                firmware_version=(rng.randrange(256), rng.randrange(256), rng.randrange(256)),
                capabilities=Capabilities(u32()), sample_period_us=u32(),
                watchdog_timeout_us=u32(), u_max=_f32(rng), last_command_seq=u32(),
                timestamp_us=ts, **echo(),
            ))  # fmt: skip
    return out


def _python_view(data: bytes, *, with_key: bool, seen: list[int]) -> str:
    """What the C program should print for this datagram, computed by the Python codec."""
    window = ReplayWindow()
    for s in seen:
        window.accept(s)
    try:
        packet = decode(data, key=KEY if with_key else None, replay=window)
    except DecodeError as exc:
        return f"ERR {exc.reason.name}"
    header = {
        "seq": packet.header.seq, "session": packet.header.session,
        "timestamp_us": packet.header.timestamp_us,
        "echo_timestamp_us": packet.header.echo_timestamp_us,
        "echo_seq": packet.header.echo_seq, "echo_hold_us": packet.header.echo_hold_us,
        "flags": int(packet.header.flags),
    }  # fmt: skip
    return f"OK {packet.type.name} {_fields(header, _make_vectors.payload_fields(packet.payload))}"


def test_c_and_python_agree_on_random_packets_both_ways(test_codec: Path) -> None:
    rng = random.Random(2024)
    packets = _random_packets(rng, 400)
    cases = []
    for i, packet in enumerate(packets):
        signed = i % 2 == 1
        data = encode(packet, key=KEY if signed else None)
        view = _python_view(data, with_key=signed, seen=[])
        cases.append((_decode_cmd(data, with_key=signed), view))
        fields = view.split(" ", 2)[2]
        cases.append((f"E {int(signed)} {packet.type.name} {fields}", data.hex()))
    outputs = _run_lines(test_codec, (cmd for cmd, _ in cases))
    for (cmd, expected), got in zip(cases, outputs, strict=True):
        assert got == expected, cmd


def _mutate(rng: random.Random, data: bytes) -> bytes:
    out = bytearray(data)
    kind = rng.randrange(6)
    i = rng.randrange(len(out))
    if kind == 0:
        out[i] ^= 1 << rng.randrange(8)
    elif kind == 1:
        out[i] = rng.randrange(256)
    elif kind == 2:
        del out[i:]
    elif kind == 3:
        out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    elif kind == 4:
        out[2:4] = bytes([rng.choice([0, 1, 2]), rng.randrange(7)])  # version and type
    else:
        out = bytearray(rng.randrange(256) for _ in range(rng.randrange(300)))
    return bytes(out)


def test_c_and_python_drop_random_damage_for_the_same_reason(test_codec: Path) -> None:
    rng = random.Random(7)
    cases = []
    for i, packet in enumerate(_random_packets(rng, 1200)):
        signed, with_key = i % 3 == 0, i % 5 < 2
        data = _mutate(rng, encode(packet, key=KEY if signed else None))
        seen = [packet.header.seq] if i % 7 == 0 else []
        expected = _python_view(data, with_key=with_key, seen=seen)
        cases.append((_decode_cmd(data, with_key=with_key, seen=seen), expected))
    outputs = _run_lines(test_codec, (cmd for cmd, _ in cases))
    for (cmd, expected), got in zip(cases, outputs, strict=True):
        assert got == expected, cmd
    assert sum(expected.startswith("ERR") for _, expected in cases) > 1000
