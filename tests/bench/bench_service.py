"""Benchmark of the live service (a script, not a test): lateness, missed deadlines,
per-stage timings and CPU use of the control loop, at T = 3 ms and 1 ms, without and with
10 WebSocket clients taking every tick.

    python tests/bench/bench_service.py [--seconds 60] [--periods 0.003 0.001] [--clients 10]
                                        [--watchdog 0.5] [--storm-misses 1000000]
                                        [--profile DIR [--profile-seconds 10]]

The whole tick's and each stage's median and p99 are exact, over the last 4096 ticks of the
window (GET /api/loop ``recent_ns``, perf_counter_ns per tick; a service without it gives
the log-bucket figures since the start, marked "bucketed"). Each case ends with the issue's
targets (docs/benchmarks.md) beside its figures. With --profile, py-spy records the control
process of every case for --profile-seconds after the measurement (never during it: its
sampling stops the process) into DIR/flame-T<ms>-c<clients>.svg (py-spy is not a dependency:
pip install py-spy).

Each case starts `hd2ctl serve` (embedded emulator, recording on) afresh, starts a run on the
figure-eight profile, waits 2 s, then measures for --seconds: the loop figures are the
service's own (GET /api/loop, since start, so the 2 s settling is included); CPU is read
from /proc for the control process, the API process and the emulator. The run uses a
0.5 s robot watchdog and no deadline-miss storm guard by default, so that a stall of a
shared VM does not fault it: a FAULTed loop sends zero volts and computes no control, which
would change what is timed. The state at the end is printed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from support import service, start_running

CLK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(p) for p in text]
    return out


def machine() -> str:
    model = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def clients_thread(url: str, n: int, stop: threading.Event, counts: list[int]) -> threading.Thread:
    async def one(i: int) -> None:
        async with websockets.connect(
            url.replace("http", "ws") + "/ws/telemetry?rate=0", max_size=None
        ) as ws:
            while not stop.is_set():
                msg = json.loads(await ws.recv())
                counts[i] += len(msg.get("frames", []))

    async def all_() -> None:
        await asyncio.gather(*(one(i) for i in range(n)), return_exceptions=True)

    th = threading.Thread(target=lambda: asyncio.run(all_()), daemon=True)
    th.start()
    return th


_BARE_LOOP = """
import sys, time
T, n = float(sys.argv[1]), int(sys.argv[2])
lat = []
t0 = time.perf_counter()
for k in range(1, n + 1):
    d = t0 + k * T
    while True:
        now = time.perf_counter()
        if now >= d:
            break
        if d - now > 2e-4:
            time.sleep(d - now - 2e-4)
    lat.append(time.perf_counter() - d)
lat.sort()
late = sum(1 for x in lat if x >= T)
print(lat[n // 2], lat[int(0.99 * n)], lat[-1], late / n)
"""


def bare_loop(period: float, seconds: float) -> tuple[float, float, float, float]:
    """The machine's own floor: a bare Python sleep-then-spin loop, nothing else, in a process
    of its own (median, p99, max lateness in s; the fraction of periods a whole period late)."""
    import subprocess

    n = int(seconds / period)
    out = subprocess.run(
        [sys.executable, "-c", _BARE_LOOP, str(period), str(n)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    med, p99, top, late = (float(v) for v in out)
    return med, p99, top, late


def profile(pid: int, seconds: float, out: Path) -> str:
    """py-spy's flame graph of the control process (native frames too)."""
    import shutil
    import subprocess

    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        return "py-spy is not installed (pip install py-spy): no profile"
    res = subprocess.run(
        [spy, "record", "--native", "--pid", str(pid), "--duration", str(round(seconds)),
         "--rate", "250", "--format", "flamegraph", "--output", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    return f"py-spy -> {out} (exit {res.returncode}) {res.stderr.strip().splitlines()[-1:]}"


def run_case(
    period: float,
    n_clients: int,
    seconds: float,
    watchdog: float,
    storm_misses: int,
    realtime_priority: int = 0,
    profile_to: Path | None = None,
    profile_seconds: float = 10.0,
) -> dict[str, object]:
    env = {
        "HD2CTL_ROBOT_WATCHDOG": str(watchdog),
        "HD2CTL_CONTROL_STORM_MISSES": str(storm_misses),
        "HD2CTL_SERVICE_REALTIME_PRIORITY": str(realtime_priority),
    }
    with (
        tempfile.TemporaryDirectory() as tmp,
        service(Path(tmp), "--period", str(period), env=env) as svc,
    ):
        c = httpx.Client(base_url=svc.url, timeout=5)
        start_running(c)
        c.put("/api/reference", json={"mode": "profile", "profile": "figure_eight"})
        pids = {"api": svc.proc.pid}
        status = svc.wait_until(
            lambda: c.get("/api/status").json().get("control_pid") and c.get("/api/status").json()
        )
        pids["control"] = int(status["control_pid"])
        kids = [p for p in children(svc.proc.pid) if p != pids["control"]]
        if kids:
            pids["emulator"] = kids[0]
        stop = threading.Event()
        counts = [0] * n_clients
        th = clients_thread(svc.url, n_clients, stop, counts) if n_clients else None
        time.sleep(2.0)
        cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
        t0 = time.monotonic()
        time.sleep(seconds)
        wall = time.monotonic() - t0
        cpu = {k: (cpu_seconds(p) - cpu0[k]) / wall for k, p in pids.items()}
        loop = c.get("/api/loop").json()
        st = c.get("/api/status").json()
        spy = profile(pids["control"], profile_seconds, profile_to) if profile_to else None
        stop.set()
        if th is not None:
            th.join(3)
        return {
            "period_s": period,
            "clients": n_clients,
            "state": st["state"],
            "frames_per_client_per_s": (sum(counts) / n_clients / (wall + 2)) if n_clients else 0,
            "loop": loop,
            "cpu": cpu,
            "samples": st["samples"],
            "predicted_samples": st["predicted_samples"],
            "ticks_without_sample": st["ticks_without_sample"],
            "ipc_dropped": st.get("ipc_dropped"),
            "profile": spy,
        }


def _stage_figures(lp: dict[str, Any]) -> tuple[dict[str, tuple[float, float]], str]:
    """Each stage's and the tick's (median, p99) in us: exact over the recent ticks, or the
    log-bucket figures since the start (a service before recent_ns)."""
    recent = lp.get("recent_ns") or {}
    if recent:
        figs = {k: (v["median_ns"] / 1e3, v["p99_ns"] / 1e3) for k, v in recent.items()}
        return figs, f"exact, last {lp.get('recent_ticks')} ticks"
    figs = {k: (v["median"] * 1e6, v["p99"] * 1e6) for k, v in lp["stages_s"].items()}
    figs["tick"] = (sum(m for m, _ in figs.values()), lp["tick_duration_p99_s"] * 1e6)
    return figs, "bucketed since the start; tick median = sum of the stage medians"


def report(r: dict[str, Any], period: float, n: int, bare_missed: float) -> None:
    lp = r["loop"]
    lat = lp["lateness_s"]
    cpu = r["cpu"]
    missed = lp["missed_fraction"]
    print(
        f"T={period * 1e3:.0f} ms clients={n:2d} state={r['state']}: ticks={lp['ticks']}"
        f" lateness median={lat['median'] * 1e6:.0f} us p99={lat['p99'] * 1e6:.0f} us"
        f" max={lat['max'] * 1e3:.1f} ms missed={missed * 100:.3f} %"
        f" (bare loop {bare_missed * 100:.3f} %, +{(missed - bare_missed) * 100:.3f} points)"
        f" | CPU control={cpu['control'] * 100:.0f} % api={cpu['api'] * 100:.0f} %"
        f" emulator={cpu.get('emulator', 0) * 100:.0f} %"
        f" | frames/client/s={r['frames_per_client_per_s']:.0f}"
        f" ipc_dropped={r['ipc_dropped']}",
        flush=True,
    )
    figs, how = _stage_figures(lp)
    print(
        f"    stages median/p99 us ({how}): "
        + ", ".join(f"{k} {m:.1f}/{p:.1f}" for k, (m, p) in figs.items())
    )
    tick_med, tick_p99 = figs.get("tick", (math.nan, math.nan))
    checks = []
    if period <= 0.001:
        checks += [
            f"tick median {tick_med:.1f} < 60 us: {'yes' if tick_med < 60 else 'NO'}",
            f"tick p99 {tick_p99:.1f} < 250 us: {'yes' if tick_p99 < 250 else 'NO'}",
            f"missed <= bare + 0.2 points: {'yes' if missed <= bare_missed + 0.002 else 'NO'}",
            f"control CPU < 30 %: {'yes' if cpu['control'] < 0.30 else 'NO'}",
        ]
    elif n > 0:
        checks += [
            f"lateness p99 {lat['p99'] * 1e3:.3f} < 0.3 ms: {'yes' if lat['p99'] < 3e-4 else 'NO'}",
            f"missed {missed * 100:.3f} < 0.05 %: {'yes' if missed < 5e-4 else 'NO'}",
        ]
    if checks:
        print("    targets (issue 12): " + "; ".join(checks))
    if r.get("profile"):
        print(f"    {r['profile']}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--periods", type=float, nargs="+", default=[0.003, 0.001])
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument(
        "--watchdog",
        type=float,
        default=0.5,
        help="robot watchdog and link-LOST time, s (default 0.5: a stall of a shared VM over "
        "the 0.1 s default faults the run, and a FAULTed loop computes no control, which "
        "would change what is timed)",
    )
    ap.add_argument(
        "--storm-misses",
        type=int,
        default=1_000_000,
        help="missed deadlines within 1 s that fault the run (default: never; the service's "
        "default of 50 trips within seconds at 1 ms on a VM whose bare loop misses 5 %%)",
    )
    ap.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        help="service.realtime_priority: the control thread SCHED_FIFO at this priority "
        "(0 = off, the default; needs root or CAP_SYS_NICE)",
    )
    ap.add_argument("--profile", type=Path, help="py-spy flame graphs into this directory")
    ap.add_argument("--profile-seconds", type=float, default=10.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    print(f"machine: {machine()}; load average before: {os.getloadavg()}")
    print(
        f"robot watchdog and link-LOST time: {args.watchdog} s; "
        f"deadline-miss storm: {args.storm_misses} in 1 s; "
        f"realtime priority: {args.realtime_priority or 'off'}"
    )
    results = []
    for period in args.periods:
        med, p99, top, late = bare_loop(period, 20.0)
        print(
            f"T={period * 1e3:.0f} ms bare Python sleep+spin loop, 20 s (the machine's floor): "
            f"lateness median={med * 1e6:.0f} us p99={p99 * 1e6:.0f} us max={top * 1e3:.1f} ms "
            f"late by a period or more: {late * 100:.2f} %",
            flush=True,
        )
        for n in (0, args.clients):
            out = None
            if args.profile is not None:
                args.profile.mkdir(parents=True, exist_ok=True)
                out = args.profile / f"flame-T{period * 1e3:g}ms-c{n}.svg"
            r = run_case(
                period, n, args.seconds, args.watchdog, args.storm_misses,
                args.realtime_priority, out, args.profile_seconds,
            )  # fmt: skip
            results.append(r)
            report(r, period, n, late)
    print(f"load average after: {os.getloadavg()}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
