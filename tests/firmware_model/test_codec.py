"""firmware_model.codec and e2e, bit-for-bit against cantools and the DBC."""

from __future__ import annotations

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from firmware_model import codec, e2e

DB = dbc.load()

# (message name, pack, unpack, NamedTuple type, field -> DBC signal name)
FRAMES = [
    (
        "PLANT_FEEDBACK",
        codec.plant_feedback_pack,
        codec.plant_feedback_unpack,
        codec.PlantFeedback,
        {
            "crc": "Crc",
            "alive_counter": "AliveCounter",
            "valve_timeout": "ValveTimeout",
            "hard_stop_contact": "HardStopContact",
            "experiment_mismatch": "ExperimentMismatch",
            "rod_position": "RodPosition",
            "pressure_a": "PressureA",
            "pressure_b": "PressureB",
        },
    ),
    (
        "VALVE_COMMAND",
        codec.valve_command_pack,
        codec.valve_command_unpack,
        codec.ValveCommand,
        {
            "crc": "Crc",
            "alive_counter": "AliveCounter",
            "valve_voltage": "ValveVoltage",
            "excitation_applied": "ExcitationApplied",
        },
    ),
    (
        "EXCITATION",
        codec.excitation_pack,
        codec.excitation_unpack,
        codec.Excitation,
        {"crc": "Crc", "alive_counter": "AliveCounter", "excitation_voltage": "ExcitationVoltage"},
    ),
    (
        "SETPOINT",
        codec.setpoint_pack,
        codec.setpoint_unpack,
        codec.Setpoint,
        {
            "crc": "Crc",
            "alive_counter": "AliveCounter",
            "enable": "Enable",
            "trial_start": "TrialStart",
            "controller_select": "ControllerSelect",
            "position_setpoint": "PositionSetpoint",
        },
    ),
    (
        "CONTROLLER_STATUS",
        codec.controller_status_pack,
        codec.controller_status_unpack,
        codec.ControllerStatus,
        {
            "crc": "Crc",
            "alive_counter": "AliveCounter",
            "node_state": "NodeState",
            "active_controller": "ActiveController",
            "fault_flags": "FaultFlags",
            "tracking_error": "TrackingError",
            "rejected_frames": "RejectedFrames",
            "timeout_count": "TimeoutCount",
            "overrun_count": "OverrunCount",
        },
    ),
    (
        "CONTROLLER_TIMING",
        codec.controller_timing_pack,
        codec.controller_timing_unpack,
        codec.ControllerTiming,
        {
            "crc": "Crc",
            "alive_counter": "AliveCounter",
            "trigger": "Trigger",
            "period_error_p99": "PeriodErrorP99",
            "period_error_max": "PeriodErrorMax",
            "reply_latency_p99": "ReplyLatencyP99",
            "late_frames": "LateFrames",
            "missing_frames": "MissingFrames",
        },
    ),
]


def _field_range(sig) -> tuple[int, int]:  # noqa: ANN001
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


@pytest.mark.parametrize("name,pack,unpack,cls,fields", FRAMES, ids=[f[0] for f in FRAMES])
def test_pack_and_unpack_equal_cantools_raw_over_the_full_field_width(
    name,
    pack,
    unpack,
    cls,
    fields,  # noqa: ANN001
) -> None:
    msg = DB.get_message_by_name(name)
    sigs = {s.name: s for s in msg.signals}
    assert set(fields.values()) == set(sigs), "codec fields cover exactly the DBC signals"
    rng = random.Random(name)
    for k in range(3000):
        raw = {}
        for f, s in fields.items():
            lo, hi = _field_range(sigs[s])
            raw[f] = lo if k == 0 else hi if k == 1 else rng.randint(lo, hi)
        ours = pack(cls(**raw))
        theirs = msg.encode({fields[f]: v for f, v in raw.items()}, scaling=False, strict=False)
        assert ours == theirs, raw
        assert unpack(ours) == cls(**raw)
        dec = msg.decode(theirs, scaling=False, decode_choices=False)
        assert unpack(theirs)._asdict() == {f: dec[s] for f, s in fields.items()}


def test_frame_ids_and_lengths_match_the_dbc() -> None:
    for name, fid, length in [
        ("PLANT_FEEDBACK", codec.PLANT_FEEDBACK_FRAME_ID, codec.PLANT_FEEDBACK_LENGTH),
        ("VALVE_COMMAND", codec.VALVE_COMMAND_FRAME_ID, codec.VALVE_COMMAND_LENGTH),
        ("SETPOINT", codec.SETPOINT_FRAME_ID, codec.SETPOINT_LENGTH),
        ("CONTROLLER_STATUS", codec.CONTROLLER_STATUS_FRAME_ID, codec.CONTROLLER_STATUS_LENGTH),
    ]:
        m = DB.get_message_by_name(name)
        assert (m.frame_id, m.length) == (fid, length)
        assert m.dbc.attributes["E2EDataId"].value == fid


def test_is_in_range_helpers_match_the_dbc_min_max() -> None:
    cases = [
        ("PLANT_FEEDBACK", "RodPosition", codec.plant_feedback_rod_position_is_in_range),
        ("PLANT_FEEDBACK", "PressureA", codec.plant_feedback_pressure_a_is_in_range),
        ("PLANT_FEEDBACK", "PressureB", codec.plant_feedback_pressure_b_is_in_range),
        ("VALVE_COMMAND", "ValveVoltage", codec.valve_command_valve_voltage_is_in_range),
        ("EXCITATION", "ExcitationVoltage", codec.excitation_excitation_voltage_is_in_range),
        ("SETPOINT", "ControllerSelect", codec.setpoint_controller_select_is_in_range),
        ("SETPOINT", "PositionSetpoint", codec.setpoint_position_setpoint_is_in_range),
        ("CONTROLLER_STATUS", "NodeState", codec.controller_status_node_state_is_in_range),
        (
            "CONTROLLER_STATUS",
            "ActiveController",
            codec.controller_status_active_controller_is_in_range,
        ),
    ]
    for mname, sname, fn in cases:
        sig = DB.get_message_by_name(mname).get_signal_by_name(sname)
        lo, hi = _field_range(sig)
        for raw in range(lo, hi + 1, max(1, (hi - lo) // 5000)):
            phys = raw * sig.scale + sig.offset
            inside = sig.minimum - 1e-12 <= phys <= sig.maximum + 1e-12
            assert fn(raw) == inside, (sname, raw)


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8), st.integers(0, 15))
def test_protect_then_check_accepts_and_keeps_the_signal_nibble(
    data_id: int, payload: bytes, counter: int
) -> None:
    buf = bytearray(payload)
    high = buf[1] & 0xF0
    e2e.protect(data_id, buf, counter)
    assert buf[1] == high | counter
    assert e2e.check(data_id, buf)
    assert buf[2:] == payload[2:]


@given(st.binary(min_size=2, max_size=8), st.data())
def test_every_single_and_double_bit_error_is_detected(payload: bytes, data) -> None:  # noqa: ANN001
    buf = bytearray(payload)
    e2e.protect(0x100, buf, 3)
    nbits = 8 * len(buf)
    i = data.draw(st.integers(0, nbits - 1))
    j = data.draw(st.integers(0, nbits - 1))
    bad = bytearray(buf)
    bad[i // 8] ^= 1 << (i % 8)
    if j != i:
        bad[j // 8] ^= 1 << (j % 8)
    assert not e2e.check(0x100, bad)


def test_crc8_is_sae_j1850_over_the_data_id_then_bytes_1_on() -> None:
    # SAE J1850 check value: CRC of b"123456789" is 0x4B
    def j1850(bs: bytes) -> int:
        crc = 0xFF
        for b in bs:
            crc ^= b
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc ^ 0xFF

    assert j1850(b"123456789") == 0x4B
    frame = bytes([0, 0x12, 0x34, 0x56])
    assert e2e.crc8(0x0110, frame) == j1850(bytes([0x10, 0x01, 0x12, 0x34, 0x56]))


def test_wrong_data_id_fails_the_check() -> None:
    buf = bytearray(8)
    e2e.protect(0x100, buf, 1)
    assert not e2e.check(0x120, buf)
