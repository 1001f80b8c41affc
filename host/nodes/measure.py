"""The measurement tool as its own process: ``pneubench measure``, an XCP DAQ master on the bus.

Like a calibration tool's measurement beside a running ECU: at start it
connects to the firmware and sets its DAQ lists up (:class:`~host.gains.daq.DaqMaster`;
a refusal is the process's one-line error, before ``ready``), starts them at
scenario time 0 (``--epoch``, just before the firmware's tick there), keeps
its session live while it measures, and at ``--until``, ``--duration``,
SIGINT or SIGTERM stops them, disconnects and writes the MF4 file
(:mod:`host.analysis.measurement`): sample times are the DTOs' arrival on the
bus, seconds after the epoch, the time base of the run's trace.

A stop or disconnect the firmware no longer answers (it stopped first) does
not lose the samples: they are written, and the stats say what failed.
Every sample is also appended to the file's journal as it comes
(:mod:`host.gains.journal`, ``FILE.journal.jsonl``), removed once the MF4 is
whole: a SIGKILL loses at most the samples of the last 0.1 s, and
``pneubench measure --recover`` (or ``pneubench report``) writes the MF4 from
what the journal holds.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can

from dbc import PERIOD_S
from firmware_model.measurements import MeasDef
from host.analysis.measurement import Measurement
from host.gains.client import XcpCommError
from host.gains.daq import DaqMaster
from host.gains.journal import JournalWriter, journal_path
from host.nodes.realtime import StatsFile, StopFlag

POLL_S = 0.02
"""The wait loop's step (wall s): the stop flag, the end and the keep-alive are checked."""
CONNECT_RETRY_S = 0.5
"""Between two tries to reach a firmware that does not answer CONNECT yet (still booting, or
in another master's session): tried until :data:`CONNECT_MARGIN_S` before the start."""
CONNECT_MARGIN_S = 1.0
START_LEAD_S = PERIOD_S / 2
"""The lists start this long before the epoch, so the first sample is the tick at the epoch."""


class MeasureProgram:
    """One measurement (see the module docstring)."""

    name = "measure"

    def __init__(
        self,
        bus: can.BusABC,
        variables: Sequence[MeasDef],
        out: Path,
        *,
        epoch: float,
        prescaler: int = 1,
        stop: StopFlag | None = None,
        stats: StatsFile | None = None,
        end_t: float | None = None,
        now: Callable[[], float] = time.time,
        connect_now: bool = True,
    ) -> None:
        self.out = out
        self.epoch = epoch
        self.stop = stop if stop is not None else StopFlag()
        self.stats_file = stats if stats is not None else StatsFile(None)
        self.end_t = end_t
        self._now = now
        self._setup = (bus, tuple(variables), prescaler)
        # with a start line to come (--wait-start) the firmware answers only once it runs:
        # the session is opened in run(), once the epoch is known
        self.master: DaqMaster | None = self._connect() if connect_now else None
        self.started_at: float | None = None
        self.stopped_by: str | None = None
        self.notes: list[str] = []
        self.samples = 0
        self.journal: JournalWriter | None = None

    def _connect(self) -> DaqMaster:
        """Connect and set the lists up now (a refusal fails the start at once); a firmware
        that does not answer yet is tried again until shortly before the start."""
        bus, variables, prescaler = self._setup
        deadline = self.epoch - START_LEAD_S - CONNECT_MARGIN_S
        while True:
            master = DaqMaster(bus, variables, prescaler=prescaler)
            try:
                return master.__enter__()
            except XcpCommError as exc:
                if exc.error_code is not None or self.stop or self._now() >= deadline:
                    raise
            time.sleep(CONNECT_RETRY_S)

    def figures(self) -> dict[str, object]:
        return {
            "node": self.name,
            "variables": [m.name for m in self._setup[1]],
            "started_at": self.started_at,
            "dtos_received": self.master.frames if self.master is not None else 0,
            "samples": self.samples,
            "file": str(self.out),
            "stopped_by": self.stopped_by,
            "notes": list(self.notes),
        }

    def _wait(self, until: float | None, *, keepalive: bool) -> bool:
        """Sleep until ``until`` (wall s) or a stop; False if stopped first."""
        while not self.stop:
            now = self._now()
            if until is not None and now >= until:
                return True
            if self.stats_file.due():
                self.stats_file.post(self.figures())
            if keepalive and self.master is not None:
                self.master.keepalive()
            time.sleep(POLL_S if until is None else max(min(POLL_S, until - now), 0.0))
        return False

    def start_at(self, epoch: float, end_t: float | None) -> None:
        """Scenario time 0 and the end, from the start line (``--wait-start``)."""
        self.epoch = epoch
        if end_t is not None:
            self.end_t = end_t

    def quiet(self) -> None:
        """Before real time is asked for: a full collection, and what is alive kept out of
        later ones (the master's work is in pyxcp's threads; this loop only waits)."""
        gc.collect()
        gc.freeze()

    def run(self, granted: object = None) -> dict[str, object]:
        """Measure from shortly before the epoch to the end; ``granted``: the scheduling the
        node got (the loop only waits, so nothing of it is used here)."""
        if self.master is None:
            self.master = self._connect()
        try:
            if self._wait(self.epoch - START_LEAD_S, keepalive=False):
                assert self.master is not None
                self.journal = JournalWriter(
                    journal_path(self.out),
                    self.master.journal_lists(),
                    epoch_s=self.epoch,
                    calibration=self.master.calibration,
                )
                self.master.start(self.journal)
                self.started_at = self._now()
                finished = self._wait(self.end_t, keepalive=True)
                self.stopped_by = "end" if finished else f"signal {self.stop.signal}"
            else:
                self.stopped_by = f"signal {self.stop.signal} (before the start)"
            self._finish()
        finally:
            final = self.figures()
            self.stats_file.write(final)
        return final

    def _finish(self) -> None:
        assert self.master is not None
        try:
            self.master.stop()
        except XcpCommError as exc:
            self.notes.append(f"DAQ stop: {exc}")
        try:
            self.master.__exit__(None, None, None)
        except XcpCommError as exc:  # pragma: no cover - the disconnect swallows its errors
            self.notes.append(f"disconnect: {exc}")
        measured = Measurement.from_lists(
            self.master.results(),
            epoch_s=self.epoch,
            dtos_sent=None,
            dtos_received=self.master.frames,
            calibration=self.master.calibration,
        )
        self.samples = sum(len(g.t_s) for g in measured.groups)
        if self.journal is not None:
            self.journal.close(end={"dtos_received": self.master.frames, "samples": self.samples})
            if self.journal.failed:
                self.notes.append(self.journal.failed)
            measured.journal = self.journal.path
        measured.write_mf4(self.out)
