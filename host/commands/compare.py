"""``pneubench compare``: controllers on the paper's two tests, Tables 2 and 3 beside its values."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from host.analysis.verdict import exit_status
from host.base.errors import UsageError
from host.commands import DURATION, HelpFormatter, add_study_output_options
from host.studies.compare import (
    DEFAULT_CONTROLLERS,
    default_entries,
    print_tables,
    run_compare,
    tuned_entries,
    verdict_of,
)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "compare",
        help="run paper-tracking and paper-disturbance for each controller: Tables 2 and 3",
        description="Run the paper's tracking and disturbance tests (lock-step) for each "
        "controller and print Tables 2 and 3 beside the paper's values; writes each run's "
        "trace and metrics.json, compare.json and the plots of Figs. 13-16 to --out.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        metavar="NAME,...",
        help="firmware controllers at their calibration defaults",
    )
    p.add_argument(
        "--include-tuned",
        action="append",
        default=[],
        metavar="FILE[:CONTROLLER]",
        help="also run a `pneubench gains save` file (repeatable): with the controller named, "
        "or with each controller whose parameters it changes",
    )
    p.add_argument(
        "--duration",
        type=DURATION,
        default=None,
        metavar="S",
        help="shorten both scenarios (seconds of simulated time)",
    )
    add_study_output_options(p, Path("runs/compare"), quiet="no progress bar and no tables")
    p.set_defaults(func=_do_compare)


def _do_compare(args: argparse.Namespace) -> int:
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    entries = default_entries(names)
    for spec in args.include_tuned:
        entries += tuned_entries(spec)
    if not entries:
        raise UsageError("nothing to compare: --controllers is empty and no --include-tuned")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    if args.quiet:
        result = run_compare(
            entries, out, duration_s=args.duration, engine=args.engine, firmware=args.firmware
        )
    else:
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} runs"),
            TimeRemainingColumn(),
            transient=True,
        ) as bar:
            task = bar.add_task("compare", total=2 * len(entries))

            def progress(done: int, total: int, what: str) -> None:
                bar.update(task, completed=done, total=total, description=what)

            result = run_compare(
                entries,
                out,
                duration_s=args.duration,
                progress=progress,
                engine=args.engine,
                firmware=args.firmware,
            )
        print_tables(result)
        print(f"wrote {out / 'compare.json'}  " + "  ".join(result["plots"]), file=sys.stderr)
    return exit_status(verdict_of(result))
