"""Make the results section of docs/reliability.md from one fault-suite run.

    python tests/faults/make_report.py --run     # runs tests/faults (~5 min) into a fresh
                                                 # results file, commits it beside the doc
                                                 # (docs/reliability-results.jsonl) and
                                                 # rewrites the doc's results section from it
    python tests/faults/make_report.py           # rewrites the section from that file
    python tests/faults/make_report.py --check   # CI (tests/unit/test_reliability_report.py)

The section is made from docs/reliability-results.jsonl, the records of one run (checked in:
a CI run's own figures differ from run to run, so the doc is checked against the run it was
made from, not re-made). It names the file's SHA-256, and prints the tracking bounds each case
asserted, as the case recorded them. ``--check`` exits 1 when the section is not what the file
gives (a number edited by hand, or the file changed without the doc), or when a bound recorded
in the file is not the one tests/bounds.toml now sets (bounds moved without a new run), or
when a record does not come from one run (cases of several runs mixed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "reliability-results.jsonl"
DOC = ROOT / "docs" / "reliability.md"
BEGIN = "<!-- results:begin (tests/faults/make_report.py writes this part) -->"
END = "<!-- results:end -->"
GROUPS = ("network", "crash", "guards", "access", "api", "load")


def latest(path: Path) -> list[dict[str, Any]]:
    """The newest record of each case, in the order of GROUPS then first appearance."""
    by_case: dict[str, dict[str, Any]] = {}
    order: list[str] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        if rec["case"] not in by_case:
            order.append(rec["case"])
        by_case[rec["case"]] = rec
    rank = {g: i for i, g in enumerate(GROUPS)}
    return sorted(
        (by_case[c] for c in order),
        key=lambda r: (rank.get(r.get("group", ""), len(GROUPS)), order.index(r["case"])),
    )


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v * 1e3:.1f}"


def _ms(v: float | None) -> str:
    return "–" if v is None else f"{v * 1e3:.1f} ms"


def _did(r: dict[str, Any]) -> str:
    text = _did_text(r)
    return f"{text}; {r['note']}" if r.get("note") else text


def _did_text(r: dict[str, Any]) -> str:
    if r["case"].startswith("schemathesis"):  # its summary line: "N generated, N passed"
        lines = [ln for ln in r.get("summary", []) if re.match(r"^\d+ generated", ln)]
        return f"{'; '.join(lines) or '?'}; exit code {r.get('exit_code')}"
    if "did" in r:
        return str(r["did"])
    moves = [t.replace("->", " → ") for t in r.get("transitions", []) if "IDLE (stop" not in t]
    if not moves and "transitions" in r:
        return "ran on (RUNNING until stopped)"
    return "; ".join(moves) or "–"


def _robot(r: dict[str, Any]) -> str:
    watchdog = r.get("checks", {}).get("robot_stopped_within_watchdog", {}).get("detail") or {}
    if watchdog.get("silence_s") is not None:
        return (
            f"watchdog tripped {_ms(watchdog['silence_s'])} after the last command it got "
            f"(robot clock), u = {watchdog.get('u')}"
        )
    if "robot_after" in r:
        a = r["robot_after"]
        return (
            f"at 0 V {_ms(r.get('robot_at_0_V_after_s'))} after the kill, u = {a['u_applied']}, "
            f"watchdog tripped: {a['watchdog_tripped']}"
        )
    if "robot" in r and "rejected_growth" in r["robot"]:
        rb = r["robot"]
        return f"never moved; rejected {rb['rejected_growth']}"
    if "robot_u_max" in r:
        return f"applied max {r['robot_u_max']:.2f} V"
    if "robot_while_fault" in r:
        return f"restarted robot held at {r['robot_while_fault']['u_applied']} V until reset"
    rb = r.get("robot", {})
    if "watchdog_tripped" in rb:
        d = rb.get("delta", {})
        return (
            f"watchdog never tripped; got {d.get('commands_received', '?')} commands, "
            f"missed {d.get('commands_missed', '?')}"
        )
    return "–"


def _recording(r: dict[str, Any]) -> str:
    rec = r.get("recording")
    if not rec:
        return "–"
    gaps = "contiguous" if not rec["gaps"] else f"GAPS {rec['gaps']}"
    return f"{rec['ticks']} ticks, {gaps}" + ("" if rec["complete"] else " (unfinished file)")


def _u(r: dict[str, Any]) -> str:
    if "u_max" not in r:
        return "–"
    return f"{r['u_max']:.2f} / {r['u_limit']:g} V"


def _tracking(r: dict[str, Any]) -> str:
    t = r.get("tracking") or {}
    if not t.get("frames"):
        return "–"
    figures = f"{_mm(t['rmse_x'])} / {_mm(t['rmse_y'])} / {_mm(t['rmse_theta'])}"
    return figures if "tracking" in r.get("tracking_asserted", []) else f"({figures})"


def _result(r: dict[str, Any]) -> str:
    ok = "pass" if r.get("passed") else "**FAIL**"
    attempts = r.get("attempts") or []
    if len(attempts) > 1:
        why = [
            "a VM stall" if a.get("stall_before_fault_s") else ", ".join(a["faults"]) or "?"
            for a in attempts[:-1]
        ]
        ok += f" (attempt {len(attempts)}; before: {'; '.join(why)})"
    return ok


def table(records: list[dict[str, Any]]) -> list[str]:
    out = [
        "| case | injected | service did | link seen | robot | recording | max abs(u) / limit "
        "| RMSE x / y (mm) / θ (mrad), (not asserted) | loop p99 | result |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in records:
        t = r.get("tracking") or {}
        row = [
            f"`{r['case']}`",
            r["injected"],
            _did(r),
            ", ".join(r.get("link_states", [])) or "–",
            _robot(r),
            _recording(r),
            _u(r),
            _tracking(r),
            _ms(t.get("lateness_p99")),
            _result(r),
        ]
        out.append("| " + " | ".join(str(c).replace("|", "/") for c in row) + " |")
    return out


def details(records: list[dict[str, Any]]) -> list[str]:
    """The figures particular to some cases."""
    out: list[str] = []
    by = {r["case"]: r for r in records}
    if "delay_steps" in by:
        out += [
            "",
            "Delay steps (one run, RMSE per step after 1 s of settling; asserted up to 20 ms):",
            "",
        ]
        out += ["| one-way delay | frames | RMSE x / y (mm) / θ (mrad) | loop p99 |"]
        out += ["| --- | --- | --- | --- |"]
        for w in by["delay_steps"].get("windows", []):
            out.append(
                f"| {w['delay_s'] * 1e3:g} ms | {w['frames']} | {_mm(w['rmse_x'])} / "
                f"{_mm(w['rmse_y'])} / {_mm(w['rmse_theta'])} | {_ms(w['lateness_p99'])} |"
            )
    for name in ("blackout", "blackout_uplink"):
        r = by.get(name)
        if r and r.get("robot_trip"):
            trip = r["robot_trip"]
            out += [
                "",
                f"`{name}`: the robot's watchdog tripped between {_ms(trip['after_s'])} and "
                f"{_ms(trip['before_s'])} after the cut (two polls of its status); the service "
                f"went FAULT {_ms(r.get('service_fault_delay_s'))} after the last tick that had "
                f"a sample; after the blackout the robot was not driven again "
                f"({not r.get('robot_moved_after_blackout')}).",
            ]
    if "garbage_flood" in by:
        r = by["garbage_flood"]
        q, f = r.get("quiet_window", {}), r.get("flood_window", {})
        out += [
            "",
            f"`garbage_flood`: {r.get('sent_flood')} datagrams from a stranger, "
            f"{r.get('wrong_source')} counted as `wrong_source`, "
            f"{r.get('kernel_drops_flood')} dropped by the kernel; crafted packets counted per "
            f"reason: {r.get('per_reason')}. Quiet window {q.get('frames')} ticks, p99 "
            f"{_ms(q.get('lateness_p99'))}; flood window {f.get('frames')} ticks, p99 "
            f"{_ms(f.get('lateness_p99'))}; ticks without a fresh sample "
            f"{_pct(q.get('lost_fraction'))} -> {_pct(f.get('lost_fraction'))}.",
        ]
    if "api_load" in by:
        r = by["api_load"]
        out += [
            "",
            "`api_load`: unloaded and loaded segments alternate in one run (every tick's "
            "lateness, pooled per kind; equal total time):",
            "",
            "| window | ticks | missed deadlines | lateness p50 | p99 | max |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for name, w in r.get("windows", {}).items():
            out.append(
                f"| {name} | {w['ticks']} | {w['missed_deadlines']} | "
                f"{_us(w['lateness_p50_s'])} | {_ms(w['lateness_p99_s'])} | "
                f"{_ms(w['lateness_max_s'])} |"
            )
        segs = r.get("segments", [])
        ld = r.get("load", {})
        ratio = r.get("p99_ratio")
        out += [
            "",
            (
                f"p99 loaded / unloaded = {ratio:.2f} (the issue asks <= 1.20; measured, "
                "not asserted). "
                if ratio
                else ""
            )
            + "p99 per segment, unloaded / loaded: "
            + ", ".join(f"{_ms(g['unloaded_p99_s'])} / {_ms(g['loaded_p99_s'])}" for g in segs)
            + f". REST: {ld.get('rest_codes')}, bursts of {ld.get('rest_burst_s')} s, latency "
            f"p50 {_ms(ld.get('rest_latency_p50_s'))}, p99 {_ms(ld.get('rest_latency_p99_s'))}; "
            f"WebSocket frames per client and segment {ld.get('ws_frames_min')} (least) to "
            f"{ld.get('ws_frames_median')} (median).",
        ]
    crash = [by[c] for c in ("emulator_restart", "service_sigkill", "api_sigkill") if c in by]
    for r in crash:
        bits = {
            "emulator_restart": lambda r: (
                f"FAULT seen within {r.get('fault_after_s')} s of the kill (status polled), the "
                f"restarted robot heard again {r.get('heard_again_after_s')} s after it started,"
                f" after reset and start it travelled "
                f"{r.get('after_restart', {}).get('travelled_m', 0):.2f} m"
            ),
            "service_sigkill": lambda r: (
                f"last frame seen {r.get('last_frame_seen')}, last tick in the file "
                f"{r.get('recording', {}).get('last_k')} ({r.get('lost_at_the_end_ticks')} "
                f"ticks lost at the end, the bound is 333 = 1 s); {r.get('ignored_bytes')} "
                f"torn bytes ignored"
            ),
            "api_sigkill": lambda r: (
                f"the control process stopped by itself {r.get('control_process_exit_s')} s "
                f"after the API process died"
            ),
        }
        out += ["", f"`{r['case']}`: {bits[r['case']](r)}."]
    return out


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v * 100:.0f} %"


def _us(v: float | None) -> str:
    return "–" if v is None else f"{v * 1e6:.1f} us"


def bounds_table(records: list[dict[str, Any]]) -> list[str]:
    """The tracking bounds each case asserted (tests/bounds.toml [faults_tracking], as the case
    recorded them), mm and mrad."""
    out = [
        "",
        "Tracking bounds asserted (RMSE x / y in mm, θ in mrad; tests/bounds.toml, 3x the worst "
        "of three runs):",
        "",
        "| case | window | bound x / y / θ |",
        "| --- | --- | --- |",
    ]
    for r in records:
        for label, b in (r.get("bounds") or {}).items():
            cells = " / ".join("–" if v is None else f"{v * 1e3:.2g}" for v in b.values())
            out.append(f"| `{r['case']}` | {label} | {cells} |")
    return out


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def render(records: list[dict[str, Any]], sha256: str) -> str:
    passed = sum(1 for r in records if r.get("passed"))
    newest = max((r.get("time", "") for r in records), default="")
    loads = [r["loadavg"][0] for r in records if "loadavg" in r]
    rt = {r.get("rt_priority") for r in records}
    retried = [r["case"] for r in records if len(r.get("attempts") or []) > 1]
    head = [
        f"<!-- made from docs/reliability-results.jsonl, sha256 {sha256} -->",
        f"{passed} of {len(records)} cases pass in one run of the suite (newest result {newest}; "
        f"1-minute load average during the cases {min(loads):.1f} to {max(loads):.1f}; rig "
        f"SCHED_FIFO priority {', '.join(str(p) for p in sorted(rt, key=str))}; "
        + (f"retried once after a VM stall: {', '.join(retried)})." if retried else "no retry)."),
        "",
    ]
    return "\n".join([*head, *table(records), *bounds_table(records), *details(records)])


def stale_bounds(records: list[dict[str, Any]]) -> list[str]:
    """Bounds recorded in the results that tests/bounds.toml no longer sets."""
    sys.path.insert(0, str(ROOT / "tests"))
    import bounds

    bad = []
    for r in records:
        for label, b in (r.get("bounds") or {}).items():
            for axis, value in b.items():
                name = f"{r['case']}.{label}.{axis}"
                try:
                    now: float | None = bounds.bound("faults_tracking", name)
                except KeyError:
                    now = None
                if value != now:
                    bad.append(f"{name}: {value} in the results, {now} in tests/bounds.toml")
    return bad


def run_suite(out: Path) -> int:
    """tests/faults into a fresh results file ``out``; the pytest exit code."""
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp) / "results.jsonl"
        env = {**os.environ, "HD2CTL_FAULTS_RESULTS": str(fresh)}
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/faults"]
        code = subprocess.run(cmd, cwd=ROOT, env=env).returncode
        out.write_bytes(fresh.read_bytes())
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--doc", type=Path, default=DOC)
    parser.add_argument("--run", action="store_true", help="run tests/faults into --results first")
    parser.add_argument("--check", action="store_true", help="only compare, exit 1 if stale")
    args = parser.parse_args(argv)
    code = run_suite(args.results) if args.run else 0
    doc = args.doc.read_text(encoding="utf-8")
    if BEGIN not in doc or END not in doc:
        print(f"{args.doc}: the markers are missing:\n{BEGIN}\n{END}", file=sys.stderr)
        return 2
    before, rest = doc.split(BEGIN, 1)
    _, after = rest.split(END, 1)
    records = latest(args.results)
    new = f"{before}{BEGIN}\n{render(records, digest(args.results))}\n{END}{after}"
    if args.check:
        problems = stale_bounds(records)
        n_lines = sum(1 for ln in args.results.read_text().splitlines() if ln.strip())
        if n_lines != len(records):
            problems.append(f"{n_lines} records for {len(records)} cases: not one run")
        if new != doc:
            problems.append(f"{args.doc.name}: the results section is not what the file gives")
        for p in problems:
            print(p, file=sys.stderr)
        return 1 if problems else 0
    args.doc.write_text(new, encoding="utf-8")
    print(f"wrote {args.doc} from {args.results}")
    return code


if __name__ == "__main__":
    sys.exit(main())
