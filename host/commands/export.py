"""``pneubench export TRACE OUT...``: a trace's decoded signals as CSV, MATLAB .mat or Parquet."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.analysis.export import COLUMNS, FORMATS, columns, write
from host.analysis.trace import read
from host.base.errors import UsageError
from host.commands import HelpFormatter


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    names = ", ".join(["t_s", *(name for name, _, _ in COLUMNS)])
    p = subparsers.add_parser(
        "export",
        help="write a trace's decoded signals as columns: CSV, MATLAB .mat, Parquet",
        description="Decode a trace (any format the bench reads) with the DBC and write its "
        f"physical signals, one row per 10 ms tick from tick 0: {names} (NaN where a tick had "
        "no frame). The suffix of each OUT picks the format: .csv (state_name beside state), "
        ".mat (scipy.io, a units struct, the NodeState value table), .parquet (pyarrow, each "
        "column's unit and DBC signal in its metadata).",
        epilog="examples:\n"
        "  pneubench export runs/paper-tracking-ilc/trace.blf run.csv\n"
        "  pneubench export runs/paper-tracking-ilc/trace.blf run.mat run.parquet",
        formatter_class=HelpFormatter,
    )
    p.add_argument("trace", type=Path, help="trace file (.blf, .asc, .log, .csv, .trc, .mf4)")
    p.add_argument("out", type=Path, nargs="+", help=f"output file(s): {', '.join(FORMATS)}")
    p.set_defaults(func=_do_export)


def _do_export(args: argparse.Namespace) -> int:
    for out in args.out:  # every name checked before the trace is read
        if out.suffix.lower() not in FORMATS:
            raise UsageError(f"{out}: export writes {', '.join(FORMATS)}, not {out.suffix!r}")
        if out.resolve() == args.trace.resolve():
            raise UsageError(f"{out}: that is the trace itself")
    table = columns(read(args.trace))
    for out in args.out:
        write(table, out)
        print(f"wrote {out} ({table.rows} rows, {len(table.data)} columns)", file=sys.stderr)
    return 0
