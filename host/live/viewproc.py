"""The live view's process seen from the bench's: started, waited for, watched, closed.

``pneubench live`` and ``run --live`` keep the run in their own process
(:class:`~host.live.session.LiveBench`, its frames forwarded raw) and serve the page from a
child (:func:`host.live.view.view_main`, ``multiprocessing``'s ``spawn``: a fresh
interpreter, no lock or thread of the bench's inherited), so that the page's decoding,
judging and serving run under an interpreter lock of their own.

:class:`ViewProcess` starts the child and waits (at most :data:`BIND_TIMEOUT_S`) for its
bind's outcome: the URL, or the child's one line (a port taken) raised here before anything
says "serving".  :func:`serve` is the command line's: ``live: URL`` on stdout, then until
SIGINT or SIGTERM; a view that dies is said in one line and the run goes on to its end,
whole.  The child dies with the bench (``PR_SET_PDEATHSIG``), and is ended on every way
out of :func:`serve` (terminated, then killed, each wait bounded): no orphan.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable

from host.base.errors import UnavailableError, UsageError
from host.live.forward import BenchLink
from host.live.server import HOST
from host.live.session import LiveBench
from host.live.view import ViewConfig, view_main
from host.live.wire import channel_pair

BIND_TIMEOUT_S = 120.0
"""The view's process has this long to import Bokeh and listen (a loaded machine: slow)."""
CLOSE_S = 5.0
"""...and this long to end on SIGTERM before it is killed."""
WATCH_S = 0.2


class ViewProcess:
    """The view's child process for ``bench`` on 127.0.0.1:``port`` (0: a free one)."""

    def __init__(self, bench: LiveBench, port: int, *, udp_port: int | None = None) -> None:
        if not 0 <= port <= 65535:
            raise UsageError(f"--port must be 0..65535, got {port}")
        ctx = multiprocessing.get_context("spawn")
        bench_end, view_end = channel_pair()
        mine, theirs = ctx.Pipe()
        config = ViewConfig(port, udp_port, bench.request, bench.measure, bench.prescaler,
                            os.getpid())  # fmt: skip
        self.proc = ctx.Process(
            target=view_main, args=(config, view_end, theirs), name="pneubench-live-view",
            daemon=True,  # and multiprocessing ends it at the bench's exit, too
        )  # fmt: skip
        self.proc.start()
        view_end.close()
        theirs.close()
        try:
            self.port = self._bound(mine)
        except BaseException:
            bench_end.close()
            mine.close()
            self.close()
            raise
        self.url = f"http://{HOST}:{self.port}/"
        self.link = BenchLink(bench, bench_end, mine)

    def _bound(self, conn: multiprocessing.connection.Connection) -> int:
        try:
            if not conn.poll(BIND_TIMEOUT_S):
                raise UnavailableError(f"the live view did not start within {BIND_TIMEOUT_S:g} s")
            _, port, error = conn.recv()
        except EOFError:
            self.proc.join(CLOSE_S)
            raise UnavailableError(
                f"the live view's process ended as it started (exit {self.proc.exitcode})"
            ) from None
        if error is not None:
            raise UsageError(error)
        return int(port)

    def alive(self) -> bool:
        return self.proc.is_alive()

    def close(self) -> None:
        """End the view (SIGTERM, then SIGKILL), each wait bounded; then the bench's threads."""
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(CLOSE_S)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(CLOSE_S)
        link = getattr(self, "link", None)
        if link is not None:
            link.close()


def serve(
    bench: LiveBench,
    port: int,
    *,
    udp_port: int | None = None,
    then: Callable[[], None] | None = None,
) -> bool:
    """Serve ``bench``'s page from its own process until SIGINT or SIGTERM, the run stopped and
    written first; ``then()`` once the page is served.  False if the view died on the way (the
    run it had went on to its end first)."""
    view = ViewProcess(bench, port, udp_port=udp_port)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    lived = True
    try:
        print(f"live: {view.url}", flush=True)
        if then is not None:
            then()
        while not stop.wait(WATCH_S):
            if not view.alive():
                lived = False
                print(
                    f"live: the view's process ended (exit {view.proc.exitcode}): the page is "
                    "gone; the run goes on to its end, its results whole",
                    file=sys.stderr, flush=True,
                )  # fmt: skip
                while not stop.is_set() and not bench.wait(WATCH_S):
                    pass
                break
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        print("live: stopping (the run's outputs are written first)", file=sys.stderr, flush=True)
        bench.close()
        view.close()
    return lived
