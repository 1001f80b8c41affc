"""``pneubench a2l``: the A2L parses with pya2ldb and says what the tables and the DBC say."""

from __future__ import annotations

import os
from fractions import Fraction

import pya2l  # pya2ldb, in the test extra
import pytest

from dbc import XCP_MASTER_ID, XCP_SLAVE_ID
from firmware_model import daq
from firmware_model.measurements import MEAS_BASE_ADDR, MEAS_SIZE, MEASUREMENTS
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE, PARAMS
from host.commands.cli import main


@pytest.fixture(scope="module")
def parsed(tmp_path_factory):
    out = tmp_path_factory.mktemp("a2l") / "pneubench.a2l"
    assert main(["a2l", "--out", str(out)]) == 0
    import pya2l.model as model

    cwd = os.getcwd()
    os.chdir(out.parent)  # pya2l writes its database beside the working directory
    try:
        session = pya2l.import_a2l(str(out), in_memory=True, progress_bar=False, loglevel="ERROR")
    finally:
        os.chdir(cwd)
    session.setup_ifdata_parser(loglevel="ERROR")
    return session, model, out


@pytest.mark.slow
def test_parser_reports_no_error(tmp_path, capfd) -> None:
    out = tmp_path / "x.a2l"
    assert main(["a2l", "--out", str(out)]) == 0
    capfd.readouterr()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        pya2l.import_a2l(str(out), in_memory=True, progress_bar=False, loglevel="WARNING")
    finally:
        os.chdir(cwd)
    captured = capfd.readouterr()
    assert "[error]" not in captured.out + captured.err
    assert "[warning]" not in captured.out + captured.err


@pytest.mark.slow
def test_one_characteristic_per_parameter_at_its_address(parsed) -> None:
    session, model, _ = parsed
    chars = {c.name: c for c in session.query(model.Characteristic).all()}
    assert set(chars) == {p.name for p in PARAMS}
    for p in PARAMS:
        c = chars[p.name]
        assert c.address == p.address
        lo = Fraction(p.min_raw * p.scale_num, p.scale_den)
        hi = Fraction(p.max_raw * p.scale_num, p.scale_den)
        assert c.lowerLimit == pytest.approx(float(lo), abs=1e-12)
        assert c.upperLimit == pytest.approx(float(hi), abs=1e-12)


def test_compu_methods_carry_the_exact_scaling(parsed) -> None:
    session, model, _ = parsed
    methods = {m.name: m for m in session.query(model.CompuMethod).all()}
    chars = {c.name: c for c in session.query(model.Characteristic).all()}
    for p in PARAMS:
        m = methods[chars[p.name].conversion]
        assert m.conversionType == "RAT_FUNC"
        co = m.coeffs
        f = Fraction(p.scale_num, p.scale_den)
        # raw = (b * phys) / f  ->  phys = raw * f / b
        assert (co.a, co.c, co.d, co.e) == (0, 0, 0, 0)
        assert Fraction(co.f) / Fraction(co.b) == f, p.name


def test_memory_segments_and_xcp_pages(parsed) -> None:
    session, model, _ = parsed
    segs = {s.name: s for s in session.query(model.MemorySegment).all()}
    cal = segs["CAL_PAGES"]
    assert (cal.address, cal.size) == (CAL_BASE_ADDR, CAL_SIZE)
    ifdata = session.parse_ifdata(cal.if_data)[0]["XCP"][0]["SEGMENT"]
    pages = ifdata[5]["PAGE"]
    assert pages[0][0] == 0 and pages[0][3] == "XCP_WRITE_ACCESS_NOT_ALLOWED"
    assert pages[1][0] == 1 and pages[1][1] == "ECU_ACCESS_NOT_ALLOWED"
    assert ifdata[5]["CHECKSUM"][0] == "XCP_CRC_32"


def test_xcp_on_can_ids_are_the_dbc_ones(parsed) -> None:
    session, model, _ = parsed
    module = session.query(model.Module).first()
    xcp = session.parse_ifdata(module.if_data)[0]["XCP"]
    can_block = next(item["XCP_ON_CAN"] for item in xcp if "XCP_ON_CAN" in item)
    params = can_block[0][1]
    assert params["CAN_ID_MASTER"] == XCP_MASTER_ID
    assert params["CAN_ID_SLAVE"] == XCP_SLAVE_ID
    proto = next(item["PROTOCOL_LAYER"] for item in xcp if "PROTOCOL_LAYER" in item)
    assert proto[8:10] == [8, 8]  # MAX_CTO, MAX_DTO


def test_stdout_when_no_out(capsys) -> None:
    assert main(["a2l"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("ASAP2_VERSION 1 71")
    assert text.count("/begin CHARACTERISTIC") == len(PARAMS)
    assert text.count("/begin MEASUREMENT") == len(MEASUREMENTS)


def test_one_measurement_per_table_row_at_its_address_with_its_scaling(parsed) -> None:
    session, model, _ = parsed
    meas = {m.name: m for m in session.query(model.Measurement).all()}
    methods = {m.name: m for m in session.query(model.CompuMethod).all()}
    assert set(meas) == {m.name for m in MEASUREMENTS}
    types = {"uint8": "UBYTE", "int16": "SWORD", "uint16": "UWORD", "int32": "SLONG",
             "uint32": "ULONG"}  # fmt: skip
    limits = {"uint8": (0, 255), "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
              "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1)}  # fmt: skip
    for row in MEASUREMENTS:
        m = meas[row.name]
        assert m.ecu_address.address == row.address, row.name
        assert m.datatype == types[row.ctype]
        scale = Fraction(row.scale_num, row.scale_den)
        if scale == 1:
            assert m.conversion == "CM_IDENTICAL"
        else:
            co = methods[m.conversion].coeffs
            assert Fraction(co.f) / Fraction(co.b) == scale, row.name
        lo, hi = limits[row.ctype]
        assert m.lowerLimit == pytest.approx(float(lo * scale), rel=1e-12)
        assert m.upperLimit == pytest.approx(float(hi * scale), rel=1e-12)


def test_the_measurable_memory_is_a_memory_segment(parsed) -> None:
    session, model, _ = parsed
    segs = {s.name: s for s in session.query(model.MemorySegment).all()}
    assert (segs["MEAS_RAM"].address, segs["MEAS_RAM"].size) == (MEAS_BASE_ADDR, MEAS_SIZE)


def test_the_daq_block_describes_the_slaves_daq_processor_and_events(parsed) -> None:
    session, model, _ = parsed
    module = session.query(model.Module).first()
    xcp = session.parse_ifdata(module.if_data)[0]["XCP"]
    block = next(item["DAQ"] for item in xcp if "DAQ" in item)
    assert block[:10] == [
        "DYNAMIC",
        daq.MAX_DAQ,
        len(daq.EVENTS),
        0,
        "OPTIMISATION_TYPE_DEFAULT",
        "ADDRESS_EXTENSION_DAQ",
        "IDENTIFICATION_FIELD_TYPE_ABSOLUTE",
        "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE",
        daq.MAX_ODT_ENTRY_SIZE,
        "NO_OVERLOAD_INDICATION",
    ]
    tags = block[10]
    assert tags["PRESCALER_SUPPORTED"] is True
    assert tags["TIMESTAMP_SUPPORTED"] == [1, "SIZE_WORD", "UNIT_10MS", {"TIMESTAMP_FIXED": True}]
    assert tags["EVENT"] == [
        [e.name, e.short_name, e.number, "DAQ", daq.EVENT_MAX_LISTS, e.cycle, e.unit, e.priority]
        for e in daq.EVENTS
    ]
    proto = next(item["PROTOCOL_LAYER"] for item in xcp if "PROTOCOL_LAYER" in item)
    assert {"FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT", "ALLOC_ODT_ENTRY", "GET_DAQ_CLOCK",
            "GET_DAQ_PROCESSOR_INFO", "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO",
            "GET_DAQ_LIST_MODE"} <= set(proto[12]["OPTIONAL_CMD"])  # fmt: skip
