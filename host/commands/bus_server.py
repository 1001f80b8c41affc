"""``pneubench bus-server``: a python-can-remote server on 127.0.0.1 for node processes.

For machines whose kernel has no CAN (no vcan): the server holds one
python-can ``virtual`` channel, and every client process joins it with
``interface=remote``, ``channel=ws://127.0.0.1:PORT/``.  It binds to the
loopback address only.  The first line on stdout is the channel URL.
"""

from __future__ import annotations

import argparse
import logging

from host.errors import UsageError
from host.nodes.realtime import announce, die_with_parent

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
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    p.add_argument(
        "--channel",
        default="pneubench",
        metavar="NAME",
        help="name of the virtual channel behind the server",
    )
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

    try:  # a SIGTERM just after the announcement (a client's fast stop) ends it cleanly too
        signal.signal(signal.SIGTERM, stop)
        die_with_parent()  # a child of `run --processes` stops when the run dies
        announce(f"ws://{LOOPBACK}:{server.server_port}/")
        server.serve_forever(poll_interval=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
