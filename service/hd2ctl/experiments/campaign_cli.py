"""``hd2ctl campaign``: the command line of a robustness campaign (docs/campaign.md).

``cli.py`` wires it in with :func:`add_campaign_parser`. Exit codes: 0 done, 2 bad
arguments (a spec error names the key and its bound; an output directory holding another
campaign names the difference), 3 the Dask scheduler could not be reached, 130 interrupted
(the rows done are kept: the same command resumes).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any


def add_campaign_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``campaign`` subcommand (it sets its own ``func``)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "campaign",
        help="many closed-loop runs on randomised plants, delays and losses; Parquet rows, "
        "summary.json, figures",
        description="Run N closed-loop simulations, each on a plant, a loop delay, a loss "
        "model and rate and a reference profile drawn from the spec (run i's draws depend on "
        "the seed and i alone), once per controller of the spec, on local processes or a "
        "Dask cluster; write DIR/runs.parquet (a row per run and controller, as runs "
        "finish: a rerun resumes), DIR/summary.json and DIR/figures/*.png (docs/campaign.md).",
    )
    p.add_argument("--runs", type=int, metavar="N", help="draws to run (required)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (required)")
    p.add_argument(
        "--spec",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="the distributions (default: the spec shipped with hd2ctl, docs/campaign.md)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a Dask scheduler (tcp://host:8786) to run on; default: local processes",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="local processes (default: the CPUs this process may use); not with --scheduler",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--print-spec", action="store_true", help="print the default spec and exit")
    p.set_defaults(func=run_campaign_cli)
    return p


def _error(message: str) -> int:
    print(f"hd2ctl campaign: error: {message}", file=sys.stderr)
    return 2


def run_campaign_cli(args: argparse.Namespace) -> int:
    from hd2ctl.experiments.campaign_spec import SpecError, default_spec_text, load_spec

    if args.print_spec:
        print(default_spec_text(), end="")
        return 0
    if args.runs is None or args.out is None:
        return _error("--runs N and --out DIR are required")
    if args.runs < 1:
        return _error(f"--runs must be >= 1, got {args.runs}")
    if args.seed < 0:
        return _error(f"--seed must be >= 0, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        return _error(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        return _error("--workers is for local processes; a Dask cluster has its own workers")
    try:
        spec, text = load_spec(args.spec)
    except SpecError as exc:
        return _error(f"--spec: {exc}")

    from hd2ctl.experiments.campaign import (
        CampaignInterruptedError,
        SchedulerUnreachableError,
        run_campaign,
    )
    from hd2ctl.experiments.campaign_report import format_summary
    from hd2ctl.experiments.campaign_store import CampaignMismatchError

    try:
        summary = run_campaign(
            args.out,
            runs=args.runs,
            seed=args.seed,
            spec=spec,
            spec_text=text,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=sys.stderr,
            figures=not args.no_figures,
            command=" ".join(["hd2ctl", *map(shlex.quote, sys.argv[1:])]),
        )
    except CampaignMismatchError as exc:
        return _error(f"--out: {exc}")
    except CampaignInterruptedError as exc:
        print(f"hd2ctl campaign: {exc}; run the same command again to resume", file=sys.stderr)
        return 130
    except SchedulerUnreachableError as exc:
        print(f"hd2ctl campaign: error: --scheduler {args.scheduler}: {exc}", file=sys.stderr)
        return 3
    print(format_summary(summary))
    print(f"wrote {args.out / 'runs.parquet'}, {args.out / 'summary.json'}", end="")
    print(
        f", {len(summary['figures'])} figures in {args.out / 'figures'}"
        if summary["figures"]
        else ""
    )
    return 0
