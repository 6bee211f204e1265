"""Re-measure every accuracy bound of the tests (tests/bounds.toml) and print bound / measured.

    python tests/bench/measure_bounds.py                   # every group, prints the table
    python tests/bench/measure_bounds.py --only engine_closed_loop --only delay_link_21ms
    python tests/bench/measure_bounds.py --write           # ... and re-set the bounds from it
    python tests/bench/measure_bounds.py --list            # the groups and their tests

The figures are the tests' own: the script runs the tests that assert them (each group of
bounds.toml names them) under pytest with HD2TEST_BOUNDS_MEASURE=1, in which
tests/bounds.py records every figure a test checks and fails none, and collects what they
recorded. A group run more than once (``runs``, for the cases on real processes, whose
figures depend on the machine's timing) keeps its worst figure: the highest for a "max"
bound, the lowest for a "min" one.

Printed per figure: the group, the figure, the bound, the figure measured now, the ratio
bound / measured now (a "max" bound must be above 1, a "min" bound below), the figure the
bound was set from, and the test. ``--write`` re-sets every bound of the groups measured
(bound = margin x measured, rounded up to two significant digits; measured / margin for a
"min" bound, rounded down), except the groups with ``margin = 0`` (a claim the docs make:
reported, never moved), and writes bounds.toml; the diff shows what moved. Exit status 1
when a figure measured now is outside its bound (before any --write), or a test did not
record a figure it has a bound for.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
BOUNDS = ROOT / "tests" / "bounds.toml"
SETTINGS = ("tests", "kind", "margin", "floor", "runs", "unit", "note")


def _load() -> tuple[list[str], dict[str, Any]]:
    text = BOUNDS.read_text(encoding="utf-8")
    header = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        header.append(line)
    return header, tomllib.loads(text)


def _sig(v: float, up: bool) -> float:
    """v rounded to two significant digits, up or down."""
    if v == 0 or not math.isfinite(v):
        return v
    e = math.floor(math.log10(abs(v))) - 1
    q = 10.0**e
    return (math.ceil(v / q) if up else math.floor(v / q)) * q


def _num(v: float) -> str:
    return f"{v:.3g}" if v != 0 else "0.0"


def _toml(header: list[str], data: dict[str, Any]) -> str:
    out = [*header, ""]
    for name, g in data.items():
        out.append(f"[{name}]")
        for key in SETTINGS:
            if isinstance(g.get(key), list):
                out += [f"{key} = [", *(f"    {json.dumps(v)}," for v in g[key]), "]"]
            elif key in g:
                out.append(f"{key} = {json.dumps(g[key])}")
        for fig, entry in g.items():
            if key_is_setting(fig):
                continue
            parts = [f"bound = {_num(entry['bound'])}"]
            if entry.get("measured") is not None:
                parts.append(f"measured = {_num(entry['measured'])}")
            out.append(f"{json.dumps(fig)} = {{ {', '.join(parts)} }}")
        out.append("")
    return "\n".join(out)


def key_is_setting(key: str) -> bool:
    return key in SETTINGS


def _run(tests: list[str], out: Path, log: Path) -> int:
    env = {**os.environ, "HD2TEST_BOUNDS_MEASURE": "1", "HD2TEST_BOUNDS_OUT": str(out)}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests]
    with log.open("a") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        return subprocess.run(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT).returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", default=[], help="a group (repeatable)")
    ap.add_argument("--runs", type=int, help="runs per group (default: the group's own)")
    ap.add_argument("--write", action="store_true", help="re-set the bounds and write the file")
    ap.add_argument("--list", action="store_true", help="list the groups and their tests")
    args = ap.parse_args(argv)

    header, data = _load()
    groups = args.only or list(data)
    unknown = [g for g in groups if g not in data]
    if unknown:
        print(f"unknown groups {unknown}; known: {', '.join(data)}", file=sys.stderr)
        return 2
    if args.list:
        for g in groups:
            print(f"{g}: {', '.join(data[g]['tests'])}")
        return 0

    runs = {g: args.runs or int(data[g].get("runs", 1)) for g in groups}
    values: dict[tuple[str, str], list[float]] = defaultdict(list)
    tests_of: dict[tuple[str, str], str] = {}
    codes = []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "pytest.log"
        t0 = time.monotonic()
        for r in range(max(runs.values())):
            tests = sorted({t for g in groups if runs[g] > r for t in data[g]["tests"]})
            out = Path(tmp) / f"run{r}.jsonl"
            print(f"run {r + 1}: {len(tests)} tests ...", file=sys.stderr, flush=True)
            codes.append(_run(tests, out, log))
            for line in out.read_text().splitlines() if out.exists() else []:
                row = json.loads(line)
                key = (row["group"], row["figure"])
                if row["group"] in groups and runs[row["group"]] > r:
                    values[key].append(math.nan if row["value"] is None else float(row["value"]))
                    tests_of[key] = row["test"]
        wall = time.monotonic() - t0
        if any(codes):
            print(
                f"pytest exited {codes} (a test failed on something other than a bound):\n"
                + log.read_text()[-4000:],
                file=sys.stderr,
            )

    bad = 0
    rows = [("group", "figure", "bound", "measured", "ratio", "set from", "runs (min-max)",
             "test")]  # fmt: skip
    for g in groups:
        kind = data[g].get("kind", "max")
        for fig in [k for k in data[g] if not key_is_setting(k)] + sorted(
            f for (gg, f) in values if gg == g and f not in data[g]
        ):
            vals = values.get((g, fig), [])
            entry = data[g].get(fig, {})
            b = entry.get("bound")
            if not vals:
                rows.append((g, fig, _num(b) if b is not None else "-", "NOT RECORDED", "", "",
                             "0", ""))  # fmt: skip
                bad += 1
                continue
            m = max(vals) if kind == "max" else min(vals)
            ratio = (b / m if m else math.inf) if b is not None else math.nan
            holds = b is not None and math.isfinite(m) and (m < b if kind == "max" else m > b)
            bad += not holds
            flag = "" if holds else "  OUTSIDE"
            if holds and kind == "max" and ratio > 3.0:
                flag = "  LOOSE (> 3x)"
            elif holds and kind == "min" and ratio < 1 / 3:
                flag = "  LOOSE (< 1/3)"
            set_from = entry.get("measured")
            rows.append((
                g, fig, _num(b) if b is not None else "-", _num(m) + flag,
                f"{ratio:.2f}", _num(set_from) if set_from is not None else "-",
                f"{len(vals)} ({_num(min(vals))}-{_num(max(vals))})" if len(vals) > 1 else "1",
                tests_of.get((g, fig), ""),
            ))  # fmt: skip
            if args.write and float(data[g].get("margin", 0)) > 0 and math.isfinite(m):
                margin, floor = float(data[g]["margin"]), float(data[g].get("floor", 0.0))
                nb = _sig(m * margin, up=True) if kind == "max" else _sig(m / margin, up=False)
                data[g][fig] = {"bound": max(nb, floor) if kind == "max" else nb, "measured": m}
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    load = os.getloadavg()
    print(
        f"\n{sum(len(v) for v in values.values())} figures from {len(codes)} pytest run(s) in "
        f"{wall:.0f} s; load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, "
        f"{os.cpu_count()} cores"
    )
    if args.write:
        BOUNDS.write_text(_toml(header, data), encoding="utf-8")
        print(f"wrote {BOUNDS.relative_to(ROOT)}")
    return 1 if bad or any(codes) else 0


if __name__ == "__main__":
    sys.exit(main())
