"""``pneubench bus-server``: a python-can-remote server on 127.0.0.1 for node processes.

For machines whose kernel has no CAN (no vcan): the server holds one
python-can ``virtual`` channel, and every client process joins it with
``interface=remote``, ``channel=ws://127.0.0.1:PORT/``.  It binds to the
loopback address only.  The first line on stdout is the channel URL.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from host.base.errors import UsageError
from host.base.jsonfile import write_json
from host.commands import PORT, HelpFormatter
from host.nodes.cli import SWITCH_INTERVAL_S, add_sched_options, sched_of
from host.nodes.realtime import announce, die_with_parent
from host.nodes.sched import current, request

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 54701


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bus-server",
        help="serve a shared CAN bus to processes (python-can-remote, 127.0.0.1)",
        description="Start a python-can-remote server with a virtual backend, bound to "
        "127.0.0.1 only. Clients: -i remote -c ws://127.0.0.1:PORT/. Prints the channel URL "
        "on its first line; stops on SIGINT/SIGTERM.",
        epilog=(
            "examples:\n"
            "  pneubench bus-server --port 54701 &\n"
            "  pneubench plant -i remote -c ws://127.0.0.1:54701/ &"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--port",
        type=PORT,
        default=DEFAULT_PORT,
        help="TCP port (0 picks a free one)",
    )
    p.add_argument(
        "--channel",
        default="pneubench",
        metavar="NAME",
        help="name of the virtual channel behind the server",
    )
    p.add_argument(
        "--stats",
        type=Path,
        default=None,
        metavar="FILE",
        help="write what the OS granted (scheduling) and, at the end, how long the relay's "
        "threads waited to be scheduled, as JSON here",
    )
    add_sched_options(p)
    p.set_defaults(func=_do_bus_server)


def _do_bus_server(args: argparse.Namespace) -> int:
    import signal

    from can_remote.server import RemoteServer

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {args.port}")
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = RemoteServer(LOOPBACK, args.port, bustype="virtual", channel=args.channel)

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    sched = sched_of(args)
    figures: dict[str, Any] = {"node": "bus-server"}
    try:  # a SIGTERM just after the announcement (a client's fast stop) ends it cleanly too
        signal.signal(signal.SIGTERM, stop)
        die_with_parent()  # a child of `run --processes` stops when the run dies
        # the relay's threads start per client, after this: they inherit the grant
        granted = current() if sched.policy == "off" else request(sched)
        if sched.policy != "off":
            sys.setswitchinterval(SWITCH_INTERVAL_S)  # a frame's thread gets the GIL in time
        figures["sched"] = granted.to_json()
        _write(args.stats, figures)
        print(f"scheduling: {granted.note()}", file=sys.stderr, flush=True)
        announce(f"ws://{LOOPBACK}:{server.server_port}/")
        server.serve_forever(poll_interval=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        figures["relay_waited_ms"] = _threads_waited_ms()
        _write(args.stats, figures)
        server.server_close()
    return 0


def _write(path: Path | None, figures: dict[str, Any]) -> None:
    if path is not None:
        write_json(path, figures)


def _threads_waited_ms() -> dict[str, float] | None:
    """Each live thread's total run-queue wait (ms): how long the relay waited to run."""
    out: dict[str, float] = {}
    try:
        for task in Path("/proc/self/task").iterdir():
            fields = (task / "schedstat").read_text().split()
            out[task.name] = round(int(fields[1]) / 1e6, 3)
    except (OSError, ValueError, IndexError):
        return None
    return out
