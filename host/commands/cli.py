"""The ``pneubench`` command line.

Errors end as one line ``error: ...`` on stderr and exit status 2 (bad
usage or bad input) unless ``--debug`` is given, in which case the
traceback is shown; argparse's own refusals (an unknown option, a number out of
its option's range) are one line too (:class:`Parser`).  Output piped into a
reader that stops early (``| head``) ends the command quietly, as Unix tools
end: status 141 (128 + SIGPIPE), no message.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

from host.base.errors import PneubenchError, UsageError
from host.commands import COMMANDS


class Parser(argparse.ArgumentParser):
    """argparse, with its refusals as :class:`~host.base.errors.UsageError`: the CLI's one line
    ``error: pneubench CMD: argument --opt: why``, exit status 2 (the usage is ``--help``'s);
    its subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="pneubench",
        description="Virtual CAN bench for a pneumatic position controller.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    subparsers = parser.add_subparsers(title="commands", dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMANDS:
        importlib.import_module(f"host.commands.{name.replace('-', '_')}").add_subparser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra and not getattr(args, "pass_through", False):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # --help into a closed pipe
        return _reader_gone()
    args.extra = extra  # a wrapper's arguments for the tool it runs (`pneubench test`)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _reader_gone()
    except SystemExit as exc:  # rich's console exits 1 on a broken pipe: the same quiet end
        if isinstance(exc.__context__, BrokenPipeError):
            return _reader_gone()
        raise
    except PneubenchError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _reader_gone() -> int:
    """The reader of stdout went away: nothing more can be said there, and nothing is said
    elsewhere (stdout points at /dev/null, so the interpreter's last flush is silent)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 128 + signal.SIGPIPE
