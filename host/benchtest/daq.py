"""Measurement in a bench test: the firmware's internal variables over XCP DAQ, judged.

A test names what it measures with ``@pytest.mark.measure("pid_integrator", "law_output",
prescaler=1)`` (the measurement table's names or short names,
:mod:`firmware_model.measurements`); the bench sets the DAQ lists up with pyxcp before
tick 0 and samples them at the control task's event all through the test.
:meth:`~host.benchtest.session.BenchSession.measured` gives a variable's samples so far
(:class:`Measured`: seconds from tick 0, physical values), and
:meth:`~host.benchtest.session.BenchSession.expect_measured` judges them.

Where the samples come from depends on the device, never on the test:

- ``model`` and ``c`` (:class:`InBenchDaq`): the bench's own DAQ node
  (:class:`host.bench.measure.BenchMeasurement`), the slave's events run right after the
  firmware's tick, each DTO stamped with the tick's time; the DTOs the slave sent are
  all waited for before the samples are read, so the count is exact;
- ``process`` and ``external`` (:class:`RemoteDaq`): a pyxcp DAQ master
  (:class:`host.gains.daq.DaqMaster`) on the test's bus, the device sampling at its own
  control task; the sample times are the firmware's DAQ clock from the lists' start,
  placed at the bench's tick the lists started at (a device on its own timer: within a
  period).  A device that offers no DAQ (or no XCP), or refuses the lists, makes the
  test INCONCLUSIVE with the device's answer (:class:`~host.benchtest.record.CannotMeasure`):
  what it asked was not seen, and that is never a pass.

Truth: a window of a measurement that lost samples (a gap in the firmware's DAQ clock,
DTOs sent and not decoded, fewer samples than the ticks run) or that has none is
INCONCLUSIVE, whatever the samples there said: the bench could not see what the test
asked, and that is never a pass.  The test's measurement is written beside its trace
(``measurements.mf4``, on the times the test judged) with a journal on the way (a killed
bench keeps its samples; a device's journal keeps the DTOs' arrival times).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path

import can

from dbc import PERIOD_S
from firmware_model import daq as slave_daq
from firmware_model.measurements import MeasDef
from host.analysis.measurement import MF4_NAME, Measurement
from host.analysis.verdict import Check, Verdict
from host.base.errors import InputError
from host.bench.measure import BenchMeasurement
from host.benchtest.record import CannotMeasure
from host.gains.client import XcpCommError
from host.gains.daq import (
    DaqMaster,
    DaqSample,
    ListResult,
    UnknownMeasurement,
    parse_names,
    resolve,
)
from host.gains.journal import JournalWriter, journal_path

OPS: dict[str, Callable[[float, float, float | None], bool]] = {
    "<": lambda v, x, _: v < x,
    "<=": lambda v, x, _: v <= x,
    "==": lambda v, x, _: v == x,
    "!=": lambda v, x, _: v != x,
    ">=": lambda v, x, _: v >= x,
    ">": lambda v, x, _: v > x,
    "in": lambda v, x, hi: x <= v <= (hi if hi is not None else math.inf),
    "abs<=": lambda v, x, _: abs(v) <= x,
    "abs>=": lambda v, x, _: abs(v) >= x,
}
"""The conditions :meth:`~host.benchtest.session.BenchSession.expect_measured` takes."""
REMOTE_WAIT_S = 2.0
"""How long (wall s) the bench waits for a device's DTOs of the ticks run before it judges."""
KEEPALIVE_TICKS = 100
"""A master's GET_DAQ_CLOCK every this many ticks (the slave takes 200 idle ticks for a
master that died)."""


def variables_of(args: Sequence[object]) -> tuple[MeasDef, ...]:
    """The ``measure`` marker's names -> their table rows; InputError naming the choices."""
    names = [n for a in args for n in (a.split(",") if isinstance(a, str) else [a])]
    if not names or not all(isinstance(n, str) for n in names):
        raise InputError("@pytest.mark.measure takes variable names, e.g. 'pid_integrator'")
    try:
        return tuple(parse_names([str(n) for n in names]))
    except UnknownMeasurement as exc:
        raise InputError(f"@pytest.mark.measure: {exc}") from None


@dataclass(frozen=True)
class Measured:
    """One measured variable over a window: times (s from tick 0), physical and raw values."""

    variable: MeasDef
    t_s: tuple[float, ...]
    values: tuple[float, ...]
    raw: tuple[int, ...]
    period_s: float
    """The list's sampling period (the event's cycle times the prescaler)."""
    lost: str | None = None
    """What the measurement lost in this window (samples missing, DTOs not decoded), in one
    line; None when it is whole."""

    @property
    def name(self) -> str:
        return self.variable.name

    @property
    def unit(self) -> str:
        return self.variable.unit

    def between(self, start_s: float, end_s: float) -> Measured:
        """The samples with ``start_s <= t < end_s``; ``lost`` says the gaps inside it."""
        eps = 1e-9
        keep = [i for i, t in enumerate(self.t_s) if start_s - eps <= t < end_s - eps]
        t = tuple(self.t_s[i] for i in keep)
        lost = self.lost
        if lost is None and t:
            steps = zip(t, t[1:], strict=False)
            gaps = sum(max(round((b - a) / self.period_s) - 1, 0) for a, b in steps)
            if gaps:
                lost = f"{gaps} sample(s) of {self.name} missing from {t[0]:g} to {t[-1]:g} s"
        return Measured(
            self.variable,
            t,
            tuple(self.values[i] for i in keep),
            tuple(self.raw[i] for i in keep),
            self.period_s,
            lost,
        )

    def longest(self, holds: Callable[[float], bool]) -> tuple[float, float | None]:
        """The longest time ``holds(value)`` held on consecutive samples (s, each sample counts
        one period), and when that run started (None if never)."""
        best, best_at, run, at = 0, None, 0, None
        for t, v in zip(self.t_s, self.values, strict=True):
            if holds(v):
                if run == 0:
                    at = t
                run += 1
                if run > best:
                    best, best_at = run, at
            else:
                run = 0
        return round(best * self.period_s, 9), best_at


class BenchDaq:
    """What the session asks of a measurement (:class:`InBenchDaq`, :class:`RemoteDaq`)."""

    variables: tuple[MeasDef, ...]
    prescaler: int

    def lists(self) -> list[ListResult]:
        """Each list's samples up to the last tick run (waited for)."""
        raise NotImplementedError

    @property
    def calibration(self) -> dict[str, int] | None:
        """The firmware's active set (raw), read over XCP as the measurement started."""
        raise NotImplementedError

    def sample_time(self, lst: ListResult, rx_ns: int, fw_ns: int) -> float:
        raise NotImplementedError

    def lost(self, lst: ListResult) -> str | None:
        """What the list lost up to now (DTOs not decoded, fewer samples than ticks)."""
        raise NotImplementedError

    def after_tick(self, k: int) -> None:
        """Between two ticks (the session's loop)."""

    def finish(self) -> Measurement | None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def measured(self, *names: str) -> tuple[Measured, ...]:
        """Variables' samples so far (the test's names or short names), from one look at
        what arrived: variables of one list have the same samples."""
        lists = self.lists()
        return tuple(self._one(name, lists) for name in names)

    def _one(self, name: str, lists: list[ListResult]) -> Measured:
        try:
            m = resolve(name)
        except UnknownMeasurement as exc:
            raise InputError(str(exc)) from None
        for lst in lists:
            if m in lst.variables:
                i = lst.variables.index(m)
                scale = Fraction(m.scale_num, m.scale_den)
                raw = tuple(s.values[i] for s in lst.samples)
                return Measured(
                    m,
                    tuple(self.sample_time(lst, s.rx_ns, s.fw_ns) for s in lst.samples),
                    tuple(float(v * scale) for v in raw),
                    raw,
                    slave_daq.EVENTS[lst.event].period_s * lst.prescaler,
                    self.lost(lst),
                )
        names = ", ".join(v.name for v in self.variables)
        raise InputError(
            f"{m.name} is not measured in this test (measured: {names}); add it to its "
            "@pytest.mark.measure"
        )


class InBenchDaq(BenchDaq):
    """The bench's own DAQ node on an in-process firmware (``model``, ``c``)."""

    def __init__(self, node: BenchMeasurement, epoch_s: float) -> None:
        self.node = node
        self.variables = tuple(node.variables)
        self.prescaler = node.prescaler
        self.epoch_s = epoch_s
        self.drained = True

    @property
    def calibration(self) -> dict[str, int] | None:
        master = self.node.master
        return master.calibration if master is not None else None

    def lists(self) -> list[ListResult]:
        self.drained = self.node.drain()
        master = self.node.master
        return master.results() if master is not None else []

    def sample_time(self, lst: ListResult, rx_ns: int, fw_ns: int) -> float:
        return round(rx_ns / 1e9 - self.epoch_s, 6)  # the tick's time, as the trace stamps it

    def lost(self, lst: ListResult) -> str | None:
        master = self.node.master
        sent, got = self.node.adapter.dtos_sent, master.frames if master is not None else 0
        if not self.drained or got < sent:
            return f"{sent - got} of {sent} DTOs the firmware sent were not decoded"
        return None

    def finish(self) -> Measurement | None:
        return None  # the bench's finish() collects it (Bench.measurement)

    def close(self) -> None:
        pass  # the bench closes its node


class RemoteDaq(BenchDaq):
    """A pyxcp DAQ master on the test's bus, for a device that samples on its own
    (``process``, ``external``)."""

    def __init__(
        self,
        bus: can.BusABC,
        variables: Sequence[MeasDef],
        *,
        prescaler: int,
        start_k: int,
        realtime: bool,
        journal: Path,
    ) -> None:
        self.variables = tuple(variables)
        self.prescaler = prescaler
        self.bus = bus
        self.realtime = realtime
        self.start_k = start_k
        self.k = start_k
        self.lock = threading.Lock()
        """Held for each use of the session (the keep-alive thread's and the test's)."""
        master = DaqMaster(bus, self.variables, prescaler=prescaler)
        try:
            self.master = master.__enter__()
        except XcpCommError as exc:
            raise CannotMeasure(f"the device cannot measure over XCP DAQ: {exc}") from None
        # the journal keeps the DTOs' arrival stamps (wall clock): its epoch is the wall time
        # of the bench's tick the lists start at, less the ticks before it
        self.journal = JournalWriter(
            journal,
            master.journal_lists(),
            epoch_s=time.time() - start_k * PERIOD_S,
            calibration=master.calibration,
        )
        try:
            master.start(self.journal)
        except XcpCommError as exc:
            self.close()
            raise CannotMeasure(f"the device cannot measure over XCP DAQ: {exc}") from None
        self._stop = threading.Event()
        self._keepalive: threading.Thread | None = None
        if realtime:  # beside the ticking bench: a round trip must never hold a tick up
            self._keepalive = threading.Thread(target=self._keep, name="daq-keepalive",
                                               daemon=True)  # fmt: skip
            self._keepalive.start()

    def _keep(self) -> None:
        while not self._stop.wait(0.5):
            try:
                with self.lock:
                    self.master.keepalive()
            except XcpCommError:
                return  # the device went; what it measured is judged as it is

    def after_tick(self, k: int) -> None:
        self.k = k + 1
        if not self.realtime and (k - self.start_k) % KEEPALIVE_TICKS == KEEPALIVE_TICKS - 1:
            with self.lock:
                self.master.keepalive(force=True)

    def expected(self, lst: ListResult) -> int:
        """Samples of a control-event list the ticks run so far must have given."""
        if lst.event != slave_daq.EVENT_CONTROL:
            return 0
        ticks = self.k - self.start_k
        n = -(-ticks // lst.prescaler)
        return max(n - 2, 0) if self.realtime else n  # a device on its own timer: +-1 tick

    @property
    def calibration(self) -> dict[str, int] | None:
        return self.master.calibration

    def lists(self) -> list[ListResult]:
        deadline = time.monotonic() + REMOTE_WAIT_S
        while True:
            got = self.master.results()
            if all(len(lst.samples) >= self.expected(lst) for lst in got):
                return got
            if time.monotonic() >= deadline:
                return got
            time.sleep(0.005)

    def sample_time(self, lst: ListResult, rx_ns: int, fw_ns: int) -> float:
        return round(self.start_k * PERIOD_S + fw_ns / 1e9, 6)

    def lost(self, lst: ListResult) -> str | None:
        want, got = self.expected(lst), len(lst.samples)
        if got < want:
            return (
                f"{want - got} of {want} samples of DAQ list {lst.name} did not arrive "
                f"within {REMOTE_WAIT_S:g} s"
            )
        return None

    def finish(self) -> Measurement | None:
        with self.lock:
            self._stop.set()
            try:
                self.master.stop()
            except XcpCommError:
                pass  # a device already gone: its samples are kept
        # the file's times are the ones the test judged (the DAQ clock from the lists' start)
        lists = [
            replace(lst, samples=[
                DaqSample(round(self.sample_time(lst, s.rx_ns, s.fw_ns) * 1e9), s.fw_ns, s.values)
                for s in lst.samples])
            for lst in self.master.results()
        ]  # fmt: skip
        measured = Measurement.from_lists(
            lists,
            epoch_s=0.0,
            dtos_sent=None,
            dtos_received=self.master.frames,
            calibration=self.master.calibration,
        )
        self.journal.close(end={"dtos_received": self.master.frames})
        measured.journal = self.journal.path
        return measured

    def close(self) -> None:
        self._stop.set()
        if self._keepalive is not None:
            self._keepalive.join(timeout=2.0)
        self.journal.close()
        try:
            self.master.__exit__(None, None, None)
        except XcpCommError:
            pass


def judge(
    m: Measured,
    op: str,
    value: float,
    hi: float | None,
    *,
    longest: float | None,
    title: str,
    start_s: float,
    end_s: float,
) -> Check:
    """Every sample of ``m`` meets ``op value`` (or, with ``longest``, never for longer than
    ``longest`` s in a row); INCONCLUSIVE where the measurement lost samples or has none."""
    holds = OPS[op]
    limit = f"{op} {value:g}" + (f"..{hi:g}" if op == "in" and hi is not None else "")
    if not m.t_s:
        why = m.lost or "the measurement delivered none"
        return Check(
            title, Verdict.INCONCLUSIVE,
            f"no sample of {m.name} between {start_s:g} and {end_s:g} s ({why})",
            limit=limit, unit=m.unit, t_s=end_s,
        )  # fmt: skip
    if longest is not None:
        run, at = m.longest(lambda v: holds(v, value, hi))
        verdict = Verdict.PASS if run <= longest + 1e-9 else Verdict.FAIL
        where = f" from {at:g} s" if at is not None else ""
        detail = (f"{m.name} {limit} for at most {run:g} s in a row{where} "
                  f"(limit {longest:g} s, {len(m.t_s)} samples)")  # fmt: skip
        check = Check(title, verdict, detail, measured=run, limit=f"<= {longest:g}", unit="s",
                      t_s=at if verdict is Verdict.FAIL else end_s)  # fmt: skip
    else:
        bad = next(
            ((t, v) for t, v in zip(m.t_s, m.values, strict=True) if not holds(v, value, hi)),
            None,
        )
        lo_v, hi_v = min(m.values), max(m.values)
        if bad is None:
            detail = (f"all {len(m.t_s)} samples of {m.name} {limit} "
                      f"(from {lo_v:g} to {hi_v:g} {m.unit})")  # fmt: skip
            check = Check(title, Verdict.PASS, detail, limit=limit, unit=m.unit, t_s=end_s)
        else:
            detail = f"{m.name} = {bad[1]:g} {m.unit} at {bad[0]:g} s, not {limit}"
            check = Check(title, Verdict.FAIL, detail, measured=bad[1], limit=limit,
                          unit=m.unit, t_s=bad[0])  # fmt: skip
    return qualify(check, (m,))


def qualify(check: Check, data: Sequence[Measured]) -> Check:
    """``check`` as judged on ``data``: INCONCLUSIVE if any of it lost samples or is empty
    (the bench could not see what the check needs), saying what the check alone said."""
    why = next(
        (m.lost or f"no sample of {m.name}" for m in data if m.lost is not None or not m.t_s),
        None,
    )
    if why is None or check.verdict not in (Verdict.PASS, Verdict.FAIL):
        return check
    return replace(
        check,
        verdict=Verdict.INCONCLUSIVE,
        detail=f"the measurement lost samples ({why}): the check alone said "
        f"{check.verdict.name}: {check.detail}",
    )


def journal_of(out_dir: Path) -> Path:
    """A bench test's journal, beside its trace."""
    return out_dir / journal_path(Path(MF4_NAME))
