"""``pneubench learn``: the learning ILC over N trials of a scenario's cycle, against its goals."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from host.analysis.summary import print_learning, print_summary
from host.base.errors import UsageError
from host.base.options import add_options, from_options
from host.bench.processes import ProcessOptions
from host.commands import (
    UNIX_TIME,
    HelpFormatter,
    add_study_output_options,
    scenario_label,
    verdict_status,
)
from host.interfaces.busopts import add_bus_options, bus_kwargs
from host.nodes.cli import add_sched_options, sched_of
from host.nodes.sched import SchedRequest
from host.scenarios.scenario import load
from host.studies.learn import LearnOptions, learning_scenario, run_learning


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
            "  pneubench learn --scenario repetitive-cycle --trials 40 --payload 15\n"
            "  pneubench learn --scenario fast-cycle --trials 50 --processes"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="repetitive-cycle",
        metavar="NAME|FILE",
        help="shipped scenario or a TOML file; its first trial is the cycle",
    )
    add_options(p, LearnOptions)
    p.add_argument(
        "--epoch",
        type=UNIX_TIME,
        default=None,
        metavar="UNIX_S",
        help="the Unix time the trace's timestamps count from (default: the run's start)",
    )
    g = p.add_argument_group("one process per node (real time)")
    g.add_argument(
        "--processes",
        action="store_true",
        help="run every node as its own process on the wall clock (as run --processes): "
        "trials the bench disturbed are marked and left out of the goals",
    )
    add_options(g, ProcessOptions, "trigger")
    add_sched_options(g)
    add_bus_options(p)
    add_study_output_options(p, "runs/learn-SCENARIO, -PAYLOADkg with --payload")
    p.set_defaults(func=_do_learn)


def _do_learn(args: argparse.Namespace) -> int:
    scenario = load(args.scenario)
    out = args.out
    if out is None:
        name = f"learn-{scenario_label(args.scenario, scenario)}"
        if args.payload is not None:
            name += f"-{args.payload:g}kg"
        if args.processes:
            name += "-processes"
        out = Path("runs") / name
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    asked = args.trigger != ProcessOptions.trigger or args.sched != SchedRequest.policy
    if not args.processes and (asked or args.cpus):
        raise UsageError("--trigger, --sched and --cpus apply to --processes runs only")
    if args.processes and args.epoch is not None:
        raise UsageError("--epoch is for lock-step runs: --processes runs on the wall clock")
    opts = from_options(
        LearnOptions,
        args,
        scenario=scenario,
        out_dir=out,
        epoch_s=float(math.floor(time.time())) if args.epoch is None else args.epoch,
        firmware=args.firmware,
        bus_kwargs=bus_kwargs(args),
        processes=(
            from_options(ProcessOptions, args, sched=sched_of(args), announce_bus=not args.quiet)
            if args.processes
            else None
        ),
        engine=args.engine,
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
    return verdict_status(result.metrics, say=args.quiet)
