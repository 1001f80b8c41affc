"""``pneubench log``: record every frame on a CAN bus into a trace file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.analysis.trace import SUFFIXES, check_trace_path
from host.analysis.verdict import Verdict, exit_status
from host.base.errors import UsageError
from host.commands import HelpFormatter, Number, count
from host.nodes.cli import add_node_options, end_of, run_node
from host.nodes.log import FLUSH_S, LogProgram


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "log",
        help="record a CAN bus into a trace file (any python-can format)",
        description="Record every frame on the bus, with the bus's timestamps, into FILE "
        f"({', '.join(SUFFIXES)} by suffix) until SIGINT/SIGTERM, --duration or "
        "--max-frames; the trace is always closed complete.",
        epilog=(
            "examples:\n"
            "  pneubench log bench.blf -i remote -c ws://127.0.0.1:54701/\n"
            "  pneubench log bench.log --duration 10 -i socketcan -c vcan0"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("file", type=Path, metavar="FILE", help="trace file to write")
    p.add_argument(
        "--max-frames", type=count(1, 10**12), default=None, metavar="N", help="stop after N frames"
    )
    p.add_argument(
        "--flush-interval",
        type=Number(0.0, 3600.0, unit="s"),
        default=None,
        metavar="S",
        help="hand written frames to the kernel at most S seconds after writing them, so "
        "a SIGKILL loses at most S of traffic (0: only when python-can's "
        "buffers fill)",
    )

    add_node_options(p, phase_ms=None, epoch=False, clock=False)
    p.set_defaults(func=_do_log)


def _do_log(args: argparse.Namespace) -> int:
    check_trace_path(args.file)
    if args.max_frames is not None and args.max_frames <= 0:
        raise UsageError(f"--max-frames must be > 0, got {args.max_frames}")
    end = end_of(args)

    flush_s = FLUSH_S if args.flush_interval is None else args.flush_interval
    if flush_s < 0:
        raise UsageError(f"--flush-interval must be >= 0 s, got {flush_s:g}")

    made: list[LogProgram] = []

    def make(bus, stop, stats):  # type: ignore[no-untyped-def]
        program = LogProgram(
            bus,
            args.file,
            stop=stop,
            stats=stats,
            end_t=end,
            max_frames=args.max_frames,
            flush_s=flush_s,
        )
        made.append(program)
        return program

    status = run_node(args, make)
    dropped = made[0].dropped() if made else 0
    if dropped:
        print(
            f"pneubench log: the trace is incomplete: the kernel dropped {dropped} frame(s) "
            "its receive queue had no room for (the logger was not scheduled in time)",
            file=sys.stderr,
        )
        return exit_status(Verdict.INCONCLUSIVE)
    return status
