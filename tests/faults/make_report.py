"""Turn the fault suite's results (artifacts/faults/results.jsonl) into the tables of
docs/reliability.md.

    python -m pytest tests/faults -q          # writes artifacts/faults/results.jsonl
    python tests/faults/make_report.py        # rewrites the part of docs/reliability.md
                                              # between the two "results" markers

The newest record of each case wins (the file is appended to by every run). ``--check``
exits 1 when the document is not what the results give (nothing is written).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "artifacts" / "faults" / "results.jsonl"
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
    if r["case"] == "schemathesis":  # its summary line: "N generated, N passed"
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


def render(records: list[dict[str, Any]]) -> str:
    passed = sum(1 for r in records if r.get("passed"))
    newest = max((r.get("time", "") for r in records), default="")
    loads = [r["loadavg"][0] for r in records if "loadavg" in r]
    rt = {r.get("rt_priority") for r in records}
    head = [
        f"{passed} of {len(records)} cases pass (newest result {newest}; 1-minute load average "
        f"during the cases {min(loads):.1f} to {max(loads):.1f}; rig SCHED_FIFO priority "
        f"{', '.join(str(p) for p in sorted(rt, key=str))}).",
        "",
    ]
    return "\n".join([*head, *table(records), *details(records)])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--doc", type=Path, default=DOC)
    parser.add_argument("--check", action="store_true", help="only compare, exit 1 if stale")
    args = parser.parse_args(argv)
    doc = args.doc.read_text(encoding="utf-8")
    if BEGIN not in doc or END not in doc:
        print(f"{args.doc}: the markers are missing:\n{BEGIN}\n{END}", file=sys.stderr)
        return 2
    before, rest = doc.split(BEGIN, 1)
    _, after = rest.split(END, 1)
    new = f"{before}{BEGIN}\n{render(latest(args.results))}\n{END}{after}"
    if args.check:
        return 0 if new == doc else 1
    args.doc.write_text(new, encoding="utf-8")
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
