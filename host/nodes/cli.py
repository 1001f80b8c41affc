"""What every node program's command line shares: bus, clock, stats and stopping."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from dbc import PERIOD_S
from host.errors import BusError, UsageError
from host.interfaces.busopts import add_bus_options, bus_kwargs, open_bus
from host.nodes.realtime import (
    GridClock,
    StatsFile,
    StopFlag,
    announce,
    check_time_scale,
    die_with_parent,
    stop_on_signals,
)

EPOCH_LEAD_S = 1.0
"""Without ``--epoch``, scenario time 0 is the first whole second at least this far ahead."""


def add_node_options(
    p: argparse.ArgumentParser, *, phase_ms: float | None, epoch: bool = True, clock: bool = True
) -> None:
    """Bus options, ``--stats``, ``--duration``, and ``--epoch`` / ``--phase-ms`` /
    ``--time-scale`` (``clock``) if wanted."""
    p.add_argument(
        "--stats",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the node's figures (timing, counters) as JSON here, "
        "every second and at the end",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--until",
        type=float,
        default=None,
        metavar="UNIX_S",
        help="stop at this wall time (Unix seconds), e.g. a scenario's end",
    )
    if epoch:
        p.add_argument(
            "--epoch",
            type=float,
            default=None,
            metavar="UNIX_S",
            help="wall time of scenario time 0 (the payload schedule and the "
            "host's first setpoint); default: the next whole second",
        )
    if clock:
        p.add_argument(
            "--time-scale",
            type=float,
            default=1.0,
            metavar="F",
            help="wall seconds per second of scenario time: every 10 ms period lasts F times "
            "as long (a machine too slow for the 10 ms grid, e.g. an emulated one); every "
            "node of the bench must run with the same F (default 1: real time)",
        )
    if phase_ms is not None:
        p.add_argument(
            "--phase-ms",
            type=float,
            default=phase_ms,
            metavar="MS",
            help=f"offset of this node's deadlines in the 10 ms grid (default {phase_ms:g})",
        )
    add_bus_options(p)


def epoch_of(args: argparse.Namespace, *, now: Callable[[], float] = time.time) -> float:
    """Scenario time 0 on the wall clock, on the grid (10 ms times ``--time-scale``)."""
    epoch = args.epoch if args.epoch is not None else math.ceil(now() + EPOCH_LEAD_S)
    period = PERIOD_S * time_scale_of(args)
    return round(epoch / period) * period


def time_scale_of(args: argparse.Namespace) -> float:
    """``--time-scale`` (1 where the command has none), checked (UsageError, one line)."""
    scale = float(getattr(args, "time_scale", 1.0))
    check_time_scale(scale)
    return scale


def clock_of(args: argparse.Namespace, phase_s: float | None = None) -> GridClock:
    """The node's grid clock: ``phase_s`` (default ``--phase-ms``, else 0), ``--time-scale``."""
    if phase_s is None:
        phase_s = getattr(args, "phase_ms", 0.0) / 1e3
    return GridClock(phase_s, time_scale=time_scale_of(args))


def end_of(args: argparse.Namespace, *, now: Callable[[], float] = time.time) -> float | None:
    """When the node stops by itself: the earlier of ``--duration`` and ``--until``; None: never."""
    ends = []
    if args.duration is not None:
        if args.duration <= 0:
            raise UsageError(f"--duration must be > 0 s, got {args.duration:g}")
        ends.append(now() + args.duration)
    if args.until is not None:
        ends.append(args.until)
    return min(ends) if ends else None


def _shutdown(bus: can.BusABC) -> None:
    """Close the bus; a bus already gone (its server stopped first, as a Ctrl-C to a whole
    terminal does) is said in one line, not raised: the node's files are closed by then."""
    try:
        bus.shutdown()
    except (OSError, can.CanError) as exc:
        print(f"warning: the bus was already gone at shutdown: {exc}", file=sys.stderr)
        bus._is_shutdown = True  # python-can's flag: no second attempt (and traceback) at exit


def run_node(
    args: argparse.Namespace,
    make: Callable[[can.BusABC, StopFlag, StatsFile], Any],
    *,
    bus_extra: dict[str, Any] | None = None,
) -> int:
    """Open the bus, build the program, announce ``ready``, run it until stopped.

    The final figures go to ``--stats`` and, as one JSON line, to stdout.
    """
    stop = StopFlag()
    stats = StatsFile(args.stats)
    with stop_on_signals(stop):
        die_with_parent()  # a child of `run --processes` stops when the run dies
        bus = open_bus(bus_kwargs(args, default={}), **(bus_extra or {}))
        try:
            program = make(bus, stop, stats)
            announce("ready")
            try:
                final = program.run()
            except OSError as exc:  # the connection itself broke (a bus server stopped)
                raise BusError(f"the CAN bus failed: {exc}") from None
        finally:
            _shutdown(bus)
    print(json.dumps(final), file=sys.stdout, flush=True)
    return 0
