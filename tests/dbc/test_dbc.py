"""dbc/pneubench.dbc: loads strictly, documents every signal, dumps cleanly."""

from __future__ import annotations

import subprocess
import sys

import cantools
import pytest

import dbc

CYCLIC = ("PLANT_FEEDBACK", "VALVE_COMMAND", "SETPOINT", "CONTROLLER_STATUS", "EXPERIMENT")


def test_loads_in_strict_mode() -> None:
    db = cantools.database.load_file(str(dbc.DBC_PATH), database_format="dbc", strict=True)
    names = {m.name for m in db.messages}
    assert names == set(CYCLIC) | {
        "CONTROLLER_TIMING",
        "EXCITATION",
        "EXPERIMENT_INFO",
        "XCP_MASTER",
        "XCP_SLAVE",
    }


def test_every_signal_has_unit_min_and_max() -> None:
    for msg in dbc.load().messages:
        for sig in msg.signals:
            assert sig.unit, f"{msg.name}.{sig.name} has no unit"
            assert sig.minimum is not None and sig.maximum is not None, f"{msg.name}.{sig.name}"
            assert sig.minimum < sig.maximum


def test_signal_ranges_fit_their_fields() -> None:
    for msg in dbc.load().messages:
        for sig in msg.signals:
            lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
            hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
            raw_lo = (sig.minimum - sig.offset) / sig.scale
            raw_hi = (sig.maximum - sig.offset) / sig.scale
            assert lo - 1e-6 <= raw_lo and raw_hi <= hi + 1e-6, f"{msg.name}.{sig.name}"


def test_cyclic_messages_carry_cycle_time_data_id_crc_and_counter() -> None:
    db = dbc.load()
    for name in CYCLIC:
        msg = db.get_message_by_name(name)
        assert msg.cycle_time == 10, name
        assert msg.dbc.attributes["E2EDataId"].value == msg.frame_id
        crc = msg.get_signal_by_name("Crc")
        cnt = msg.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length) == (0, 8)
        assert (cnt.start, cnt.length) == (8, 4)


def test_timing_message_is_protected_and_once_a_second() -> None:
    msg = dbc.load().get_message_by_name("CONTROLLER_TIMING")
    assert msg.cycle_time == 1000
    assert msg.dbc.attributes["E2EDataId"].value == msg.frame_id
    assert (msg.get_signal_by_name("Crc").start, msg.get_signal_by_name("Crc").length) == (0, 8)
    cnt = msg.get_signal_by_name("AliveCounter")
    assert (cnt.start, cnt.length) == (8, 4)


def test_experiment_info_is_protected_and_multiplexed_by_item() -> None:
    msg = dbc.load().get_message_by_name("EXPERIMENT_INFO")
    assert msg.dbc.attributes["E2EDataId"].value == msg.frame_id
    assert msg.is_multiplexed()
    # the name's chunks share one signal over items 1..8 (extended multiplexing)
    for item in range(1, 9):
        data = msg.encode({"Crc": 0, "AliveCounter": 0, "Item": item, "NameChars": 0x41})
        assert msg.decode(data)["NameChars"] == 0x41


def test_frame_id_constants_match() -> None:
    db = dbc.load()
    assert db.get_message_by_name("PLANT_FEEDBACK").frame_id == dbc.PLANT_FEEDBACK_ID
    assert db.get_message_by_name("VALVE_COMMAND").frame_id == dbc.VALVE_COMMAND_ID
    assert db.get_message_by_name("SETPOINT").frame_id == dbc.SETPOINT_ID
    assert db.get_message_by_name("CONTROLLER_STATUS").frame_id == dbc.CONTROLLER_STATUS_ID
    assert db.get_message_by_name("CONTROLLER_TIMING").frame_id == dbc.CONTROLLER_TIMING_ID
    assert db.get_message_by_name("XCP_MASTER").frame_id == dbc.XCP_MASTER_ID
    assert db.get_message_by_name("XCP_SLAVE").frame_id == dbc.XCP_SLAVE_ID


@pytest.mark.slow
def test_cantools_dump_runs_cleanly() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(dbc.DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    for name in CYCLIC:
        assert name in r.stdout
    assert "Traceback" not in r.stdout
