"""python-can bus options for every ``pneubench`` command that opens a bus, and opening it.

The options are python-can's own (``can.cli.add_bus_arguments``: ``-i``,
``-c``, ``-b``, ``--bus-kwargs`` ...) plus ``--config-context NAME``, which
selects a section of python-can's configuration (``~/.canrc``,
``CAN_INTERFACE_<NAME>`` variables), as ``can.Bus(config_context=NAME)``.
python-can's bit rates are parsed as every numeric option is (:data:`host.base.argtypes.BITRATE`:
a whole number of bit/s, refused in one line beyond 10 Mbit/s or below 1).
:func:`open_bus` is the one place a bus is opened from them, with the same
one-line error everywhere when no bus is given.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any, cast

import can
import can.cli

from host.base.argtypes import BITRATE
from host.base.errors import BusError

_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing")

NO_BUS = (
    "no CAN bus given: pass -i/-c (e.g. -i remote -c ws://127.0.0.1:54701/) or "
    "configure python-can (CAN_INTERFACE/CAN_CHANNEL, ~/.canrc)"
)


RATE_OPTIONS = ("bitrate", "data-bitrate")


def add_can_arguments(parser: argparse.ArgumentParser, *, prefix: str = "", title: str) -> None:
    """python-can's bus options (``can.cli.add_bus_arguments``), their bit rates bounded as
    every number here (python-can parses them with a plain ``int``)."""
    can.cli.add_bus_arguments(parser, prefix=prefix or None, group_title=title)
    rates = {f"--{prefix}-{o}" if prefix else f"--{o}" for o in RATE_OPTIONS}
    for action in parser._actions:
        if rates.intersection(action.option_strings):
            action.type = BITRATE


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    add_can_arguments(parser, title="CAN bus (python-can options)")
    parser.add_argument(
        "--config-context",
        metavar="NAME",
        default=None,
        help="use the [NAME] section of python-can's configuration for every bus",
    )


def bus_kwargs(
    args: argparse.Namespace, *, default: dict[str, object] | None = None
) -> dict[str, object] | None:
    """``can.Bus`` keyword arguments from the options, or ``default`` if none given."""
    kwargs: dict[str, object] = {}
    for key in _KEYS:
        if key in args:
            kwargs[key] = getattr(args, key)
    if "bus_kwargs" in args:
        kwargs.update(args.bus_kwargs)
    if getattr(args, "config_context", None):
        kwargs["config_context"] = args.config_context
    return kwargs or default


def open_bus(kwargs: Mapping[str, object] | None, **extra: object) -> can.BusABC:
    """Open ``can.Bus(**kwargs, **extra)``; no or empty ``kwargs``: python-can's configuration.

    Raises ValueError (one line) when neither options nor configuration name
    an interface, or they name one that python-can does not have; OSError
    when the interface exists but the bus cannot be opened.
    """
    kwargs = dict(kwargs or {})
    try:
        # python-can checks its own options: passed through as given
        return can.Bus(**cast("dict[str, Any]", kwargs), **cast("dict[str, Any]", extra))
    except can.CanInterfaceNotImplementedError as exc:
        if not kwargs or set(kwargs) == {"config_context"}:
            raise BusError(NO_BUS) from None
        raise BusError(f"cannot open the CAN bus: {exc}") from None
    except (can.CanError, ImportError, NotImplementedError) as exc:
        raise BusError(f"cannot open the CAN bus {describe(kwargs)}: {exc}") from None
    except OSError as exc:  # python-can-remote's socket, a serial port, ...: the OS refused
        hint = ""
        if kwargs.get("interface") == "remote":
            hint = (
                "; is a bus server running there? start one with `pneubench bus-server "
                "--port PORT` (it prints its URL)"
            )
        reason = exc.strerror or str(exc)
        raise BusError(f"cannot open the CAN bus {describe(kwargs)}: {reason}{hint}") from None


def describe(kwargs: Mapping[str, object]) -> str:
    """``-i remote -c ws://127.0.0.1:54701/``: the bus as the options name it."""
    parts = []
    if kwargs.get("interface"):
        parts.append(f"-i {kwargs['interface']}")
    if kwargs.get("channel") is not None:
        parts.append(f"-c {kwargs['channel']}")
    if kwargs.get("config_context"):
        parts.append(f"--config-context {kwargs['config_context']}")
    return " ".join(parts) or "of python-can's configuration"
