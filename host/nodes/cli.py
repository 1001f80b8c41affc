"""What every node program's command line shares: bus, clock, stats and stopping."""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

import can

from dbc import PERIOD_S
from host.base.argtypes import PHASE_MS, TIME_SCALE, UNIX_TIME, WALL_DURATION
from host.base.errors import BenchError, BusError, UsageError
from host.base.options import add_options, from_options
from host.interfaces.busopts import add_bus_options, bus_kwargs, open_bus
from host.interfaces.canbus import acceptance_filters
from host.nodes import NodeLoop
from host.nodes.realtime import (
    GridClock,
    StatsFile,
    StopFlag,
    announce,
    check_time_scale,
    die_with_parent,
    stop_on_signals,
)
from host.nodes.sched import Granted, SchedRequest, current, release, request
from host.nodes.stepped import CountingBus, SteppedLoop

EPOCH_LEAD_S = 1.0
"""Without ``--epoch``, scenario time 0 is the first whole second at least this far ahead."""


def add_node_options(
    p: argparse.ArgumentParser,
    *,
    phase_ms: float | None,
    epoch: bool = True,
    step: bool = False,
    clock: bool = True,
) -> None:
    """Bus options, ``--stats``, ``--duration``, and ``--epoch`` / ``--phase-ms`` / ``--step``
    / ``--time-scale`` (``clock``) if wanted."""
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
        type=WALL_DURATION,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--until",
        type=UNIX_TIME,
        default=None,
        metavar="UNIX_S",
        help="stop at this wall time (Unix seconds), e.g. a scenario's end",
    )
    if epoch:
        p.add_argument(
            "--epoch",
            type=UNIX_TIME,
            default=None,
            metavar="UNIX_S",
            help="wall time of scenario time 0 (the payload schedule and the "
            "host's first setpoint); default: the next whole second",
        )
    p.add_argument(
        "--wait-start",
        action="store_true",
        help="after 'ready', wait for one line 'start EPOCH [UNTIL]' on stdin (Unix seconds; "
        "UNTIL may be '-'), which replaces --epoch and --until: how run --processes starts "
        "every node on one epoch once all are up",
    )
    add_sched_options(p)
    if clock:
        p.add_argument(
            "--time-scale",
            type=TIME_SCALE,
            default=1.0,
            metavar="F",
            help="wall seconds per second of scenario time: every 10 ms period lasts F times "
            "as long (a machine too slow for the 10 ms grid, e.g. an emulated one); every "
            "node of the bench must run with the same F (1: real time)",
        )
    if phase_ms is not None:
        p.add_argument(
            "--phase-ms",
            type=PHASE_MS,
            default=phase_ms,
            metavar="MS",
            help="offset of this node's deadlines in the 10 ms grid",
        )
    if step:
        p.add_argument(
            "--step",
            action="store_true",
            help="lock-step: tick on the bench's commands on stdin, not on the wall clock "
            "(a bench test's process device; host/nodes/stepped.py)",
        )
    add_bus_options(p)


def add_sched_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--sched``, ``--rt-priority``, ``--cpus``: what the node's loop asks the OS for
    (:class:`SchedRequest`'s options; in a group of their own on a parser, into ``p`` itself
    if it is a group)."""
    add_options(p, SchedRequest, title="real-time scheduling (docs/realtime.md)")


def sched_of(args: argparse.Namespace) -> SchedRequest:
    """The node's :class:`SchedRequest` from its options; UsageError if they are wrong."""
    return from_options(SchedRequest, args)


def ask(sched: SchedRequest, stop: StopFlag) -> Granted:
    """Ask the OS for ``sched`` for this thread; its watchdog stops the node (SIGXCPU)."""
    if sched.policy == "off":
        return current()
    return request(sched, on_watchdog=lambda: stop.set(signal.SIGXCPU))


SWITCH_INTERVAL_S = 0.0005
"""A real-time node's thread waiting for the GIL gets it within this (Python's default is
5 ms: a gain push or an XCP thread could hold a node's loop a whole half period)."""
START_WAIT_S = 120.0
"""How long a node started with --wait-start waits for its start line."""


def read_start(
    stop: StopFlag, *, stream: IO[str] | None = None, timeout: float = START_WAIT_S
) -> tuple[float, float | None] | None:
    """The ``start EPOCH [UNTIL]`` line on stdin; None if a stop signal came first.

    Raises UsageError for a malformed line, BusError (the run is gone) at EOF
    or after ``timeout`` seconds without one.
    """
    stream = stream if stream is not None else sys.stdin
    end = time.monotonic() + timeout
    while not stop:
        left = end - time.monotonic()
        if left <= 0:
            raise BenchError(f"no start line on stdin within {timeout:g} s")
        ready, _, _ = select.select([stream], [], [], min(left, 0.1))
        if not ready:
            continue
        line = stream.readline()
        if not line:
            raise BenchError("stdin closed before the start line came")
        return parse_start(line)
    return None


def parse_start(line: str) -> tuple[float, float | None]:
    """``"start 1700000000.00 1700000020.00"`` -> (epoch, until); until ``-`` or absent: None."""
    parts = line.split()
    try:
        if len(parts) not in (2, 3) or parts[0] != "start":
            raise ValueError
        epoch = float(parts[1])
        until = float(parts[2]) if len(parts) == 3 and parts[2] != "-" else None
    except ValueError:
        raise UsageError(f"expected 'start EPOCH [UNTIL]' on stdin, got {line.strip()!r}") from None
    if not (math.isfinite(epoch) and (until is None or math.isfinite(until))):
        raise UsageError(f"expected finite times in the start line, got {line.strip()!r}")
    return round(epoch / PERIOD_S) * PERIOD_S, until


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


def node_filters(args: argparse.Namespace, node: str) -> dict[str, object] | None:
    """The bus options that pass only ``node``'s identifiers (``can_filters``: in the kernel on
    SocketCAN, in python-can elsewhere); None with ``--step``, whose protocol counts every
    frame the bench sent on the node's connection."""
    if getattr(args, "step", False):
        return None
    return {"can_filters": acceptance_filters(node)}


def run_node(
    args: argparse.Namespace,
    make: Callable[[can.BusABC, StopFlag, StatsFile], NodeLoop],
    *,
    bus_extra: Mapping[str, object] | None = None,
) -> int:
    """Open the bus, build the program, announce ``ready``, run it until stopped.

    With ``--wait-start`` the program then waits for its start line
    (:func:`read_start`).  The loop asks for its scheduling (``--sched``) just
    before its first period, after the imports and the bus are done, and says
    what it got on stderr in one line.  The final figures go to ``--stats``
    and, as one JSON line, to stdout.  With
    ``--step`` the program is driven by the bench's tick commands on stdin
    (:class:`~host.nodes.stepped.SteppedLoop`), its sends counted.
    """
    stop = StopFlag()
    stats = StatsFile(args.stats)
    sched = sched_of(args)
    with stop_on_signals(stop):
        die_with_parent()  # a child of `run --processes` stops when the run dies
        bus = open_bus(bus_kwargs(args, default={}), **(bus_extra or {}))
        stepped = CountingBus(bus) if getattr(args, "step", False) else None
        if stepped is not None:  # lock-step: no deadline; a real-time class would only starve
            sched = SchedRequest("off")  # the bench that steps it (it polls for its frames)
        try:
            program = make(stepped if stepped is not None else bus, stop, stats)
            if sched.policy != "off":
                # the full collection and the freeze before real time is asked for: done
                # at a real-time priority, they kept the other nodes waiting (60 ms measured)
                program.quiet()
                sys.setswitchinterval(SWITCH_INTERVAL_S)
            # asked during start-up, not at the start line: locking the memory takes tens
            # of milliseconds, and the loop then only waits on its bus until the start
            granted = ask(sched, stop)
            print(f"scheduling: {granted.note()}", file=sys.stderr, flush=True)
            announce("ready")
            start = read_start(stop) if getattr(args, "wait_start", False) else None
            if start is not None:
                program.start_at(*start)
            try:
                if stepped is not None:
                    final = SteppedLoop(program, stepped, sys.stdin, sys.stdout).run()
                else:
                    final = program.run(granted)
            except OSError as exc:  # the connection itself broke (a bus server stopped)
                raise BusError(f"the CAN bus failed: {exc}") from None
            finally:
                release()  # the teardown must not keep the nodes still running waiting
                stats.events.close()
        finally:
            if stepped is not None:
                stepped.shutdown()
            _shutdown(bus)
    print(json.dumps(final), file=sys.stdout, flush=True)
    return 0
