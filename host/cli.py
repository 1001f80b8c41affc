"""The ``pneubench`` command line.

Errors end as one line ``error: ...`` on stderr and exit status 2 (bad
usage or bad input) unless ``--debug`` is given, in which case the
traceback is shown.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

import can

from host.commands import COMMANDS


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def self_command(*args: str) -> list[str]:
    """``pneubench ARGS`` as a child process of this interpreter.

    ``-P``: the child's working directory is not put first on its import path,
    so a child started inside a source checkout imports the installed package
    (whose ``firmware_c`` holds the compiled C), not the checkout's sources.
    """
    return [sys.executable, "-P", "-m", "host.cli", *args]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, OSError, LookupError, can.CanError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    # ``python -m host.cli``: run the imported module's main, so that the commands'
    # ``host.cli.CliError`` is the class caught there (not a ``__main__`` copy)
    from host.cli import main as _main

    sys.exit(_main())
