"""Hostile DAQ: random command sequences and events against both slaves.

Whatever a master sends, neither slave crashes, the DAQ pool never holds more
than its bytes, the calibration pages and the status block never change (the
slave is locked: no sequence of DAQ traffic reaches them), every negative
response to a DAQ command is one the XCP standard lists for that command
(:data:`firmware_model.daq.ERRORS`, or ERR_CMD_SYNTAX for a short packet), and
every DTO is a classic CAN frame with a DTO's PID.  On the C twin every
response, the pool's use and every DTO are also the model's.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import daq
from firmware_model.calibration import Calibration
from firmware_model.measurements import MEAS_BASE_ADDR, MEAS_SIZE, MEASUREMENTS, STATUS_ADDR
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE
from firmware_model.xcp_codes import Err
from firmware_model.xcp_slave import XcpSlave
from tests.helpers.hyp import light


def make_slave(implementation: str):  # noqa: ANN201
    """A connected slave: the model's, or the model's and the C's at once."""
    if implementation == "model":
        s = XcpSlave(Calibration())
    else:
        from tests.helpers.c_twin import TwinCalibration, TwinSlave

        s = TwinSlave(TwinCalibration())
    assert s.handle(b"\xff\x00") is not None
    return s


small = st.integers(0, 3)
counts = st.one_of(st.integers(0, 8), st.integers(0, 255))
addresses = st.one_of(
    st.sampled_from([m.address for m in MEASUREMENTS]),
    st.integers(MEAS_BASE_ADDR - 8, MEAS_BASE_ADDR + MEAS_SIZE + 8),
    st.integers(STATUS_ADDR - 4, STATUS_ADDR + 14),
    st.integers(CAL_BASE_ADDR, CAL_BASE_ADDR + CAL_SIZE),
    st.integers(0, 0xFFFF_FFFF),
)


def _cmd(code: int, *fields: bytes) -> bytes:
    return bytes([code]) + b"".join(fields)


u8 = st.integers(0, 255).map(lambda v: bytes([v]))
u16 = st.one_of(small, st.integers(0, 0xFFFF)).map(lambda v: struct.pack("<H", v))
commands = st.one_of(
    st.just(bytes([0xD6])),  # FREE_DAQ
    st.builds(
        lambda n: _cmd(0xD5, b"\0", struct.pack("<H", n)),
        st.one_of(small, counts, st.integers(0, 0xFFFF)),
    ),  # fmt: skip
    st.builds(lambda d, n: _cmd(0xD4, b"\0", d, bytes([n])), u16, counts),
    st.builds(lambda d, o, n: _cmd(0xD3, b"\0", d, bytes([o, n])), u16, counts, counts),
    st.builds(lambda d, o, e: _cmd(0xE2, b"\0", d, bytes([o, e])), u16, counts, counts),
    st.builds(
        lambda bit, size, ext, a: _cmd(0xE1, bytes([bit, size, ext]), struct.pack("<I", a)),
        st.sampled_from([0xFF, 0xFF, 0xFF, 0, 7, 31]),
        st.integers(0, 9),
        st.sampled_from([0, 0, 0, 1, 255]),
        addresses,
    ),
    st.builds(
        lambda mode, d, ev, pre, prio: _cmd(
            0xE0, bytes([mode]), d, struct.pack("<H", ev), bytes([pre, prio])
        ),  # fmt: skip
        st.sampled_from([0x10, 0x00, 0x10, 0x01, 0x02, 0x20, 0xFF]),
        u16,
        st.integers(0, 3),
        st.integers(0, 4),
        st.integers(0, 255),
    ),
    st.builds(lambda d: _cmd(0xDF, b"\0", d), u16),
    st.builds(lambda m, d: _cmd(0xDE, bytes([m]), d), st.integers(0, 3), u16),
    st.builds(lambda m: _cmd(0xDD, bytes([m])), st.integers(0, 3)),
    st.sampled_from([bytes([0xDC]), bytes([0xDA]), bytes([0xD9]), bytes([0xFD])]),
    st.builds(lambda e: _cmd(0xD7, b"\0", e), u16),
    # truncated and random packets with a DAQ command code
    st.builds(
        lambda c, tail: bytes([c]) + tail,
        st.sampled_from(sorted(daq.DAQ_COMMANDS)),
        st.binary(max_size=7),
    ),  # fmt: skip
    st.sampled_from([b"\xfe", b"\xff\x00"]),  # DISCONNECT, CONNECT
    st.binary(min_size=1, max_size=8),  # anything at all
)
events = st.tuples(st.integers(0, 2), st.integers(0, 255), st.integers(0, 0xFFFF_FFFF))


@st.composite
def setups(draw: st.DrawFn) -> list:
    """A well-formed configuration of 1-3 lists, started or selected: the state the hostile
    commands around it then meet (a list running, the pool in use)."""
    out = [bytes([0xD6])]
    n_lists = draw(st.integers(1, 3))
    out.append(_cmd(0xD5, b"\0", struct.pack("<H", n_lists)))
    layouts = []
    for d in range(n_lists):
        odts = draw(st.lists(st.lists(st.sampled_from(MEASUREMENTS), min_size=1, max_size=2),
                             min_size=1, max_size=6))  # fmt: skip
        odts = [
            entries[:1] if j == 0 or sum(m.size for m in entries) > daq.ODT_CAPACITY else entries
            for j, entries in enumerate(odts)
        ]  # each ODT fits its DTO
        layouts.append(odts)
        out.append(_cmd(0xD4, b"\0", struct.pack("<H", d), bytes([len(odts)])))
    for d, odts in enumerate(layouts):
        for j, entries in enumerate(odts):
            out.append(_cmd(0xD3, b"\0", struct.pack("<H", d), bytes([j, len(entries)])))
    for d, odts in enumerate(layouts):
        for j, entries in enumerate(odts):
            out.append(_cmd(0xE2, b"\0", struct.pack("<H", d), bytes([j, 0])))
            for m in entries:
                out.append(_cmd(0xE1, bytes([0xFF, m.size, 0]), struct.pack("<I", m.address)))
        event, prescaler = draw(st.integers(0, 1)), draw(st.integers(1, 4))
        out.append(_cmd(0xE0, b"\x10", struct.pack("<HH", d, event), bytes([prescaler, 0])))
        out.append(_cmd(0xDE, bytes([draw(st.integers(1, 2))]), struct.pack("<H", d)))
    if draw(st.booleans()):
        out.append(bytes([0xDD, 1]))  # start the selected ones
    return out + draw(st.lists(events, max_size=6))


steps = st.lists(
    st.one_of(commands, events, setups(), st.lists(events, min_size=1, max_size=8)),
    min_size=1,
    max_size=40,
).map(lambda items: [x for item in items for x in (item if isinstance(item, list) else [item])])


@pytest.mark.slow
@pytest.mark.parametrize("implementation", ["model", pytest.param("c-twin", marks=pytest.mark.c)])
@given(sequence=steps)
@light
def test_random_daq_traffic_never_crashes_overflows_or_touches_the_calibration(
    implementation: str, sequence: list
) -> None:
    s = make_slave(implementation)
    cal = s.calibration
    pages = (cal.read(0, 0, CAL_SIZE), cal.read(1, 0, CAL_SIZE))
    status = cal.status_image()
    for step in sequence:
        if isinstance(step, tuple):
            event, fill, ts = step
            image = bytes((fill + i) & 0xFF for i in range(MEAS_SIZE))
            dtos = s.daq_event(event, lambda image=image: image, ts)
            assert len(dtos) <= daq.EVENT_DTO_LIMIT
            for dto in dtos:
                assert 1 <= len(dto) <= daq.MAX_DTO and dto[0] < daq.PID_COUNT
            continue
        res = s.handle(step)
        if res is not None:
            assert len(res) <= 8
            if res[0] == 0xFE and step[0] in daq.DAQ_COMMANDS:
                allowed = daq.ERRORS[step[0]] | {Err.CMD_SYNTAX}
                assert Err(res[1]) in allowed, f"{step.hex()} -> {res.hex()}"
        assert s.daq.pool_used <= daq.POOL_BYTES
    assert (cal.read(0, 0, CAL_SIZE), cal.read(1, 0, CAL_SIZE)) == pages
    assert cal.status_image() == status
