"""``pneubench learn``: the learning ILC over N trials of a scenario's cycle, against its goals."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from host.analysis.summary import print_learning, print_summary
from host.commands import expectation_status
from host.errors import UsageError
from host.scenario import load
from host.studies.learn import LearnOptions, learning_scenario, run_learning

DEFAULT_TRIALS = 30
"""Enough to evaluate every goal (the growth goals need more than 20 trials)."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "learn",
        help="run the learning ILC over N trials of a scenario's cycle and check its goals",
        description="Play the scenario's first trial N times with the learning ILC (lock-step), "
        "then report the learning curve against the goals: RMS error 10x lower than in trial "
        "0 within 20 trials (5x with --payload other than the scenario's), no growth after, "
        "and the monotonic-convergence condition on the loop identified from the run. Writes "
        "learn.json, learning.png, trials.png, the trace and metrics.json to --out.",
        epilog=(
            "examples:\n"
            "  pneubench learn\n"
            "  pneubench learn --scenario fast-cycle --trials 200\n"
            "  pneubench learn --scenario repetitive-cycle --trials 40 --payload 15"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="repetitive-cycle",
        metavar="NAME|FILE",
        help="shipped scenario or a TOML file; its first trial is the cycle (default "
        "repetitive-cycle)",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=DEFAULT_TRIALS,
        metavar="N",
        help=f"number of trials (default {DEFAULT_TRIALS})",
    )
    p.add_argument(
        "--payload",
        type=float,
        default=None,
        metavar="KG",
        help="a constant payload instead of the scenario's (a robustness run)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output directory (default runs/learn-SCENARIO, -PAYLOADkg with --payload)",
    )
    p.add_argument(
        "--epoch",
        type=float,
        default=None,
        metavar="UNIX_S",
        help="the Unix time the trace's timestamps count from (default: the run's start)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=_do_learn)


def _do_learn(args: argparse.Namespace) -> int:
    if not 1 <= args.trials <= 10000:
        raise UsageError(f"--trials must be in [1, 10000], got {args.trials}")
    scenario = load(args.scenario)
    out = args.out
    if out is None:
        name = f"learn-{scenario.name}"
        if args.payload is not None:
            name += f"-{args.payload:g}kg"
        out = Path("runs") / name
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    opts = LearnOptions(
        scenario=scenario,
        trials=args.trials,
        out_dir=out,
        payload_kg=args.payload,
        epoch_s=float(math.floor(time.time())) if args.epoch is None else args.epoch,
    )
    sc = learning_scenario(opts)  # bad input fails here, before anything is written
    if args.quiet:
        result = run_learning(opts)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        n = sc.n_ticks // args.trials
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("trial {task.fields[trial]}/{task.fields[trials]}"),
            TimeRemainingColumn(),
            transient=True,
        ) as bar:
            task = bar.add_task(sc.name, total=sc.n_ticks, trial=0, trials=args.trials)
            opts.progress = lambda done, total: bar.update(
                task, completed=done, trial=min(done // n + 1, args.trials)
            )
            result = run_learning(opts)
    if not args.quiet:
        print_summary(result.metrics)
        print_learning(result.report)
        print("  ".join(f"{p}" for p in result.paths), file=sys.stderr)
    if result.interrupted:
        print("interrupted: what was written is marked so", file=sys.stderr)
        return 130
    return expectation_status(scenario, result.metrics)
