"""The firmware's frame codec: raw pack/unpack of the bench's frames, written as MCU code is.

A deliberate twin of the protocol layer (:mod:`dbc`): the MCU cannot load a
DBC, so its frame ids, lengths, ranges and layouts are constants here, named
like the C that ``cantools generate_c_source`` writes: ``<msg>_pack`` /
``<msg>_unpack`` on raw integers only (the MCU never sees a float),
``<msg>_<sig>_is_in_range`` against the DBC's [min, max].  The whole set is
kept, as the generated C has it, though the node itself packs only what it
sends and unpacks only what it receives; tests/firmware_model/test_codec.py proves every
function bit-for-bit equal to cantools over every signal's full field width,
and tests/firmware_model/test_protocol_twin.py the constants equal to the protocol layer's.

Pack masks every raw value to its field width (two's complement for signed
fields), as the generated C does; unpack sign-extends signed fields.

Rounding: physical -> raw happens only on the host (``dbc.codec``, cantools'
rule: round half to even on the double quotient).  Integer views the firmware
uses: rod position and setpoint in micrometres are ``raw - 1000``; the valve
voltage raw value is millivolts; the tracking error raw value is 10 um.

Pure: standard library only.
"""

from __future__ import annotations

from typing import NamedTuple

PLANT_FEEDBACK_FRAME_ID = 0x100
VALVE_COMMAND_FRAME_ID = 0x110
SETPOINT_FRAME_ID = 0x120
EXCITATION_FRAME_ID = 0x121
CONTROLLER_STATUS_FRAME_ID = 0x130
CONTROLLER_TIMING_FRAME_ID = 0x131

PLANT_FEEDBACK_LENGTH = 8
VALVE_COMMAND_LENGTH = 4
SETPOINT_LENGTH = 8
EXCITATION_LENGTH = 4
CONTROLLER_STATUS_LENGTH = 8
CONTROLLER_TIMING_LENGTH = 8

POSITION_OFFSET_UM = 1000
"""RodPosition / PositionSetpoint: um = raw - 1000 (offset -0.001 m, factor 1 um)."""

# raw [min, max] of the DBC's physical [min, max]
ROD_POSITION_RAW_MAX = 202_000
PRESSURE_RAW_MAX = 16_000
VALVE_VOLTAGE_RAW_MIN = -12_000
VALVE_VOLTAGE_RAW_MAX = 12_000
CONTROLLER_SELECT_RAW_MAX = 4
EXCITATION_VOLTAGE_RAW_MIN = -12_000
EXCITATION_VOLTAGE_RAW_MAX = 12_000
NODE_STATE_RAW_MAX = 4
TRACKING_ERROR_RAW_MIN = -32_768
TRACKING_ERROR_RAW_MAX = 32_767
# CONTROLLER_STATUS.FaultFlags bits (the DBC's BitNames attribute of the signal)
FAULT_FB_TIMEOUT = 1 << 0
FAULT_SP_TIMEOUT = 1 << 1
FAULT_NVM_DEFAULTS = 1 << 2  # owned by the calibration side
FAULT_CAL_REJECTED = 1 << 3  # owned by the calibration side
FAULT_OVERRUN = 1 << 4
FAULT_LEARNING_FROZEN = 1 << 5
FAULT_PARAMS_INVALID = 1 << 6
TIMING_P99_RAW_MAX = 1023  # PeriodErrorP99, ReplyLatencyP99: 10 us units
TIMING_MAX_RAW_MAX = 4095  # PeriodErrorMax: 10 us units


class PlantFeedback(NamedTuple):
    """PLANT_FEEDBACK (0x100, 8 bytes), raw values."""

    crc: int
    alive_counter: int
    valve_timeout: int
    hard_stop_contact: int
    rod_position: int
    pressure_a: int
    pressure_b: int
    experiment_mismatch: int = 0


class ValveCommand(NamedTuple):
    """VALVE_COMMAND (0x110, 4 bytes), raw values (valve_voltage in mV, signed)."""

    crc: int
    alive_counter: int
    valve_voltage: int
    excitation_applied: int = 0


class Setpoint(NamedTuple):
    """SETPOINT (0x120, 8 bytes), raw values."""

    crc: int
    alive_counter: int
    enable: int
    trial_start: int
    controller_select: int
    position_setpoint: int


class Excitation(NamedTuple):
    """EXCITATION (0x121, 4 bytes), raw values (excitation_voltage in mV, signed)."""

    crc: int
    alive_counter: int
    excitation_voltage: int


class ControllerStatus(NamedTuple):
    """CONTROLLER_STATUS (0x130, 8 bytes), raw values (tracking_error signed, 10 um)."""

    crc: int
    alive_counter: int
    node_state: int
    active_controller: int
    fault_flags: int
    tracking_error: int
    rejected_frames: int
    timeout_count: int
    overrun_count: int


class ControllerTiming(NamedTuple):
    """CONTROLLER_TIMING (0x131, 8 bytes), raw values (times in 10 us)."""

    crc: int
    alive_counter: int
    trigger: int
    period_error_p99: int
    period_error_max: int
    reply_latency_p99: int
    late_frames: int
    missing_frames: int


# ---------------------------------------------------------------- PLANT_FEEDBACK
def plant_feedback_pack(msg: PlantFeedback) -> bytes:
    """Pack raw values into the 8-byte payload (fields masked to their widths)."""
    v = (
        (msg.crc & 0xFF)
        | (msg.alive_counter & 0xF) << 8
        | (msg.valve_timeout & 0x1) << 12
        | (msg.hard_stop_contact & 0x1) << 13
        | (msg.experiment_mismatch & 0x1) << 14
        | (msg.rod_position & 0xFFFFF) << 16
        | (msg.pressure_a & 0x3FFF) << 36
        | (msg.pressure_b & 0x3FFF) << 50
    )
    return v.to_bytes(8, "little")


def plant_feedback_unpack(data: bytes | bytearray) -> PlantFeedback:
    """Unpack the first 8 bytes of ``data`` (the caller checks the length)."""
    v = int.from_bytes(data[:8], "little")
    return PlantFeedback(
        v & 0xFF,
        (v >> 8) & 0xF,
        (v >> 12) & 0x1,
        (v >> 13) & 0x1,
        (v >> 16) & 0xFFFFF,
        (v >> 36) & 0x3FFF,
        (v >> 50) & 0x3FFF,
        (v >> 14) & 0x1,
    )


def plant_feedback_rod_position_is_in_range(raw: int) -> bool:
    return 0 <= raw <= ROD_POSITION_RAW_MAX


def plant_feedback_pressure_a_is_in_range(raw: int) -> bool:
    return 0 <= raw <= PRESSURE_RAW_MAX


def plant_feedback_pressure_b_is_in_range(raw: int) -> bool:
    return 0 <= raw <= PRESSURE_RAW_MAX


# ---------------------------------------------------------------- VALVE_COMMAND
def valve_command_pack(msg: ValveCommand) -> bytes:
    """Pack raw values into the 4-byte payload (valve_voltage two's complement)."""
    v = (
        (msg.crc & 0xFF)
        | (msg.alive_counter & 0xF) << 8
        | (msg.excitation_applied & 0x1) << 12
        | (msg.valve_voltage & 0xFFFF) << 16
    )
    return v.to_bytes(4, "little")


def valve_command_unpack(data: bytes | bytearray) -> ValveCommand:
    """Unpack the first 4 bytes of ``data``; valve_voltage sign-extended."""
    v = int.from_bytes(data[:4], "little")
    volt = (v >> 16) & 0xFFFF
    return ValveCommand(
        v & 0xFF,
        (v >> 8) & 0xF,
        volt - 0x10000 if volt & 0x8000 else volt,
        (v >> 12) & 0x1,
    )


def valve_command_valve_voltage_is_in_range(raw: int) -> bool:
    return VALVE_VOLTAGE_RAW_MIN <= raw <= VALVE_VOLTAGE_RAW_MAX


# ---------------------------------------------------------------- SETPOINT
def setpoint_pack(msg: Setpoint) -> bytes:
    """Pack raw values into the 8-byte payload."""
    v = (
        (msg.crc & 0xFF)
        | (msg.alive_counter & 0xF) << 8
        | (msg.enable & 0x1) << 12
        | (msg.trial_start & 0x1) << 13
        | (msg.controller_select & 0xF) << 16
        | (msg.position_setpoint & 0xFFFFF) << 20
    )
    return v.to_bytes(8, "little")


def setpoint_unpack(data: bytes | bytearray) -> Setpoint:
    """Unpack the first 8 bytes of ``data``."""
    v = int.from_bytes(data[:8], "little")
    return Setpoint(
        v & 0xFF,
        (v >> 8) & 0xF,
        (v >> 12) & 0x1,
        (v >> 13) & 0x1,
        (v >> 16) & 0xF,
        (v >> 20) & 0xFFFFF,
    )


def setpoint_controller_select_is_in_range(raw: int) -> bool:
    return 0 <= raw <= CONTROLLER_SELECT_RAW_MAX


def setpoint_position_setpoint_is_in_range(raw: int) -> bool:
    return 0 <= raw <= ROD_POSITION_RAW_MAX


# ---------------------------------------------------------------- EXCITATION
def excitation_pack(msg: Excitation) -> bytes:
    """Pack raw values into the 4-byte payload (excitation_voltage two's complement)."""
    v = (msg.crc & 0xFF) | (msg.alive_counter & 0xF) << 8 | (msg.excitation_voltage & 0xFFFF) << 16
    return v.to_bytes(4, "little")


def excitation_unpack(data: bytes | bytearray) -> Excitation:
    """Unpack the first 4 bytes of ``data``; excitation_voltage sign-extended."""
    v = int.from_bytes(data[:4], "little")
    volt = (v >> 16) & 0xFFFF
    return Excitation(v & 0xFF, (v >> 8) & 0xF, volt - 0x10000 if volt & 0x8000 else volt)


def excitation_excitation_voltage_is_in_range(raw: int) -> bool:
    return EXCITATION_VOLTAGE_RAW_MIN <= raw <= EXCITATION_VOLTAGE_RAW_MAX


# ---------------------------------------------------------------- CONTROLLER_STATUS
def controller_status_pack(msg: ControllerStatus) -> bytes:
    """Pack raw values into the 8-byte payload (tracking_error two's complement)."""
    v = (
        (msg.crc & 0xFF)
        | (msg.alive_counter & 0xF) << 8
        | (msg.node_state & 0xF) << 12
        | (msg.active_controller & 0xF) << 16
        | (msg.fault_flags & 0xFF) << 20
        | (msg.tracking_error & 0xFFFF) << 28
        | (msg.rejected_frames & 0xFF) << 44
        | (msg.timeout_count & 0x3F) << 52
        | (msg.overrun_count & 0x3F) << 58
    )
    return v.to_bytes(8, "little")


def controller_status_unpack(data: bytes | bytearray) -> ControllerStatus:
    """Unpack the first 8 bytes of ``data``; tracking_error sign-extended."""
    v = int.from_bytes(data[:8], "little")
    te = (v >> 28) & 0xFFFF
    return ControllerStatus(
        v & 0xFF,
        (v >> 8) & 0xF,
        (v >> 12) & 0xF,
        (v >> 16) & 0xF,
        (v >> 20) & 0xFF,
        te - 0x10000 if te & 0x8000 else te,
        (v >> 44) & 0xFF,
        (v >> 52) & 0x3F,
        (v >> 58) & 0x3F,
    )


def controller_status_node_state_is_in_range(raw: int) -> bool:
    return 0 <= raw <= NODE_STATE_RAW_MAX


def controller_status_active_controller_is_in_range(raw: int) -> bool:
    return 0 <= raw <= CONTROLLER_SELECT_RAW_MAX


# ---------------------------------------------------------------- CONTROLLER_TIMING
def controller_timing_pack(msg: ControllerTiming) -> bytes:
    """Pack raw values into the 8-byte payload."""
    v = (
        (msg.crc & 0xFF)
        | (msg.alive_counter & 0xF) << 8
        | (msg.trigger & 0x1) << 12
        | (msg.period_error_p99 & 0x3FF) << 16
        | (msg.period_error_max & 0xFFF) << 26
        | (msg.reply_latency_p99 & 0x3FF) << 38
        | (msg.late_frames & 0xFF) << 48
        | (msg.missing_frames & 0xFF) << 56
    )
    return v.to_bytes(8, "little")


def controller_timing_unpack(data: bytes | bytearray) -> ControllerTiming:
    """Unpack the first 8 bytes of ``data``."""
    v = int.from_bytes(data[:8], "little")
    return ControllerTiming(
        v & 0xFF,
        (v >> 8) & 0xF,
        (v >> 12) & 0x1,
        (v >> 16) & 0x3FF,
        (v >> 26) & 0xFFF,
        (v >> 38) & 0x3FF,
        (v >> 48) & 0xFF,
        (v >> 56) & 0xFF,
    )
