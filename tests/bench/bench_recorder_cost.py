"""What recording costs the control process (a script, not a test): its CPU, the loop's
lateness and the recording's bytes per second at T = 3 ms, recording off and on, for one or
more source trees (this one, and e.g. an export of the commit before a change).

    python tests/bench/bench_recorder_cost.py [--seconds 20] [--repeat 2] [--src DIR ...]

    # before and after a change, in one run:
    git archive <commit> | tar -x -C /tmp/before
    python tests/bench/bench_recorder_cost.py --src /tmp/before .

Each case starts `hd2ctl serve` from that tree (PYTHONPATH=<tree>/service; embedded emulator,
0.5 s watchdog) afresh, runs the figure-eight profile, waits 3 s, then measures for
--seconds: the control process's CPU from /proc, the loop's lateness (GET /api/loop, since
the start) and the growth of the recording being written. The cases alternate (tree by tree,
off then on, --repeat times) so that a change in the machine's load spreads over all.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import bare_loop, cpu_seconds, machine

from support import free_port, start_running


def run_case(src: Path, record: bool, seconds: float) -> dict[str, float]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_")}
    env.update(
        PYTHONPATH=str(src / "service"),
        PYTHONUNBUFFERED="1",
        HD2CTL_ROBOT_WATCHDOG="0.5",
        HD2CTL_CONTROL_STORM_MISSES="1000000",
    )
    with tempfile.TemporaryDirectory() as tmp:
        rec_dir = Path(tmp) / "rec"
        argv = [
            sys.executable, "-m", "hd2ctl.cli", "serve", "--port", str(port),
            "--viewer-port", "0", "--period", "0.003", "--record-dir", str(rec_dir),
            "--log-level", "warning", *([] if record else ["--no-record"]),
        ]  # fmt: skip
        proc = subprocess.Popen(argv, env=env, cwd=tmp, stdout=subprocess.DEVNULL)
        try:
            c = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5)
            t_end = time.monotonic() + 60
            while True:
                try:
                    if c.get("/api/status").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > t_end:
                    raise RuntimeError("the service did not start")
                time.sleep(0.2)
            start_running(c, timeout=20)
            c.put("/api/reference", json={"mode": "profile", "profile": "figure_eight"})
            time.sleep(3.0)
            control = int(c.get("/api/status").json()["control_pid"])

            def size() -> int:
                return sum(p.stat().st_size for p in rec_dir.glob("*.mcap"))

            cpu0, size0, t0 = cpu_seconds(control), size(), time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            cpu, grown = (cpu_seconds(control) - cpu0) / wall, (size() - size0) / wall
            loop = c.get("/api/loop").json()
            state = c.get("/api/status").json()["state"]
            c.post("/api/run", json={"action": "stop"})
        finally:
            proc.terminate()
            proc.wait(15)
    return {
        "cpu": cpu,
        "bytes_per_s": grown,
        "p99_ms": loop["lateness_s"]["p99"] * 1e3,
        "median_ms": loop["lateness_s"]["median"] * 1e3,
        "missed": loop["missed_fraction"],
        "running": float(state == "RUNNING"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--src", type=Path, nargs="+", default=[Path(".")])
    args = ap.parse_args()
    results: dict[tuple[str, bool], list[dict[str, float]]] = {}
    load = [os.getloadavg()[0]]
    for _ in range(args.repeat):
        for src in args.src:
            for record in (False, True):
                r = run_case(src.resolve(), record, args.seconds)
                results.setdefault((str(src), record), []).append(r)
                load.append(os.getloadavg()[0])
    floor = bare_loop(0.003, 10.0)
    print(f"machine: {machine()}; load average {min(load):.1f} to {max(load):.1f}")
    print(
        f"bare loop floor at 3 ms (10 s): median {floor[0] * 1e3:.3f} ms, "
        f"p99 {floor[1] * 1e3:.3f} ms"
    )
    print("tree | recording | control CPU (s/s) | bytes/s | lateness median, p99 (ms) | missed")
    for (src, record), runs in results.items():
        m = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        each = ", ".join(f"{r['cpu']:.3f}" for r in runs)
        print(
            f"{src} | {'on' if record else 'off'} | {m['cpu']:.3f} "
            f"({each}) | {m['bytes_per_s'] / 1e3:.1f} KB/s | "
            f"{m['median_ms']:.3f}, {m['p99_ms']:.3f} | {m['missed']:.4f}"
            f"{'' if all(r['running'] for r in runs) else ' (a run left RUNNING)'}"
        )


if __name__ == "__main__":
    main()
