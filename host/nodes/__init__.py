"""Node programs: one bench node per process, on any python-can bus.

``pneubench plant``, ``pneubench firmware``, ``pneubench host`` and
``pneubench log`` each run one of these; ``pneubench run --processes``
starts them together.  Every program:

- opens its bus with python-can (options, config context, or python-can's
  configuration as ``can.Bus()`` reads it);
- keeps its own 100 Hz clock with absolute deadlines on the shared grid
  (:mod:`host.nodes.realtime`), waiting on the bus between deadlines so that every
  received frame is stamped on arrival (on SocketCAN with the kernel's receive
  time, :mod:`host.interfaces.canbus`);
- counts the error frames its bus reports, by class (bus-off among them), and
  keeps running through them;
- prints ``ready`` on stdout once its bus is open, and stops cleanly on
  SIGINT or SIGTERM (the period in progress ends, files are closed);
- keeps its figures in a JSON stats file, rewritten every second (a node
  killed with SIGKILL leaves its last second's figures).

The firmware on a processor of its own: :mod:`host.nodes.qemu` (the emulated
Cortex-M4, its UART an slcan adapter on a loopback port),
:mod:`host.nodes.gateway` (frames between the bench's bus and a device's own
link, and the lock-step wait for its answer), :mod:`host.nodes.mcu_program`
(``pneubench firmware --target qemu``).
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

import can

from firmware_model.timing import ArrivalCount
from host.interfaces.canbus import error_classes, kernel_stamped
from host.nodes.realtime import GridClock, Percentiles, StatsFile, StopFlag

CATCH_UP_PERIODS = 10
"""A node this many periods behind skips ahead (counted) instead of catching up."""


class NodeLoop:
    """The wall-clock loop of one node process.

    Subclasses implement :meth:`on_frame` (every received frame, with its
    arrival time) and :meth:`on_tick` (each deadline of the node's grid), and
    may end the loop by returning False from :meth:`on_tick`.
    """

    name = "node"
    stats_lead_s = 0.005
    """The stats file is rewritten this long before a deadline: away from the node's replies."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: GridClock,
        *,
        stop: StopFlag | None = None,
        stats: StatsFile | None = None,
        end_t: float | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.stop = stop if stop is not None else StopFlag()
        self.stats_file = stats if stats is not None else StatsFile(None)
        self.end_t = end_t
        self.period_error = Percentiles()
        self.ticks = 0
        self.overruns = 0
        self.skipped_periods = 0
        self.frames_received = 0
        self.bus_errors = 0
        self.error_frames: Counter[str] = Counter()
        self.kernel_stamps = kernel_stamped(bus)
        """Frames carry the kernel's receive time (SocketCAN): arrivals are stamped with it."""
        self.stopped_by: str | None = None

    # -- hooks ---------------------------------------------------------
    def on_frame(self, msg: can.Message, t: float) -> None:
        """One received frame, ``t`` its arrival on this node's clock."""

    def on_tick(self, k: int, late_s: float) -> bool:
        """The work of grid period ``k``; False ends the loop."""
        return True

    def figures(self) -> dict[str, Any]:
        """Node-specific figures for the stats file."""
        return {}

    # -- loop ----------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        return {
            "node": self.name,
            "ticks": self.ticks,
            "period_error_ms": self.period_error.summary(),
            "overruns": self.overruns,
            "skipped_periods": self.skipped_periods,
            "frames_received": self.frames_received,
            "bus_errors": self.bus_errors,
            "error_frames": dict(self.error_frames),
            "receive_stamps": "kernel" if self.kernel_stamps else "node",
            "acceptance_filter": _filtered_by(self.bus),
            "stopped_by": self.stopped_by,
            **self.figures(),
        }

    def first_index(self) -> int:
        return self.clock.index_after(self.clock.now())

    def receive_until(self, deadline: float) -> None:
        """Take frames until ``deadline`` (wall seconds), stamping each on arrival.

        The arrival is the kernel's receive time where the bus gives it (its
        age, on the wall clock, taken from this node's clock), else the moment
        ``recv`` returned it.  Error frames are counted by class, then passed on
        like any frame (the nodes' drivers drop and count them as ``error``).
        """
        clock = self.clock
        while not self.stop:
            remaining = deadline - clock.now()
            if remaining <= 0:
                return
            try:
                msg = self.bus.recv(timeout=remaining)
            except can.CanError:
                self.bus_errors += 1
                continue
            if msg is None:
                continue
            self.frames_received += 1
            t = clock.now()
            if self.kernel_stamps:
                t -= max(time.time() - msg.timestamp, 0.0)
            if msg.is_error_frame:
                self.error_frames.update(error_classes(msg))
            self.on_frame(msg, t)

    def run(self) -> dict[str, Any]:
        """Tick until stopped, :attr:`end_t` or :meth:`on_tick` says so; the final stats."""
        clock = self.clock
        k = self.first_index()
        try:
            while not self.stop:
                deadline = clock.deadline(k)
                if self.end_t is not None and deadline >= self.end_t:
                    self.stopped_by = "end"
                    break
                if self.stats_file.due():
                    self.receive_until(deadline - self.stats_lead_s)
                    self.stats_file.write(self.stats())
                self.receive_until(deadline)
                if self.stop:
                    break
                late = clock.now() - deadline
                self.period_error.add(late)
                if late > clock.overrun_tolerance_s:
                    self.overruns += 1
                self.ticks += 1
                if not self.on_tick(k, late):
                    self.stopped_by = "done"
                    break
                k += 1
                behind = clock.index_after(clock.now()) - k
                if behind > CATCH_UP_PERIODS:
                    self.skipped_periods += behind
                    k += behind
        finally:
            if self.stop and self.stopped_by is None:
                self.stopped_by = f"signal {self.stop.signal}"
            final = self.stats()
            self.stats_file.write(final)
        return final


def _filtered_by(bus: can.BusABC) -> str | None:
    """Who applies the node's ``can_filters``: "kernel" (SocketCAN), "python-can" (in
    software, every other bus), None without filters."""
    if not getattr(bus, "filters", None):  # a test's stand-in bus may have none
        return None
    return "kernel" if getattr(bus, "_is_filtered", False) else "python-can"


class WindowCounter:
    """Arrivals of one expected frame, counted one by one and closed at each tick.

    The missing/late rule is the firmware's own (:class:`ArrivalCount`),
    without its saturation.
    """

    def __init__(self) -> None:
        self.count = 0
        self.periods = ArrivalCount(limit=None)

    @property
    def missing(self) -> int:
        return self.periods.missing

    @property
    def late(self) -> int:
        return self.periods.late

    def arrived(self) -> None:
        self.count += 1

    def close(self) -> int:
        """End the period; the number of frames it held."""
        n, self.count = self.count, 0
        self.periods.close(n)
        return n
