"""Mutation testing of the core with mutmut (docs/testing.md has the last campaign's results).

    python tests/mutation/run.py                          # every module, nice 19
    python tests/mutation/run.py --only runtime.loop --only supervisor
    python tests/mutation/run.py --keep DIR               # keep the scratch copies in DIR
    python tests/mutation/run.py --keep DIR --report-only # re-read a kept campaign

What is mutated: identification/, control/, link/protocol.py, robot/firmware.py,
runtime/loop.py and the supervisor (runtime/supervisor.py: the guards, the per-tick check,
the reset-storm window and the start's refusal; runtime/safety.py: the state machine). One
campaign per module (CAMPAIGNS), one after the
other, each with the fast unit tests of its module (without the `slow` ones and the
hypothesis-driven closed-loop runs); mutmut runs, for each mutant, only those of them that
call the mutated function (its stats run records which), fastest first, up to the first
failure. Hypothesis runs derandomized, 10 examples (the "mutation" profile, tests/conftest.py).

mutmut (3.x) wants the code under ``src/``: the campaign runs in a scratch copy of the work
tree (tracked and untracked-but-not-ignored files) with ``service/`` moved to ``src/``, so
nothing in the work tree is touched. Decorated functions are not mutated by mutmut (its
trampoline would replace the decorated object): that leaves out the properties. The numba
kernels are plain ``*_py`` functions compiled by assignment (``f = kernel(f_py)``), which
mutmut does mutate; numba cannot compile mutmut's trampoline, so the campaign runs with
``NUMBA_DISABLE_JIT=1`` (the kernels as plain Python, the same code).

The score is killed / (mutants - the ones tests/mutation/equivalent.txt explains as
equivalent); a mutant no test reaches counts as surviving. Prints the score per module, every
survivor (its diff from ``mutmut show``), the wall time and the machine's load average.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EQUIVALENT = Path(__file__).resolve().parent / "equivalent.txt"
MUTMUT = [sys.executable, "-m", "mutmut"]


@dataclass(frozen=True)
class Campaign:
    """One module's campaign: the files mutated, the mutants run, the fast tests that may
    kill them (pytest arguments; mutmut runs a mutant against those of them that reach it)."""

    files: tuple[str, ...]
    mutants: tuple[str, ...]
    tests: tuple[str, ...]


# closed-loop runs of seconds each (a simulation scenario, an engine switch, a convergence
# run): every mutant they reach would run them all (a path mutant that survives ran 60 to
# 250 s of them at load 10-20); the unit tests of each law and the engine's short runs stay
_NOT_CLOSED_LOOP_RUNS = (
    "not commands_are_finite and not simulation_scenario and not ideal_unicycle_converges"
    " and not bumpless"
)

CAMPAIGNS = {
    "identification": Campaign(
        ("src/hd2ctl/identification/*",),
        ("hd2ctl.identification.*",),
        ("tests/unit/test_ekf.py", "tests/unit/test_rhonn.py", "tests/unit/test_rhonn_advance.py",
         "tests/unit/test_learned_input_gains.py", "tests/unit/test_delay.py",
         "tests/unit/test_engine.py", "-k", _NOT_CLOSED_LOOP_RUNS),
    ),
    "control": Campaign(
        ("src/hd2ctl/control/*",),
        ("hd2ctl.control.*",),
        ("tests/unit/test_kinematic.py", "tests/unit/test_super_twisting.py",
         "tests/unit/test_inverse_optimal.py", "tests/unit/test_gains.py",
         "tests/unit/test_super_twisting_kinematic.py", "tests/unit/test_reference.py",
         "tests/unit/test_pi_speed.py", "tests/unit/test_path.py",
         "tests/unit/test_path_spec.py", "tests/unit/test_registry.py",
         "tests/unit/test_controller_blocks.py",
         "tests/unit/test_engine.py",
         "-k", _NOT_CLOSED_LOOP_RUNS),
    ),
    "link.protocol": Campaign(
        ("src/hd2ctl/link/protocol.py",),
        ("hd2ctl.link.protocol.*",),
        ("tests/unit/test_protocol.py", "tests/unit/test_protocol_fuzz.py"),
    ),
    "robot.firmware": Campaign(
        ("src/hd2ctl/robot/firmware.py",),
        ("hd2ctl.robot.firmware.*",),
        ("tests/unit/test_firmware_behaviour.py", "tests/unit/test_firmware_contract.py"),
    ),
    "runtime.loop": Campaign(
        ("src/hd2ctl/runtime/loop.py",),
        ("hd2ctl.runtime.loop.*",),
        ("tests/unit/test_fixed_period_loop.py",),
    ),
    "supervisor": Campaign(
        ("src/hd2ctl/runtime/supervisor.py", "src/hd2ctl/runtime/safety.py"),
        ("hd2ctl.runtime.supervisor.*", "hd2ctl.runtime.safety.*"),
        ("tests/unit/test_supervisor.py", "tests/unit/test_state_machine.py"),
    ),
}  # fmt: skip


_MESSAGE_LINES = (r"^\s*raise \w+\(",)  # raise ValueError(f"... {bound} ...")


def _scratch_copy(dest: Path, campaign: Campaign) -> None:
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
    (dest / "service").rename(dest / "src")
    # mutmut copies src/ and tests/ into mutants/; docs/ too: tests compare with docs/method.md
    lines = ["[mutmut]", "source_paths=src", "also_copy=", "    docs", "only_mutate="]
    lines += [f"    {m}" for m in campaign.files]
    lines += ["pytest_add_cli_args_test_selection="]
    lines += [f"    {t}" for t in campaign.tests]
    # the message of a raised error is text, not behaviour: its condition is mutated, the
    # words and numbers of the message are not (mutmut skips an expression that starts on a
    # line matching a pattern, and everything inside it)
    lines += ["do_not_mutate_patterns=", *(f"    {p}" for p in _MESSAGE_LINES)]
    lines += ["pytest_add_cli_args=", "    -p", "    no:cacheprovider", "    -m", "    not slow"]
    lines += ["    --hypothesis-profile=mutation", ""]
    (dest / "setup.cfg").write_text("\n".join(lines), encoding="utf-8")


def _equivalent() -> dict[str, str]:
    out = {}
    for line in EQUIVALENT.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, why = line.partition(" ")
            out[name] = why.strip()
    return out


def _module(name: str) -> str:
    """hd2ctl.runtime.loop.xǁFixedPeriodLoopǁwait__mutmut_3 -> hd2ctl.runtime.loop"""
    m = re.match(r"(.*?)\.x(?:_|ǁ)", name)
    return m.group(1) if m else name


_DIFFS = """
import json, sys
from mutmut.__main__ import find_mutant
from mutmut.mutation.diff_apply import get_diff_for_mutant
out = {}
for name in json.load(sys.stdin):
    try:
        out[name] = get_diff_for_mutant(name, path=find_mutant(name).path)
    except Exception as exc:  # a mutant mutmut cannot show: say so, keep the others
        out[name] = f"+ ({type(exc).__name__}: {exc})"
json.dump(out, sys.stdout)
"""


def _diffs(work: Path, names: list[str]) -> dict[str, str]:
    """Each mutant's diff (what ``mutmut show`` prints), from one process for all of them."""
    res = subprocess.run(
        [sys.executable, "-c", _DIFFS], cwd=work, input=json.dumps(names),
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    diffs: dict[str, str] = json.loads(res.stdout)
    return diffs


def report(works: list[tuple[Path, Campaign]]) -> int:
    status: dict[str, str] = {}
    where: dict[str, Path] = {}
    for work, campaign in works:
        res = subprocess.run(
            [*MUTMUT, "results", "--all", "true"], cwd=work, capture_output=True, text=True
        )
        for line in res.stdout.splitlines():
            m = re.match(r"\s*(\S+): (.+)$", line)
            if m and any(fnmatch.fnmatch(m.group(1), p) for p in campaign.mutants):
                status[m.group(1)] = m.group(2).strip()
                where[m.group(1)] = work
    equivalent = _equivalent()
    per: dict[str, Counter[str]] = defaultdict(Counter)
    survivors = []
    for name, st in sorted(status.items()):
        kind = "killed" if st in ("killed", "timeout") else st
        if kind not in ("killed", "not checked") and name in equivalent:
            kind = "equivalent"
        per[_module(name)][kind] += 1
        if kind not in ("killed", "equivalent", "not checked"):
            survivors.append((name, st))
    # a campaign stopped before its end leaves mutants "not checked": they are counted apart
    # (not run) and the score is over the mutants run
    total = Counter[str]()
    print(f"{'module':<36} {'mutants':>7} {'not run':>7} {'killed':>7} {'equiv.':>7} "
          f"{'other':>7} {'score':>7}")  # fmt: skip
    for mod, c in [*sorted(per.items()), ("all", total)]:
        if mod != "all":
            total.update(c)
        n = sum(c.values())
        run = n - c["not checked"]
        other = run - c["killed"] - c["equivalent"]
        score = c["killed"] / (run - c["equivalent"]) if run > c["equivalent"] else 1.0
        print(f"{mod:<36} {n:>7} {c['not checked']:>7} {c['killed']:>7} {c['equivalent']:>7} "
              f"{other:>7} {score:>7.1%}")  # fmt: skip
    print(f"\nstatuses: {dict(sum(per.values(), Counter()))}")
    print(f"\n{len(survivors)} not killed and not explained as equivalent:")
    diffs: dict[str, str] = {}
    for work in {where[name] for name, _ in survivors}:
        diffs.update(_diffs(work, [name for name, _ in survivors if where[name] == work]))
    for name, st in survivors:
        changed = [
            ln
            for ln in diffs.get(name, "").splitlines()
            if ln[:1] in "+-" and ln[:3] not in ("+++", "---")
        ]
        print(f"  {name} [{st}]: " + " | ".join(s.strip() for s in changed))
    return 0 if score >= 0.9 else 1


class _LoadSampler(threading.Thread):
    """The 1-minute load average every 15 s while a campaign runs (its min and max)."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples = [os.getloadavg()[0]]
        self._stop = threading.Event()

    def run(self) -> None:
        while not self._stop.wait(15.0):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> tuple[float, float]:
        self._stop.set()
        self.samples.append(os.getloadavg()[0])
        return min(self.samples), max(self.samples)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", default=[], choices=list(CAMPAIGNS))
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--nice", type=int, default=0, help="niceness of mutmut (default 0)")
    ap.add_argument("--keep", type=Path, help="run in (and keep) DIR/<campaign>")
    ap.add_argument("--report-only", action="store_true", help="only report the kept DIR")
    args = ap.parse_args(argv)
    names = args.only or list(CAMPAIGNS)
    base = (args.keep or Path(tempfile.mkdtemp(prefix="hd2ctl-mutation-"))).resolve()
    works = [(base / name, CAMPAIGNS[name]) for name in names]
    if args.report_only:
        return report(works)
    # one numba cache for every campaign: the kernels are compiled once, by the first stats
    # run, and every later process (and every forked mutant) loads them from it
    # NUMBA_DISABLE_JIT=1: the kernels are plain functions compiled by assignment
    # (``f = kernel(f_py)``), so mutmut mutates them, and numba cannot compile mutmut's
    # trampoline (docs/testing.md): the campaign runs them as the plain Python they are
    env = {
        **os.environ,
        "NUMBA_CACHE_DIR": str(base / "numba-cache"),
        "NUMBA_DISABLE_JIT": "1",
    }
    t0 = time.monotonic()
    codes = []
    timing = []
    for name, (work, campaign) in zip(names, works, strict=True):
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        _scratch_copy(work, campaign)
        t1 = time.monotonic()
        sampler = _LoadSampler()
        sampler.start()
        with open(work / "mutmut.log", "w", encoding="utf-8") as log:
            run = subprocess.run(
                ["nice", "-n", str(args.nice), *MUTMUT, "run", "--max-children",
                 str(args.max_children), *campaign.mutants],
                cwd=work, stdout=log, stderr=subprocess.STDOUT, env=env,
            )  # fmt: skip
        lo, hi = sampler.stop()
        minutes = (time.monotonic() - t1) / 60
        timing.append((name, minutes, lo, hi))
        print(f"{name}: mutmut exit {run.returncode}, {minutes:.1f} min, load {lo:.1f}-{hi:.1f}",
              file=sys.stderr, flush=True)  # fmt: skip
        if run.returncode != 0:
            tail = (work / "mutmut.log").read_text(encoding="utf-8", errors="replace")[-3000:]
            print(tail, file=sys.stderr)
        codes.append(run.returncode)
    wall = time.monotonic() - t0
    code = report(works)
    print(f"\nmutmut at nice {args.nice}, {args.max_children} children, {os.cpu_count()} cores:")
    for name, minutes, lo, hi in timing:
        print(f"  {name:<16} {minutes:5.1f} min wall, load average (1 min) {lo:.1f}-{hi:.1f}")
    print(f"  {'all':<16} {wall / 60:5.1f} min wall; in {base}")
    if args.keep is None:
        shutil.rmtree(base, ignore_errors=True)
    return code if not any(codes) else max(codes)


if __name__ == "__main__":
    sys.exit(main())
