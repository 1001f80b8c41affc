"""A node program stepped by the bench: its ticks come down a pipe, its frames go over the bus.

``pneubench firmware --step`` and ``pneubench plant --step`` run their program
(:class:`~host.nodes.NodeLoop`'s ``on_frame`` and ``on_tick``) in lock-step with a bench
that owns the clock, as a simulator steps a co-simulated unit: the frames still travel
only through python-can, and only the tick (the MCU's timer interrupt) is the bench's.

The protocol, one line each way per tick, on the node's stdin and stdout (after its
``ready``)::

    bench -> node   tick K N    tick period K once N frames (counted from the start)
                                have been received from the bus
    node  -> bench  done K M    period K ticked; M frames sent so far (from the start)
    bench -> node   stop        (or end of input) the node prints its figures and exits

The counts make the step exact over any transport: the node ticks on exactly the
frames the bench forwarded before the tick, and the bench waits for exactly the frames
the node sent before it goes on (:class:`host.bench.nodeproc.Link`).  Frames are taken
from the bus by a thread of their own and handed to ``on_frame`` under the node's lock
(an XCP command is answered at once, from the receive path, as the MCU's CAN interrupt
does; the tick runs under the same lock, as the MCU masks that interrupt in its
critical sections).  A count that does not come within :data:`STEP_DEADLINE_S` is an
error line (``error ...``) and exit status 2: a bench that died never leaves the node
waiting.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import IO

import can

from host.base.errors import BenchError
from host.nodes import NodeLoop

STEP_DEADLINE_S = 10.0
"""Longest wait for the frames a tick command announces (s)."""
RECV_POLL_S = 0.05
"""How long the receiving thread blocks on the bus before it checks for a stop (s)."""


class CountingBus(can.BusABC):
    """A bus connection that counts the frames sent through it (the node's ``M``).

    Everything else goes to the inner bus; the caller owns (and shuts down) the inner bus.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.sent = 0
        self._lock = threading.Lock()
        self.channel_info = f"counting on {inner.channel_info}"
        super().__init__(channel=inner.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            self.inner.send(msg, timeout)
            self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()  # the inner bus is the caller's


class SteppedLoop:
    """Drives ``program`` from tick commands on ``commands``, replying on ``replies``.

    ``bus`` is the connection the program sends on (a :class:`CountingBus`); frames are
    received from it by a thread and passed to ``program.on_frame``.
    """

    def __init__(
        self,
        program: NodeLoop,
        bus: CountingBus,
        commands: IO[str],
        replies: IO[str],
        *,
        deadline_s: float = STEP_DEADLINE_S,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.program = program
        self.bus = bus
        self.commands = commands
        self.replies = replies
        self.deadline_s = deadline_s
        self._now = now
        self.received = 0
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._error: BaseException | None = None

    def _receive(self) -> None:
        bus, program = self.bus, self.program
        try:
            while not self._stop.is_set():
                msg = bus.recv(timeout=RECV_POLL_S)
                if msg is None:
                    continue
                with self._arrived:
                    program.frames_received += 1
                    program.on_frame(msg, self._now())
                    self.received += 1
                    self._arrived.notify_all()
        except (can.CanError, OSError) as exc:
            with self._arrived:
                self._error = exc
                self._arrived.notify_all()

    def _wait_for(self, n: int, k: int) -> None:
        """Block until ``n`` frames have been taken (the lock held on return)."""
        deadline = self._now() + self.deadline_s
        while self.received < n:
            if self._error is not None:
                raise BenchError(f"tick {k}: the bus failed: {self._error}")
            left = deadline - self._now()
            if left <= 0:
                raise BenchError(
                    f"tick {k}: {n - self.received} of the {n} frames announced never "
                    f"arrived within {self.deadline_s:g} s"
                )
            self._arrived.wait(timeout=left)

    def run(self) -> dict[str, object]:
        """Serve tick commands until ``stop`` or end of input; the program's final figures."""
        reader = threading.Thread(target=self._receive, name="step-recv", daemon=True)
        reader.start()
        program = self.program
        try:
            for line in self.commands:
                words = line.split()
                if not words:
                    continue
                if words[0] == "stop":
                    program.stopped_by = "stop"
                    break
                if words[0] != "tick" or len(words) != 3:
                    raise BenchError(f"not a step command: {line.strip()!r}")
                k, n = int(words[1]), int(words[2])
                with self._arrived:
                    self._wait_for(n, k)
                    program.ticks += 1
                    program.on_tick(k, 0.0)
                    sent = self.bus.sent
                self.replies.write(f"done {k} {sent}\n")
                self.replies.flush()
            else:
                program.stopped_by = "end of input"
        finally:
            self._stop.set()
            reader.join(timeout=1.0)
        final = program.stats()
        program.stats_file.write(final)
        return final
