"""``hd2ctl reproduce``: the paper's scenarios, tables and figures (docs/results.md).

``cli.py`` wires it in with :func:`add_reproduce_parser` and calls :func:`run_reproduce`.
Exit codes: 0 done, 2 bad arguments (an unknown scenario, a plant file that cannot be read or
has a bad key: the message names it).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path("out/reproduce")


def add_reproduce_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``reproduce`` subcommand; the caller sets ``func``."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "reproduce",
        help="run the paper's scenarios; write results.json, results.md and figures",
        description="Run the paper's scenarios (simulation, comparison_inverse_optimal, "
        "comparison_super_twisting, realtime_1, realtime_2), the comparison under the "
        "real-time impairments, and the delay and loss sweep, and write OUT/results.json, "
        "OUT/results.md and OUT/figures/*.png (docs/results.md).",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="DIR",
        help=f"output directory (default ./{DEFAULT_OUT})",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument(
        "--plant",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="plant parameters from the [plant] table of a TOML file (keys left out keep "
        "their defaults); the controllers and the identifier keep the same settings",
    )
    p.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help="run only this scenario (repeatable); delay_sweep names the sweep",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--no-sweep", action="store_true", help="skip the delay and loss sweep (60 short runs)"
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=10,
        metavar="N",
        help="seeds of the comparison over seeds, 0 .. N-1 (default 10; 0 skips it: every "
        "controller of the comparison in two regimes, 20 s each)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=2,
        metavar="N",
        help="processes to run the scenarios on (default 2; the numbers do not depend on it)",
    )
    return p


def _error(message: str) -> int:
    print(f"hd2ctl reproduce: error: {message}", file=sys.stderr)
    return 2


def run_reproduce(args: argparse.Namespace) -> int:
    from hd2ctl.experiments.report import format_summary
    from hd2ctl.experiments.reproduce import reproduce, select_scenarios
    from hd2ctl.robot.plant import PlantConfigError, PlantParams

    plant = PlantParams()
    if args.plant is not None:
        try:
            plant = PlantParams.from_toml(args.plant)
        except PlantConfigError as exc:
            return _error(f"--plant {args.plant}: {exc}")
        except OSError as exc:
            return _error(f"--plant {args.plant}: {exc.strerror or exc}")
        except UnicodeDecodeError:
            return _error(f"--plant {args.plant}: not a UTF-8 text file")
    if args.jobs < 1:
        return _error(f"--jobs must be >= 1, got {args.jobs}")
    if args.seeds < 0:
        return _error(f"--seeds must be >= 0, got {args.seeds}")
    try:
        select_scenarios(plant, args.seed, args.only)
    except ValueError as exc:
        return _error(f"--only: {exc}")

    record = reproduce(
        args.out,
        plant=plant,
        seed=args.seed,
        only=args.only,
        figures=not args.no_figures,
        sweep=not args.no_sweep,
        seeds=args.seeds,
        jobs=args.jobs,
        progress=sys.stderr,
        command=" ".join(["hd2ctl", *map(shlex.quote, sys.argv[1:])]),
    )
    print(format_summary(record))
    for name, s in record["scenarios"].items():
        tr = s["tracking_rmse"]
        cells = ", ".join(
            f"{k} {v * 1e3:.3g} {'mrad' if k == 'theta' else 'mm'}" if v is not None else f"{k} n/a"
            for k, v in tr.items()
        )
        print(f"  {name:<28} tracking RMSE {cells}  ({s['speed']:.1f} sim s / wall s)")
    multi = record.get("comparison_multiseed")
    if multi:
        print(f"comparison over {len(multi['seeds'])} seeds (median x / y mm, theta mrad):")
        for regime, per in multi["regimes"].items():
            cells = "; ".join(
                f"{c} {f['x']['median'] * 1e3:.3g} / {f['y']['median'] * 1e3:.3g} / "
                f"{f['theta']['median'] * 1e3:.3g}"
                for c, f in per.items()
            )
            print(f"  {regime}: {cells}")
    print(f"wrote {args.out / 'results.json'}, {args.out / 'results.md'}", end="")
    print(
        f", {len(record['figures'])} figures in {args.out / 'figures'}" if record["figures"] else ""
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hd2ctl")
    sub = parser.add_subparsers(dest="command", required=True)
    add_reproduce_parser(sub).set_defaults(func=run_reproduce)
    args = parser.parse_args(["reproduce", *(sys.argv[1:] if argv is None else argv)])
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
