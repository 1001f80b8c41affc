"""``pneubench a2l``: write the A2L description of the firmware's calibration memory."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.base.errors import UsageError
from host.base.jsonfile import write_text
from host.commands import HelpFormatter
from host.gains.a2l import render


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "a2l",
        help="write the A2L file (ASAP2) for XCP calibration tools",
        description="Write an A2L file describing every calibration parameter (address, "
        "type, scaling, limits) and the XCP-on-CAN connection, from the parameter table.",
        epilog="example:\n  pneubench a2l --out pneubench.a2l",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE",
        help="output file (default: standard output)",
    )
    p.set_defaults(func=_do_a2l)


def _do_a2l(args: argparse.Namespace) -> int:
    text = render()
    if args.out is None:
        sys.stdout.write(text)
        return 0
    if args.out.is_dir():
        raise UsageError(f"--out {args.out} is a directory")
    write_text(args.out, text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
