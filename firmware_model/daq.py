"""XCP dynamic DAQ over the measurable memory: the slave's DAQ lists, events and DTOs.

:class:`DaqProcessor` answers the DAQ commands the XCP slave hands it
(:mod:`firmware_model.xcp_slave`) and, at an event, turns the lists running
on that event into DTO packets (:meth:`DaqProcessor.event`).

Configuration (dynamic, XCP 1.x): FREE_DAQ, then ALLOC_DAQ, then ALLOC_ODT
per list, then ALLOC_ODT_ENTRY per ODT, in that order (any other order
answers ``ERR_SEQUENCE``; a list's ODTs, and an ODT's entries, are allocated
once).  Everything lives in one pool of :data:`POOL_BYTES` bytes, as an MCU
keeps it in a static block: :data:`LIST_BYTES` per list, :data:`ODT_BYTES`
per ODT, :data:`ENTRY_BYTES` per entry (address u32, size u8); an
allocation beyond it answers ``ERR_MEMORY_OVERFLOW`` and allocates nothing.
SET_DAQ_PTR then WRITE_DAQ (auto-incrementing the entry) fill the entries;
an entry is 1 to :data:`MAX_ODT_ENTRY_SIZE` bytes at address extension 0,
wholly inside one region of the measurable memory
(:func:`firmware_model.measurements.region_of`), else ``ERR_ACCESS_DENIED``
(outside it) or ``ERR_OUT_OF_RANGE`` (size, bit offset, extension); entries
that would make an ODT's DTO longer than 8 bytes answer ``ERR_DAQ_CONFIG``.
SET_DAQ_LIST_MODE picks the event, the prescaler (>= 1) and the priority;
its mode byte may only ask for the timestamp (alternating display, STIM and
PID_OFF are not supported: ``ERR_MODE_NOT_VALID``).  No configuration
command touches a running list (``ERR_DAQ_ACTIVE``); FREE_DAQ stops every
list and frees the pool.

Start: START_STOP_DAQ_LIST (start, or select for START_STOP_SYNCH) checks
that the list is complete (mode set, every ODT's entries allocated and
written) and that the DTOs of every list started or selected on its event
fit the event's period: at most :data:`EVENT_DTO_LIMIT` per event
occurrence, else ``ERR_DAQ_CONFIG``, as a real slave refuses a
configuration its transmit queue and bus cannot carry.  The positive
response carries the list's first PID.

DTOs (XCP on CAN, :data:`MAX_DTO` bytes at most): identification field
IDF_ABS_ODT_NUMBER, so byte 0 is the absolute ODT number (the PID, below
0xFC); the first ODT of a list then carries the timestamp (u16
little-endian, fixed: every list has one), then the entries' bytes in
order.  The DAQ clock counts control ticks (unit 10 ms, GET_DAQ_CLOCK
answers it as u32); an event's DTOs carry the clock at its task's start, the
16 low bits (the master unwraps).

Events (GET_DAQ_EVENT_INFO, the A2L's EVENT blocks): :data:`EVENTS`, the
10 ms control task and the 1 s timing task.  At an event every running list
on it counts its prescaler; a list whose count comes round (the first
occurrence after its start, then every prescaler-th) is sampled.  The
values come from one snapshot of the measurable memory taken at that moment
(the node's block and the status block), so all lists of an event see the
same tick (consistency per event channel) and a sample is never torn
across a calibration commit, which happens at the start of a tick.

Pure: standard library only, integers only, no I/O, no clock.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

from firmware_model.measurements import (
    MEAS_BASE_ADDR,
    REGION_NODE,
    REGION_STATUS,
    STATUS_ADDR,
    region_of,
)
from firmware_model.xcp_codes import PID_RES, Cmd, Err, XcpError

MAX_DTO = 8
"""Bytes of a DTO on classic CAN."""
POOL_BYTES = 1024
"""The DAQ memory pool: lists, ODTs and entries together."""
LIST_BYTES = 12
ODT_BYTES = 8
ENTRY_BYTES = 5
MAX_DAQ = POOL_BYTES // LIST_BYTES
"""GET_DAQ_PROCESSOR_INFO's MAX_DAQ: the lists the pool could hold, with nothing else."""
MAX_ODT_ENTRY_SIZE = 4
"""Largest ODT entry (bytes): one 32-bit variable, or smaller neighbours merged."""
TIMESTAMP_SIZE = 2
ODT_CAPACITY = MAX_DTO - 1
"""Data bytes of an ODT after its PID."""
FIRST_ODT_CAPACITY = ODT_CAPACITY - TIMESTAMP_SIZE
"""Data bytes of a list's first ODT, which also carries the timestamp."""
MAX_ENTRIES_PER_ODT = ODT_CAPACITY
"""An entry is at least one byte: no ODT can hold more entries."""
PID_COUNT = 0xFC
"""Absolute ODT numbers 0 .. 0xFB: 0xFC and above are SERV, EV, ERR and RES packets."""
EVENT_DTO_LIMIT = 16
"""DTOs one event occurrence may send: 16 eight-byte frames take 4.3 ms of a 10 ms period
at 500 kbit/s with worst-case stuffing (43 % of the bus), beside the bench's own ~13 %."""

PROPERTIES = 0x13
"""GET_DAQ_PROCESSOR_INFO properties: dynamic, prescaler, timestamps (no resume, STIM, PID_OFF)."""
KEY_BYTE = 0x30
"""IDF_ABS_ODT_NUMBER, one address extension for all lists (0), default optimisation."""
GRANULARITY = 1
TIMESTAMP_UNIT_10MS = 7
TIMESTAMP_FIXED = 0x08
TIMESTAMP_MODE = (TIMESTAMP_UNIT_10MS << 4) | TIMESTAMP_FIXED | TIMESTAMP_SIZE
TIMESTAMP_TICKS = 1
EVENT_PROPERTIES = 0x84
"""GET_DAQ_EVENT_INFO properties: DAQ only, consistency per event channel."""
EVENT_MAX_LISTS = 0xFF

MODE_SELECTED = 0x01
MODE_ALTERNATING = 0x01
MODE_DIRECTION = 0x02
MODE_TIMESTAMP = 0x10
MODE_PID_OFF = 0x20
MODE_RUNNING = 0x40

SSL_STOP, SSL_START, SSL_SELECT = 0, 1, 2
SYNCH_STOP_ALL, SYNCH_START_SELECTED, SYNCH_STOP_SELECTED = 0, 1, 2

SEQ_FREE, SEQ_DAQ, SEQ_ODT, SEQ_ENTRY = 0, 1, 2, 3
"""Where the allocation sequence stands: freed, lists, ODTs, entries allocated."""

EVENT_UNIT_1MS = 6
EVENT_UNIT_1S = 9


@dataclass(frozen=True, slots=True)
class EventDef:
    """One event channel."""

    number: int
    name: str
    short_name: str
    """At most 8 characters (the A2L's EVENT_CHANNEL_SHORT_NAME)."""
    cycle: int
    unit: int
    """XCP time unit code of ``cycle`` (6: 1 ms, 9: 1 s)."""
    priority: int
    period_s: float


EVENT_CONTROL = 0
EVENT_TIMING = 1
EVENTS: tuple[EventDef, ...] = (
    EventDef(EVENT_CONTROL, "control task, end (10 ms)", "ctrl10ms", 10, EVENT_UNIT_1MS, 1, 0.01),
    EventDef(EVENT_TIMING, "timing task, 1 s window closed", "tim1s", 1, EVENT_UNIT_1S, 0, 1.0),
)


class _List:
    __slots__ = (
        "first_odt",
        "odt_count",
        "odts_done",
        "configured",
        "event",
        "prescaler",
        "priority",
        "running",
        "selected",
        "counter",
    )

    def __init__(self) -> None:
        self.first_odt = 0
        self.odt_count = 0
        self.odts_done = False
        self.configured = False
        self.event = 0
        self.prescaler = 1
        self.priority = 0
        self.running = False
        self.selected = False
        self.counter = 0


class _Odt:
    __slots__ = ("first_entry", "entry_count", "entries_done")

    def __init__(self) -> None:
        self.first_entry = 0
        self.entry_count = 0
        self.entries_done = False


def _u16(cto: bytes, at: int) -> int:
    return int(cto[at]) | int(cto[at + 1]) << 8


class DaqProcessor:
    """The DAQ lists of one slave (see the module docstring).

    Parameters
    ----------
    clock : callable returning int, optional
        The DAQ clock (the firmware's tick counter); without one it reads 0.
    """

    def __init__(self, clock: Callable[[], int] | None = None) -> None:
        self._clock = clock
        self.reset()

    def reset(self) -> None:
        """FREE_DAQ: every list stopped and freed (CONNECT and DISCONNECT do it too)."""
        self.lists: list[_List] = []
        self.odts: list[_Odt] = []
        self.entries: list[list[int]] = []  # [address, size]; size 0: not written yet
        self.seq = SEQ_FREE
        self.ptr: tuple[int, int, int] | None = None  # list, relative ODT, relative entry

    @property
    def pool_used(self) -> int:
        """Bytes of the pool the configuration takes."""
        return (
            len(self.lists) * LIST_BYTES
            + len(self.odts) * ODT_BYTES
            + len(self.entries) * ENTRY_BYTES
        )

    def running(self) -> bool:
        """Whether any list is running (GET_STATUS's DAQ_RUNNING)."""
        return any(lst.running for lst in self.lists)

    def active(self, event: int) -> bool:
        """Whether a list runs on ``event`` (the caller samples only then)."""
        return any(lst.running and lst.event == event for lst in self.lists)

    # ------------------------------------------------------------------ commands
    def handle(self, code: int, cto: bytes) -> bytes:
        """The positive response to DAQ command ``code``; XcpError for a negative one."""
        return _HANDLERS[code](self, cto)

    def _need(self, cto: bytes, n: int) -> None:
        if len(cto) < n:
            raise XcpError(Err.CMD_SYNTAX)

    def _allocating(self) -> None:
        if self.running():
            raise XcpError(Err.DAQ_ACTIVE)

    def _fits_pool(self, more: int) -> None:
        if self.pool_used + more > POOL_BYTES:
            raise XcpError(Err.MEMORY_OVERFLOW)

    def _list(self, cto: bytes, at: int = 2) -> _List:
        daq = _u16(cto, at)
        if daq >= len(self.lists):
            raise XcpError(Err.OUT_OF_RANGE)
        return self.lists[daq]

    def _free_daq(self, cto: bytes) -> bytes:
        self.reset()
        return bytes([PID_RES])

    def _alloc_daq(self, cto: bytes) -> bytes:
        self._need(cto, 4)
        self._allocating()
        if self.seq != SEQ_FREE:
            raise XcpError(Err.SEQUENCE)
        count = _u16(cto, 2)
        if count == 0:
            raise XcpError(Err.OUT_OF_RANGE)
        self._fits_pool(count * LIST_BYTES)
        self.lists = [_List() for _ in range(count)]
        self.seq = SEQ_DAQ
        return bytes([PID_RES])

    def _alloc_odt(self, cto: bytes) -> bytes:
        self._need(cto, 5)
        self._allocating()
        if self.seq not in (SEQ_DAQ, SEQ_ODT):
            raise XcpError(Err.SEQUENCE)
        lst = self._list(cto)
        if lst.odts_done:
            raise XcpError(Err.SEQUENCE)
        count = cto[4]
        if count == 0 or len(self.odts) + count > PID_COUNT:
            raise XcpError(Err.OUT_OF_RANGE)
        self._fits_pool(count * ODT_BYTES)
        lst.first_odt = len(self.odts)
        lst.odt_count = count
        lst.odts_done = True
        self.odts += [_Odt() for _ in range(count)]
        self.seq = SEQ_ODT
        return bytes([PID_RES])

    def _alloc_odt_entry(self, cto: bytes) -> bytes:
        self._need(cto, 6)
        self._allocating()
        if self.seq not in (SEQ_ODT, SEQ_ENTRY):
            raise XcpError(Err.SEQUENCE)
        lst = self._list(cto)
        rel = cto[4]
        if rel >= lst.odt_count:
            raise XcpError(Err.OUT_OF_RANGE)
        odt = self.odts[lst.first_odt + rel]
        if odt.entries_done:
            raise XcpError(Err.SEQUENCE)
        count = cto[5]
        if count > MAX_ENTRIES_PER_ODT:
            raise XcpError(Err.OUT_OF_RANGE)
        self._fits_pool(count * ENTRY_BYTES)
        odt.first_entry = len(self.entries)
        odt.entry_count = count
        odt.entries_done = True
        self.entries += [[0, 0] for _ in range(count)]
        self.seq = SEQ_ENTRY
        return bytes([PID_RES])

    def _set_daq_ptr(self, cto: bytes) -> bytes:
        self._need(cto, 6)
        lst = self._list(cto)
        rel = cto[4]
        if rel >= lst.odt_count:
            raise XcpError(Err.OUT_OF_RANGE)
        if lst.running:
            raise XcpError(Err.DAQ_ACTIVE)
        if cto[5] >= self.odts[lst.first_odt + rel].entry_count:
            raise XcpError(Err.OUT_OF_RANGE)
        self.ptr = (_u16(cto, 2), rel, cto[5])
        return bytes([PID_RES])

    def _write_daq(self, cto: bytes) -> bytes:
        self._need(cto, 8)
        if self.ptr is None:
            raise XcpError(Err.SEQUENCE)
        daq, rel, index = self.ptr
        lst = self.lists[daq]
        if lst.running:
            raise XcpError(Err.DAQ_ACTIVE)
        odt = self.odts[lst.first_odt + rel]
        if index >= odt.entry_count:
            raise XcpError(Err.OUT_OF_RANGE)
        bit_offset, size, ext = cto[1], cto[2], cto[3]
        if bit_offset != 0xFF or not 1 <= size <= MAX_ODT_ENTRY_SIZE or ext != 0:
            raise XcpError(Err.OUT_OF_RANGE)
        (address,) = struct.unpack_from("<I", cto, 4)
        if region_of(address, size) is None:
            raise XcpError(Err.ACCESS_DENIED)
        entries = self.entries[odt.first_entry : odt.first_entry + odt.entry_count]
        used = sum(e[1] for i, e in enumerate(entries) if i != index)
        if used + size > (FIRST_ODT_CAPACITY if rel == 0 else ODT_CAPACITY):
            raise XcpError(Err.DAQ_CONFIG)
        self.entries[odt.first_entry + index] = [address, size]
        self.ptr = (daq, rel, index + 1)
        return bytes([PID_RES])

    def _set_daq_list_mode(self, cto: bytes) -> bytes:
        self._need(cto, 8)
        lst = self._list(cto)
        if lst.running:
            raise XcpError(Err.DAQ_ACTIVE)
        if cto[1] & ~MODE_TIMESTAMP:
            raise XcpError(Err.MODE_NOT_VALID)
        event = _u16(cto, 4)
        if event >= len(EVENTS) or cto[6] == 0:
            raise XcpError(Err.OUT_OF_RANGE)
        lst.event = event
        lst.prescaler = cto[6]
        lst.priority = cto[7]
        lst.configured = True
        return bytes([PID_RES])

    def _get_daq_list_mode(self, cto: bytes) -> bytes:
        self._need(cto, 4)
        lst = self._list(cto)
        mode = MODE_TIMESTAMP
        mode |= MODE_SELECTED if lst.selected else 0
        mode |= MODE_RUNNING if lst.running else 0
        return struct.pack("<BBHHBB", PID_RES, mode, 0, lst.event, lst.prescaler, lst.priority)

    def _complete(self, lst: _List) -> bool:
        if not lst.configured or lst.odt_count == 0:
            return False
        for odt in self.odts[lst.first_odt : lst.first_odt + lst.odt_count]:
            if not odt.entries_done:
                return False
            for e in self.entries[odt.first_entry : odt.first_entry + odt.entry_count]:
                if e[1] == 0:
                    return False
        return True

    def event_dtos(self, event: int, *, besides: _List | None = None) -> int:
        """DTOs per occurrence of ``event`` of the lists started or selected on it."""
        return sum(
            lst.odt_count
            for lst in self.lists
            if lst is not besides and lst.event == event and (lst.running or lst.selected)
        )

    def _start_stop_daq_list(self, cto: bytes) -> bytes:
        self._need(cto, 4)
        mode = cto[1]
        if mode > SSL_SELECT:
            raise XcpError(Err.MODE_NOT_VALID)
        lst = self._list(cto)
        if mode == SSL_STOP:
            lst.running = False
            lst.selected = False
        else:
            if not self._complete(lst):
                raise XcpError(Err.DAQ_CONFIG)
            if self.event_dtos(lst.event, besides=lst) + lst.odt_count > EVENT_DTO_LIMIT:
                raise XcpError(Err.DAQ_CONFIG)  # does not fit the event's period
            if mode == SSL_START:
                lst.running = True
                lst.selected = False
                lst.counter = 0
            else:
                lst.selected = True
        return bytes([PID_RES, lst.first_odt])

    def _start_stop_synch(self, cto: bytes) -> bytes:
        self._need(cto, 2)
        mode = cto[1]
        if mode > SYNCH_STOP_SELECTED:
            raise XcpError(Err.MODE_NOT_VALID)
        if mode == SYNCH_STOP_ALL:
            for lst in self.lists:
                lst.running = False
                lst.selected = False
            return bytes([PID_RES])
        chosen = [lst for lst in self.lists if lst.selected]
        if not chosen:
            raise XcpError(Err.DAQ_CONFIG)
        if mode == SYNCH_START_SELECTED and any(
            self.event_dtos(event) > EVENT_DTO_LIMIT for event in range(len(EVENTS))
        ):
            raise XcpError(Err.DAQ_CONFIG)  # a selected list moved onto a full event
        for lst in chosen:
            lst.selected = False
            lst.running = mode == SYNCH_START_SELECTED
            lst.counter = 0
        return bytes([PID_RES])

    def _get_daq_clock(self, cto: bytes) -> bytes:
        now = self._clock() if self._clock is not None else 0
        return struct.pack("<BBBBI", PID_RES, 0, 0, 0, now & 0xFFFF_FFFF)

    def _get_daq_processor_info(self, cto: bytes) -> bytes:
        return struct.pack("<BBHHBB", PID_RES, PROPERTIES, MAX_DAQ, len(EVENTS), 0, KEY_BYTE)

    def _get_daq_resolution_info(self, cto: bytes) -> bytes:
        return struct.pack(
            "<BBBBBBH",
            PID_RES,
            GRANULARITY,
            MAX_ODT_ENTRY_SIZE,
            GRANULARITY,
            0,
            TIMESTAMP_MODE,
            TIMESTAMP_TICKS,
        )

    def _get_daq_event_info(self, cto: bytes) -> bytes:
        self._need(cto, 4)
        number = _u16(cto, 2)
        if number >= len(EVENTS):
            raise XcpError(Err.OUT_OF_RANGE)
        ev = EVENTS[number]
        return bytes(
            [PID_RES, EVENT_PROPERTIES, EVENT_MAX_LISTS, 0, ev.cycle, ev.unit, ev.priority]
        )

    # ------------------------------------------------------------------ events
    def event(
        self,
        event: int,
        sample: Callable[[], bytes],
        status: Callable[[], bytes],
        timestamp: int,
    ) -> list[bytes]:
        """The DTO packets of ``event`` now, in list then ODT order (none: nothing is due).

        ``sample`` gives the node's measurement block, ``status`` the status
        block; both are called once, and only when a list is due.
        ``timestamp``: the DAQ clock at the task's start.
        """
        due: list[_List] = []
        for lst in self.lists:
            if lst.running and lst.event == event:
                if lst.counter == 0:
                    due.append(lst)
                lst.counter = (lst.counter + 1) % lst.prescaler
        if not due:
            return []
        memory = {REGION_NODE: (MEAS_BASE_ADDR, sample()), REGION_STATUS: (STATUS_ADDR, status())}
        stamp = struct.pack("<H", timestamp & 0xFFFF)
        out: list[bytes] = []
        for lst in due:
            for rel in range(min(lst.odt_count, EVENT_DTO_LIMIT - len(out))):  # start checked
                odt = self.odts[lst.first_odt + rel]
                dto = bytearray([lst.first_odt + rel])
                if rel == 0:
                    dto += stamp
                entries = self.entries[odt.first_entry : odt.first_entry + odt.entry_count]
                for address, size in entries:
                    region = region_of(address, size)
                    assert region is not None  # checked by WRITE_DAQ
                    base, image = memory[region]
                    dto += image[address - base : address - base + size]
                out.append(bytes(dto))
        return out


_HANDLERS: dict[int, Callable[[DaqProcessor, bytes], bytes]] = {
    Cmd.FREE_DAQ: DaqProcessor._free_daq,
    Cmd.ALLOC_DAQ: DaqProcessor._alloc_daq,
    Cmd.ALLOC_ODT: DaqProcessor._alloc_odt,
    Cmd.ALLOC_ODT_ENTRY: DaqProcessor._alloc_odt_entry,
    Cmd.SET_DAQ_PTR: DaqProcessor._set_daq_ptr,
    Cmd.WRITE_DAQ: DaqProcessor._write_daq,
    Cmd.SET_DAQ_LIST_MODE: DaqProcessor._set_daq_list_mode,
    Cmd.GET_DAQ_LIST_MODE: DaqProcessor._get_daq_list_mode,
    Cmd.START_STOP_DAQ_LIST: DaqProcessor._start_stop_daq_list,
    Cmd.START_STOP_SYNCH: DaqProcessor._start_stop_synch,
    Cmd.GET_DAQ_CLOCK: DaqProcessor._get_daq_clock,
    Cmd.GET_DAQ_PROCESSOR_INFO: DaqProcessor._get_daq_processor_info,
    Cmd.GET_DAQ_RESOLUTION_INFO: DaqProcessor._get_daq_resolution_info,
    Cmd.GET_DAQ_EVENT_INFO: DaqProcessor._get_daq_event_info,
}
DAQ_COMMANDS = frozenset(_HANDLERS)
"""The DAQ command codes (answered only by a slave that offers DAQ)."""

ERRORS: dict[int, frozenset[Err]] = {
    Cmd.FREE_DAQ: frozenset(),
    Cmd.ALLOC_DAQ: frozenset({Err.DAQ_ACTIVE, Err.SEQUENCE, Err.OUT_OF_RANGE, Err.MEMORY_OVERFLOW}),
    Cmd.ALLOC_ODT: frozenset({Err.DAQ_ACTIVE, Err.SEQUENCE, Err.OUT_OF_RANGE, Err.MEMORY_OVERFLOW}),
    Cmd.ALLOC_ODT_ENTRY: frozenset(
        {Err.DAQ_ACTIVE, Err.SEQUENCE, Err.OUT_OF_RANGE, Err.MEMORY_OVERFLOW}
    ),
    Cmd.SET_DAQ_PTR: frozenset({Err.DAQ_ACTIVE, Err.OUT_OF_RANGE}),
    Cmd.WRITE_DAQ: frozenset(
        {Err.DAQ_ACTIVE, Err.SEQUENCE, Err.OUT_OF_RANGE, Err.ACCESS_DENIED, Err.DAQ_CONFIG}
    ),
    Cmd.SET_DAQ_LIST_MODE: frozenset({Err.DAQ_ACTIVE, Err.OUT_OF_RANGE, Err.MODE_NOT_VALID}),
    Cmd.GET_DAQ_LIST_MODE: frozenset({Err.OUT_OF_RANGE}),
    Cmd.START_STOP_DAQ_LIST: frozenset({Err.OUT_OF_RANGE, Err.MODE_NOT_VALID, Err.DAQ_CONFIG}),
    Cmd.START_STOP_SYNCH: frozenset({Err.MODE_NOT_VALID, Err.DAQ_CONFIG}),
    Cmd.GET_DAQ_CLOCK: frozenset(),
    Cmd.GET_DAQ_PROCESSOR_INFO: frozenset(),
    Cmd.GET_DAQ_RESOLUTION_INFO: frozenset(),
    Cmd.GET_DAQ_EVENT_INFO: frozenset({Err.OUT_OF_RANGE}),
}
"""The negative responses each DAQ command can give, besides ERR_CMD_SYNTAX for a short
packet: each is one the XCP standard lists for that command's failures."""
