"""python-can bus options for every ``pneubench`` command that opens a bus.

The options are python-can's own (``can.cli.add_bus_arguments``: ``-i``,
``-c``, ``-b``, ``--bus-kwargs`` ...) plus ``--config-context NAME``, which
selects a section of python-can's configuration (``~/.canrc``,
``CAN_INTERFACE_<NAME>`` variables), as ``can.Bus(config_context=NAME)``.
"""

from __future__ import annotations

import argparse
from typing import Any

import can.cli

_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing")


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can options)")
    parser.add_argument(
        "--config-context", metavar="NAME", default=None,
        help="use the [NAME] section of python-can's configuration for every bus",
    )


def bus_kwargs(args: argparse.Namespace, *, default: dict[str, Any] | None = None
               ) -> dict[str, Any] | None:
    """``can.Bus`` keyword arguments from the options, or ``default`` if none given."""
    kwargs: dict[str, Any] = {}
    for key in _KEYS:
        if key in args:
            kwargs[key] = getattr(args, key)
    if "bus_kwargs" in args:
        kwargs.update(args.bus_kwargs)
    if getattr(args, "config_context", None):
        kwargs["config_context"] = args.config_context
    return kwargs or default
