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
import itertools
import json
import random
import shutil
import struct
import subprocess
from collections import Counter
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
    HelloAckPayload,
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
from support import missing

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


# --- the sketch itself, on a simulated Arduino -----------------------------------------
#
# hd2.ino is compiled with g++ against a few stubs of the Arduino, WiFiEsp and UDP API (a
# simulated clock, the ADC at fixed values, datagrams fed from a script), then run for a
# simulated second: HELLO, a stream of commands, a lost one, a stray datagram, a wrong
# source, silence (watchdog), an e-stop. Its output datagrams are decoded with the Python
# codec and checked against docs/protocol.md. The encoders stay still (speeds 0).

_SIM_HEADERS = {
    "Arduino.h": r"""
#pragma once
#include <stdint.h>
#include <stddef.h>
#include <math.h>
#define HIGH 1
#define LOW 0
#define INPUT_PULLUP 2
#define OUTPUT 1
#define CHANGE 1
#define HEX 16
enum { A0 = 54, A1, A2, A3, A4, A5, A6, A7, A8, A9, A10, A11, A12, A13, A14, A15 };
#define F(s) (s)
void pinMode(uint8_t, uint8_t);
void digitalWrite(uint8_t, uint8_t);
int digitalRead(uint8_t);
int analogRead(uint8_t);
void analogWrite(uint8_t, int);
unsigned long micros(void);
void delay(unsigned long);
void noInterrupts(void);
void interrupts(void);
int digitalPinToInterrupt(uint8_t);
void attachInterrupt(int, void (*)(void), int);
class IPAddress {
public:
    IPAddress() : a(0) {}
    explicit IPAddress(uint32_t v) : a(v) {}
    bool operator==(const IPAddress &o) const { return a == o.a; }
    uint32_t a;
};
class HardwareSerial {
public:
    void begin(unsigned long) {}
    size_t print(const char *) { return 0; }
    size_t print(unsigned long, int = 10) { return 0; }
    size_t println(unsigned long, int = 10) { return 0; }
    size_t println(const char *) { return 0; }
};
extern HardwareSerial Serial, Serial3;
""",
    "WiFiEsp.h": r"""
#pragma once
#include "Arduino.h"
#define WL_NO_SHIELD 255
#define WL_CONNECTED 3
class WiFiEspClass {
public:
    void init(HardwareSerial *) {}
    int status() { return WL_CONNECTED; }
    int begin(const char *, const char *) { return WL_CONNECTED; }
};
extern WiFiEspClass WiFi;
""",
    "WiFiEspUdp.h": r"""
#pragma once
#include "Arduino.h"
class WiFiEspUDP {
public:
    uint8_t begin(uint16_t) { return 1; }
    int parsePacket();
    IPAddress remoteIP();
    uint16_t remotePort();
    int available();
    int read();
    int read(unsigned char *buf, size_t len);
    int beginPacket(IPAddress ip, uint16_t port);
    size_t write(const uint8_t *buf, size_t size);
    int endPacket();
};
""",
}

_SIM_MAIN = r"""
// The simulated board: stdin has "<time_us> <source> <hex>" lines (sorted), stdout gets
// "TX <time_us> <port> <hex>" for every datagram the sketch sends.
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <vector>
#include "Arduino.h"
#include "WiFiEsp.h"
#include "WiFiEspUdp.h"

HardwareSerial Serial, Serial3;
WiFiEspClass WiFi;
static uint64_t g_now = 0;
static int g_pwm[64];

void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t, uint8_t) {}
int digitalRead(uint8_t) { return 0; }
int analogRead(uint8_t pin) {
    g_now += 112;  // conversion time
    if (pin == A2) return 861;  // 4.21 V at the divider: 24.0 V battery
    if (pin == A15) return (int)(g_now % 1024);
    return 512;  // ACS712 at zero current
}
void analogWrite(uint8_t pin, int duty) { g_pwm[pin] = duty; }
unsigned long micros(void) { g_now += 4; return (unsigned long)(uint32_t)g_now; }
void delay(unsigned long ms) { g_now += 1000ull * ms; }
void noInterrupts(void) {}
void interrupts(void) {}
int digitalPinToInterrupt(uint8_t p) { return p; }
void attachInterrupt(int, void (*)(void), int) {}

struct Datagram { uint64_t t; uint32_t src; std::vector<uint8_t> bytes; };
static std::vector<Datagram> g_in;
static size_t g_next = 0;
static const Datagram *g_cur = 0;
static size_t g_pos = 0;
static std::vector<uint8_t> g_out;
static uint16_t g_out_port;

int WiFiEspUDP::parsePacket() {
    g_cur = 0;
    if (g_next < g_in.size() && g_in[g_next].t <= g_now) {
        g_cur = &g_in[g_next++];
        g_pos = 0;
        return (int)g_cur->bytes.size();
    }
    return 0;
}
IPAddress WiFiEspUDP::remoteIP() { return IPAddress(g_cur ? g_cur->src : 0); }
uint16_t WiFiEspUDP::remotePort() { return (uint16_t)(g_cur ? 50000 + g_cur->src : 0); }
int WiFiEspUDP::available() { return g_cur ? (int)(g_cur->bytes.size() - g_pos) : 0; }
int WiFiEspUDP::read() { return available() > 0 ? g_cur->bytes[g_pos++] : -1; }
int WiFiEspUDP::read(unsigned char *buf, size_t len) {
    size_t n = 0;
    while (n < len && available() > 0) buf[n++] = (unsigned char)read();
    return (int)n;
}
int WiFiEspUDP::beginPacket(IPAddress, uint16_t port) {
    g_out.clear();
    g_out_port = port;
    return 1;
}
size_t WiFiEspUDP::write(const uint8_t *buf, size_t size) {
    g_out.insert(g_out.end(), buf, buf + size);
    return size;
}
int WiFiEspUDP::endPacket() {
    printf("TX %llu %u ", (unsigned long long)g_now, (unsigned)g_out_port);
    for (size_t i = 0; i < g_out.size(); i++) printf("%02x", g_out[i]);
    printf("\n");
    return 1;
}

void setup();
void loop();

int main(int argc, char **argv) {
    static char line[4096];
    uint64_t end_us = argc > 1 ? strtoull(argv[1], 0, 10) : 1000000;
    while (fgets(line, sizeof line, stdin)) {
        Datagram d;
        char hex[2048] = "";
        unsigned long long t;
        unsigned src;
        if (sscanf(line, "%llu %u %2047s", &t, &src, hex) < 2) continue;
        d.t = t;
        d.src = src;
        for (size_t i = 0; hex[2 * i] && hex[2 * i + 1]; i++) {
            unsigned v;
            sscanf(hex + 2 * i, "%2x", &v);
            d.bytes.push_back((uint8_t)v);
        }
        g_in.push_back(d);
    }
    setup();
    printf("BOOT %llu\n", (unsigned long long)g_now);
    while (g_now < end_us) loop();
    return 0;
}
"""


@pytest.fixture(scope="module")
def sketch_sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    gcc, gxx = shutil.which("gcc"), shutil.which("g++")
    if gcc is None:
        pytest.fail("gcc is needed to check the firmware codec (apt-get install gcc)")
    if gxx is None:  # the sketch run is extra coverage; the codec checks above need only gcc
        missing("g++ (to run hd2.ino on the simulated board)", "apt-get install g++")
    work = tmp_path_factory.mktemp("sketch")
    for name, text in _SIM_HEADERS.items():
        (work / name).write_text(text)
    (work / "sim_main.cpp").write_text(_SIM_MAIN)
    (work / "hd2.cpp").write_text((FIRMWARE / "hd2.ino").read_text())
    steps = [
        [gcc, *CFLAGS, "-c", "-o", str(work / "hd2_codec.o"), str(FIRMWARE / "hd2_codec.c")],
        [gxx, "-std=gnu++11", "-Wall", "-Wextra", "-Werror", f"-I{work}", f"-I{FIRMWARE}",
         "-o", str(work / "sim"), str(work / "hd2.cpp"), str(work / "sim_main.cpp"),
         str(work / "hd2_codec.o")],
    ]  # fmt: skip
    for cmd in steps:
        build = subprocess.run(cmd, capture_output=True, text=True)
        assert build.returncode == 0, build.stderr
    return work / "sim"


LAPTOP, STRANGER = 1, 2


def _run_sketch(sim: Path, script: list[tuple[int, int, bytes]], end_us: int) -> list[str]:
    lines = "".join(f"{t} {src} {data.hex()}\n" for t, src, data in sorted(script))
    result = subprocess.run(
        [str(sim), str(end_us)], input=lines, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def _sketch_script() -> tuple[list[tuple[int, int, bytes]], dict[int, int]]:
    """HELLO at 50 ms; commands 1..25 every 10 ms (10 lost, 20 saturating, 25 an e-stop);
    a stray datagram and a stranger's command; CLEAR_ESTOP + RESET_ODOMETRY (26) and a new
    ENABLE (27) after the e-stop; a second HELLO; then silence (the watchdog)."""
    t0 = 50_000
    hello = make_hello(0, nonce=0xABCD, sample_period_us=10_000, watchdog_timeout_us=100_000,
                       timestamp_us=t0)  # fmt: skip
    script = [(t0, LAPTOP, encode(hello))]
    sent: dict[int, int] = {}  # command seq -> arrival time
    for seq in range(1, 28):
        t = t0 + 10_000 * seq + 3_000
        if seq == 10:
            continue  # lost on the way: one missed command
        flags, u = CommandFlags.ENABLE, 30.0 if seq == 20 else 6.0  # 30 V: saturates
        if seq == 25:
            flags |= CommandFlags.ESTOP
        if seq == 26:
            t += 150_000
            flags, u = CommandFlags.CLEAR_ESTOP | CommandFlags.RESET_ODOMETRY, 0.0
        if seq == 27:
            t += 180_000
        script.append((t, LAPTOP, encode(make_command(seq, u, -u, flags=flags, timestamp_us=t))))
        sent[seq] = t
    script.append((t0 + 55_000, LAPTOP, b"\x00garbage"))
    script.append((t0 + 57_000, STRANGER, encode(make_command(99, 1.0, 1.0, timestamp_us=0))))
    again = make_hello(28, nonce=0xBEEF, timestamp_us=sent[27] + 5_000)
    script.append((sent[27] + 5_000, LAPTOP, encode(again)))
    return script, sent


def test_sketch_runs_the_protocol_on_a_simulated_board(sketch_sim: Path) -> None:
    script, sent = _sketch_script()
    estop_at, clear_at = sent[25], sent[26]
    out = _run_sketch(sketch_sim, script, end_us=sent[27] + 300_000)
    assert out[0].startswith("BOOT")
    packets = [(int(t), int(port), decode(bytes.fromhex(h)))
               for _, t, port, h in (line.split() for line in out[1:])]  # fmt: skip
    assert all(port == 50000 + LAPTOP for _, port, _ in packets)  # answers the HELLO's source

    acks = [p for _, _, p in packets if isinstance(p.payload, HelloAckPayload)]
    assert len(acks) == 2
    first, second = acks[0].payload, acks[1].payload
    assert isinstance(first, HelloAckPayload) and isinstance(second, HelloAckPayload)
    assert first.nonce == 0xABCD and first.last_command_seq == NO_SEQ
    assert (first.sample_period_us, first.watchdog_timeout_us) == (10_000, 100_000)
    assert first.u_max == 24.0 and not first.capabilities & Capabilities.SIGNING
    assert acks[0].header.echo_seq == 0 and acks[0].header.echo_timestamp_us == 50_000
    assert second.nonce == 0xBEEF and second.last_command_seq == 27  # resume after 27
    session = acks[0].header.session
    assert session != 0 and acks[1].header.session == session

    telemetry = [p for _, _, p in packets if isinstance(p.payload, TelemetryPayload)]
    tel = [p.payload for p in telemetry if isinstance(p.payload, TelemetryPayload)]
    assert len(tel) > 60 and all(p.header.session == session for p in telemetry)
    indices = [p.sample_index for p in tel]
    assert indices == list(range(indices[0], indices[0] + len(tel)))
    gaps = [b.sample_time_us - a.sample_time_us for a, b in itertools.pairwise(tel)]
    assert all(abs(g - 10_000) < 1_500 for g in gaps), gaps
    assert all(abs(p.battery_v - 24.0) < 0.1 and p.state[3:5] == (0.0, 0.0) for p in tel)

    phases: Counter[str] = Counter()
    for prev, cur in itertools.pairwise(tel):  # cur reports the interval (prev, cur]
        start, end = prev.sample_time_us, cur.sample_time_us
        newest = max((s for s, t in sent.items() if t <= start), default=None)
        latched = bool(cur.status & StatusFlags.ESTOP_LATCHED)
        if newest is None or start - sent[newest] > 100_000:
            phase = "watchdog"
            assert cur.applied_command_seq == NO_SEQ and cur.u_applied == (0.0, 0.0)
            assert cur.status & StatusFlags.WATCHDOG_TRIPPED
        elif start < estop_at < end:
            phase = "estop_cut"  # cut mid-interval: a time average, no single command
            assert cur.applied_command_seq == NO_SEQ and latched and 0 < cur.u1 < 6.0
        elif estop_at <= start < clear_at:
            phase = "estop_latched"
            assert cur.applied_command_seq == NO_SEQ and latched and cur.u1 == 0.0
        elif newest == 26:
            phase = "cleared"  # a valid command without ENABLE: 0 V, but it is applied
            assert cur.applied_command_seq == 26 and not latched and cur.u1 == 0.0
            assert not cur.status & StatusFlags.MOTORS_ENABLED
        else:
            phase = "driven"
            assert cur.applied_command_seq == newest, (start, newest)
            assert cur.status & StatusFlags.MOTORS_ENABLED and not latched
            expected = 24.0 if newest == 20 else 6.0
            assert abs(cur.u1 - expected) <= 24.0 / 255 and cur.u2 == -cur.u1
            assert bool(cur.status & StatusFlags.SATURATED) == (newest == 20)
        phases[phase] += 1
    assert set(phases) == {"watchdog", "estop_cut", "estop_latched", "cleared", "driven"}
    assert sum(bool(p.status & StatusFlags.ODOMETRY_RESET) for p in tel) == 1

    last = tel[-1]
    assert last.commands_received == len(sent)  # the stranger's does not count
    assert last.commands_missed == 1  # seq 10
    assert last.commands_rejected == 2  # the garbage (BAD_MAGIC) and WRONG_SOURCE
    assert telemetry[-1].header.echo_seq == 28  # the second HELLO, the last packet accepted
    assert telemetry[-1].header.echo_timestamp_us == sent[27] + 5_000
