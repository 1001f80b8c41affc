"""The bench's end of the live view in another process: frames out, commands in.

:class:`BenchLink` runs two threads in the bench's process, neither of them the run's:

- ``live-link`` (every :data:`LINK_PERIOD_S`): the current run's new
  frames and measured samples (:class:`~host.live.session.Forwarder`), packed raw
  (:func:`host.live.wire.pack_records`) and sent to the view, then the bench's state
  (:class:`~host.live.session.BenchState`) when it changed, and at least every
  :data:`STATE_EVERY_S`.  Nothing is decoded or judged here, and a send never blocks
  (:class:`host.live.wire.DataSender`): what the view cannot take now is dropped for
  the page, and the count goes out with the next state.  The state is sent from the
  same thread after the frames, so a state that says ``fed_all`` follows the last of them.
- ``live-commands``: the page's commands from the view (:class:`host.live.wire.Command`),
  done on the :class:`~host.live.session.LiveBench`, each answered (:class:`Reply`: the
  value, or a refusal's one line).

A view that dies or hangs changes nothing here but the counts: the run goes on.
"""

from __future__ import annotations

import pickle
import socket
import threading
import time
from multiprocessing.connection import Connection

from host.base.errors import PneubenchError
from host.live.runs import ProcessRun
from host.live.session import BenchState, Forwarder, LiveBench
from host.live.wire import (
    BATCH,
    DAQ,
    SEND_BUFFER,
    STATE,
    Command,
    DataSender,
    Reply,
    batches,
    pack_records,
)

LINK_PERIOD_S = 0.05
"""How often the link takes the run's new frames: each wake costs the bench's process a
little besides the frames themselves (its thread takes the interpreter lock from the loop),
so it wakes no more often than the page needs (its plots update every 0.5 s; a UDP tool
gets the ticks in bursts 50 ms apart)."""
STATE_EVERY_S = 1.0
"""The state is sent at least this often, changed or not (a dropped one is made good)."""
POLL_S = 0.2
"""How long the commands' thread waits for one before it checks for a stop."""
COMMANDS = ("start", "stop", "set_speed", "request_push")
"""The :class:`LiveBench` methods a view may call (and ``t0``, see :meth:`BenchLink._t0`)."""


class BenchLink:
    """The bench's two threads for a view in another process (see the module docstring)."""

    def __init__(
        self,
        bench: LiveBench,
        data: socket.socket,
        commands: Connection,
        *,
        send_buffer: int = SEND_BUFFER,
    ) -> None:
        self.bench = bench
        self.sender = DataSender(data, buffer=send_buffer)
        self.commands = commands
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._forward, name="live-link", daemon=True),
            threading.Thread(target=self._serve, name="live-commands", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self.sender.close()
        self.commands.close()

    # -- frames and state out --------------------------------------------------------
    def _forward(self) -> None:
        last: tuple[object, ...] | None = None
        sent_at = 0.0
        while True:
            self.forward_once()
            state = self.bench.state()
            state.dropped = self.sender.counts()
            now = time.monotonic()
            key = fingerprint(state)
            if key != last or now - sent_at >= STATE_EVERY_S:
                data = pickle.dumps((STATE, state), protocol=pickle.HIGHEST_PROTOCOL)
                if self.sender.send_bytes(data):
                    last, sent_at = key, now
            if self._stop.wait(LINK_PERIOD_S):
                return

    def forward_once(self) -> None:
        """Send what the current run recorded since the last call (dropped where it cannot go)."""
        with self.bench.lock:
            feed, run_id = self.bench.feed, self.bench.run_id
        if not isinstance(feed, Forwarder):
            return
        records, samples, _ = feed.take()
        for chunk in batches(records, self.sender.max_message):
            self.sender.send((BATCH, run_id, pack_records(chunk)), frames=len(chunk))
        if samples:
            self.sender.send((DAQ, run_id, samples))

    # -- commands in -----------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                if not self.commands.poll(POLL_S):
                    continue
                cmd = self.commands.recv()
            except (EOFError, OSError):  # the view has gone: no more commands
                return
            reply = self.do(cmd)
            try:
                self.commands.send(reply)
            except OSError:
                return

    def do(self, cmd: Command) -> Reply:
        """One command, done; its reply."""
        try:
            if cmd.method == "t0":
                run_id, t0 = cmd.args
                if not isinstance(run_id, int) or not isinstance(t0, float):
                    return Reply(cmd.serial, error=f"t0 wants (run id, time), got {cmd.args!r}")
                return Reply(cmd.serial, self._t0(run_id, t0))
            if cmd.method not in COMMANDS:
                return Reply(cmd.serial, error=f"unknown command {cmd.method!r}")
            value: object = getattr(self.bench, cmd.method)(*cmd.args)
        except PneubenchError as exc:
            return Reply(cmd.serial, error=str(exc))
        return Reply(cmd.serial, None if cmd.method == "start" else value)

    def _t0(self, run_id: int, t0: float) -> bool:
        """The view has placed tick 0 of a node process run on the bus's clock (its frames are
        decoded there, not here): the run's pushes are placed on its ticks from it, and the
        run is running (its first tick is on the bus)."""
        with self.bench.lock:
            run = self.bench.run
            if run_id != self.bench.run_id or not isinstance(run, ProcessRun):
                return False
            if run.t0 is None:
                run.t0 = t0
            run.set_running()
            return True


def fingerprint(state: BenchState) -> tuple[object, ...]:
    """What tells one state from another without pickling it (a finished run's state holds
    its metrics: pickled at every wake, that was most of the link's cost between runs)."""
    last_note = state.notes[-1] if state.notes else None
    return (
        state.run_id, state.request, state.state, state.error, state.t0, state.fed_all,
        len(state.notes), last_note, state.active, state.active_note, len(state.page_events),
        len(state.gain_changes), state.metrics is None, tuple(state.dropped.items()),
    )  # fmt: skip
