"""``pneubench report TRACE``: metrics.json and plots from a trace file alone."""

from __future__ import annotations

import argparse
from pathlib import Path

from dbc import PERIOD_S
from host.analysis import metrics, results
from host.analysis.artifacts import write_artifacts
from host.analysis.results import RunResult
from host.analysis.summary import print_summary
from host.analysis.trace import Record, read
from host.errors import UsageError
from host.nodes.realtime import check_time_scale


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
    p.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="the trace is of a run on a clock F times slower than real time "
        "(`run --processes --time-scale F`): its spans are divided by F (default 1)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=_do_report)


def _do_report(args: argparse.Namespace) -> int:
    check_time_scale(args.time_scale)
    records = read(args.trace)
    if not records:
        raise UsageError(f"{args.trace}: the trace holds no frames")
    metrics.check_timestamps(records)  # before anything spans them (one line, not a traceback)
    records = metrics.rescaled(records, args.time_scale)
    _check_period(args.trace, records, args.time_scale)
    m, series = results.assemble(
        None,
        records,
        clock=metrics.clock_of(records),
        processes=False,
        wall_s=None,
        nodes=None,
        extra={"source": str(args.trace), "time_scale": args.time_scale},
    )
    m["scenario"] = args.scenario or (m.get("experiment") or {}).get("name")
    write_artifacts(RunResult(m, series, args.trace), args.out, plots=not args.no_plots)
    if not args.quiet:
        print_summary(m)
    return 0


PERIOD_TOLERANCE = 0.2
"""A trace whose EXPERIMENT frames come more than 20 % off 10 ms (after --time-scale) is
refused: its metrics would be computed on the wrong time base."""


def _check_period(trace: Path, records: list[Record], time_scale: float) -> None:
    seen = metrics.experiment_period_s(records)
    if seen is None or abs(seen / PERIOD_S - 1.0) <= PERIOD_TOLERANCE:
        return
    raw = seen * time_scale
    raise UsageError(
        f"{trace}: its EXPERIMENT frames come every {raw * 1e3:.3g} ms of the trace's time, "
        f"so the run's clock was {raw / PERIOD_S:.3g} times slower than real time: pass "
        f"--time-scale {raw / PERIOD_S:.3g}"
        + (f" (not {time_scale:g})" if time_scale != 1.0 else "")
    )
