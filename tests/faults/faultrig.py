"""The fault-injection rig: the emulator and the service as real processes on loopback, and
what every case measures (docs/reliability.md).

Each process is started as ``python -m hd2ctl.cli ...`` in a session of its own, so a test
can kill a whole process group (the service and its control process) as a crash would,
without touching pytest. The emulator can be started on a fixed port (to restart it on the
same one). Figures are read from the recording of the run (every tick's frame: e_track, u,
loop lateness), from the service's API and from the emulator's control channel.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import httpx
import websockets

import bounds
import retries
from hd2ctl.recordings.listing import list_recordings
from hd2ctl.recordings.reader import read_events, read_ticks
from support import ROOT, free_port, serve_argv

# every case appends its record here (tests/faults/make_report.py --run points it at a fresh
# file, the one docs/reliability.md is made from)
RESULTS = Path(
    os.environ.get("HD2CTL_FAULTS_RESULTS", ROOT / "artifacts" / "faults" / "results.jsonl")
)
U_LIMIT = 24.0  # control.u_limit, the default (V)
PERIOD = 0.003


def _rt_allowed() -> int | None:
    """SCHED_FIFO priority for the rig, as deploy/hd2ctl.service grants it (CAP_SYS_NICE);
    None where this user may not use it (the figures are then those of a normal process)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError, AttributeError):
        return None
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return 50


RT_PRIORITY = _rt_allowed() if os.environ.get("HD2CTL_FAULTS_RT", "1") != "0" else None
# the service as deployed (docs/deploy.md): the control thread SCHED_FIFO at priority 50
SERVICE_ENV = {"HD2CTL_SERVICE_REALTIME_PRIORITY": str(RT_PRIORITY)} if RT_PRIORITY else {}


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_")}
    env["PYTHONPATH"] = str(ROOT / "service") + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


def kill_group(proc: subprocess.Popen[Any], sig: int = signal.SIGKILL) -> None:
    """Signal the process group the process leads (it was started in a session of its own)."""
    if proc.poll() is None:
        with suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)


def _stop(proc: subprocess.Popen[Any], timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            kill_group(proc)
            proc.wait()


# --- the emulator --------------------------------------------------------------------------
@dataclass
class Emu:
    proc: subprocess.Popen[str]
    port: int
    control_port: int

    def control(self, request: dict[str, Any], timeout: float = 2.0) -> dict[str, Any]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout)
            s.sendto(json.dumps(request).encode(), ("127.0.0.1", self.control_port))
            reply: dict[str, Any] = json.loads(s.recv(1 << 20))
        if not reply.get("ok"):
            raise RuntimeError(f"emulator refused {request}: {reply}")
        return reply

    def status(self, *, timing: bool = False) -> dict[str, Any]:
        """The emulator's status; without ``timing`` (its percentiles cost the emulator's loop
        milliseconds, too much to poll often)."""
        st: dict[str, Any] = self.control({"cmd": "status", "timing": timing})["status"]
        return st

    def impair(self, direction: str = "both", **fields: Any) -> None:
        """Replace the impairments of ``direction`` (no impairment when no fields)."""
        self.control({"cmd": "impair", "direction": direction, "set": fields, "replace": True})

    def clear(self) -> None:
        self.impair("both")
        self.control({"cmd": "blackout", "direction": "both", "on": False})


def start_emulator(
    *args: str, port: int = 0, control_port: int = 0, rt: int | None = RT_PRIORITY
) -> Emu:
    """``hd2ctl emulate`` on ``port`` (0 = any free); ``rt``: run it SCHED_FIFO at that
    priority (the robot's firmware has a processor of its own; on this shared VM the
    emulator would otherwise compete with everything else for the two cores)."""
    prefix = ["chrt", "-f", str(rt)] if rt and shutil.which("chrt") else []
    proc = subprocess.Popen(
        [
            *prefix,
            sys.executable,
            "-m",
            "hd2ctl.cli",
            "emulate",
            "--port",
            str(port),
            "--control-port",
            str(control_port),
            *args,
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
        start_new_session=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    try:
        ready = json.loads(line)
    except ValueError:
        _stop(proc)
        raise RuntimeError(f"the emulator did not start: {line!r}") from None
    return Emu(proc, int(ready["port"]), int(ready["control_port"]))


@contextmanager
def emulator(*args: str, port: int = 0, rt: int | None = RT_PRIORITY) -> Iterator[Emu]:
    emu = start_emulator(*args, port=port, rt=rt)
    try:
        yield emu
    finally:
        _stop(emu.proc)


# --- the service ---------------------------------------------------------------------------
@dataclass
class Svc:
    proc: subprocess.Popen[str]
    url: str
    log: Path
    record_dir: Path
    token: str | None = None

    def client(self, *, auth: bool = True, **kw: Any) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"} if auth and self.token else {}
        return httpx.Client(base_url=self.url, timeout=5.0, headers=headers, **kw)

    def status(self) -> dict[str, Any]:
        st: dict[str, Any] = httpx.get(self.url + "/api/status", timeout=5).json()
        return st

    def link(self) -> dict[str, Any]:
        ln: dict[str, Any] = httpx.get(self.url + "/api/link", timeout=5).json()
        return ln


def start_service(
    tmp: Path, *args: str, env: dict[str, str] | None = None, token: str | None = None
) -> Svc:
    port = free_port()
    log = tmp / "service.log"
    record_dir = tmp / "recordings"
    extra = {**SERVICE_ENV, **(env or {})}
    if token:
        extra["HD2CTL_TOKEN"] = token
    with log.open("w") as out:
        proc = subprocess.Popen(
            serve_argv(port, record_dir, *args),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env=_env(extra),
            start_new_session=True,  # its own process group: a test can kill it as a crash
        )
    svc = Svc(proc, f"http://127.0.0.1:{port}", log, record_dir, token)
    t_end = time.monotonic() + 40
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"service exited: {log.read_text()}")
        try:
            if httpx.get(svc.url + "/api/status", timeout=1).json().get("state"):
                return svc
        except (httpx.HTTPError, ValueError):
            pass
        if time.monotonic() > t_end:
            _stop(proc)
            raise RuntimeError(f"service did not start: {log.read_text()}")
        time.sleep(0.1)


@contextmanager
def service(tmp: Path, *args: str, **kw: Any) -> Iterator[Svc]:
    svc = start_service(tmp, *args, **kw)
    try:
        yield svc
    finally:
        _stop(svc.proc)


def wait_until(predicate: Callable[[], Any], timeout: float = 10.0, every: float = 0.05) -> Any:
    t_end = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < t_end:
        last = predicate()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"condition not met in {timeout} s; last value {last!r}")


def to_idle(svc: Svc) -> None:
    with svc.client() as c:
        c.post("/api/run", json={"action": "stop"})
        c.post("/api/estop/reset")
        c.put("/api/reference", json={"mode": "constant", "v": 0.0, "omega": 0.0})
        wait_until(lambda: c.get("/api/status").json()["state"] == "IDLE", 3)


def start_running(svc: Svc, timeout: float = 10.0) -> str:
    """POST start until accepted (a fresh or recovering link refuses it); the recording id."""
    with svc.client() as c:
        t_end = time.monotonic() + timeout
        while True:
            r = c.post("/api/run", json={"action": "start"})
            if r.status_code == 200:
                break
            if time.monotonic() > t_end:
                raise AssertionError(f"start refused: {r.status_code} {r.text}")
            time.sleep(0.1)
        rid: str = wait_until(lambda: svc.status().get("recording_id"), 5)
        return rid


def stop_run(svc: Svc, recording_id: str, timeout: float = 10.0) -> Path:
    """Stop (if running) and wait until the run's recording is closed; its path."""
    with svc.client() as c:
        c.post("/api/run", json={"action": "stop"})
    path = svc.record_dir / f"{recording_id}.mcap"
    wait_until(
        lambda: any(r.id == recording_id and r.complete for r in list_recordings(svc.record_dir)),
        timeout,
    )
    return path


# --- what a case measures -------------------------------------------------------------------
def _rms(values: list[float]) -> float | None:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def _quantile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


@dataclass
class RunData:
    """The ticks of one recording and the figures every case reports."""

    path: Path
    ticks: list[dict[str, Any]]
    events: list[dict[str, Any]]
    complete: bool
    sequences: list[int] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path) -> RunData:
        ticks = read_ticks(path)
        events = read_events(path)
        return cls(
            path,
            [m.data for m in ticks.messages],
            [m.data for m in events.messages],
            ticks.complete,
            [m.sequence for m in ticks.messages],
        )

    @property
    def ks(self) -> list[int]:
        return [int(f["k"]) for f in self.ticks]

    def gaps(self) -> list[tuple[int, int]]:
        """(k before, k after) wherever the tick index jumps: a lost tick."""
        ks = self.ks
        return [(a, b) for a, b in pairwise(ks) if b != a + 1]

    def contiguous(self) -> bool:
        seq_ok = all(b == a + 1 for a, b in pairwise(self.sequences))
        return not self.gaps() and seq_ok

    def max_abs_u(self) -> float:
        return max((abs(v) for f in self.ticks for v in f["u"] if v is not None), default=0.0)

    def non_finite_u(self) -> int:
        return sum(1 for f in self.ticks for v in f["u"] if v is None or not math.isfinite(v))

    def running(self, skip_s: float = 0.0, until_s: float | None = None) -> list[dict[str, Any]]:
        """Frames in RUNNING, from ``skip_s`` after the run started, until ``until_s``."""
        run = [f for f in self.ticks if f["state"] == "RUNNING"]
        if not run:
            return []
        t0 = run[0]["t"]
        return [
            f for f in run if f["t"] - t0 >= skip_s and (until_s is None or f["t"] - t0 < until_s)
        ]

    def states(self) -> list[str]:
        """The state transitions in the recording's events: 'A->B (reason)'."""
        return [
            f"{e['from']}->{e['to']} ({e.get('reason', '')})"
            for e in self.events
            if e.get("kind") == "state"
        ]

    def fault_reasons(self) -> list[str]:
        return [str(e.get("reason")) for e in self.events if e.get("to") == "FAULT"]


def tracking(frames: list[dict[str, Any]]) -> dict[str, float | None]:
    """RMSE of e_track (x, y in m, theta in rad) and the loop lateness over ``frames``."""
    e = [f["e_track"] for f in frames if None not in f["e_track"]]
    lat = [f["loop"]["lateness_s"] for f in frames]
    return {
        "frames": len(frames),
        "rmse_x": _rms([v[0] for v in e]),
        "rmse_y": _rms([v[1] for v in e]),
        "rmse_theta": _rms([v[2] for v in e]),
        "max_e_xy": max((max(abs(v[0]), abs(v[1])) for v in e), default=None),
        "lateness_p50": _quantile(lat, 0.5),
        "lateness_p99": _quantile(lat, 0.99),
        "lost_fraction": sum(1 for f in frames if f["lost"]) / len(frames) if frames else None,
    }


def record(result: dict[str, Any]) -> None:
    """Append one case's result to artifacts/faults/results.jsonl (tests/faults/make_report.py
    turns the file into docs/reliability.md)."""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    result = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "loadavg": os.getloadavg(), **result}
    with RESULTS.open("a", encoding="utf-8") as f:
        f.write(json.dumps(result, default=str) + "\n")


# --- WebSocket -----------------------------------------------------------------------------
class FrameStream:
    """A WebSocket client on its own thread collecting every frame (rate=0) until closed."""

    def __init__(self, url: str, rate: float = 0) -> None:
        self.url = url.replace("http://", "ws://") + f"/ws/telemetry?rate={rate}"
        self.frames: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    async def _run(self) -> None:
        try:
            async with websockets.connect(self.url, max_size=None) as ws:
                await ws.recv()  # hello
                self._connected.set()
                while not self._stop.is_set():
                    try:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                    except TimeoutError:
                        continue
                    self.frames.extend(msg["frames"])
        except (OSError, websockets.exceptions.WebSocketException):
            self._connected.set()

    def __enter__(self) -> FrameStream:
        self._thread.start()
        if not self._connected.wait(10):
            raise RuntimeError("the WebSocket did not connect")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


# --- one case: its checks, its record --------------------------------------------------------
# Tracking bounds asserted on the emulator (RMSE of the frames' e_track over a run, after the
# first second), per case and window, in tests/bounds.toml's [faults_tracking]: 3x the worst
# of three runs on the 2-core VM (tests/bench/measure_bounds.py --only faults_tracking).
STALL_S = retries.STALL_S  # a tick this late after the one before: the process was not running


class Case:
    """Collects what one fault case injected, observed and checked; :meth:`finish` writes the
    record (pass or fail) and then fails the test if a check failed."""

    def __init__(self, name: str, group: str, injected: str, **params: Any) -> None:
        self.result: dict[str, Any] = {
            "case": name,
            "group": group,
            "injected": injected,
            "params": params,
            "rt_priority": RT_PRIORITY,
            "attempts": [],
        }
        self.checks: dict[str, dict[str, Any]] = {}

    def __setitem__(self, key: str, value: Any) -> None:
        self.result[key] = value

    def __getitem__(self, key: str) -> Any:
        return self.result[key]

    def check(self, name: str, ok: bool, detail: Any = None) -> bool:
        self.checks[name] = {"ok": bool(ok), "detail": detail}
        return bool(ok)

    def run_figures(self, run: RunData, *, skip_s: float = 1.0, u_limit: float = U_LIMIT) -> None:
        """The figures every case reports from its recording, and the two checks every case
        makes: nothing lost from the recording, no command beyond the voltage limit."""
        self.result["recording"] = {
            "file": run.path.name,
            "ticks": len(run.ticks),
            "first_k": run.ks[0] if run.ks else None,
            "last_k": run.ks[-1] if run.ks else None,
            "gaps": run.gaps()[:10],
            "complete": run.complete,
        }
        self.result["transitions"] = run.states()
        self.result["fault_reasons"] = run.fault_reasons()
        self.result["estop"] = any("STOPPED_BY_ESTOP" in s for s in run.states())
        self.result["link_states"] = sorted({f["link"]["state"] for f in run.ticks})
        self.result["u_max"] = run.max_abs_u()
        self.result["u_limit"] = u_limit
        self.result["tracking"] = tracking(run.running(skip_s=skip_s))
        self.check("recording_contiguous", run.contiguous() and bool(run.ticks), run.gaps()[:5])
        self.check(
            "u_within_limit",
            run.max_abs_u() <= u_limit + 1e-9 and run.non_finite_u() == 0,
            {"u_max": run.max_abs_u(), "non_finite": run.non_finite_u()},
        )

    def check_zero_volts_after_fault(self, run: RunData) -> None:
        """The run went FAULT and every frame from then on commanded zero volts."""
        after = [f for f in run.ticks if f["state"] == "FAULT"]
        self.check(
            "zero_volts_after_the_fault",
            bool(after) and all(f["u"] == [0.0, 0.0] for f in after),
            len(after),
        )

    def check_robot_stopped_within_watchdog(
        self, tripped: dict[str, Any] | None, watchdog: float, period: float = PERIOD
    ) -> None:
        """On the robot's own clock: its watchdog gave the motors 0 V from the first sample
        boundary more than its time after the last command it took, so within one period
        more. ``tripped`` is the emulator's status at the first poll that saw the trip.

        Only the upper bound is asserted: the emulator decides when its loop reaches a
        boundary, late on a stalled VM, so the boundary can also fall a little short of the
        watchdog time after the command's arrival stamp (by 0.06 ms in one CI run). That it
        never trips early is the firmware unit tests' to show, clocked by hand."""
        fw = tripped["firmware"] if tripped is not None else {}
        last, at = fw.get("last_command_t_s"), fw.get("tripped_at_t_s")
        silence = None if last is None or at is None else at - last
        self.check(
            "robot_stopped_within_watchdog",
            silence is not None
            and silence <= watchdog + period + 1e-5
            and fw["u_applied"] == [0.0, 0.0],
            {
                "last_command_t_s": last,
                "tripped_at_t_s": at,
                "silence_s": silence,
                "u": fw.get("u_applied"),
            },
        )

    def check_tracking(self, figures: dict[str, Any], label: str = "tracking") -> None:
        """RMSE x, y, theta under the case's bounds (tests/bounds.toml [faults_tracking],
        figures ``<case>.<label>.x|y|theta``); the bounds go into the record, so the report
        prints the bounds the suite asserted."""
        names = {"x": "rmse_x", "y": "rmse_y", "theta": "rmse_theta"}
        values = {f"{self.result['case']}.{label}.{a}": figures[k] for a, k in names.items()}
        bad = bounds.failures("faults_tracking", values)
        self.result.setdefault("tracking_asserted", []).append(label)
        self.result.setdefault("bounds", {})[label] = {
            a: None if bounds.measuring() else bounds.bound("faults_tracking", f)
            for a, f in zip(names, values, strict=True)
        }
        self.check(
            f"{label}_bounded", not bad, {k: figures[k] for k in ("rmse_x", "rmse_y", "rmse_theta")}
        )

    def finish(self) -> None:
        failed = [k for k, v in self.checks.items() if not v["ok"]]
        self.result["checks"] = self.checks
        self.result["passed"] = not failed
        record(self.result)
        assert not failed, {k: self.checks[k] for k in failed}


def stall_before_fault(run: RunData) -> float | None:
    """If the run faulted right after the control process itself did not run for STALL_S or
    more (the VM or a neighbour took the CPU: the silence was the laptop's, not the link's),
    the longest such gap between ticks in the 0.15 s before the fault; else None."""
    idx = next((i for i, f in enumerate(run.ticks) if f["state"] == "FAULT"), None)
    if idx is None or idx == 0:
        return None
    return retries.stall_before([f["t"] for f in run.ticks[: idx + 1]], run.ticks[idx]["t"])


def reference(svc: Svc, ref: dict[str, Any]) -> None:
    with svc.client() as c:
        r = c.put("/api/reference", json=ref)
        assert r.status_code == 200, r.text


REF = {"mode": "profile", "profile": "sinusoid"}


Accept = Callable[["RunData", dict[str, Any]], bool]


def expect_fault(reason: str) -> Accept:
    """An attempt counts if its first fault names ``reason`` and came after the injection
    (``during`` sets ``fault_before_injection`` when the run had already left RUNNING)."""

    def accept(run: RunData, extra: dict[str, Any]) -> bool:
        reasons = run.fault_reasons()
        return not extra.get("fault_before_injection") and bool(reasons) and reason in reasons[0]

    return accept


def run_attempts(
    case: Case,
    attempt: Callable[[], tuple[RunData, dict[str, Any]]],
    *,
    accept: Accept | None = None,
) -> tuple[RunData, dict[str, Any]]:
    """Run ``attempt`` (one run); run it once more only if it does not count AND a VM stall
    faulted it (stall_before_fault: the control process did not run for STALL_S or more
    right before the fault, the machine's doing, not the fault under test). The retry is
    counted (tests/retries.py: the session's summary lists it, a second one fails the test)
    and every attempt is in the record. By default a run counts unless it faulted; a case
    about a fault passes ``accept`` (e.g. :func:`expect_fault`)."""
    for n in (1, 2):
        run, extra = attempt()
        stall = stall_before_fault(run)
        case.result["attempts"].append(
            {"n": n, "faults": run.fault_reasons(), "stall_before_fault_s": stall}
        )
        counts = accept(run, extra) if accept is not None else not faulted(run)
        if counts or stall is None:
            return run, extra
        retries.allow_one(f"{case['case']}: faulted after a {stall * 1e3:.0f} ms stall")
    return run, extra


# --- one run of a case on a shared rig ---------------------------------------------------------
def _robot(st: dict[str, Any]) -> dict[str, Any]:
    fw = st["firmware"]
    keys = ("commands_received", "commands_missed", "commands_late", "commands_repeated")
    return {
        "motors_stopped": st["motors_stopped"],
        "watchdog_tripped": st["watchdog_tripped"],
        "u_applied": fw["u_applied"],
        "rejected": {k: v for k, v in fw["rejected"].items() if v},
        **{k: fw[k] for k in keys},
        "channels": st["channels"],
    }


def _delta(after: dict[str, Any], before: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in after.items():
        if isinstance(v, int | float) and not isinstance(v, bool) and k in before:
            out[k] = v - before[k]
    return out


def impaired_run(
    rig: tuple[Emu, Svc],
    case: Case,
    setup: Callable[[Emu], None],
    *,
    seconds: float = 4.0,
    during: Callable[[Emu, Svc], dict[str, Any]] | None = None,
    ref: dict[str, Any] = REF,
    accept: Accept | None = None,
) -> tuple[RunData, dict[str, Any]]:
    """One run: impairments set, start, the reference, ``during`` (or a sleep), stop."""
    emu, svc = rig

    def attempt() -> tuple[RunData, dict[str, Any]]:
        to_idle(svc)
        emu.clear()
        wait_until(lambda: svc.link()["state"] != "lost", 10)
        setup(emu)
        before = _robot(emu.status())
        rid = start_running(svc)
        reference(svc, ref)
        extra = during(emu, svc) if during else {}
        if during is None:
            time.sleep(seconds)
        extra["status_at_end"] = {k: svc.status()[k] for k in ("state", "reason", "link_state")}
        link = svc.link()
        extra["link_at_end"] = {
            "loss": link["loss"],
            "dropped": {k: v for k, v in link["dropped_total"].items() if v},
            "reordered": link["monitor"].get("telemetry_reordered"),
            "duplicates": link["monitor"].get("telemetry_duplicates"),
        }
        after = _robot(emu.status())
        extra["robot"] = {**after, "delta": _delta(after, before)}
        path = stop_run(svc, rid)
        emu.clear()
        return RunData.read(path), extra

    return run_attempts(case, attempt, accept=accept)


def faulted(run: RunData) -> bool:
    """Whether the run left RUNNING for FAULT or STOPPED_BY_ESTOP."""
    return any("->FAULT" in s or "->STOPPED_BY_ESTOP" in s for s in run.states())
