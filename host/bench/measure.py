"""``--measure`` on the in-process bench: the firmware's DAQ events each tick, a pyxcp master
recording them, the measurement written beside the trace.

:class:`BenchMeasurement` is a bench node (``tick(k, t)``, run right after the
firmware's) with a call on each side of the loop: :meth:`start` before tick 0 (a
DAQ master on a bus connection of its own sets the lists up and starts them),
:meth:`tick` (the slave's DAQ events: their DTOs are frames of that tick,
stamped as the trace stamps it; and, every second of simulated time, the
master's GET_DAQ_CLOCK that keeps its session live), :meth:`finish` after the
last tick (every DTO sent is waited for, the lists are stopped, the session
closed).  Everything it sends between two ticks is
answered before the loop goes on, so a lock-step trace with a measurement is
as reproducible as one without.

Every sample is also appended to the measurement's journal as it is decoded
(:mod:`host.gains.journal`, ``measurements.journal.jsonl`` in the run's folder):
a run killed before it writes measurements.mf4 loses at most its last 0.2 s of
samples (in lock-step the loop lets pyxcp catch up every :data:`CATCH_UP_TICKS`
ticks; the journal takes what pyxcp decoded within 0.1 s), and ``pneubench
report`` or ``pneubench measure --recover`` writes the MF4 from the journal.

Real time (``--clock realtime``) works the same way: the events run in the
loop's thread right after the firmware's tick, the DTOs carry the wall time the
trace gives the tick's frames.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from dbc import PERIOD_S
from firmware_model.daq import EVENT_CONTROL
from firmware_model.measurements import MeasDef
from host.analysis.measurement import Measurement
from host.base.errors import UsageError
from host.gains.daq import DaqMaster, event_of
from host.gains.journal import JournalWriter
from host.nodes.xcp_adapter import DaqEvents, XcpAdapter

CATCH_UP_TICKS = 5
"""Every this many ticks the loop waits until pyxcp has decoded the DTOs sent up to the
previous such tick: the master never lags the slave by more than twice this (a lock-step
run goes faster than pyxcp may decode, and what is not decoded is not in the journal)."""
KEEPALIVE_TICKS = 100
"""The master's GET_DAQ_CLOCK every this many ticks (1 s; the slave's idle limit is 2 s)."""
DRAIN_TIMEOUT_S = 10.0
"""How long :meth:`BenchMeasurement.finish` waits for the last DTOs to be decoded (wall s)."""


class BenchMeasurement:
    """The DAQ of one bench run (see the module docstring).

    Parameters
    ----------
    variables : sequence of MeasDef
        What to measure.
    prescaler : int >= 1
        Sample at every ``prescaler``-th event occurrence.
    open_bus : callable
        Opens the master's own bus connection (closed by :meth:`finish`).
    adapter : XcpAdapter
        The firmware's XCP slave on the bus.
    node, sample
        The firmware node and its measurement block's sampler
        (:attr:`host.bench.firmware.Firmware.sample`).
    stamp : callable
        A tick's time (s of simulated time) -> the timestamp its frames carry in the
        trace (the bench's own stamping, lock-step or real time).
    journal : Path, optional
        The journal to append each sample to (None: none kept).
    epoch_s : float
        The Unix time of tick 0 (the journal's header keeps it).
    catch_up : bool
        Lock-step: every :data:`CATCH_UP_TICKS` ticks, wait for pyxcp to decode what the
        slave sent (so a killed run loses at most the last 0.2 s of samples); off in real
        time, where a wait would hold a tick up and pyxcp keeps pace with the wall clock.
    """

    def __init__(
        self,
        variables: Sequence[MeasDef],
        *,
        prescaler: int,
        open_bus: Callable[[], can.BusABC],
        adapter: XcpAdapter,
        node: Any,
        sample: Callable[[Any], bytes],
        stamp: Callable[[float], float],
        journal: Path | None = None,
        epoch_s: float = 0.0,
        catch_up: bool = True,
    ) -> None:
        self.variables = list(variables)
        self.prescaler = prescaler
        self._open_bus = open_bus
        self.events = DaqEvents(adapter, node, sample)
        self.adapter = adapter
        self._stamp = stamp
        self._bus: can.BusABC | None = None
        self._master: DaqMaster | None = None
        self.ticks = 0
        self.drained = True
        self.journal_path = journal
        self.epoch_s = epoch_s
        self.journal: JournalWriter | None = None
        self._checkpoint = 0
        self.catch_up = catch_up

    @property
    def master(self) -> DaqMaster | None:
        """The DAQ master while the measurement runs (its samples so far: ``results()``)."""
        return self._master

    def start(self) -> None:
        """Connect, set the lists up and start them (before tick 0)."""
        self._bus = self._open_bus()
        try:
            master = DaqMaster(self._bus, self.variables, prescaler=self.prescaler)
            self._master = master.__enter__()
            if self.journal_path is not None:
                self.journal = JournalWriter(
                    self.journal_path,
                    master.journal_lists(),
                    epoch_s=self.epoch_s,
                    calibration=master.calibration,
                )
            master.start(self.journal)
        except BaseException:
            self.close()
            raise

    def drain(self) -> bool:
        """Wait until pyxcp has decoded every DTO the slave sent so far (False: not in
        :data:`DRAIN_TIMEOUT_S`)."""
        master = self._master
        return master is None or master.wait_for(self.adapter.dtos_sent, DRAIN_TIMEOUT_S)

    def tick(self, k: int, t: float) -> None:
        """After the firmware's tick ``k`` (a bench node): its DAQ events, the DTOs stamped as
        the trace stamps the tick's frames; the session's keep-alive."""
        self.events.after_tick(stamp=self._stamp(t))
        self.ticks = k + 1
        if self.catch_up and self._master is not None and k % CATCH_UP_TICKS == CATCH_UP_TICKS - 1:
            self._master.wait_for(self._checkpoint, DRAIN_TIMEOUT_S)
            self._checkpoint = self.adapter.dtos_sent
        if self._master is not None and k % KEEPALIVE_TICKS == KEEPALIVE_TICKS - 1:
            self._master.keepalive(force=True)

    def samples_since(self, seen: list[int]) -> list[tuple[MeasDef, float, float]]:
        """What the master decoded since the last call (:meth:`DaqMaster.samples_since`)."""
        master = self._master
        return master.samples_since(seen) if master is not None else []

    @property
    def calibration(self) -> dict[str, int] | None:
        """The active set the master read over XCP at the session's start (raw)."""
        return self._master.calibration if self._master is not None else None

    def finish(self, *, epoch_s: float) -> Measurement:
        """Wait for every DTO, stop, disconnect; the measurement on the trace's time base.

        ``epoch_s``: the Unix time of tick 0 (the trace's timestamps count from it).
        """
        master = self._master
        assert master is not None, "start() first"
        journal = self.journal
        try:
            self.drained = self.drain()
            master.stop()
            if journal is not None:  # the end record: the measurement finished
                self.journal = None
                journal.close(end={"dtos_sent": self.adapter.dtos_sent,
                                   "dtos_received": master.frames})  # fmt: skip
        finally:
            self.close()  # a journal still open is closed as it is: a cut measurement
        measured = Measurement.from_lists(
            master.results(),
            epoch_s=epoch_s,
            dtos_sent=self.adapter.dtos_sent,
            dtos_received=master.frames,
            send_errors=self.adapter.dto_errors,
            duration_s=self.ticks * PERIOD_S,
            calibration=master.calibration,
        )
        measured.journal = journal.path if journal is not None else None
        return measured

    def close(self) -> None:
        """End the session and close the master's bus (idempotent); a journal not finished
        is closed as it is (no end record: what it holds is a cut measurement)."""
        journal, self.journal = self.journal, None
        if journal is not None:
            journal.close()
        master, self._master = self._master, None
        try:
            if master is not None:
                master.__exit__(None, None, None)
        finally:
            bus, self._bus = self._bus, None
            if bus is not None:
                bus.shutdown()


def check_variables(variables: Sequence[MeasDef], *, timing_task: bool) -> None:
    """UsageError naming the variables a bench without task timing can never sample."""
    if timing_task:
        return
    never = [m.name for m in variables if event_of(m) != EVENT_CONTROL]
    if never:
        raise UsageError(
            f"{', '.join(never)}: sampled by the firmware's 1 s timing task, which runs only "
            "on a timer of its own (pneubench run --processes); the in-process bench's "
            "firmware keeps no task timing"
        )
