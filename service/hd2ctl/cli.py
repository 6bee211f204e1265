"""The ``hd2ctl`` command: one subcommand per job, each wired in from its own module.

hd2ctl serve       the control service (docs/deploy.md)
hd2ctl emulate     the robot emulator on a UDP port (docs/link.md)
hd2ctl reproduce   the paper's scenarios, tables and figures (docs/results.md)
hd2ctl campaign    randomised closed-loop runs, locally or on a Dask cluster (docs/campaign.md)
hd2ctl demo        a short offline identification and control run, printed
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hd2ctl import __version__

# the libraries whose versions decide how the service behaves (``hd2ctl --version``)
_KEY_LIBRARIES = ("numpy", "numba", "fastapi", "uvicorn", "viser")


def version_text() -> str:
    """hd2ctl's version and those of the key libraries installed beside it."""
    from importlib.metadata import PackageNotFoundError, version

    def _of(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    libs = ", ".join(f"{name} {_of(name)}" for name in _KEY_LIBRARIES)
    return f"hd2ctl {__version__} (Python {sys.version.split()[0]}; {libs})"


def _add_demo_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("demo", help="a short offline identification + control run")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated time (default 10)")
    p.add_argument("--period", type=float, default=1e-3, help="sample time T, s (default 1e-3)")
    p.set_defaults(func=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    import time

    from hd2ctl.experiments.closed_loop import Scenario, simulate
    from hd2ctl.experiments.metrics import identification_rmse, tracking_rmse
    from hd2ctl.experiments.scenarios import SIMULATION_PROFILE, TUNED

    sc = Scenario(
        "demo", "inverse_optimal", args.period, args.seconds, SIMULATION_PROFILE, settings=TUNED
    )
    t0 = time.perf_counter()
    tr = simulate(sc)
    wall = time.perf_counter() - t0
    track = tracking_rmse(tr, sc.transient)
    ident = identification_rmse(tr, sc.transient)
    print(f"{args.seconds:g} s simulated at T = {args.period * 1e3:g} ms in {wall:.1f} s")
    print("tracking RMSE after 2 s: " + ", ".join(f"{k} {v:.3g}" for k, v in track.items()))
    print("one-step identification RMSE: " + ", ".join(f"{k} {v:.3g}" for k, v in ident.items()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hd2ctl",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,  # --version on one line
    )
    parser.add_argument("--version", action="version", version=version_text())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from hd2ctl.robot.emulator_cli import add_emulate_parser, run_emulate

    add_emulate_parser(sub).set_defaults(func=run_emulate)
    from hd2ctl.serve import add_serve_parser

    add_serve_parser(sub)
    from hd2ctl.experiments.reproduce_cli import add_reproduce_parser, run_reproduce

    add_reproduce_parser(sub).set_defaults(func=run_reproduce)
    from hd2ctl.experiments.campaign_cli import add_campaign_parser

    add_campaign_parser(sub)
    _add_demo_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
