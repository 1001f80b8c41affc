"""``pneubench measure``: XCP DAQ of the firmware's internal variables, into an MF4 file."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from firmware_model.measurements import MeasDef
from host.base.errors import UnavailableError, UsageError
from host.base.options import add_options
from host.bench.lockstep import BenchOptions
from host.commands import PRESCALER, HelpFormatter
from host.gains.daq import UnknownMeasurement, parse_names, variables_brief, variables_markdown
from host.nodes.cli import add_node_options, end_of, epoch_of, run_node
from host.nodes.measure import MeasureProgram


def add_run_measure_options(p: argparse.ArgumentParser) -> None:
    """A run's ``--measure NAMES`` and ``--prescaler N`` (``run``, ``live``)."""
    p.add_argument(
        "--measure",
        default=None,
        metavar="NAMES",
        help="measure these firmware variables over XCP DAQ (comma-separated, e.g. "
        "ilc_memory,pid_integrator,law_output; `pneubench measure --list` and "
        "docs/measurement.md list them): written beside the trace as measurements.mf4 "
        "(needs the [mf4] extra), plotted, summed up in metrics.json",
    )
    add_options(p, BenchOptions, "measure_prescaler")


def run_measure_of(args: argparse.Namespace, *, no_trace: bool = False) -> tuple[MeasDef, ...]:
    """The ``--measure`` variables (checked against the table); () without the option."""
    if args.measure is None:
        if args.prescaler != 1:
            raise UsageError("--prescaler applies to --measure")
        return ()
    if no_trace:
        raise UsageError("--measure records beside the trace: drop --no-trace")
    if importlib.util.find_spec("asammdf") is None:
        raise UnavailableError(
            "--measure writes measurements.mf4, which needs asammdf: pip install 'pneubench[mf4]'"
        )
    try:
        return tuple(parse_names(args.measure))
    except UnknownMeasurement as exc:
        raise UsageError(f"--measure: {exc}") from None


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "measure",
        help="measure the firmware's internal variables over XCP DAQ into an MF4 file",
        description="Connect to the firmware's XCP slave, set DAQ lists up for NAMES with "
        "pyxcp (the 10 ms control task's event; the timing task's figures at its 1 s event), "
        "start them at --epoch and record every sample until --until, --duration or "
        "SIGINT/SIGTERM; then write FILE (MF4, the [mf4] extra): sample times are seconds "
        "after the epoch, as the run's trace. Prints 'ready' once the lists are set up.",
        epilog=(
            "examples:\n"
            "  pneubench measure ilc_memory,pid_integrator --out m.mf4 --duration 10 "
            "-i remote -c ws://127.0.0.1:54701/\n"
            "  pneubench measure law_output,node_state --prescaler 10 --out m.mf4 "
            "-i socketcan -c vcan0"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "names", nargs="?", metavar="NAMES", help="variables, comma-separated (short names ok)"
    )
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="MF4 file to write")
    p.add_argument(
        "--list",
        action="store_true",
        help="print the measurable variables (a Markdown table: docs/measurement.md's) and exit",
    )
    p.add_argument(
        "--brief",
        action="store_true",
        help="with --list: their short names grouped by unit (the README's list)",
    )
    p.add_argument(
        "--recover",
        type=Path,
        default=None,
        metavar="JOURNAL",
        help="write the MF4 file of a measurement whose master was killed from the journal it "
        "left (FILE.journal.jsonl; --out defaults to FILE.mf4 beside it) and exit",
    )
    p.add_argument(
        "--prescaler",
        type=PRESCALER,
        default=1,
        metavar="N",
        help="sample at every N-th event (1..255)",
    )
    add_node_options(p, phase_ms=None)
    p.set_defaults(func=_do_measure)


def _do_measure(args: argparse.Namespace) -> int:

    if args.brief and not args.list:
        raise UsageError("--brief goes with --list")
    if args.list:
        print(variables_brief() if args.brief else variables_markdown(), end="")
        return 0
    if args.recover is not None:
        return _recover(args.recover, args.out)
    if args.names is None or args.out is None:
        raise UsageError("measure needs NAMES and --out FILE (or --list)")
    if importlib.util.find_spec("asammdf") is None:
        raise UnavailableError(
            "measure writes MF4, which needs asammdf: pip install 'pneubench[mf4]'"
        )
    if args.out.suffix.lower() != ".mf4":
        raise UsageError(f"--out {args.out}: the measurement is written as MF4 (.mf4)")
    try:
        variables = parse_names(args.names)
    except UnknownMeasurement as exc:
        raise UsageError(str(exc)) from None
    epoch, end = epoch_of(args), end_of(args)

    def make(bus, stop, stats):  # type: ignore[no-untyped-def]
        return MeasureProgram(
            bus,
            variables,
            args.out,
            epoch=epoch,
            prescaler=args.prescaler,
            stop=stop,
            stats=stats,
            end_t=end,
            connect_now=not args.wait_start,
        )

    return run_node(args, make)


def _recover(journal: Path, out: Path | None) -> int:
    """``--recover JOURNAL``: the MF4 from a journal; the journal is removed once the MF4
    beside it is whole (a file elsewhere leaves it)."""
    from host.analysis.measurement import Measurement  # deferred: asammdf, numpy
    from host.gains.journal import mf4_path

    if not journal.is_file():
        raise UsageError(f"--recover {journal}: no such file")
    target = out if out is not None else mf4_path(journal)
    if target.suffix.lower() != ".mf4":
        raise UsageError(f"--out {target}: the measurement is written as MF4 (.mf4)")
    measured = Measurement.from_journal(journal)
    measured.write_mf4(target)
    samples = sum(len(g.t_s) for g in measured.groups)
    how = measured.recovered or "the master had finished: every sample it decoded"
    print(f"{target}: {samples} samples of {', '.join(measured.names)}; {how}")
    return 0
