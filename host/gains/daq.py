"""The host as an XCP DAQ master: the firmware's internal variables measured with pyxcp.

Names are the measurement table's (:mod:`firmware_model.measurements`), or
their short form without the unit suffix (``pid_integrator`` for
``pid_integrator_uv``).  :class:`DaqMaster` is a :class:`~host.gains.GainsClient`
session whose pyxcp ``Master`` carries a DAQ processor (pyxcp's
``DaqOnlinePolicy``): one pyxcp ``DaqList`` per event the variables belong to
(the timing task's figures, ``timing_*``, to the 1 s timing event, every
other variable to the 10 ms control task's), set up by pyxcp itself
(GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO, FREE_DAQ, ALLOC_DAQ,
ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE,
START_STOP_DAQ_LIST select), started with START_STOP_SYNCH; before the setup
it reads the firmware's active parameter set, which the measurement keeps.  pyxcp's
processor decodes every DTO; this module keeps each sample with the bus
timestamp of the DTO that completed it and the firmware's DAQ clock.

While it measures the master sends GET_DAQ_CLOCK now and then
(:meth:`DaqMaster.keepalive`), so the firmware's slave keeps its session live
(a session idle for 2 s is taken as a master that died).

A configuration the firmware refuses (ERR_DAQ_CONFIG: the lists' DTOs do not
fit an event's period) is :class:`DaqRefused`, whose one line says how many
DTOs each event would need against what the firmware sends per period.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, SupportsInt

import can

from firmware_model import daq as slave_daq
from firmware_model.measurements import MEAS_BY_NAME, MEASUREMENTS, MeasDef
from firmware_model.xcp_codes import Err
from host.gains.client import DEFAULT_TIMEOUT_S, GainsClient, XcpCommError
from host.gains.journal import JournalList, JournalWriter

PYXCP_TYPES = {"uint8": "U8", "int16": "I16", "uint16": "U16", "int32": "I32", "uint32": "U32"}
"""pyxcp's DaqList type names of the table's C types."""
SUFFIXES = ("uv", "um", "mv", "us")
"""Unit suffixes a short name leaves out."""
KEEPALIVE_S = 0.5
"""How often a measuring master sends GET_DAQ_CLOCK (wall clock s): well inside the slave's
2 s session idle time."""
DRAIN_POLL_S = 0.002


def event_of(m: MeasDef) -> int:
    """The event a variable is measured at: the timing task's figures at the 1 s timing task."""
    return slave_daq.EVENT_TIMING if m.name.startswith("timing_") else slave_daq.EVENT_CONTROL


@lru_cache(maxsize=1)
def aliases() -> dict[str, str]:
    """Short names: the table name without its unit suffix (``law_output_uv`` -> ``law_output``)."""
    out: dict[str, str] = {}
    for m in MEASUREMENTS:
        head, _, tail = m.name.rpartition("_")
        if head and tail in SUFFIXES and head not in MEAS_BY_NAME:
            out[head] = m.name
    return out


def short_name(m: MeasDef) -> str:
    """The name a user types most easily: the short form if there is one."""
    return next((a for a, n in aliases().items() if n == m.name), m.name)


def variables_markdown() -> str:
    """The measurable variables as a Markdown table (docs/measurement.md's list, generated).

    One row per table row: name (short name), address, type, unit and scaling, the
    event it is measured at, the description.
    """
    lines = [
        "| name (short) | address | type | unit | scale | event | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in MEASUREMENTS:
        short = short_name(m)
        name = f"`{m.name}`" + (f" ({short})" if short != m.name else "")
        scale = "1" if m.scale_num == m.scale_den else f"{m.scale_num}/{m.scale_den}"
        event = slave_daq.EVENTS[event_of(m)].short_name
        desc = m.description.replace("|", "\\|")
        lines.append(
            f"| {name} | 0x{m.address:08X} | {m.ctype} | {m.unit} | {scale} | {event} | {desc} |"
        )
    return "\n".join(lines) + "\n"


def variables_brief(width: int = 80) -> str:
    """The measurable variables by short name, grouped by unit (the README's list, generated):
    one paragraph per unit, wrapped at ``width``."""
    import textwrap  # deferred: only for this list

    groups: dict[str, list[str]] = {}
    for m in MEASUREMENTS:
        groups.setdefault(m.unit, []).append(f"`{short_name(m)}`")
    lines = [f"- {unit}: {', '.join(names)}" for unit, names in groups.items()]
    return "\n".join(textwrap.fill(ln, width, subsequent_indent="  ") for ln in lines) + "\n"


class UnknownMeasurement(KeyError):
    """A variable the measurement table does not have; the message names the known ones."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


def resolve(name: str) -> MeasDef:
    """The table row of a name or its short form; UnknownMeasurement naming the choices."""
    name = name.strip()
    if name in MEAS_BY_NAME:
        return MEAS_BY_NAME[name]
    alias = aliases().get(name)
    if alias is not None:
        return MEAS_BY_NAME[alias]
    choices = ", ".join(short_name(m) for m in MEASUREMENTS)
    raise UnknownMeasurement(f"unknown variable {name!r} (measurable: {choices})")


def parse_names(text: str | Iterable[str]) -> list[MeasDef]:
    """``"ilc_memory,pid_integrator"`` -> their rows, in order, each once."""
    items = text.split(",") if isinstance(text, str) else list(text)
    rows: list[MeasDef] = []
    for item in items:
        if not item.strip():
            raise UnknownMeasurement(f"empty variable name in {text!r}")
        m = resolve(item)
        if m not in rows:
            rows.append(m)
    if not rows:
        raise UnknownMeasurement("no variable named")
    return rows


@dataclass(frozen=True, slots=True)
class DaqSample:
    """One sample of one DAQ list, as pyxcp's processor decoded it."""

    rx_ns: int
    """Bus timestamp of the DTO that completed the sample (ns; python-can's, as pyxcp reads it)."""
    fw_ns: int
    """The firmware's DAQ clock, from the list's first sample on (ns, unwrapped by pyxcp)."""
    values: tuple[int, ...]
    """Raw values, in the list's variable order."""


@dataclass
class ListResult:
    """What one DAQ list measured."""

    name: str
    event: int
    prescaler: int
    variables: list[MeasDef]
    odts: int
    """DTOs per sample (pyxcp's ODT layout)."""
    dto_bytes: list[int]
    """Length of each ODT's DTO (PID, timestamp in the first, data)."""
    samples: list[DaqSample] = field(default_factory=list)


class DaqRefused(XcpCommError):
    """The firmware refused the DAQ configuration (ERR_DAQ_CONFIG); the message says why."""


def _policy_class() -> type:
    # deferred: pyxcp's DAQ extension is imported with the first DAQ session, not with the CLI
    from pyxcp.daq_stim import DaqOnlinePolicy
    from pyxcp.transport.base import FrameCategory

    daq_category = int(FrameCategory.DAQ)

    class Recorder(DaqOnlinePolicy):
        """pyxcp's DAQ processor, keeping each decoded sample with its DTO's bus timestamp."""

        def __init__(self, lists: list[Any]) -> None:
            # a logger of its own: without one pyxcp's processor builds its application from
            # this process's command line (and warns about every option it does not know)
            super().__init__(lists, logger=logging.getLogger("pyxcp.daq_stim"))
            self.pid_off = False  # what pyxcp sets from that application: no PID_OFF on CAN
            self.samples: list[list[DaqSample]] = [[] for _ in lists]
            self.frames = 0
            self._rx_ns = 0
            self.journal: JournalWriter | None = None
            self.orders: list[list[int]] = []
            """Per list: the indices that put pyxcp's values in the variables' order."""

        def feed(self, category: SupportsInt, counter: int, timestamp: int, payload: bytes) -> None:
            if int(category) == daq_category:
                self.frames += 1
                self._rx_ns = int(timestamp)
            super().feed(category, counter, timestamp, payload)

        def on_daq_list(self, daq_list: int, ts0: int, ts1: int, payload: Sequence[int]) -> None:
            # called from inside feed(): the DTO just fed completed this sample
            sample = DaqSample(self._rx_ns, int(ts1), tuple(payload))
            self.samples[daq_list].append(sample)
            journal = self.journal
            if journal is not None:
                order = self.orders[daq_list]
                journal.add(daq_list, sample.rx_ns, sample.fw_ns, [sample.values[i] for i in order])

        def initialize(self) -> None:
            pass

        def finalize(self) -> None:
            pass

    return Recorder


class DaqMaster:
    """A DAQ session with the firmware measuring ``variables`` (see the module docstring).

    Parameters
    ----------
    bus : can.BusABC
        Open bus to the firmware (not shut down here).
    variables : sequence of MeasDef
        What to measure (:func:`parse_names`).
    prescaler : int >= 1
        Every list samples at each ``prescaler``-th occurrence of its event.
    timeout : float > 0
        pyxcp response timeout per command (s).

    Use as a context manager: entering connects and sets the lists up (not started),
    :meth:`start` starts them, :meth:`stop` stops them, leaving disconnects.
    """

    def __init__(
        self,
        bus: can.BusABC,
        variables: Sequence[MeasDef],
        *,
        prescaler: int = 1,
        timeout: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        # deferred: pyxcp's DAQ extension (see _policy_class)
        from pyxcp.daq_stim import DaqList

        if not 1 <= prescaler <= 255:
            raise ValueError(f"the prescaler must be 1..255, got {prescaler}")
        self.variables = list(variables)
        self._by_name = {m.name: m for m in self.variables}
        self.prescaler = prescaler
        by_event: dict[int, list[MeasDef]] = {}
        for m in self.variables:
            by_event.setdefault(event_of(m), []).append(m)
        self._events = sorted(by_event)
        self._daq_lists = [
            DaqList(
                name=slave_daq.EVENTS[ev].short_name,
                event_num=ev,
                stim=False,
                enable_timestamps=True,
                measurements=[(m.name, m.address, 0, PYXCP_TYPES[m.ctype]) for m in by_event[ev]],
                priority=0,
                prescaler=prescaler,
            )
            for ev in self._events
        ]
        self._recorder = _policy_class()(self._daq_lists)
        self.client = GainsClient(bus, timeout=timeout, policy=self._recorder)
        self._last_keepalive = 0.0
        self.started = False
        self.calibration: dict[str, int] | None = None
        """The firmware's active parameter set (raw), read at the session's start."""

    # -- session ---------------------------------------------------------------
    def __enter__(self) -> DaqMaster:
        self.client.__enter__()
        try:
            # the set the measurement runs on, kept with it (as a calibration tool does)
            self.calibration = self.client.read_active().as_dict()
            self._setup()
        except BaseException:
            self.client.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.client.__exit__(None, None, None)

    def _setup(self) -> None:
        try:
            self.client.call("DAQ setup", self._recorder.setup)
        except XcpCommError as exc:
            if exc.error_code == Err.DAQ_CONFIG:
                raise DaqRefused(self._refusal(), exc.error_code) from exc
            raise
        except (RuntimeError, TypeError) as exc:  # pyxcp: no DAQ resource, or DAQ info garbled
            raise XcpCommError(f"DAQ setup: {exc}") from exc

    def _refusal(self) -> str:
        parts = []
        for dl, ev in zip(self._daq_lists, self._events, strict=True):
            n = len(dl.measurements_opt)
            parts.append(f"{n} DTOs at each {slave_daq.EVENTS[ev].short_name} event")
        return (
            f"the firmware refused the DAQ lists (ERR_DAQ_CONFIG): {', '.join(parts)}, and it "
            f"sends at most {slave_daq.EVENT_DTO_LIMIT} per event occurrence (its DTO queue "
            "and the bus's share of one period): measure fewer variables"
        )

    def start(self, journal: JournalWriter | None = None) -> None:
        """START_STOP_SYNCH: every list starts sampling at its event's next occurrence;
        each sample decoded from then on is also added to ``journal`` (:meth:`journal_lists`
        is its layout)."""
        self._recorder.orders = self._orders()
        self._recorder.journal = journal
        self.client.call("START_STOP_SYNCH start", self._recorder.start)
        self.started = True
        self._last_keepalive = time.monotonic()

    def stop(self) -> None:
        """START_STOP_SYNCH stop all (the session stays open)."""
        if self.started:
            self.client.call("START_STOP_SYNCH stop", self._recorder.stop)
            self.started = False

    def keepalive(self, *, force: bool = False) -> int | None:
        """GET_DAQ_CLOCK at most every :data:`KEEPALIVE_S` (or now, ``force``): the clock read."""
        now = time.monotonic()
        if not force and now - self._last_keepalive < KEEPALIVE_S:
            return None
        self._last_keepalive = now
        res = self.client.call("GET_DAQ_CLOCK", self.client.master.getDaqClock)
        return int(res.timestamp)

    # -- what arrived -----------------------------------------------------------
    @property
    def frames(self) -> int:
        """DTOs pyxcp's processor has been fed so far."""
        return int(self._recorder.frames)

    def wait_for(self, frames: int, timeout: float) -> bool:
        """Wait until ``frames`` DTOs have been processed, at most ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while self.frames < frames:
            if time.monotonic() >= deadline:
                return False
            time.sleep(DRAIN_POLL_S)
        return True

    def _rows(self, dl: Any) -> list[MeasDef]:
        names = [h[0] for h in dl.headers]
        return [m for m in self.variables if m.name in names]

    def _orders(self) -> list[list[int]]:
        # pyxcp's processor gives the values in its own layout's order (dl.headers):
        # each sample is put back in the order the variables were asked for
        out = []
        for dl in self._daq_lists:
            names = [h[0] for h in dl.headers]
            out.append([names.index(m.name) for m in self._rows(dl)])
        return out

    @staticmethod
    def _dto_bytes(dl: Any) -> list[int]:
        sizes = []
        for j, odt in enumerate(dl.measurements_opt):
            data = sum(e.length for e in odt.entries)
            sizes.append(1 + (slave_daq.TIMESTAMP_SIZE if j == 0 else 0) + data)
        return sizes

    def journal_lists(self) -> list[JournalList]:
        """The lists' layout as a journal's header keeps it (after the setup)."""
        return [
            JournalList(dl.name, ev, self.prescaler, tuple(self._rows(dl)),
                        tuple(self._dto_bytes(dl)))
            for dl, ev in zip(self._daq_lists, self._events, strict=True)
        ]  # fmt: skip

    def samples_since(self, seen: list[int]) -> list[tuple[MeasDef, float, float]]:
        """The samples decoded since the last call, as (variable, bus time s, raw value).

        A live view while the lists run (the live page): ``seen`` holds how many samples of
        each list were taken before (one count per list, zeros at first) and is advanced.
        """
        out: list[tuple[MeasDef, float, float]] = []
        lists = zip(self._daq_lists, self._recorder.samples, strict=True)
        for i, (dl, samples) in enumerate(lists):
            new = samples[seen[i] :]  # appended by pyxcp's listener thread: a copy of the tail
            seen[i] += len(new)
            rows = [self._by_name[h[0]] for h in dl.headers]
            for s in new:
                t = s.rx_ns / 1e9
                out += [(m, t, float(v)) for m, v in zip(rows, s.values, strict=True)]
        return out

    def results(self) -> list[ListResult]:
        """Each list's layout and samples (values in the order of its variables)."""
        out = []
        for dl, ev, samples, order in zip(
            self._daq_lists, self._events, self._recorder.samples, self._orders(), strict=True
        ):
            samples = [DaqSample(s.rx_ns, s.fw_ns, tuple(s.values[i] for i in order))
                       for s in list(samples)]  # fmt: skip
            sizes = self._dto_bytes(dl)
            out.append(
                ListResult(
                    name=dl.name,
                    event=ev,
                    prescaler=self.prescaler,
                    variables=self._rows(dl),
                    odts=len(dl.measurements_opt),
                    dto_bytes=sizes,
                    samples=samples,
                )
            )
        return out
