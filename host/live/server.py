"""The live page's server: Bokeh's, on 127.0.0.1 only, every asset from the installed package.

Why Bokeh's server: it is made for this.  A document per tab lives on the server, a
``ColumnDataSource.stream`` sends only the new points (with a rollover that bounds what
a tab keeps), widgets call Python back on the server (the calibration, Start, Stop),
and periodic callbacks run on its Tornado loop; BokehJS is served by the same server
from the wheel (no CDN, no internet).  Panel is built on it and would add a layer the
page does not need; Dash polls from the browser (``dcc.Interval``) and would send the
data to each client on its request, where Bokeh pushes only what changed.

:func:`make_server` binds 127.0.0.1 (never another address); a port already taken is
one line naming it.  ``pneubench live`` runs it in a process of its own, the live view's
(:mod:`host.live.view`, started by :mod:`host.live.viewproc`), never in the bench's.
"""

from __future__ import annotations

import errno
import functools
import socket
from typing import TYPE_CHECKING

from host.base.errors import UnavailableError, UsageError
from host.live.session import PageBench

if TYPE_CHECKING:
    from bokeh.server.server import Server

HOST = "127.0.0.1"
DEFAULT_PORT = 5006
"""Bokeh's own default port."""
REINSTALL = "reinstall pneubench (Bokeh is one of its dependencies)"
UNUSED_SESSION_MS = 5000
"""A tab's document is dropped this long after its last connection closed (Bokeh's default is
15 s, checked every 17 s): until then its periodic update runs in the bench's process, for
nobody (benchmarks/live.py measured its CPU in the runs after a page was closed)."""
CHECK_UNUSED_MS = 1000


def require_bokeh() -> None:
    """UnavailableError (one line) where Bokeh is missing from a broken install."""
    try:
        # deferred: Bokeh (a core dependency) is imported by the live page alone
        import bokeh.server.server  # noqa: F401
    except ImportError:
        raise UnavailableError(f"the live page needs Bokeh: {REINSTALL}") from None


def free_port() -> int:
    """A port free on 127.0.0.1 now (for ``--port 0``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def make_server(bench: PageBench, port: int) -> Server:
    """Bokeh's server for ``bench`` on 127.0.0.1:``port`` (0: a free one), not started.

    A port already taken is one line naming it (UsageError)."""
    require_bokeh()
    # deferred: Bokeh, for the live page alone
    from bokeh.application import Application
    from bokeh.application.handlers.function import FunctionHandler
    from bokeh.server.server import Server

    from host.live import page

    if not 0 <= port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {port}")
    port = port or free_port()
    app = Application(FunctionHandler(functools.partial(page.build, bench)))
    try:
        return Server(
            {"/": app},
            address=HOST,
            port=port,
            allow_websocket_origin=[f"{HOST}:{port}", f"localhost:{port}"],
            num_procs=1,
            check_unused_sessions_milliseconds=CHECK_UNUSED_MS,
            unused_session_lifetime_milliseconds=UNUSED_SESSION_MS,
        )
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise UsageError(
                f"port {port} on {HOST} is taken (another pneubench live?): choose another "
                "with --port, or --port 0 for a free one"
            ) from None
        raise
