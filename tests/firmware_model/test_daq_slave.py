"""The slave's dynamic DAQ, packet by packet, on the model and on the model and C at once."""

from __future__ import annotations

import struct

import pytest

from firmware_model import daq
from firmware_model.calibration import Calibration
from firmware_model.measurements import MEAS_BASE_ADDR, MEAS_BY_NAME, MEAS_SIZE, STATUS_ADDR
from firmware_model.xcp_codes import Err
from firmware_model.xcp_slave import XcpSlave

OK = bytes([0xFF])


@pytest.fixture(autouse=True, params=["model", pytest.param("c-twin", marks=pytest.mark.c)])
def _implementation(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every sequence on the model alone, and on the model and the C firmware's slave at once
    (tests/helpers/c_twin.py: responses, pool use, pages and status compared after each)."""
    if request.param == "c-twin":
        from tests.helpers.c_twin import TwinCalibration, TwinSlave

        monkeypatch.setitem(globals(), "XcpSlave", TwinSlave)
        monkeypatch.setitem(globals(), "Calibration", TwinCalibration)
    return request.param


def err(code: Err) -> bytes:
    return bytes([0xFE, code])


def connected(ticks: list[int] | None = None) -> XcpSlave:
    clock = (lambda: ticks[0]) if ticks is not None else None
    s = XcpSlave(Calibration(), ticks=clock)
    assert s.handle(b"\xff\x00") is not None
    return s


def alloc_daq(n: int) -> bytes:
    return bytes([0xD5, 0]) + struct.pack("<H", n)


def alloc_odt(daq_list: int, n: int) -> bytes:
    return bytes([0xD4, 0]) + struct.pack("<H", daq_list) + bytes([n])


def alloc_entry(daq_list: int, odt: int, n: int) -> bytes:
    return bytes([0xD3, 0]) + struct.pack("<H", daq_list) + bytes([odt, n])


def set_ptr(daq_list: int, odt: int, entry: int) -> bytes:
    return bytes([0xE2, 0]) + struct.pack("<H", daq_list) + bytes([odt, entry])


def write_daq(size: int, address: int, *, bit: int = 0xFF, ext: int = 0) -> bytes:
    return bytes([0xE1, bit, size, ext]) + struct.pack("<I", address)


def set_mode(daq_list: int, event: int, prescaler: int = 1, mode: int = 0x10) -> bytes:
    return bytes([0xE0, mode]) + struct.pack("<HH", daq_list, event) + bytes([prescaler, 0])


def start_list(daq_list: int, mode: int = 1) -> bytes:
    return bytes([0xDE, mode]) + struct.pack("<H", daq_list)


ADDR = {name: m.address for name, m in MEAS_BY_NAME.items()}


def configure(
    s: XcpSlave, odts: list[list[tuple[int, int]]], *, event: int = 0, prescaler: int = 1
) -> None:
    """One list with the given ODTs of (size, address) entries, mode set (not started)."""
    assert s.handle(bytes([0xD6])) == OK
    assert s.handle(alloc_daq(1)) == OK
    assert s.handle(alloc_odt(0, len(odts))) == OK
    for j, entries in enumerate(odts):
        assert s.handle(alloc_entry(0, j, len(entries))) == OK
    for j, entries in enumerate(odts):
        assert s.handle(set_ptr(0, j, 0)) == OK
        for size, address in entries:
            assert s.handle(write_daq(size, address)) == OK
    assert s.handle(set_mode(0, event, prescaler)) == OK


def image(fill: int = 0) -> bytes:
    return bytes((fill + i) & 0xFF for i in range(MEAS_SIZE))


# ------------------------------------------------------------------ information commands
def test_processor_info_says_dynamic_prescaler_timestamps_and_the_key_byte() -> None:
    res = connected().handle(bytes([0xDA]))
    assert res == struct.pack("<BBHHBB", 0xFF, 0x13, daq.MAX_DAQ, len(daq.EVENTS), 0, 0x30)


def test_resolution_info_says_byte_granularity_and_a_fixed_16_bit_10_ms_timestamp() -> None:
    res = connected().handle(bytes([0xD9]))
    assert res == struct.pack("<BBBBBBH", 0xFF, 1, daq.MAX_ODT_ENTRY_SIZE, 1, 0, 0x7A, 1)


@pytest.mark.parametrize("event", daq.EVENTS, ids=lambda e: e.short_name)
def test_event_info_gives_each_channels_cycle(event: daq.EventDef) -> None:
    res = connected().handle(bytes([0xD7, 0]) + struct.pack("<H", event.number))
    assert res == bytes([0xFF, 0x84, 0xFF, 0, event.cycle, event.unit, event.priority])


def test_an_unknown_event_is_out_of_range() -> None:
    s = connected()
    assert s.handle(bytes([0xD7, 0]) + struct.pack("<H", len(daq.EVENTS))) == err(Err.OUT_OF_RANGE)


def test_daq_clock_reads_the_tick_counter() -> None:
    ticks = [123_456]
    assert connected(ticks).handle(bytes([0xDC])) == bytes([0xFF, 0, 0, 0]) + struct.pack(
        "<I", 123_456
    )


# ------------------------------------------------------------------ allocation
def test_allocation_out_of_sequence_answers_err_sequence() -> None:
    s = connected()
    assert s.handle(alloc_odt(0, 1)) == err(Err.SEQUENCE)  # no lists yet
    assert s.handle(alloc_daq(2)) == OK
    assert s.handle(alloc_daq(1)) == err(Err.SEQUENCE)  # lists once per FREE_DAQ
    assert s.handle(alloc_entry(0, 0, 1)) == err(Err.SEQUENCE)  # no ODTs yet
    assert s.handle(alloc_odt(0, 2)) == OK
    assert s.handle(alloc_odt(0, 1)) == err(Err.SEQUENCE)  # a list's ODTs once
    assert s.handle(alloc_entry(0, 1, 2)) == OK
    assert s.handle(alloc_odt(1, 1)) == err(Err.SEQUENCE)  # no ODT after entries
    assert s.handle(alloc_entry(0, 1, 1)) == err(Err.SEQUENCE)  # an ODT's entries once
    assert s.handle(bytes([0xD6])) == OK
    assert s.handle(alloc_daq(1)) == OK  # FREE_DAQ starts the sequence again


def test_allocation_beyond_the_pool_answers_memory_overflow_and_allocates_nothing() -> None:
    s = connected()
    too_many = daq.POOL_BYTES // daq.LIST_BYTES + 1
    assert s.handle(alloc_daq(too_many)) == err(Err.MEMORY_OVERFLOW)
    assert s.daq.pool_used == 0
    assert s.handle(alloc_daq(10)) == OK  # the refused one took nothing
    assert s.handle(alloc_odt(0, 100)) == OK
    assert s.handle(alloc_odt(1, 100)) == err(Err.MEMORY_OVERFLOW)  # 120 + 800 + 800 > 1024
    assert s.daq.pool_used == 10 * daq.LIST_BYTES + 100 * daq.ODT_BYTES


def test_odts_past_the_pid_space_are_out_of_range() -> None:
    s = connected()
    assert s.handle(alloc_daq(2)) == OK
    assert s.handle(alloc_odt(0, 0)) == err(Err.OUT_OF_RANGE)
    assert s.handle(alloc_odt(0, 100)) == OK


def test_a_list_or_odt_that_does_not_exist_is_out_of_range() -> None:
    s = connected()
    assert s.handle(alloc_daq(1)) == OK
    assert s.handle(alloc_odt(1, 1)) == err(Err.OUT_OF_RANGE)
    assert s.handle(alloc_odt(0, 1)) == OK
    assert s.handle(alloc_entry(0, 1, 1)) == err(Err.OUT_OF_RANGE)
    assert s.handle(alloc_entry(0, 0, daq.MAX_ENTRIES_PER_ODT + 1)) == err(Err.OUT_OF_RANGE)


# ------------------------------------------------------------------ entries
def test_write_daq_needs_a_pointer() -> None:
    s = connected()
    assert s.handle(write_daq(4, ADDR["law_output_uv"])) == err(Err.SEQUENCE)


def test_write_daq_outside_the_measurable_memory_is_access_denied() -> None:
    s = connected()
    for cmd in (alloc_daq(1), alloc_odt(0, 1), alloc_entry(0, 0, 4), set_ptr(0, 0, 0)):
        assert s.handle(cmd) == OK
    for address in (0x2000_1000, MEAS_BASE_ADDR - 1, MEAS_BASE_ADDR + MEAS_SIZE - 1, 0):
        assert s.handle(write_daq(2, address)) == err(Err.ACCESS_DENIED)
    assert s.handle(write_daq(2, STATUS_ADDR + 9)) == err(Err.ACCESS_DENIED)  # past its end


def test_write_daq_with_a_bad_size_bit_or_extension_is_out_of_range() -> None:
    s = connected()
    for cmd in (alloc_daq(1), alloc_odt(0, 1), alloc_entry(0, 0, 1), set_ptr(0, 0, 0)):
        assert s.handle(cmd) == OK
    a = ADDR["law_output_uv"]
    assert s.handle(write_daq(0, a)) == err(Err.OUT_OF_RANGE)
    assert s.handle(write_daq(daq.MAX_ODT_ENTRY_SIZE + 1, a)) == err(Err.OUT_OF_RANGE)
    assert s.handle(write_daq(4, a, bit=3)) == err(Err.OUT_OF_RANGE)
    assert s.handle(write_daq(4, a, ext=1)) == err(Err.OUT_OF_RANGE)
    assert s.handle(write_daq(4, a)) == OK
    assert s.handle(write_daq(4, a)) == err(Err.OUT_OF_RANGE)  # past the ODT's last entry


def test_entries_longer_than_a_dto_are_a_configuration_error() -> None:
    s = connected()
    for cmd in (alloc_daq(1), alloc_odt(0, 2), alloc_entry(0, 0, 2), alloc_entry(0, 1, 2)):
        assert s.handle(cmd) == OK
    a = ADDR["law_output_uv"]
    assert s.handle(set_ptr(0, 0, 0)) == OK
    assert s.handle(write_daq(4, a)) == OK
    assert s.handle(write_daq(2, a)) == err(Err.DAQ_CONFIG)  # 1 + 2 + 6 > 8: the timestamp
    assert s.handle(set_ptr(0, 1, 0)) == OK
    assert s.handle(write_daq(4, a)) == OK
    assert s.handle(write_daq(3, a)) == OK  # 1 + 7 = 8 in a later ODT


# ------------------------------------------------------------------ mode and start
def test_list_mode_refuses_stim_pid_off_and_alternating() -> None:
    s = connected()
    assert s.handle(alloc_daq(1)) == OK
    for mode in (0x01, 0x02, 0x20, 0x04, 0x80):
        assert s.handle(set_mode(0, 0, mode=mode)) == err(Err.MODE_NOT_VALID)
    assert s.handle(set_mode(0, 0, prescaler=0)) == err(Err.OUT_OF_RANGE)
    assert s.handle(set_mode(0, len(daq.EVENTS))) == err(Err.OUT_OF_RANGE)
    assert s.handle(set_mode(0, 1, prescaler=7)) == OK
    res = s.handle(bytes([0xDF, 0, 0, 0]))
    assert res == bytes([0xFF, 0x10, 0, 0]) + struct.pack("<H", 1) + bytes([7, 0])


def test_an_incomplete_list_does_not_start() -> None:
    s = connected()
    for cmd in (alloc_daq(1), alloc_odt(0, 1), alloc_entry(0, 0, 2), set_ptr(0, 0, 0)):
        assert s.handle(cmd) == OK
    assert s.handle(write_daq(4, ADDR["law_output_uv"])) == OK  # the second entry unwritten
    assert s.handle(set_mode(0, 0)) == OK
    assert s.handle(start_list(0)) == err(Err.DAQ_CONFIG)


def test_start_answers_the_first_pid_and_get_status_shows_daq_running() -> None:
    s = connected()
    for cmd in (alloc_daq(2), alloc_odt(0, 2), alloc_odt(1, 1)):
        assert s.handle(cmd) == OK
    for j in range(2):
        assert s.handle(alloc_entry(0, j, 1)) == OK
    assert s.handle(alloc_entry(1, 0, 1)) == OK
    for lst, j in ((0, 0), (0, 1), (1, 0)):
        assert s.handle(set_ptr(lst, j, 0)) == OK
        assert s.handle(write_daq(1, ADDR["node_state"])) == OK
    assert s.handle(set_mode(0, 0)) == OK and s.handle(set_mode(1, 0)) == OK
    assert s.handle(start_list(1, mode=2)) == bytes([0xFF, 2])  # its ODT is absolute number 2
    assert s.handle(bytes([0xFD]))[1] & 0x40 == 0  # selected is not running
    assert s.handle(bytes([0xDD, 1])) == OK  # START_STOP_SYNCH start selected
    assert s.handle(bytes([0xFD]))[1] & 0x40
    assert s.handle(set_ptr(1, 0, 0)) == err(Err.DAQ_ACTIVE)
    assert s.handle(alloc_daq(1)) == err(Err.DAQ_ACTIVE)
    assert s.handle(bytes([0xDD, 0])) == OK  # stop all
    assert s.handle(bytes([0xFD]))[1] & 0x40 == 0


def test_lists_that_do_not_fit_the_events_period_are_refused() -> None:
    s = connected()
    limit = daq.EVENT_DTO_LIMIT
    assert s.handle(alloc_daq(2)) == OK
    assert s.handle(alloc_odt(0, limit)) == OK
    assert s.handle(alloc_odt(1, 1)) == OK
    for j in range(limit):
        assert s.handle(alloc_entry(0, j, 1)) == OK
    assert s.handle(alloc_entry(1, 0, 1)) == OK
    for lst, j in [(0, j) for j in range(limit)] + [(1, 0)]:
        assert s.handle(set_ptr(lst, j, 0)) == OK
        assert s.handle(write_daq(1, ADDR["node_state"])) == OK
    assert s.handle(set_mode(0, 0)) == OK and s.handle(set_mode(1, 0)) == OK
    assert s.handle(start_list(0)) == bytes([0xFF, 0])  # exactly the limit
    assert s.handle(start_list(1)) == err(Err.DAQ_CONFIG)  # one DTO more per 10 ms
    assert s.handle(set_mode(1, 1)) == OK
    assert s.handle(start_list(1)) == bytes([0xFF, limit])  # on the 1 s event it fits


# ------------------------------------------------------------------ events and DTOs
def test_a_dto_is_pid_then_timestamp_in_the_first_odt_then_the_entries() -> None:
    s = connected()
    a, b = ADDR["law_output_uv"], ADDR["node_state"]
    configure(s, [[(4, a), (1, b)], [(4, a)]])
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    img = image(7)
    off_a, off_b = a - MEAS_BASE_ADDR, b - MEAS_BASE_ADDR
    dtos = s.daq_event(0, lambda: img, 0x12345)
    assert dtos == [
        bytes([0, 0x45, 0x23]) + img[off_a : off_a + 4] + img[off_b : off_b + 1],
        bytes([1]) + img[off_a : off_a + 4],
    ]


def test_the_status_block_is_measurable() -> None:
    s = connected()
    configure(s, [[(2, STATUS_ADDR + 4)]])  # commits applied (u16)
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    status = s.calibration.status_image()
    assert s.daq_event(0, image, 0) == [bytes([0, 0, 0]) + status[4:6]]


def test_the_prescaler_samples_every_nth_event_from_the_first() -> None:
    s = connected()
    configure(s, [[(1, ADDR["node_state"])]], prescaler=3)
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    sent = [bool(s.daq_event(0, image, k)) for k in range(9)]
    assert sent == [True, False, False] * 3


def test_a_list_on_the_timing_event_is_not_sampled_by_the_control_event() -> None:
    s = connected()
    configure(s, [[(4, ADDR["timing_p99_period_us"])]], event=daq.EVENT_TIMING)
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    assert s.daq_event(daq.EVENT_CONTROL, image, 0) == []
    assert len(s.daq_event(daq.EVENT_TIMING, image, 0)) == 1


def test_the_sample_is_taken_only_when_a_list_is_due(_implementation: str) -> None:
    s = connected()
    calls = []

    def sample() -> bytes:
        calls.append(1)
        return image()

    assert s.daq_event(0, sample, 0) == []  # nothing configured
    configure(s, [[(1, ADDR["node_state"])]], prescaler=2)
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    for k in range(4):
        s.daq_event(0, sample, k)
    assert len(calls) == 2 * (2 if _implementation == "c-twin" else 1)  # each slave its own


@pytest.mark.parametrize("end", ["disconnect", "wrong key"])
def test_the_session_ending_frees_every_list(end: str) -> None:
    s = connected()  # locked: CAL/PAG needs the key, DAQ does not
    configure(s, [[(1, ADDR["node_state"])]])
    assert s.handle(start_list(0)) == bytes([0xFF, 0])
    if end == "disconnect":
        assert s.handle(b"\xfe") == OK
    else:
        assert s.handle(bytes([0xF8, 0, 1]))[:2] == bytes([0xFF, 4])  # GET_SEED CAL/PAG
        assert s.handle(bytes([0xF7, 4, 0, 0, 0, 0])) == err(Err.ACCESS_LOCKED)
    assert s.daq.pool_used == 0
    assert s.handle(b"\xff\x00") is not None  # a new session
    assert s.daq_event(0, image, 0) == []
