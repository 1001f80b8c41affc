"""The firmware's (and the plant's) dependency-free constants equal the protocol layer's.

The MCU cannot read the DBC, so firmware_model keeps its own frame ids, value
codes, fault bits, period and CRCs; each is a deliberate twin, checked here.
"""

from __future__ import annotations

import zlib

from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import e2e as dbc_e2e
from dbc.enums import Controller, FaultFlag, NodeState, Trigger
from firmware_model import codec, controllers, e2e, node, nvm
from sim_bridge import plant


def test_frame_ids_lengths_and_data_ids() -> None:
    for frame_id, fw_id, fw_len in (
        (dbc.PLANT_FEEDBACK_ID, codec.PLANT_FEEDBACK_FRAME_ID, codec.PLANT_FEEDBACK_LENGTH),
        (dbc.VALVE_COMMAND_ID, codec.VALVE_COMMAND_FRAME_ID, codec.VALVE_COMMAND_LENGTH),
        (dbc.SETPOINT_ID, codec.SETPOINT_FRAME_ID, codec.SETPOINT_LENGTH),
        (dbc.EXCITATION_ID, codec.EXCITATION_FRAME_ID, codec.EXCITATION_LENGTH),
        (
            dbc.CONTROLLER_STATUS_ID,
            codec.CONTROLLER_STATUS_FRAME_ID,
            codec.CONTROLLER_STATUS_LENGTH,
        ),
        (
            dbc.CONTROLLER_TIMING_ID,
            codec.CONTROLLER_TIMING_FRAME_ID,
            codec.CONTROLLER_TIMING_LENGTH,
        ),
    ):
        assert fw_id == frame_id
        assert fw_len == dbc.load().get_message_by_frame_id(frame_id).length
        assert dbc.e2e_data_id(frame_id) == frame_id  # the firmware uses the id as data id


def test_value_codes() -> None:
    assert {n: getattr(node, f"STATE_{n}") for n in NodeState.__members__} == {
        s.name: s.value for s in NodeState
    }
    assert node.STATE_NAMES == tuple(s.name for s in sorted(NodeState))
    assert {
        "ILC": controllers.CTRL_ILC,
        "PID": controllers.CTRL_PID,
        "LEARNING_ILC": controllers.CTRL_LEARNING_ILC,
        "IT2_FUZZY": controllers.CTRL_IT2_FUZZY,
        "TS_OBSERVER": controllers.CTRL_TS_OBSERVER,
    } == {c.name: c.value for c in Controller}
    assert codec.CONTROLLER_SELECT_RAW_MAX == max(Controller)
    assert codec.NODE_STATE_RAW_MAX == max(NodeState)
    assert {t.name: t.value for t in Trigger} == {"TIMER": 0, "FRAME": 1}


def test_fault_bits() -> None:
    for name, flag in FaultFlag.__members__.items():
        assert getattr(codec, f"FAULT_{name}") == flag


def test_period() -> None:
    assert controllers.PERIOD_HZ * dbc.PERIOD_S == 1.0
    assert plant.PERIOD_S == dbc.PERIOD_S


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_crc8_equals_the_protocol_layers(data_id: int, payload: bytes) -> None:
    assert e2e.crc8(data_id, payload) == dbc_e2e.crc8(data_id, payload)


@given(st.binary(max_size=300), st.integers(0, 0xFFFF_FFFF))
def test_nvm_crc32_equals_zlib(data: bytes, start: int) -> None:
    assert nvm.crc32(data) == zlib.crc32(data)
    assert nvm.crc32(data, start) == zlib.crc32(data, start)


def _frame(counter: int, value: int, corrupt: bool, short: bool) -> bytes:
    data = bytearray(4)
    data[2] = value
    dbc_e2e.protect(dbc.VALVE_COMMAND_ID, data, counter)
    if corrupt:
        data[3] ^= 0x10
    return bytes(data[:3] if short else data)


_periods = st.lists(
    st.tuples(
        st.booleans(),  # the receiver's timeout expires before this period
        st.lists(
            st.builds(
                _frame,
                st.integers(0, 15),
                st.integers(0, 3),
                st.booleans(),
                st.booleans(),
            ),
            max_size=4,
        ),
    ),
    max_size=40,
)


@given(_periods)
def test_the_firmware_receiver_decides_as_the_protocol_layers(periods) -> None:
    """Same frames, same periods, same timeouts: the same frames accepted and refused, by reason."""
    host = dbc_e2e.Receiver(dbc.VALVE_COMMAND_ID, 4)
    fw = e2e.Receiver(codec.VALVE_COMMAND_FRAME_ID, codec.VALVE_COMMAND_LENGTH)
    assert fw.sync == host.sync == e2e.SYNC_POWER_ON == dbc_e2e.SYNC_POWER_ON
    assert (e2e.SYNC_NO_DATA, e2e.SYNC_OK) == (dbc_e2e.SYNC_NO_DATA, dbc_e2e.SYNC_OK)
    assert e2e.COUNTER_MAX_DELTA == dbc_e2e.MAX_DELTA_COUNTER
    for lost, frames in periods:
        if lost:
            host.lost()
            fw.lost()
        h_acc, h_ref = host.period(frames)
        f_acc, f_ref = fw.period(frames)
        assert f_acc == h_acc
        assert [dbc_e2e.REASONS[r] for r in f_ref] == h_ref
        assert fw.sync == host.sync
    assert node.REJECT_REASONS[: len(dbc_e2e.REASONS)] == dbc_e2e.REASONS
