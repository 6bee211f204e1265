"""Real processes for the integration and browser tests: the emulator and the service, each
started as `python -m hd2ctl.cli ...` on free loopback ports, stopped with SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]


def missing(what: str, install: str) -> NoReturn:
    """A tool a test needs is absent: skip on a developer's machine, fail under CI=true (the
    CI machine must install everything its tests need: a skip there would hide a test)."""
    message = f"{what} is absent: {install}"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{message} (CI=true: a missing tool fails, it is not skipped)")
    pytest.skip(message)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "service") + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


@dataclass
class Emulator:
    proc: subprocess.Popen[str]
    port: int
    control_port: int

    def control(self, request: dict[str, Any], timeout: float = 2.0) -> dict[str, Any]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout)
            s.sendto(json.dumps(request).encode(), ("127.0.0.1", self.control_port))
            reply: dict[str, Any] = json.loads(s.recv(65536))
        return reply


@contextmanager
def emulator(*args: str) -> Iterator[Emulator]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hd2ctl.cli",
            "emulate",
            "--port",
            "0",
            "--control-port",
            "0",
            *args,
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    assert proc.stdout is not None
    ready = json.loads(proc.stdout.readline())
    try:
        yield Emulator(proc, int(ready["port"]), int(ready["control_port"]))
    finally:
        stop(proc)


@dataclass
class Service:
    proc: subprocess.Popen[str]
    url: str
    log: Path

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=5.0, **kw)

    def wait_until(self, predicate: Any, timeout: float = 10.0, interval: float = 0.05) -> Any:
        t_end = time.monotonic() + timeout
        last: Any = None
        while time.monotonic() < t_end:
            last = predicate()
            if last:
                return last
            time.sleep(interval)
        raise AssertionError(f"condition not met in {timeout} s; last value {last!r}")


def serve_argv(port: int, record_dir: Path, *args: str) -> list[str]:
    """``hd2ctl serve`` on ``port``, no viewer unless ``args`` ask, recording to record_dir."""
    return [
        sys.executable, "-m", "hd2ctl.cli", "serve", "--port", str(port),
        "--viewer-port", "0", "--record-dir", str(record_dir), *args,
    ]  # fmt: skip


@contextmanager
def service(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> Iterator[Service]:
    port = free_port()
    log = tmp_path / "service.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            serve_argv(port, tmp_path / "recordings", *args),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env={**_env(), **(env or {})},
        )
    svc = Service(proc, f"http://127.0.0.1:{port}", log)
    try:
        t_end = time.monotonic() + 30
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"service exited: {log.read_text()}")
            try:
                if httpx.get(svc.url + "/api/status", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > t_end:
                raise RuntimeError(f"service did not start: {log.read_text()}")
            time.sleep(0.1)
        yield svc
    finally:
        stop(proc)


def stop(proc: subprocess.Popen[str], timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def start_running(
    client: httpx.Client, headers: dict[str, str] | None = None, timeout: float = 10.0
) -> None:
    """POST start until the link is up (a fresh service refuses start for a moment)."""
    t_end = time.monotonic() + timeout
    while True:
        r = client.post("/api/run", json={"action": "start"}, headers=headers)
        if r.status_code == 200:
            return
        if time.monotonic() > t_end:
            raise AssertionError(f"start refused for {timeout:g} s: {r.status_code} {r.text}")
        time.sleep(0.1)
