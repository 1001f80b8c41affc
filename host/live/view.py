"""The live view's process: Bokeh's server, the feed's decoding, the so-far judge, the UDP stream.

:func:`view_main` is the process (started by :mod:`host.live.viewproc`, ``spawn``).  It
serves the page (:mod:`host.live.page`) for :class:`ViewBench`, which stands for the
bench's :class:`~host.live.session.LiveBench` with the methods the page calls:

- what it shows (:meth:`ViewBench.snapshot`) is the bench's state as the bench's
  process last sent it (:class:`~host.live.session.BenchState`) with the samples and
  the judgement of this process's own :class:`~host.live.session.Feed`, fed by a
  :class:`RemoteRun` with the raw frames that came over the data channel;
- what it does (:meth:`ViewBench.start`, ``stop``, ``set_speed``, ``request_push``) is
  sent to the bench's process and answered from there (:mod:`host.live.forward`): a
  refusal is the bench's one line, a push's outcome the firmware's, read back there.

It runs at a lower priority than the bench (:data:`VIEW_NICE`).  The process ends with the
bench's (:func:`host.nodes.realtime.die_with_parent`), on
SIGTERM, or when the bench's end of a channel closes.  Ctrl-C is the bench's to take: the
view ignores SIGINT and is closed by the bench once the run has been written.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection

from firmware_model.measurements import MeasDef
from host.analysis.trace import Record
from host.base.errors import PneubenchError, UnavailableError, UsageError
from host.live.server import make_server
from host.live.session import (
    BenchState,
    Feed,
    Note,
    RunRequest,
    Snapshot,
    snapshot_of,
)
from host.live.udp import UdpStream
from host.live.wire import (
    BATCH,
    DAQ,
    STATE,
    Command,
    Message,
    Reply,
    Samples,
    receive,
    unpack_records,
)
from host.nodes.realtime import PARENT_PID_ENV, die_with_parent
from host.scenarios.scenario import Scenario

VIEW_NICE = 10
"""The view's process runs at this niceness: on a machine whose cores are all busy the
bench's loop goes first and the view takes what is left (falling behind, it drops for the
page, counted and shown); benchmarks/live.py measured the view at nice 0 taking a core's
share from a lock-step bench on 2 busy cores."""
COMMAND_TIMEOUT_S = 30.0
"""A command the bench has not answered within this is said on the page as unanswered."""
RECEIVE_S = 0.2
"""How long the reader waits for a message before it checks for a stop."""
PENDING_MESSAGES = 1000
"""Messages of a run the view has no state for yet, kept until it has (then dropped)."""


@dataclass(frozen=True)
class ViewConfig:
    """What the view's process is started with."""

    port: int
    udp_port: int | None
    request: RunRequest
    measure: tuple[MeasDef, ...]
    prescaler: int
    parent_pid: int


class RemoteRun:
    """A run of the bench's process as this process's :class:`Feed` reads one
    (:class:`~host.live.session.FeedRun`): its frames as they came over the data channel."""

    def __init__(self, state: BenchState, tell: Callable[[str, tuple[object, ...]], None]) -> None:
        self.run_id = state.run_id
        self.scenario: Scenario = state.request.scenario_obj()
        self.t0 = state.t0
        self.state = state
        self._tell = tell
        self._records: list[Record] = []
        self._samples: Samples = []
        self._told = False
        self._lock = threading.Lock()

    @property
    def ended(self) -> bool:
        """The run has ended and every frame of it has come (or was dropped for the page)."""
        return self.state.fed_all

    def update(self, state: BenchState) -> None:
        self.state = state
        if state.t0 is not None:
            self.t0 = state.t0

    def add(self, records: list[Record], samples: Samples) -> None:
        with self._lock:
            self._records.extend(records)
            self._samples.extend(samples)

    def poll_records(self) -> list[Record]:
        with self._lock:
            out, self._records = self._records, []
        return out

    def daq_samples(self) -> Samples:
        with self._lock:
            out, self._samples = self._samples, []
        return out

    def set_running(self) -> None:
        """Its first tick is decoded: the bench is told where tick 0 is (a node process run's
        pushes are placed on the ticks from it), once."""
        if not self._told and self.t0 is not None:
            self._told = True
            self._tell("t0", (self.run_id, self.t0))

    def gain_changes(self) -> list[dict[str, object]]:
        return self.state.gain_changes


class ViewBench:
    """The bench as the page sees it from the view's process (see the module docstring)."""

    def __init__(self, data: socket.socket, commands: Connection, config: ViewConfig) -> None:
        self.data = data
        self.commands = commands
        self.udp = UdpStream(config.udp_port) if config.udp_port is not None else None
        self.measure = config.measure
        self.prescaler = config.prescaler
        self._request = config.request
        self.state: BenchState | None = None
        self.run: RemoteRun | None = None
        self.feed: Feed | None = None
        self.bench_gone = threading.Event()
        self._pending: list[tuple[int, list[Record], Samples]] = []
        self._serial = 0
        self._calls = threading.Lock()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="live-view-reader", daemon=True)
        self._reader.start()

    @property
    def request(self) -> RunRequest:
        return self.state.request if self.state is not None else self._request

    # -- what the page does: done in the bench's process -----------------------------
    def call(self, method: str, *args: object) -> object:
        """Ask the bench's process to do ``method(*args)``; its value (UsageError: its refusal)."""
        with self._calls:
            self._serial += 1
            serial = self._serial
            try:
                self.commands.send(Command(serial, method, args))
                while self.commands.poll(COMMAND_TIMEOUT_S):
                    reply: Reply = self.commands.recv()
                    if reply.serial == serial:
                        break
                else:
                    raise UnavailableError(
                        f"the bench did not answer {method} within {COMMAND_TIMEOUT_S:g} s"
                    )
            except (EOFError, OSError):
                self.bench_gone.set()
                raise UnavailableError("the bench's process has gone") from None
        if reply.error is not None:
            raise UsageError(reply.error)
        return reply.value

    def _tell(self, method: str, args: tuple[object, ...]) -> None:
        try:
            self.call(method, *args)
        except PneubenchError:
            pass  # the bench is gone or busy: the view goes on without it

    def start(self, request: RunRequest) -> None:
        self.call("start", request)

    def stop(self) -> None:
        try:
            self.call("stop")
        except PneubenchError:
            pass  # the bench is gone: there is nothing to stop

    def set_speed(self, speed: str) -> None:
        self.call("set_speed", speed)

    def request_push(self, name: str, text: str) -> Note:
        try:
            note = self.call("request_push", name, text)
        except PneubenchError as exc:
            return Note("-", "failed", str(exc))
        return note if isinstance(note, Note) else Note("-", "failed", f"the bench said {note!r}")

    # -- what the page shows ---------------------------------------------------------
    def snapshot(self) -> Snapshot:
        with self._lock:
            st, feed = self.state, self.feed
        if st is None:
            st = BenchState(0, self._request, "idle", None, None, 0, None, None, [], None,
                            "not read yet", [], [])  # fmt: skip
        return snapshot_of(st, feed, self.udp)

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                message = receive(self.data, RECEIVE_S)
            except (EOFError, OSError):
                self.bench_gone.set()
                return
            if message is not None:
                self._take(message)

    def _take(self, message: Message) -> None:
        if message[0] == STATE:
            self._new_state(message[1])
            return
        records: list[Record] = []
        samples: Samples = []
        if message[0] == BATCH:
            run_id, records = message[1], unpack_records(message[2])
        elif message[0] == DAQ:
            run_id, samples = message[1], message[2]
        else:
            return
        with self._lock:
            run = self.run
            if run is not None and run.run_id == run_id:
                run.add(records, samples)
            elif run is None or run_id > run.run_id:
                self._pending.append((run_id, records, samples))
                del self._pending[:-PENDING_MESSAGES]

    def _new_state(self, st: BenchState) -> None:
        with self._lock:
            self.state = st
            run = self.run
            if run is not None and run.run_id == st.run_id:
                run.update(st)
                return
        if st.run_id == 0:
            return
        try:
            new = RemoteRun(st, self._tell)
        except PneubenchError:
            return  # not a run this process can judge (the bench's refusal said why)
        feed = Feed(new, self.udp)
        if st.request.measure and not st.request.processes:
            feed.sources.append(new.daq_samples)
        with self._lock:
            old, self.run, self.feed = self.feed, new, feed
            for run_id, records, samples in self._pending:
                if run_id == st.run_id:
                    new.add(records, samples)
            self._pending = [p for p in self._pending if p[0] > st.run_id]
        if old is not None:
            old.close()

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=5.0)
        if self.feed is not None:
            self.feed.close()
        if self.udp is not None:
            self.udp.close()


def view_main(config: ViewConfig, data: socket.socket, commands: Connection) -> None:
    """The view's process: serve the page until SIGTERM, the bench's death, or its channel's end.

    The first message on ``commands`` is the bind's outcome: ``("bound", port, None)``, or
    ``("bound", None, one line)`` when the server could not listen (a port taken)."""
    die_with_parent({PARENT_PID_ENV: str(config.parent_pid)})
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the bench's (it closes us)
    os.nice(VIEW_NICE)
    bench = ViewBench(data, commands, config)
    try:
        server = make_server(bench, config.port)
    except PneubenchError as exc:
        commands.send(("bound", None, str(exc)))
        bench.close()
        return
    loop = server.io_loop

    def stop(signum: int, frame: object) -> None:
        loop.add_callback_from_signal(loop.stop)

    def watch() -> None:  # the bench's end closed (it exited without a signal to us)
        bench.bench_gone.wait()
        loop.add_callback(loop.stop)

    signal.signal(signal.SIGTERM, stop)
    threading.Thread(target=watch, name="live-view-watch", daemon=True).start()
    try:
        server.start()
        commands.send(("bound", server.port, None))
        loop.start()
    finally:
        bench.close()
        server.stop()
