"""``pneubench report TRACE``: metrics.json and plots from a trace file (and its measurement)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dbc import PERIOD_S
from host.analysis import metrics, results
from host.analysis.artifacts import write_artifacts
from host.analysis.judge import check_declared
from host.analysis.measurement import MF4_NAME, Measurement
from host.analysis.results import RunResult
from host.analysis.summary import print_summary
from host.analysis.trace import Record, read
from host.base.errors import InputError, UnavailableError, UsageError
from host.base.outdir import claim
from host.commands import TIME_SCALE, HelpFormatter, verdict_status
from host.gains.journal import journal_path
from host.nodes.realtime import check_time_scale
from host.scenarios.scenario import load, shipped_names


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="recompute metrics.json and the plots from a CAN trace",
        description="Decode a trace with the DBC and recompute the run's metrics and plots.",
        epilog="example:\n  pneubench report runs/paper-tracking-ilc/trace.blf --out runs/report",
        formatter_class=HelpFormatter,
    )
    p.add_argument("trace", type=Path, help="trace file (.blf, .asc, .log, .csv, .trc, .mf4)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE",
        help="the scenario whose expectations ([expect]) judge the trace, and its name in "
        "metrics.json (default: the shipped scenario the trace's EXPERIMENT_INFO frames name; "
        "a trace of no shipped scenario is judged on clean alone)",
    )
    p.add_argument(
        "--describe",
        action="store_true",
        help="describe the run without judging it: every check a note, no verdict, exit 0",
    )
    p.add_argument(
        "--measurement",
        type=Path,
        default=None,
        metavar="FILE",
        help="the run's XCP DAQ measurement (MF4) to plot with the bus signals and sum up in "
        f"metrics.json (default: {MF4_NAME} beside the trace, if there)",
    )
    p.add_argument(
        "--time-scale",
        type=TIME_SCALE,
        default=1.0,
        metavar="F",
        help="the trace is of a run on a clock F times slower than real time "
        "(`run --processes --time-scale F`): its spans are divided by F",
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
    measured, measured_path = _measurement(args.trace, args.measurement)
    extra: dict[str, object] = {"source": str(args.trace)}
    if measured is not None:
        extra["measurement"] = measured.summary(records=records)
    records = metrics.rescaled(records, args.time_scale)
    _check_period(args.trace, records, args.time_scale)
    name, expect, why = _expectations(args.scenario, records)
    m, series = results.assemble(
        None,
        records,
        clock=metrics.clock_of(records),
        processes=False,
        wall_s=None,
        nodes=None,
        extra={**extra, "time_scale": args.time_scale},
        expectations=expect,
        judged=not args.describe,
    )
    m["scenario"] = name or (m.get("experiment") or {}).get("name")
    if why:
        m.setdefault("warnings", []).append(why)
    result = RunResult(
        m, series, args.trace, measurement=measured, measurement_path=measured_path
    )  # the measurement is read, not written again
    with claim(args.out):
        write_artifacts(result, args.out, plots=not args.no_plots)
    if not args.quiet:
        if why:
            print(f"note: {why}", file=sys.stderr)
        print_summary(m)
    return verdict_status(m, say=args.quiet)


def _expectations(scenario: str | None, records: list[Record]) -> tuple[str | None, Any, str]:
    """The scenario's name, its expectations, and a note of where they came from."""
    if scenario is not None:
        sc = load(scenario)
        check_declared(sc.expect)
        return sc.name, sc.expect, ""
    named = metrics.experiment_name(records)
    if named is not None and named in shipped_names():
        return named, load(named).expect, ""
    what = f"scenario {named!r} is not a shipped one" if named else "the trace names no scenario"
    return named, None, f"{what}: judged on clean alone (--scenario FILE gives its expectations)"


def _measurement(trace: Path, given: Path | None) -> tuple[Measurement | None, Path | None]:
    """The measurement named, else the one beside the trace, and its file; None if none.

    One beside the trace that cannot be read here (no asammdf) is said in a note
    and left out; a named one must be read.  Without an MF4 beside the trace, the
    journal a killed master left there (:mod:`host.gains.journal`) gives its samples:
    the report writes their MF4 into ``--out`` and says the measurement was cut.
    """
    path = given if given is not None else trace.parent / MF4_NAME
    if given is None and not path.exists():
        journal = journal_path(path)
        if not journal.exists():
            return None, None
        # a master killed before it wrote the MF4: what its journal holds (written to --out)
        return Measurement.from_journal(journal), None
    if given is not None and not path.is_file():
        raise InputError(f"--measurement {path}: no such file")
    try:
        return Measurement.read_mf4(path), path
    except UnavailableError as exc:
        if given is not None:
            raise
        print(f"note: {path} not read: {exc}", file=sys.stderr)
        return None, None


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
