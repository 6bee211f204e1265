"""The six mutations issue 20 names, each applied alone to a scratch copy of the work tree,
and the part of the suite that must catch it run there: each must fail (docs/testing.md).

    python tests/mutation/named.py            # all six, ~3 min
    python tests/mutation/named.py --only shutdown_zero_volts

The copy holds the tracked and untracked-but-not-ignored files; its ``service/`` comes first
on PYTHONPATH (tests/support.py and faultrig start the service from the copy too), so the
mutated code is what the tests and the processes they start run. Prints, per mutation, the
tests that failed (the ones that kill it) or SURVIVED; exit status 1 if any survived.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation(
        "kinematic_law_on_the_sample",
        "the kinematic law fed the sample instead of the predicted drift (one tick misaligned)",
        "service/hd2ctl/control/inverse_optimal.py",
        "chi2_ref = self.tracker.sprocket_reference(ahead.drift, ref2)",
        "chi2_ref = self.tracker.sprocket_reference(measurement.x, ref2)",
        (
            "tests/unit/test_engine.py::test_engine_closed_loop_short_run_tracks_within_the_measured_bounds",
            "tests/unit/test_inverse_optimal.py::test_inverse_optimal_simulation_scenario_tracks_and_identifies_within_the_measured_bounds",
        ),
    ),
    Mutation(
        "recorder_writer_10_ms",
        "the recorder's writer sleeping 10 ms per message",
        "service/hd2ctl/recordings/writer.py",
        "        channel, t, seq, payload = item\n",
        "        channel, t, seq, payload = item\n        time.sleep(0.01)\n",
        (
            "tests/unit/test_recorder.py::test_default_settings_keep_up_at_3ms_for_two_seconds",
            "tests/unit/test_recorder.py::test_the_writer_takes_a_fraction_of_the_period_per_message",
        ),
    ),
    Mutation(
        "shutdown_zero_volts",
        "the zero-volt writes of the shutdown path removed",
        "service/hd2ctl/runtime/service.py",
        "            self.link.write(Command.zero())\n            await asyncio.sleep(self.T)",
        "            await asyncio.sleep(self.T)",
        (
            "tests/faults/test_crash.py::test_the_api_process_killed_alone_stops_the_control_process_and_the_motors",
            "tests/integration/test_service.py::test_sigterm_commands_zero_volts_and_exits_cleanly",
        ),
    ),
    Mutation(
        "watchdog_at_its_time",
        "the firmware watchdog's > changed to >=",
        "service/hd2ctl/robot/firmware.py",
        "now_us - self._last_fresh_us > self._watchdog_us",
        "now_us - self._last_fresh_us >= self._watchdog_us",
        ("tests/unit/test_firmware_behaviour.py",),
    ),
    Mutation(
        "v1_neuron_without_v1_v2",
        "the v1 neuron's S(v1) S(v2) term replaced by S(v1) S(v1)",
        "service/hd2ctl/identification/rhonn.py",
        "terms = (Term((j,)), Term((j, other)), Term((other,)), Term(), Term(linear=j))",
        "terms = (Term((j,)), Term((j, j)), Term((other,)), Term(), Term(linear=j))",
        ("tests/unit/test_rhonn.py", "tests/unit/test_identification_model_free.py"),
    ),
    Mutation(
        "velocity_weight_20_T",
        "the velocity input weight 50 T changed to 20 T",
        "service/hd2ctl/identification/rhonn.py",
        "w_v, w_i = 50.0 * T, 1000.0 * T",
        "w_v, w_i = 20.0 * T, 1000.0 * T",
        ("tests/unit/test_rhonn.py", "tests/unit/test_identification_model_free.py"),
    ),
)


def _copy(dest: Path) -> None:
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for rel in filter(None, files):
        if (ROOT / rel).is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)


def run_one(m: Mutation) -> list[str]:
    """The tests that fail with ``m`` applied (empty: it survived)."""
    with tempfile.TemporaryDirectory(prefix=f"hd2ctl-{m.name}-") as tmp:
        work = Path(tmp)
        _copy(work)
        path = work / m.path
        text = path.read_text(encoding="utf-8")
        if text.count(m.old) != 1:
            raise SystemExit(f"{m.name}: {m.old!r} is not once in {m.path}: update MUTATIONS")
        path.write_text(text.replace(m.old, m.new), encoding="utf-8")
        env = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_BOUNDS")}
        env["PYTHONPATH"] = str(work / "service") + os.pathsep + env.get("PYTHONPATH", "")
        env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *m.tests],
            cwd=work, env=env, capture_output=True, text=True,
        )  # fmt: skip
        failed = re.findall(r"^FAILED (.+?)(?: - .*)?$", proc.stdout, flags=re.M)
        if proc.returncode != 0 and not failed:
            failed = [f"(pytest exit {proc.returncode}: {proc.stdout[-300:]!r})"]
        return failed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", default=[], choices=[m.name for m in MUTATIONS])
    args = ap.parse_args(argv)
    survived = 0
    for m in MUTATIONS:
        if args.only and m.name not in args.only:
            continue
        failed = run_one(m)
        survived += not failed
        print(f"{m.name}: {m.what}")
        print("    " + ("\n    ".join(f"killed by {t}" for t in failed) if failed else "SURVIVED"))
        sys.stdout.flush()
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
