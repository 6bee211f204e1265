"""``hd2ctl emulate``: the robot emulator as a command (docs/link.md §7).

``cli.py`` wires it in with :func:`add_emulate_parser` and calls :func:`run_emulate`;
``python -m hd2ctl.robot.emulator_cli [flags]`` runs the same command on its own.

On start it prints one JSON line to stdout, ``{"event": "ready", "host": ..., "port": ...,
"control_port": ...}``, with the ports actually bound (``--port 0`` picks a free one); on exit
it prints ``{"event": "stopped", "status": {...}}``. SIGINT and SIGTERM stop it cleanly.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from hd2ctl.robot.emulator import DEFAULT_PORT, EmulatorConfig, RobotEmulator
from hd2ctl.robot.firmware import FirmwareConfig
from hd2ctl.robot.impairments import ImpairmentConfig, ImpairmentConfigError
from hd2ctl.robot.plant import PlantConfigError, PlantParams, SensorModel

_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us)?\s*$")


def _duration(text: str) -> float:
    """Seconds from '0.003', '3ms', '3000us' or '0.003s'."""
    m = _DURATION.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(f"not a duration: {text!r} (e.g. 0.003, 3ms, 3000us)")
    return float(m.group(1)) * _UNITS[m.group(2) or "s"]


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], got {text}")
    return value


def _milliseconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of milliseconds: {text!r}") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0 ms, got {text}")
    return value


def _burst(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--*-burst takes P,R (Gilbert-Elliott), got {text!r}")
    p, r = (_probability(v) for v in parts)
    return p, r


def _blackout(text: str) -> tuple[float, float]:
    parts = text.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--blackout takes START:DURATION (s), got {text!r}")
    start, duration = (_duration(v) for v in parts)
    if duration <= 0:
        raise argparse.ArgumentTypeError(f"blackout duration must be > 0, got {text!r}")
    return start, duration


def parse_key(value: str) -> bytes:
    """The HMAC key from hex digits, or from a file holding hex digits or raw bytes."""
    path = Path(value)
    if path.is_file():
        raw = path.read_bytes()
        text = raw.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = raw
    else:
        try:
            key = bytes.fromhex(value)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"--key must be hex digits or an existing file, got {value!r}"
            ) from None
    if not key:
        raise argparse.ArgumentTypeError("--key is empty")
    return key


def _add_direction(parser: argparse.ArgumentParser, d: str, what: str) -> None:
    g = parser.add_argument_group(f"{d}link impairments ({what})")
    g.add_argument(
        f"--{d}-delay-ms",
        type=_milliseconds,
        default=0.0,
        metavar="MS",
        help="fixed one-way delay, ms",
    )
    g.add_argument(
        f"--{d}-jitter-ms",
        type=_milliseconds,
        default=0.0,
        metavar="MS",
        help="uniform delay variation +-MS (order kept), ms",
    )
    g.add_argument(
        f"--{d}-loss",
        type=_probability,
        default=0.0,
        metavar="P",
        help="Bernoulli loss probability",
    )
    g.add_argument(
        f"--{d}-burst",
        type=_burst,
        default=None,
        metavar="P,R",
        help="Gilbert-Elliott burst loss: P(good->bad), P(bad->good) per packet",
    )
    g.add_argument(
        f"--{d}-dup", type=_probability, default=0.0, metavar="P", help="duplication probability"
    )
    g.add_argument(
        f"--{d}-reorder",
        type=_probability,
        default=0.0,
        metavar="P",
        help="probability that a packet is held back and overtaken",
    )
    g.add_argument(
        f"--{d}-reorder-delay-ms",
        type=_milliseconds,
        default=10.0,
        metavar="MS",
        help="how long a reordered packet is held back, ms (default 10)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``emulate``."""
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"UDP port of the robot (default {DEFAULT_PORT}; 0 = any free)",
    )
    parser.add_argument(
        "--period",
        type=_duration,
        default=0.003,
        help="robot sample period (s, or with ms/us; default 3ms)",
    )
    parser.add_argument(
        "--watchdog",
        type=_duration,
        default=0.100,
        help="watchdog time (s, or with ms/us; default 100ms)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument(
        "--plant",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="plant parameters: the [plant] table of a TOML file",
    )
    parser.add_argument(
        "--key",
        type=parse_key,
        default=None,
        metavar="HEX|FILE",
        help="HMAC shared key, hex digits or a file (then unsigned packets are dropped)",
    )
    parser.add_argument("--pwm-bits", type=int, default=8, help="PWM resolution (default 8)")
    parser.add_argument(
        "--sensors",
        choices=("hd2", "ideal"),
        default="hd2",
        help="sensor noise and quantisation (default hd2)",
    )
    parser.add_argument(
        "--spin-us",
        type=float,
        default=200.0,
        help="spin this long before each deadline instead of sleeping, us",
    )
    parser.add_argument(
        "--blackout",
        type=_blackout,
        action="append",
        default=[],
        metavar="START:DURATION",
        help="link outage in both directions, s from start (repeatable)",
    )
    parser.add_argument(
        "--control-port",
        type=int,
        default=None,
        help="UDP port of the JSON control channel on 127.0.0.1 (0 = any)",
    )
    parser.add_argument(
        "--duration",
        type=_duration,
        default=None,
        help="stop after this long (default: run until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop (motors off) when the parent process is gone, e.g. a SIGKILLed "
        "`hd2ctl serve` that embedded this emulator",
    )
    _add_direction(parser, "up", "commands, laptop -> robot")
    _add_direction(parser, "down", "telemetry, robot -> laptop")


def add_emulate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``emulate`` command to an ``add_subparsers()`` object; returns its parser."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "emulate",
        help="run the robot emulator on a UDP port",
        description="The HD2 robot emulator: firmware, plant and network impairments.",
    )
    add_arguments(parser)
    parser.set_defaults(func=run_emulate)
    return parser


def _impairment(
    args: argparse.Namespace, d: str, blackouts: list[tuple[float, float]]
) -> ImpairmentConfig:
    burst = getattr(args, f"{d}_burst")
    return ImpairmentConfig(
        delay_s=getattr(args, f"{d}_delay_ms") * 1e-3,
        jitter_s=getattr(args, f"{d}_jitter_ms") * 1e-3,
        loss=getattr(args, f"{d}_loss"),
        burst_p=burst[0] if burst else 0.0,
        burst_r=burst[1] if burst else 1.0,
        duplicate=getattr(args, f"{d}_dup"),
        reorder=getattr(args, f"{d}_reorder"),
        reorder_delay_s=getattr(args, f"{d}_reorder_delay_ms") * 1e-3,
        blackouts=tuple(blackouts),
    )


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """The EmulatorConfig the flags describe; ValueError naming the bad flag."""
    params = PlantParams.from_toml(args.plant) if args.plant is not None else PlantParams()
    sensors = SensorModel.hd2_like() if args.sensors == "hd2" else SensorModel()
    firmware = FirmwareConfig(
        period_s=args.period, watchdog_s=args.watchdog, pwm_bits=args.pwm_bits, sensors=sensors
    )
    return EmulatorConfig(
        host=args.host,
        port=args.port,
        firmware=firmware,
        params=params,
        key=args.key,
        seed=args.seed,
        uplink=_impairment(args, "up", args.blackout),
        downlink=_impairment(args, "down", args.blackout),
        control_port=args.control_port,
        spin_s=args.spin_us * 1e-6,
    )


def _watch_parent(emu: RobotEmulator, interval_s: float = 0.2) -> None:
    """Stop the emulator once the process that started it is gone (it is re-parented)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval_s)
        sys.stderr.write(f"hd2ctl emulate: the parent process (pid {parent}) is gone: stopping\n")
        emu.request_stop()

    threading.Thread(target=watch, name="hd2ctl-parent-watch", daemon=True).start()


def _print(event: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(event, default=str) + "\n")
    sys.stdout.flush()


def run_emulate(args: argparse.Namespace) -> int:
    """Run the emulator until SIGINT/SIGTERM (or ``--duration``); returns the exit status."""
    try:
        config = config_from_args(args)
    except (ValueError, PlantConfigError, ImpairmentConfigError, OSError) as exc:
        sys.stderr.write(f"hd2ctl emulate: {exc}\n")
        return 2
    emu = RobotEmulator(config)
    try:
        emu.open()
    except OSError as exc:
        sys.stderr.write(f"hd2ctl emulate: cannot bind {config.host}:{config.port}: {exc}\n")
        return 1

    def _stop(signum: int, frame: object) -> None:
        emu.request_stop()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _stop)
        signal.signal(signal.SIGTERM, _stop)
    timer = None
    if args.duration is not None:
        timer = threading.Timer(args.duration, emu.request_stop)
        timer.daemon = True
        timer.start()
    host, port = emu.address
    ctl = emu.control_address
    _print(
        {
            "event": "ready",
            "host": host,
            "port": port,
            "control_port": ctl[1] if ctl else None,
            "period_s": config.firmware.period_s,
            "watchdog_s": config.firmware.watchdog_s,
        }
    )
    if args.exit_with_parent:
        _watch_parent(emu)
    try:
        emu.run()
    finally:
        if timer is not None:
            timer.cancel()
        status = emu.status()
        emu.close()
    _print({"event": "stopped", "status": status})
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m hd2ctl.robot.emulator_cli``: the ``emulate`` command on its own."""
    parser = argparse.ArgumentParser(
        prog="hd2ctl-emulate",
        description="The HD2 robot emulator: firmware, plant and network impairments.",
    )
    add_arguments(parser)
    return run_emulate(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
