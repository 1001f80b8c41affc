"""python-can bus options for every ``pneubench`` command that opens a bus, and opening it.

The options are python-can's own (``can.cli.add_bus_arguments``: ``-i``,
``-c``, ``-b``, ``--bus-kwargs`` ...) plus ``--config-context NAME``, which
selects a section of python-can's configuration (``~/.canrc``,
``CAN_INTERFACE_<NAME>`` variables), as ``can.Bus(config_context=NAME)``.
:func:`open_bus` is the one place a bus is opened from them, with the same
one-line error everywhere when no bus is given.
"""

from __future__ import annotations

import argparse
from typing import Any

import can
import can.cli

from host.errors import BusError

_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing")

NO_BUS = (
    "no CAN bus given: pass -i/-c (e.g. -i remote -c ws://127.0.0.1:54701/) or "
    "configure python-can (CAN_INTERFACE/CAN_CHANNEL, ~/.canrc)"
)


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can options)")
    parser.add_argument(
        "--config-context",
        metavar="NAME",
        default=None,
        help="use the [NAME] section of python-can's configuration for every bus",
    )


def bus_kwargs(
    args: argparse.Namespace, *, default: dict[str, Any] | None = None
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


def open_bus(kwargs: dict[str, Any] | None, **extra: Any) -> can.BusABC:
    """Open ``can.Bus(**kwargs, **extra)``; no or empty ``kwargs``: python-can's configuration.

    Raises ValueError (one line) when neither options nor configuration name
    an interface, or they name one that python-can does not have; OSError
    when the interface exists but the bus cannot be opened.
    """
    kwargs = dict(kwargs or {})
    try:
        return can.Bus(**kwargs, **extra)
    except can.CanInterfaceNotImplementedError as exc:
        if not kwargs or set(kwargs) == {"config_context"}:
            raise BusError(NO_BUS) from None
        raise BusError(f"cannot open the CAN bus: {exc}") from None
    except (can.CanError, ImportError, NotImplementedError) as exc:
        raise BusError(f"cannot open the CAN bus: {exc}") from None
