"""``hd2ctl serve``: the composition root of the live service (docs/deploy.md).

Loads the configuration (file < HD2CTL_* environment < flags), starts the robot emulator as a
child process when no robot address is configured (it then speaks the same UDP protocol on
loopback; being a process of its own it has its own core and GIL), starts the control
thread, the recorder, the 3D viewer and the HTTP server, and on SIGINT/SIGTERM stops them in
the safe order: HTTP first, then the control thread (which commands zero volts), then the
emulator.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hd2ctl.config import ConfigError, ServiceConfig, env_settings, load_config, parse_address

if TYPE_CHECKING:
    from hd2ctl.api.client import ControlClient

log = logging.getLogger("hd2ctl")


def add_serve_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "serve", help="run the control service (embedded emulator when no --robot)"
    )
    p.add_argument("--config", metavar="FILE", help="TOML configuration file")
    p.add_argument("--host", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (default 8000)")
    p.add_argument("--period", type=float, metavar="SECONDS", help="control period T")
    p.add_argument("--robot", metavar="HOST:PORT", help="the robot; none = embedded emulator")
    p.add_argument("--record-dir", metavar="DIR", help="where recordings go")
    p.add_argument("--no-record", action="store_true", help="do not record runs")
    p.add_argument("--viewer-port", type=int, help="3D viewer port (0 = off)")
    p.add_argument(
        "--foxglove-port", type=int, help="live Foxglove WebSocket bridge port (0 = off)"
    )
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the configuration in force (file < environment < flags; secrets hidden) "
        "as JSON and exit",
    )
    p.set_defaults(func=run_serve)
    return p


def _overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    return {
        "service": {
            "host": args.host,
            "port": args.port,
            "period": args.period,
            "record_dir": args.record_dir,
            "record": False if args.no_record else None,
            "viewer_port": args.viewer_port,
            "foxglove_port": args.foxglove_port,
            "log_level": args.log_level,
        },
        "robot": {"address": args.robot},
    }


class EmbeddedEmulator:
    """``hd2ctl emulate`` as a child process on a free loopback port."""

    def __init__(self, config: ServiceConfig) -> None:
        e = config.emulator
        cmd = [
            sys.executable,
            "-m",
            "hd2ctl.cli",
            "emulate",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--control-port",
            "0",
            "--exit-with-parent",
            "--period",
            repr(config.service.period),
            "--watchdog",
            repr(config.robot.watchdog),
            "--seed",
            str(e.seed),
            "--down-delay-ms",
            repr(e.down_delay_ms),
            "--up-delay-ms",
            repr(e.up_delay_ms),
            "--down-loss",
            repr(e.down_loss),
            "--up-loss",
            repr(e.up_loss),
        ]
        if e.plant:
            cmd += ["--plant", e.plant]
        with contextlib.ExitStack() as secret:
            if config.robot.key:
                # a file only this user can read, gone once the emulator has read it: on the
                # command line the key would show in `ps` and /proc/PID/cmdline to everyone
                tmp = Path(secret.enter_context(tempfile.TemporaryDirectory(prefix="hd2ctl-")))
                key_file = tmp / "key"
                key_file.touch(mode=0o600)
                key_file.write_text(config.robot.key, encoding="ascii")
                cmd += ["--key", str(key_file)]
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
            assert self.proc.stdout is not None
            line = self.proc.stdout.readline()  # "ready": the key has been read
        try:
            ready = json.loads(line)
            self.address: tuple[str, int] = ("127.0.0.1", int(ready["port"]))
            self.control_port: int | None = ready.get("control_port")
        except (ValueError, KeyError, TypeError):
            self.stop()
            raise RuntimeError(f"the embedded emulator did not start: {line!r}") from None
        log.info("embedded emulator (pid %d) on 127.0.0.1:%d", self.proc.pid, self.address[1])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        log.info("embedded emulator stopped")


def run_serve(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config, overrides=_overrides(args))
        from_env = env_settings(os.environ)
    except ConfigError as exc:
        print(f"hd2ctl serve: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(config.public(), indent=2))
        return 0
    logging.basicConfig(
        level=config.service.log_level.upper(),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
    )
    flags = _overrides(args)
    for s in from_env:
        secret = s.path in (("service", "token"), ("robot", "key"))
        flag = len(s.path) == 2 and flags.get(s.path[0], {}).get(s.path[1]) is not None
        log.info(
            "%s sets %s%s%s",
            s.var,
            ".".join(s.path),
            "" if secret else f" = {s.value!r}",
            " (a command-line flag overrides it)" if flag else "",
        )
    log.info(
        "geometry given to the identifier and the controllers: r = %g m (sprocket radius), "
        "R = %g m (half track width)",
        config.robot.r,
        config.robot.R,
    )
    sys.setswitchinterval(config.service.switch_interval)
    t_start = time.monotonic()
    with ExitStack() as stack:
        if config.robot.address:
            robot = parse_address(config.robot.address)
            log.info("robot at %s:%d", *robot)
        else:
            emulator = EmbeddedEmulator(config)
            stack.callback(emulator.stop)
            robot = emulator.address
        return _serve(config, robot, stack, t_start)


def _with_network_token(config: ServiceConfig) -> ServiceConfig:
    """Off loopback, write endpoints need a token: the configured one, or a random one made
    now and printed once (as Jupyter does), unless service.unauthenticated_writes says not."""
    svc = config.service
    if svc.token or is_loopback(svc.host):
        return config
    if svc.unauthenticated_writes:
        log.warning(
            "service.unauthenticated_writes is set: anyone who reaches %s can drive the robot",
            svc.host,
        )
        return config
    token = secrets.token_urlsafe(24)
    print(
        f"hd2ctl serve: HTTP is bound to {svc.host} with no token configured, so write "
        f"endpoints need this one (generated; set service.token or HD2CTL_TOKEN to choose "
        f"one): {token}",
        file=sys.stderr,
        flush=True,
    )
    return config.model_copy(update={"service": svc.model_copy(update={"token": token})})


def _make_server_class() -> Any:
    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn's server without its signal capture: it re-raises the signal after
        shutting down, which would kill the process before the control thread had commanded
        zero volts. serve.py installs its own handlers instead."""

        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:
            yield

    return Server


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps a server on this machine: "localhost" or a loopback
    address (all of 127.0.0.0/8, ::1). Any other name counts as the network: it could
    resolve to anything."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


READY_WAIT_WARN_S = 5.0


def _announce_ready(server: Any, service: ControlClient, t0: float, done: threading.Event) -> None:
    """Log "ready" once HTTP listens and a start would be accepted (the control process's
    ``start_refusal`` is null: link OK with a sample received); say what it waits for when
    that takes READY_WAIT_WARN_S longer than HTTP."""
    from hd2ctl.api.client import ControlProcessError

    warned = False
    http_up: float | None = None
    while not done.wait(0.02):
        if not server.started:
            continue
        http_up = time.monotonic() if http_up is None else http_up
        try:
            refusal = service.status().start_refusal
        except ControlProcessError:  # no snapshot from the control process yet
            refusal = "no status from the control process"
        if refusal is None:
            sock = server.servers[0].sockets[0]
            host, port = sock.getsockname()[:2]
            url = f"http://{f'[{host}]' if ':' in host else host}:{port}"
            log.info(
                "ready in %.1f s: dashboard %s/  API docs %s/docs",
                time.monotonic() - t0,
                url,
                url,
            )
            return
        if not warned and time.monotonic() - http_up > READY_WAIT_WARN_S:
            log.warning("HTTP is up, but a start would be refused (%s): waiting", refusal)
            warned = True


def _unix_origin(service: ControlClient) -> Callable[[], int]:
    """The Unix time, ns, of the control process's service time 0 (read once, from its
    monotonic clock origin: the same machine's clock), as the recordings stamp messages."""
    cached: list[int] = []

    def origin() -> int:
        if not cached:
            lag = time.monotonic() - service.status().clock_origin_s
            cached.append(time.time_ns() - round(lag * 1e9))
        return cached[0]

    return origin


def _serve(config: ServiceConfig, robot: tuple[str, int], stack: ExitStack, t0: float) -> int:
    import uvicorn

    from hd2ctl.api.app import create_app
    from hd2ctl.api.client import ControlClient
    from hd2ctl.api.recordings import RecordingsDir

    _Server = _make_server_class()

    service = ControlClient(config, robot)  # the control process: loop, link, recorder
    stack.callback(service.stop)
    recordings = None
    if config.service.record:
        recordings = RecordingsDir(Path(config.service.record_dir))
    viewer_url = None
    if config.service.viewer_port:
        from hd2ctl.viewer.scene import start_viewer

        viewer = start_viewer(service.hub, config.service.viewer_port, host=config.service.host)
        stack.callback(viewer.stop)
        viewer_url = viewer.url(config.service.host)
    bridge = None
    if config.service.foxglove_port:
        from hd2ctl.api.foxglove_bridge import start_bridge

        bridge = start_bridge(
            service.hub,
            lambda: service.events,
            host=config.service.host,
            port=config.service.foxglove_port,
            rate_hz=config.service.foxglove_rate_hz,
            half_track=config.robot.R,
            t0_unix_ns=_unix_origin(service),
        )
        stack.callback(bridge.stop)
    host, port = config.service.host, config.service.port
    config = _with_network_token(config)
    app = create_app(
        service, recordings=recordings, viewer_url=viewer_url, foxglove=bridge, config=config
    )
    shared = "HTTP" + (" and the 3D viewer" if viewer_url else "")
    shared += " and the Foxglove bridge" if bridge is not None else ""
    if is_loopback(host):
        log.info("%s bound to %s (this machine only; set service.host to share)", shared, host)
    else:
        log.warning(
            "%s bound to %s: reachable from the network%s",
            shared,
            host,
            "" if config.service.token else " WITHOUT a token for write endpoints",
        )
    server = _Server(
        uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False)
    )
    done = threading.Event()
    stack.callback(done.set)
    threading.Thread(
        target=_announce_ready, args=(server, service, t0, done), name="hd2ctl-ready", daemon=True
    ).start()

    def _on_signal(signum: int, _frame: object) -> None:
        log.info("%s received", signal.Signals(signum).name)
        server.should_exit = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    server.run()  # returns once a signal asked it to
    log.info("shutting down: HTTP closed; the control thread commands zero volts, then stops")
    return 0
