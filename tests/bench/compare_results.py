"""Compare two ``hd2ctl reproduce`` records figure by figure.

    python tests/bench/compare_results.py BEFORE/results.json AFTER/results.json

Every number found at the same place in both records (scenarios, sweep, comparison over
seeds: the tracking and identification figures) is compared by its relative change
|a - b| / max(|a|, |b|); the run's cost and its circumstances (wall and CPU times, speeds,
the machine, the version, the date) are left out. Prints the count compared, the largest
relative changes with their paths, and the numbers found in only one record.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

# the run's cost and circumstances, not its results
SKIP = {
    "wall_time_s", "cpu_time_s", "speed", "machine", "version", "date", "started", "jobs",
    "ticks_per_s", "wall_s", "cpu_s", "elapsed_s",
}  # fmt: skip


def leaves(node: Any, path: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(node, dict):
        for key, value in node.items():
            if key in SKIP or key.endswith("wall_time_s"):
                continue
            yield from leaves(value, f"{path}.{key}" if path else str(key))
    elif isinstance(node, list):
        for j, value in enumerate(node):
            yield from leaves(value, f"{path}[{j}]")
    elif isinstance(node, bool):
        return
    elif isinstance(node, int | float):
        yield path, float(node)


def relative(a: float, b: float) -> float:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    scale = max(abs(a), abs(b))
    return math.inf if not math.isfinite(scale) else abs(a - b) / scale


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--top", type=int, default=10)
    args = p.parse_args(argv)
    a = dict(leaves(json.loads(args.before.read_text())))
    b = dict(leaves(json.loads(args.after.read_text())))
    common = sorted(set(a) & set(b))
    changes = sorted(((relative(a[k], b[k]), k) for k in common), reverse=True)
    print(f"{len(common)} figures compared; {len(set(a) - set(b))} only before, "
          f"{len(set(b) - set(a))} only after")  # fmt: skip
    equal = sum(1 for r, _ in changes if r == 0.0)
    print(f"bit-for-bit equal: {equal} of {len(common)}")
    if changes:
        print(f"largest relative change: {changes[0][0]:.3g} ({changes[0][1]})")
    for r, k in changes[: args.top]:
        print(f"  {r:10.3g}  {k}: {a[k]!r} -> {b[k]!r}")
    for k in sorted(set(a) ^ set(b))[: args.top]:
        print(f"  only in {'before' if k in a else 'after'}: {k}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
