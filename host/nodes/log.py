"""The bus logger as its own process: ``pneubench log``.

Records every frame on the bus into a trace file in any python-can format
(suffix: ``.blf``, ``.asc``, ``.log`` candump, ``.csv``, ``.trc``, ``.mf4``),
with the bus's own timestamps.  It stops on SIGINT, SIGTERM, ``--duration``
or ``--max-frames`` and always closes the writer, so the trace is complete.
Unlike the node programs it has no period: it blocks on the bus.

SIGKILL cannot be caught, so what it loses is what the process still holds:
the writer's buffers.  The logger hands them to the kernel (where a killed
process's data is safe) at most :data:`FLUSH_S` after a frame was written:
python-can's BLF writer's open container (as a container of its own; BLF
readers take containers of any size) and the file object's buffer, at a
frame boundary, so a killed trace ends at a whole frame and reads.  The
loss is then the frames of the last ``FLUSH_S`` (docs/processes.md, measured by
``benchmarks/logger_kill.py``).  MF4 (asammdf) keeps everything until it
closes: a killed MF4 trace is lost whole.

On a bus with a kernel socket (SocketCAN, peers) the frames wait in the socket's
receive queue while the logger is not scheduled; a full queue drops them.  The
logger asks for a queue of
:data:`~host.interfaces.canbus.RECORDER_QUEUE_BYTES` (a default one holds 278 frames, a
2.2 s stall of a ``--time-scale 4`` run), and its figures carry the queue's size
and the frames the kernel dropped (``receive_queue``): a trace with drops is
incomplete, and says so (the run's verdict, ``pneubench log``'s exit status 3).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any, cast

import can

from host.analysis.trace import open_writer
from host.base.errors import UsageError
from host.interfaces.canbus import (
    RECORDER_QUEUE_BYTES,
    deepen_receive_queue,
    error_classes,
    receive_queue,
)
from host.nodes.realtime import StatsFile, StopFlag
from host.nodes.sched import Granted

POLL_S = 0.1
"""How long one ``recv`` blocks before the stop flag is checked again."""
DRAIN_QUIET_S = 0.5
"""After a stop, frames already on their way are still written until the bus is this quiet.

0.2 s lost frames on a loaded machine (benchmarks/logger_kill.py at load 8: two SIGTERMs of
fifteen lost the 0.6 s the bus server's relay stalled); 0.5 s is the margin."""
DRAIN_MAX_S = 30.0
"""Bound on the drain, for a bus that never goes quiet (a flood still running)."""
FLUSH_S = 0.05
"""Longest time a written frame stays in the process's buffers (0: python-can's own rule)."""


def flush_writer(writer: can.Listener) -> None:
    """Hand everything the writer holds to the kernel, ending at a frame boundary.

    python-can's writers have no public flush: the BLF writer's open container
    is written with its ``_flush`` (the method it calls itself when a container
    is full), and the file object is flushed (text writers write whole lines).
    """
    if isinstance(writer, can.BLFWriter):
        writer._flush()
    f = getattr(writer, "file", None)
    if f is not None and not f.closed:
        f.flush()


class LogProgram:
    name = "log"

    def quiet(self) -> None:
        """Nothing: the logger has no period, and its collections keep no deadline waiting."""

    def __init__(
        self,
        bus: can.BusABC,
        path: Path,
        *,
        stop: StopFlag | None = None,
        stats: StatsFile | None = None,
        end_t: float | None = None,
        max_frames: int | None = None,
        now: Any = None,
        flush_s: float = FLUSH_S,
    ) -> None:
        import time

        if flush_s < 0:
            raise UsageError(f"--flush-interval must be >= 0 s, got {flush_s:g}")
        self.flush_s = flush_s
        self._dirty_at: float | None = None  # when the oldest unflushed frame was written
        self.flushes = 0
        self.bus = bus
        self.path = Path(path)
        self.stop = stop if stop is not None else StopFlag()
        self.stats_file = stats if stats is not None else StatsFile(None)
        self.end_t = end_t
        self.max_frames = max_frames
        self._now = now if now is not None else time.time
        self.frames = 0
        self.by_id: dict[int, int] = {}
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.bus_errors = 0
        self.error_frames: Counter[str] = Counter()
        """Error frames recorded (they are in the trace too), by class."""
        self.stopped_by: str | None = None
        self.granted: Granted | None = None
        self.final: dict[str, object] | None = None
        """The figures :meth:`run` ended with (the bus still open)."""
        deepen_receive_queue(bus, RECORDER_QUEUE_BYTES)

    def dropped(self) -> int:
        """Frames the kernel dropped before the logger read them, as :meth:`run` ended (0
        before it ended, or where the bus cannot say)."""
        queue = cast("dict[str, int] | None", (self.final or {}).get("receive_queue"))
        return queue["dropped"] if queue else 0

    def stats(self) -> dict[str, object]:
        span = (self.last_t - self.first_t) if self.first_t is not None and self.last_t else 0.0
        return {
            "node": self.name,
            "trace": str(self.path),
            "frames": self.frames,
            "frames_by_id": {f"0x{i:03X}": n for i, n in sorted(self.by_id.items())},
            "span_s": round(span, 6),
            "rate_fps": round(self.frames / span, 1) if span > 0 else None,
            "bus_errors": self.bus_errors,
            "error_frames": dict(self.error_frames),
            "flushes": self.flushes,
            "receive_queue": receive_queue(self.bus),
            "stopped_by": self.stopped_by,
            "sched": self.granted.to_json() if self.granted is not None else None,
        }

    def _timeout(self) -> float:
        """How long the next ``recv`` may block: until a flush is due, at most POLL_S."""
        if self._dirty_at is None or not self.flush_s:
            return POLL_S
        return min(POLL_S, max(self._dirty_at + self.flush_s - self._now(), 0.0))

    def _maybe_flush(self, writer: can.Listener) -> None:
        if (
            self.flush_s
            and self._dirty_at is not None
            and self._now() - self._dirty_at >= self.flush_s
        ):
            flush_writer(writer)
            self._dirty_at = None
            self.flushes += 1

    def _write(self, writer: can.Listener, msg: can.Message) -> None:
        writer.on_message_received(msg)
        if self._dirty_at is None:
            self._dirty_at = self._now()
        self.frames += 1
        self.by_id[msg.arbitration_id] = self.by_id.get(msg.arbitration_id, 0) + 1
        if self.first_t is None:
            self.first_t = msg.timestamp
        self.last_t = msg.timestamp
        if msg.is_error_frame:
            self.error_frames.update(error_classes(msg))

    def _drain(self, writer: can.Listener) -> None:
        """Write the frames already on their way when the stop came (the trace is complete)."""
        t_end = self._now() + DRAIN_MAX_S
        while self._now() < t_end:
            try:
                msg = self.bus.recv(timeout=DRAIN_QUIET_S)
            except can.CanError:
                return
            if msg is None:
                return
            self._write(writer, msg)

    def start_at(self, epoch: float, end_t: float | None) -> None:
        """The run's start line: the logger records from the start, so only the end counts."""
        if end_t is not None:
            self.end_t = end_t

    def run(self, granted: Granted | None = None) -> dict[str, object]:
        """Write every frame until stopped; ``granted``: the scheduling, kept in the stats."""
        self.granted = granted
        writer = open_writer(self.path)
        try:
            while not self.stop:
                if self.end_t is not None and self._now() >= self.end_t:
                    self.stopped_by = "end"
                    break
                try:
                    msg = self.bus.recv(timeout=self._timeout())
                except can.CanError:
                    self.bus_errors += 1
                    continue
                if msg is not None:
                    self._write(writer, msg)
                self._maybe_flush(writer)
                if msg is None:
                    self.stats_file.maybe_write(self.stats)
                    continue
                if self.frames & 0x3FF == 0:
                    self.stats_file.maybe_write(self.stats)
                if self.max_frames is not None and self.frames >= self.max_frames:
                    self.stopped_by = "max-frames"
                    break
            if self.stop:
                self._drain(writer)
        finally:
            writer.stop()
            if self.stop and self.stopped_by is None:
                self.stopped_by = f"signal {self.stop.signal}"
            final = self.stats()
            self.final = final
            self.stats_file.write(final)
        return final
