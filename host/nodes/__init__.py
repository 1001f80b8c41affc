"""Node programs: one bench node per process, on any python-can bus.

``pneubench plant``, ``pneubench firmware``, ``pneubench host`` and
``pneubench log`` each run one of these (``pneubench measure``, the DAQ
master, too); ``pneubench run --processes`` starts them together.  Every program:

- opens its bus with python-can (options, config context, or python-can's
  configuration as ``can.Bus()`` reads it);
- keeps its own 100 Hz clock with absolute deadlines on the shared grid
  (:mod:`host.nodes.realtime`), waiting on the bus between deadlines so that every
  received frame is stamped on arrival (on SocketCAN with the kernel's receive
  time, :mod:`host.interfaces.canbus`);
- is powered on at its first period: the frames that queued on its bus while it waited
  to start (a firmware on its own timer since boot, an MCU, sends all along) belong to
  no period of the run and are discarded and counted (``frames_before_start``); taken in
  the first period they were a backlog of stale alive counters, refused by the E2E
  receiver and the frames after them while it resynchronized;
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
from collections.abc import Callable
from typing import Any

import can

from firmware_model.timing import ArrivalCount
from host.interfaces.canbus import error_classes, kernel_stamped, receive_queue
from host.nodes.realtime import (
    OVERRUN_TOLERANCE_S,
    EventLog,
    GridClock,
    Percentiles,
    StatsFile,
    StopFlag,
)
from host.nodes.sched import Granted, MissContext, MissFigures, QuietCollector, RunQueue

POWER_ON_DRAIN_S = 0.05
"""Longest a node reads its bus's backlog at power-on (a second of a full bus is ~8000
frames, read in a few ms)."""
CATCH_UP_PERIODS = 10
"""A node this many periods behind skips ahead (counted) instead of catching up."""
GC_IDLE_S = 0.003
"""The collector runs after a tick only with at least this long to the next deadline."""
YIELD_S = 0.0002
"""A real-time loop that ends a period past its next deadline sleeps this long first, so
that a loop that keeps overrunning still lets every other process run."""
NOT_SCHEDULED_SHARE = 0.5
"""A late period whose run-queue wait is at least this share of its lateness was late
because the process was not scheduled."""
MARK_IDLE_S = 0.001
"""The idle part of a period takes the :class:`~host.nodes.sched.MissContext` mark only with
at least this long to the next deadline (else the next miss's window spans more periods)."""


class NodeLoop:
    """The wall-clock loop of one node process.

    Subclasses implement :meth:`on_frame` (every received frame, with its
    arrival time) and :meth:`on_tick` (each deadline of the node's grid), and
    may end the loop by returning False from :meth:`on_tick`.

    Every period's lateness is explained as it is measured: the kernel's
    run-queue wait since the previous period (:class:`~host.nodes.sched.RunQueue`:
    the process wanted to run and was not scheduled), the CPU time of the
    node's own work, and the rest (the timer, or a stall of the machine
    outside this process).  A period that starts more than
    :data:`~host.nodes.realtime.OVERRUN_TOLERANCE_S` late is written to the
    node's event log with all three (``overrun``), as are the frames a node
    expected and did not get in time (``missing``, ``late``, from
    :class:`WindowCounter`) and anything a subclass notes (:meth:`note_event`).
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
        cpu: Callable[[], float] = time.thread_time,
        runq: RunQueue | None = None,
        context: MissContext | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.stop = stop if stop is not None else StopFlag()
        self.stats_file = stats if stats is not None else StatsFile(None)
        self.events: EventLog = self.stats_file.events
        self.end_t = end_t
        self.scenario_epoch: float | None = None
        """Wall time of scenario time 0, where the node knows it."""
        self._cpu = cpu
        self._runq = runq
        self._context = context
        self.period_error = Percentiles()
        self.not_scheduled = Percentiles()
        self.work = Percentiles()
        self.ticks = 0
        self.overruns = 0
        self.overruns_not_scheduled = 0
        self.overruns_own_work = 0
        self.overruns_hypervisor = 0
        self.skipped_periods = 0
        self.yields = 0
        self.frames_received = 0
        self.frames_before_start = 0
        self.bus_errors = 0
        self.error_frames: Counter[str] = Counter()
        self.kernel_stamps = kernel_stamped(bus)
        """Frames carry the kernel's receive time (SocketCAN): arrivals are stamped with it."""
        self.stopped_by: str | None = None
        self.granted: Granted | None = None
        self.collector = QuietCollector()
        self._work_end = -1.0  # when the previous tick's work ended (clock time)
        self._blocked = False  # the loop waited on its bus since the last tick
        self._late_cause: str | None = None  # the previous period's, if it overran
        self._work_cpu = 0.0  # its CPU time, s
        self._stats_write: tuple[float, float] | None = None  # this period's: (start, end)

    # -- hooks ---------------------------------------------------------
    def on_frame(self, msg: can.Message, t: float) -> None:
        """One received frame, ``t`` its arrival on this node's clock."""

    def on_tick(self, k: int, late_s: float) -> bool:
        """The work of grid period ``k``; False ends the loop."""
        return True

    def figures(self) -> dict[str, object]:
        """Node-specific figures for the stats file."""
        return {}

    def start_at(self, epoch: float, end_t: float | None) -> None:
        """Scenario time 0 and the end, given once every node is up (``--wait-start``)."""
        self.scenario_epoch = epoch
        if end_t is not None:
            self.end_t = end_t

    def quiet(self) -> None:
        """After start-up, before real time: a full collection, then the collector kept out of
        the ticks (:class:`~host.nodes.sched.QuietCollector`)."""
        if not self.collector.active:
            self.collector.start()

    def note_event(self, t: float, kind: str, **fields: object) -> None:
        """One entry of the node's event log: ``t`` the period's deadline (Unix s)."""
        self.events.add(t, kind, **fields)

    def note_stall(self, t: float, wall_s: float, cpu_s: float) -> None:
        """Work that took ``wall_s`` with only ``cpu_s`` of it on a CPU: the process was held
        in the middle of it (not scheduled, or the machine stalled), logged as ``stalled``."""
        if wall_s > OVERRUN_TOLERANCE_S and cpu_s < NOT_SCHEDULED_SHARE * wall_s:
            self.note_event(
                t, "stalled", wall_ms=round(wall_s * 1e3, 3), cpu_ms=round(cpu_s * 1e3, 3)
            )

    def counter(self, frame: str) -> WindowCounter:
        """A :class:`WindowCounter` for ``frame`` whose late and missing periods are logged."""
        return WindowCounter(frame, self.note_event)

    # -- loop ----------------------------------------------------------
    def stats(self) -> dict[str, object]:
        return {
            "node": self.name,
            "phase_ms": round(self.clock.phase_s * 1e3, 3),
            "epoch": self.scenario_epoch,
            "ticks": self.ticks,
            "period_error_ms": self.period_error.summary(),
            "overruns": self.overruns,
            "overruns_not_scheduled": self.overruns_not_scheduled,
            "overruns_own_work": self.overruns_own_work,
            "overruns_hypervisor": self.overruns_hypervisor,
            "not_scheduled_ms": self.not_scheduled.summary(),
            "work_ms": self.work.summary(),
            "skipped_periods": self.skipped_periods,
            "yields": self.yields,
            "frames_received": self.frames_received,
            "frames_before_start": self.frames_before_start,
            "bus_errors": self.bus_errors,
            "error_frames": dict(self.error_frames),
            "receive_stamps": "kernel" if self.kernel_stamps else "node",
            "acceptance_filter": _filtered_by(self.bus),
            "receive_queue": receive_queue(self.bus),
            "stopped_by": self.stopped_by,
            "sched": self.granted.to_json() if self.granted is not None else None,
            "gc": self.collector.figures(),
            "events": self.events.figures(),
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
            self._blocked = True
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

    def _begin(self, granted: Granted | None) -> None:
        """Quiet the collector (unless nothing was asked) and measure the run queue."""
        self.granted = granted
        if granted is None:
            return
        if granted.asked != "off":
            self.quiet()
        if self._runq is None:
            self._runq = RunQueue()
        if self._context is None:
            self._context = MissContext()

    def _explain(self, deadline: float, late: float, waited: float | None) -> None:
        """Count and log one overrun with what made it late.

        A period that starts late without the loop having waited at all since the last
        one, right after an overrun, is the loop catching up (``catching_up``): its cause
        is the first one's.  The overrun's event carries what else happened over the
        missed period (:class:`~host.nodes.sched.MissContext`: the machine's steal, the
        thread's preemptions and page faults); a period late while the hypervisor took
        the CPU is the VM host's (``hypervisor``), not the bench's own scheduling.
        """
        self.overruns += 1
        own = max(self._work_end - deadline, 0.0)
        context = self._context.since() if self._context is not None else None
        if self._late_cause is not None and not self._blocked:
            cause = "catching_up"
        elif waited is not None and waited >= NOT_SCHEDULED_SHARE * late:
            cause = "not_scheduled"
        elif own >= NOT_SCHEDULED_SHARE * late and self._work_cpu >= NOT_SCHEDULED_SHARE * own:
            cause = "own_work"
        elif self._stats_write is not None and (
            self._stats_write[1] - deadline >= NOT_SCHEDULED_SHARE * late
        ):
            cause = "stats_write"  # writing its figures file ran into the deadline
        else:
            cause = "machine"
        if cause in ("not_scheduled", "machine") and _stolen(context, late, cause):
            cause = "hypervisor"
        if cause == "not_scheduled":
            self.overruns_not_scheduled += 1
        elif cause == "own_work":
            self.overruns_own_work += 1
        elif cause == "hypervisor":
            self.overruns_hypervisor += 1
        if cause != "catching_up":
            self._late_cause = cause
        self.note_event(
            deadline,
            "overrun",
            late_ms=round(late * 1e3, 3),
            waited_ms=round(waited * 1e3, 3) if waited is not None else None,
            work_cpu_ms=round(self._work_cpu * 1e3, 3),
            cause=cause,
            **(context.fields() if context is not None else {}),
            **(
                {"stats_write_ms": round((self._stats_write[1] - self._stats_write[0]) * 1e3, 3)}
                if self._stats_write is not None
                else {}
            ),
        )

    def run(self, granted: Granted | None = None) -> dict[str, object]:
        """Tick until stopped, :attr:`end_t` or :meth:`on_tick` says so; the final stats.

        ``granted``: what :func:`~host.nodes.sched.request` got for this thread (None: a
        loop on a fake clock, no run-queue figures, the collector left alone).
        """
        self._begin(granted)
        try:
            return self._loop()
        finally:
            self.collector.stop()
            if self._runq is not None:
                self._runq.close()
            if self._context is not None:
                self._context.close()

    def _discard_queued(self) -> None:
        """Power-on: what the bus queued before the first period, taken and counted, never
        used (at most :data:`POWER_ON_DRAIN_S` of reading, so a flood cannot hold the start)."""
        until = time.monotonic() + POWER_ON_DRAIN_S
        while time.monotonic() < until:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError:
                self.bus_errors += 1
                continue
            if msg is None:
                return
            self.frames_before_start += 1

    def _loop(self) -> dict[str, Any]:
        clock = self.clock
        self._discard_queued()
        k = self.first_index()
        reading = self._runq.read() if self._runq is not None else None
        if self._context is not None:
            self._context.mark()
        try:
            while not self.stop:
                deadline = clock.deadline(k)
                if self.end_t is not None and deadline >= self.end_t:
                    self.stopped_by = "end"
                    break
                self._stats_write = None
                if self.stats_file.due():
                    self.receive_until(deadline - self.stats_lead_s)
                    w0 = clock.now()
                    self.stats_file.post(self.stats())  # written on its own thread
                    self._stats_write = (w0, clock.now())
                self.receive_until(deadline)
                if self.stop:
                    break
                woke = clock.now()
                late = woke - deadline
                previous, reading = reading, self._runq.read() if self._runq else None
                # the first wake's wait spans the idle wait before the loop: not a period
                first = self.ticks == 0
                waited = reading[1] - previous[1] if reading and previous and not first else None
                self.period_error.add(late)
                if waited is not None:
                    self.not_scheduled.add(waited)
                if late > clock.overrun_tolerance_s:
                    self._explain(deadline, late, waited)
                else:
                    self._late_cause = None
                    if waited is not None and waited > clock.overrun_tolerance_s:
                        self.note_event(deadline, "waited", waited_ms=round(waited * 1e3, 3))
                self._blocked = False
                self.ticks += 1
                c0 = self._cpu()
                more = self.on_tick(k, late)
                self._work_end = clock.now()
                self._work_cpu = self._cpu() - c0
                self.work.add(self._work_end - woke)
                self.note_stall(deadline, self._work_end - woke, self._work_cpu)
                if not more:
                    self.stopped_by = "done"
                    break
                k += 1
                self._after_tick(clock.deadline(k))
                behind = clock.index_after(clock.now()) - k
                if behind > CATCH_UP_PERIODS:
                    self.skipped_periods += behind
                    self.note_event(clock.deadline(k), "skipped", periods=behind)
                    k += behind
        finally:
            if self.stop and self.stopped_by is None:
                self.stopped_by = f"signal {self.stop.signal}"
            final = self.stats()
            self.stats_file.write(final)
        return final

    def _after_tick(self, next_deadline: float) -> None:
        """The idle part of the period: the collector, or (behind, in real time) a yield."""
        left = next_deadline - self.clock.now()
        if left >= GC_IDLE_S or self.collector.overdue():
            self.collector.idle()
        elif left < 0 and self.granted is not None and self.granted.real_time:
            self.yields += 1
            time.sleep(YIELD_S)
        if self._context is not None and next_deadline - self.clock.now() >= MARK_IDLE_S:
            self._context.mark()


def _stolen(context: MissFigures | None, late: float, cause: str) -> bool:
    """The hypervisor took the CPU over a period ``late`` s late whose cause looked like
    ``cause``: the steal the kernel's counts prove covers at least
    :data:`NOT_SCHEDULED_SHARE` of the lateness, or (nothing else explains it: ``machine``)
    the counts show any steal in the window at all."""
    if context is None or context.steal_s is None:
        return False
    if context.steal_at_least_s >= NOT_SCHEDULED_SHARE * late:
        return True
    return cause == "machine" and context.steal_s > 0


def _filtered_by(bus: can.BusABC) -> str | None:
    """Who applies the node's ``can_filters``: "kernel" (SocketCAN), "python-can" (in
    software, every other bus), None without filters."""
    if not getattr(bus, "filters", None):  # a test's stand-in bus may have none
        return None
    return "kernel" if getattr(bus, "_is_filtered", False) else "python-can"


class WindowCounter:
    """Arrivals of one expected frame, counted one by one and closed at each tick.

    The missing/late rule is the firmware's own (:class:`ArrivalCount`),
    without its saturation.  With ``note``, every missing and late period is
    told to it as ``note(t, "missing" | "late", frame=frame)`` (``t`` as
    given to :meth:`close`).
    """

    def __init__(self, frame: str = "", note: Callable[..., None] | None = None) -> None:
        self.frame = frame
        self.note = note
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

    def close(self, t: float | None = None) -> int:
        """End the period (its deadline ``t``, Unix s); the number of frames it held."""
        n, self.count = self.count, 0
        missing, late = self.periods.missing, self.periods.late
        self.periods.close(n)
        if self.note is not None and t is not None:
            if self.periods.missing > missing:
                self.note(t, "missing", frame=self.frame)
            if self.periods.late > late:
                self.note(t, "late", frame=self.frame)
        return n
