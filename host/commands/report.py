"""``pneubench report TRACE``: metrics.json and plots from a trace file alone."""

from __future__ import annotations

import argparse
from pathlib import Path

from host.analysis import metrics, results
from host.analysis.artifacts import write_artifacts
from host.analysis.results import RunResult
from host.analysis.summary import print_summary
from host.analysis.trace import read
from host.errors import UsageError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="recompute metrics.json and the plots from a CAN trace",
        description="Decode a trace with the DBC and recompute the run's metrics and plots.",
        epilog="example:\n  pneubench report runs/paper-tracking-ilc/trace.blf --out runs/report",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("trace", type=Path, help="trace file (.blf, .asc, .log, .csv, .trc, .mf4)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME",
        help="scenario name to record in metrics.json (default: the one the trace's "
        "EXPERIMENT_INFO frames carry)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=_do_report)


def _do_report(args: argparse.Namespace) -> int:
    records = read(args.trace)
    if not records:
        raise UsageError(f"{args.trace}: the trace holds no frames")
    metrics.check_timestamps(records)  # before anything spans them (one line, not a traceback)
    m, series = results.assemble(
        None,
        records,
        clock=metrics.clock_of(records),
        processes=False,
        wall_s=None,
        nodes=None,
        extra={"source": str(args.trace)},
    )
    m["scenario"] = args.scenario or (m.get("experiment") or {}).get("name")
    write_artifacts(RunResult(m, series, args.trace), args.out, plots=not args.no_plots)
    if not args.quiet:
        print_summary(m)
    return 0
