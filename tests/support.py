"""Real processes for the integration and browser tests: the emulator and the service, each
started as `python -m hd2ctl.cli ...` on free loopback ports, stopped with SIGTERM."""

from __future__ import annotations

import json
import os
import shutil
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
from websockets.sync.client import ClientConnection, connect

ROOT = Path(__file__).resolve().parents[1]


def missing(what: str, install: str) -> NoReturn:
    """A tool a test needs is absent: skip on a developer's machine, fail under CI=true (the
    CI machine must install everything its tests need: a skip there would hide a test)."""
    message = f"{what} is absent: {install}"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{message} (CI=true: a missing tool fails, it is not skipped)")
    pytest.skip(message)


@contextmanager
def tmpfs(path: Path, size: str = "600k") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at the new directory ``path`` (root only: a missing tool
    otherwise), unmounted when the block ends."""
    path.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        missing("mounting a tmpfs (root)", f"run as root: {done.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def child_env() -> dict[str, str]:
    """The environment of a service or emulator a test starts (the source tree's package)."""
    return _env()


def _env() -> dict[str, str]:
    # not the caller's HD2CTL_* variables: the service refuses one that names no key (a test
    # harness's own, such as HD2CTL_FAULTS_RT), and each test passes the ones it means
    env = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_")}
    env["PYTHONPATH"] = str(ROOT / "service") + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _installed_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


DEPLOY_DOC = ROOT / "docs" / "deploy.md"


def deploy_install_commands() -> str:
    """The shell block of docs/deploy.md's "## Install" section, as written there."""
    text = DEPLOY_DOC.read_text(encoding="utf-8")
    section = text.split("## Install", 1)[1].split("\n## ", 1)[0]
    block = section.split("```sh", 1)[1].split("```", 1)[0]
    return block.split("\n", 1)[1]  # the fence's info string (its marker) is not a command


def install_as_deploy_doc_says(workdir: Path) -> Path:
    """Run docs/deploy.md's install commands verbatim, in a copy of the source tree (the files
    git tracks or would, as a fresh clone has them) with PREFIX in ``workdir``; returns the
    installed console script."""
    src, prefix = workdir / "src", workdir / "prefix"
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, capture_output=True, check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for rel in filter(None, listed):
        path = ROOT / rel
        if path.is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, src / rel)
    env = {**_installed_env(), "PREFIX": str(prefix), "PATH": f"/usr/bin:/bin:{os.environ['PATH']}"}
    proc = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", deploy_install_commands()],
        cwd=src, env=env, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"docs/deploy.md's install failed:\n{proc.stdout}\n{proc.stderr}")
    (workdir / "install.log").write_text(proc.stdout + proc.stderr)
    return prefix / "venv" / "bin" / "hd2ctl"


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


def serve_argv(port: int, record_dir: Path, *args: str, hd2ctl: Path | None = None) -> list[str]:
    """``hd2ctl serve`` on ``port``, no viewer unless ``args`` ask, recording to record_dir;
    the source tree's, or the console script ``hd2ctl`` of an installed wheel."""
    command = [str(hd2ctl)] if hd2ctl else [sys.executable, "-m", "hd2ctl.cli"]
    return [
        *command, "serve", "--port", str(port),
        "--viewer-port", "0", "--record-dir", str(record_dir), *args,
    ]  # fmt: skip


@contextmanager
def service(
    tmp_path: Path, *args: str, env: dict[str, str] | None = None, hd2ctl: Path | None = None
) -> Iterator[Service]:
    """The service on a free port; ``hd2ctl`` an installed console script, run from
    ``tmp_path`` with nothing of the source tree on its path."""
    port = free_port()
    log = tmp_path / "service.log"
    base = _env() if hd2ctl is None else _installed_env()
    with log.open("w") as out:
        proc = subprocess.Popen(
            serve_argv(port, tmp_path / "recordings", *args, hd2ctl=hd2ctl),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env={**base, **(env or {})},
            cwd=tmp_path if hd2ctl else None,  # an installed one: away from the checkout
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


class TeleopPage:
    """A /ws/teleop client, as a page of the dashboard speaks it."""

    def __init__(self, url: str, name: str = "test", **kw: Any) -> None:
        self.ws: ClientConnection = connect(
            url.replace("http://", "ws://") + f"/ws/teleop?name={name}", **kw
        )
        self.hello = self.recv("hello")
        self.session = self.hello["session"]
        self.seq = 0

    def send(self, **msg: Any) -> None:
        self.ws.send(json.dumps(msg))

    def recv(self, kind: str, timeout: float = 3.0) -> dict[str, Any]:
        """The next message of type ``kind`` (others skipped)."""
        t_end = time.monotonic() + timeout
        while True:
            msg: dict[str, Any] = json.loads(
                self.ws.recv(timeout=max(0.01, t_end - time.monotonic()))
            )
            if msg["type"] == kind:
                return msg

    def claim(self, **kw: Any) -> None:
        self.send(type="claim", **kw)

    def drive(self, v: float, omega: float = 0.0, t: float | None = None) -> None:
        """One command; ``t`` (when it was sent, on this process's monotonic clock) lets the
        service drop a backlog."""
        self.seq += 1
        extra = {} if t is None else {"t": t}
        self.send(type="drive", seq=self.seq, v=v, omega=omega, **extra)

    def close(self) -> None:
        self.ws.close()


def emulator_truth(emu: Emulator, since: float = 0.0) -> tuple[Any, float]:
    """The emulated robot's true pose at every sample boundary after robot time ``since``:
    rows (t_robot, x, y, theta) as an array, and the robot clock's zero on the machine's
    monotonic clock (the emulator's "truth" control command: ground truth no packet carries).
    """
    import numpy as np

    rows: list[list[float]] = []
    while True:
        reply = emu.control({"cmd": "truth", "since": since})
        rows += reply["rows"]
        if not reply["more"]:
            return np.array(rows), float(reply["clock_origin_s"])
        since = rows[-1][0]


def true_tracking_rmse(truth: Any, t_svc: Any, frames: list[dict[str, Any]]) -> Any:
    """RMS per axis of the reference at service times ``t_svc`` (the frames' ``ref``,
    interpolated between ticks) minus the true poses ``truth[:, 1:4]`` (emulator_truth)."""
    import numpy as np

    t = np.array([f["t"] for f in frames])
    ref = np.array([f["ref"][:3] for f in frames])
    keep = (t_svc >= t[0]) & (t_svc <= t[-1])
    r = np.column_stack([np.interp(t_svc[keep], t, ref[:, j]) for j in range(3)])
    e = r - truth[keep, 1:4]
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.sqrt((e**2).mean(axis=0))
