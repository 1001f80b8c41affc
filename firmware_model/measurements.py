"""Measurement table: the single source of every internal variable XCP DAQ can read.

Each row names one variable of the firmware as it lives in its measurable
memory: address, C type, physical scaling, unit, where the node keeps it and a
description.  Everything else is derived from this table: the snapshot image
below (:func:`sample`), the C build's sampler (``firmware_c/generated/fw_meas.c``,
:mod:`firmware_c.codegen`), the A2L MEASUREMENTs (``pneubench a2l``) and the
list in docs/measurement.md.

Two regions, both read-only to XCP:

* ``MEAS_BASE_ADDR .. + MEAS_SIZE``: the node's variables, a RAM block the
  control task fills at its end (:func:`sample`), one field per row in table
  order, natural alignment, little-endian, padding zero.  The DAQ samples
  this block at the event, so a DAQ sample is one tick's state, taken after
  the tick's calibration swap and control step: never half before and half
  after a commit.
* ``STATUS_ADDR .. + STATUS_SIZE``: the calibration's commit status block
  (:meth:`firmware_model.calibration.Calibration.status_image`), read by the
  host to explain a commit and measurable like the rest.

Scaling: ``physical = raw * scale_num / scale_den`` (micrometres to m,
microvolts to V, microseconds to s; counts, states and flags as they are).
``source`` is the variable's path in the node, the same in the model
(attributes, ``a.b[i]``) and in the C (``fw_node_t`` fields, ``n->a.b[i]``):
where it passes through ``None`` (the model's ``timing`` without task timing
on) the sample is 0, as the C's zeroed struct reads.

Pure: standard library only, integers only.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from firmware_model.calibration import STATUS_SIZE
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE

MEAS_BASE_ADDR = 0x2000_3000
"""Address of the node's measurement block (RAM, after the calibration and status blocks)."""
STATUS_ADDR = 0x2000_2000
"""Address of the read-only commit status block (the XCP slave's memory map)."""
if CAL_BASE_ADDR + CAL_SIZE > STATUS_ADDR:  # pragma: no cover - guards future table growth
    raise ImportError("calibration image overlaps the XCP status block")

REGION_NODE = "node"
REGION_STATUS = "status"

_CTYPES: dict[str, str] = {
    # name: struct code
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
}


@dataclass(frozen=True, slots=True)
class MeasDef:
    """One measurable variable."""

    name: str
    region: str
    offset: int
    """Byte offset in its region."""
    ctype: str
    scale_num: int
    scale_den: int
    unit: str
    source: str | None
    """Path in the node (model and C alike); None for the status block's fields."""
    description: str

    @property
    def size(self) -> int:
        return struct.calcsize("<" + _CTYPES[self.ctype])

    @property
    def fmt(self) -> str:
        return "<" + _CTYPES[self.ctype]

    @property
    def address(self) -> int:
        base = MEAS_BASE_ADDR if self.region == REGION_NODE else STATUS_ADDR
        return base + self.offset


_Row = tuple[str, str, int, int, str, "str | None", str]


def _layout(region: str, rows: list[_Row]) -> tuple[MeasDef, ...]:
    """Assign offsets in table order with natural alignment, as a C struct would."""
    out: list[MeasDef] = []
    offset = 0
    for name, ctype, num, den, unit, source, desc in rows:
        size = struct.calcsize("<" + _CTYPES[ctype])
        offset = (offset + size - 1) // size * size
        out.append(MeasDef(name, region, offset, ctype, num, den, unit, source, desc))
        offset += size
    return tuple(out)


UM = 1_000_000  # micrometres (or microvolts, microseconds) per unit
# name, ctype, scale_num, scale_den, unit, source in the node, description
_NODE_ROWS: list[_Row] = [
    ("error_um", "int32", 1, UM, "m", "e_um",
     "Tracking error e = setpoint - position the active law saw at its last step"),
    ("law_output_uv", "int32", 1, UM, "V", "u_uv",
     "The active law's output before the excitation is added and the command is rounded "
     "to mV (each law clamps it to +-u_max itself)"),
    ("valve_command_mv", "int16", 1, 1000, "V", "u_mv",
     "VALVE_COMMAND sent this tick: law output plus excitation, saturated, in mV"),
    ("position_um", "int32", 1, UM, "m", "pos_um", "Newest valid rod position"),
    ("setpoint_um", "int32", 1, UM, "m", "sp_um", "Newest valid position setpoint"),
    ("excitation_uv", "int32", 1, UM, "V", "exc_uv",
     "Identification excitation added to the law's output while fresh (0 otherwise)"),
    ("ilc_memory_uv", "int32", 1, UM, "V", "ilc.u_uv",
     "ILC eq. 58 memory term u[n-1]: its last (saturated) output, kept by (1 - alpha)"),
    ("ilc_e_prev_um", "int32", 1, UM, "m", "ilc.e_prev_um",
     "ILC eq. 58 memory term e[n-1]: the error of its last step"),
    ("pid_p_uv", "int32", 1, UM, "V", "pid.p_uv", "PID eq. 60 proportional term Kp e"),
    ("pid_integrator_uv", "int32", 1, UM, "V", "pid.i_uv",
     "PID eq. 60 integral term I (clamped to +-pid_i_limit; frozen while the output "
     "saturates in the error's direction)"),
    ("pid_d_uv", "int32", 1, UM, "V", "pid.d_uv", "PID eq. 60 filtered derivative term D"),
    ("lilc_ff_uv", "int32", 1, UM, "V", "lilc.ff_uv",
     "Learning ILC feedforward uff[i] of this sample: the stored trial, read out sample by "
     "sample"),
    ("lilc_sample", "int32", 1, 1, "samples", "lilc.idx",
     "Learning ILC sample index i in the trial (-1: no trial in progress)"),
    ("lilc_sat_count", "int32", 1, 1, "samples", "lilc.sat_count",
     "Learning ILC samples of this trial at the valve's limit"),
    ("lilc_trials", "uint32", 1, 1, "count", "lilc.trials", "Learning ILC trials started"),
    ("lilc_updates", "uint32", 1, 1, "count", "lilc.updates",
     "Learning ILC updates of the stored trial (valid trials learned from)"),
    ("lilc_frozen", "uint32", 1, 1, "count", "lilc.frozen",
     "Learning ILC trials not learned from (invalid, cut short or abandoned)"),
    ("lilc_trial_valid", "uint8", 1, 1, "flag", "lilc.cur_valid",
     "Learning ILC: 1 while the trial in progress may still update the stored trial"),
    ("it2_e_prev_um", "int32", 1, UM, "m", "it2.e_prev_um",
     "IT2 T-S fuzzy eq. 61 memory term x[n-1]"),
    ("node_state", "uint8", 1, 1, "enum", "state",
     "State machine: 0 INIT, 1 READY, 2 RUN, 3 SAFE, 4 FAULT"),
    ("active_controller", "uint8", 1, 1, "enum", "active_controller",
     "Law in control (ControllerSelect: 0 ILC, 1 PID, 2 learning ILC, 3 IT2, 4 T-S observer)"),
    ("controller_select", "uint8", 1, 1, "enum", "select", "Law the newest SETPOINT selects"),
    ("enable", "uint8", 1, 1, "flag", "enable", "Enable bit of the newest SETPOINT"),
    ("fault_flags", "uint8", 1, 1, "flags", "fault_flags",
     "CONTROLLER_STATUS.FaultFlags of this tick (bits as the DBC's)"),
    ("feedback_age", "uint8", 1, 1, "periods", "fb_age",
     "Periods since the last valid PLANT_FEEDBACK (saturates at 255)"),
    ("setpoint_age", "uint8", 1, 1, "periods", "sp_age",
     "Periods since the last valid SETPOINT (saturates at 255)"),
    ("valid_run", "uint32", 1, 1, "periods", "valid_run",
     "Consecutive periods with valid feedback and none refused (saturates at 255)"),
    ("rejected_length", "uint32", 1, 1, "count", "rejections[0]",
     "Frames refused by the E2E check: wrong length"),
    ("rejected_crc", "uint32", 1, 1, "count", "rejections[1]",
     "Frames refused by the E2E check: CRC-8 mismatch"),
    ("rejected_counter", "uint32", 1, 1, "count", "rejections[2]",
     "Frames refused by the E2E check: alive counter (repeated, ahead, behind, voided)"),
    ("rejected_range", "uint32", 1, 1, "count", "rejections[3]",
     "Frames refused: a signal outside its range"),
    ("rejected_rate", "uint32", 1, 1, "count", "rejections[4]",
     "PLANT_FEEDBACK refused: implausible position change"),
    ("timeout_count", "uint8", 1, 1, "count", "timeout_count",
     "Feedback timeouts that put the node into SAFE (saturates at 63)"),
    ("ignored_frames", "uint32", 1, 1, "count", "ignored_frames",
     "Frames of other ids the node took from its driver and ignored (XCP among them)"),
    ("ticks", "uint32", 1, 1, "count", "ticks", "Control ticks run since power-on"),
    ("overrun_count", "uint8", 1, 1, "count", "overrun_count",
     "Ticks that started late (saturates at 63)"),
    ("timing_p99_period_us", "int32", 1, UM, "s", "timing.p99_period_us",
     "Task timing, last 1 s window: 99th percentile of the tick's lateness"),
    ("timing_max_period_us", "int32", 1, UM, "s", "timing.max_period_us",
     "Task timing, last 1 s window: largest lateness of a tick"),
    ("timing_p99_reply_us", "int32", 1, UM, "s", "timing.p99_reply_us",
     "Task timing, last 1 s window: 99th percentile of position-to-command latency"),
    ("timing_late_feedback", "uint8", 1, 1, "periods", "timing.feedback.late",
     "Task timing: feedback frames that slipped into the next period (saturates at 255)"),
    ("timing_missing_feedback", "uint8", 1, 1, "periods", "timing.feedback.missing",
     "Task timing: periods without a feedback frame (saturates at 255)"),
    ("timing_reports", "uint32", 1, 1, "count", "timing_reports",
     "CONTROLLER_TIMING frames sent (one per completed 1 s window)"),
]  # fmt: skip

# the status block of Calibration.status_image, field by field
_STATUS_ROWS: list[_Row] = [
    ("xcp_commit_state", "uint8", 1, 1, "enum", None,
     "Last commit: 0 idle, 1 pending, 2 applied, 3 rejected"),
    ("xcp_commit_rule", "uint8", 1, 1, "enum", None,
     "Rule a rejected commit broke: 1 range, 2 rho, 3 sigma, 4 saturation"),
    ("xcp_commit_param", "uint8", 1, 1, "enum", None,
     "Table row index of the rejected parameter (255: none)"),
    ("xcp_fault_flags", "uint8", 1, 1, "flags", None,
     "Calibration fault bits: bit2 NVM, bit3 commit rejected"),
    ("xcp_commits_applied", "uint16", 1, 1, "count", None,
     "Commits applied at a tick boundary (wraps)"),
    ("xcp_commit_requests", "uint16", 1, 1, "count", None, "Commit requests received (wraps)"),
    ("xcp_store_state", "uint8", 1, 1, "enum", None,
     "Last NVM store: 0 none, 1 storing, 2 stored, 3 no NVM, 4 failed"),
    ("xcp_stores_done", "uint8", 1, 1, "count", None, "NVM images written (wraps)"),
]  # fmt: skip

NODE_MEASUREMENTS: tuple[MeasDef, ...] = _layout(REGION_NODE, _NODE_ROWS)
STATUS_MEASUREMENTS: tuple[MeasDef, ...] = _layout(REGION_STATUS, _STATUS_ROWS)
MEASUREMENTS: tuple[MeasDef, ...] = NODE_MEASUREMENTS + STATUS_MEASUREMENTS
MEAS_BY_NAME: dict[str, MeasDef] = {m.name: m for m in MEASUREMENTS}
MEAS_SIZE: int = max(m.offset + m.size for m in NODE_MEASUREMENTS)
"""Bytes of the node's measurement block."""
if MEAS_BASE_ADDR < STATUS_ADDR + STATUS_SIZE:  # pragma: no cover - guards the memory map
    raise ImportError("measurement block overlaps the status block")
if max(m.offset + m.size for m in STATUS_MEASUREMENTS) != STATUS_SIZE:  # pragma: no cover
    raise ImportError("the status rows do not tile the status block")


def region_of(address: int, length: int) -> str | None:
    """The region [address, address + length) lies wholly inside, or None."""
    end = address + length
    if MEAS_BASE_ADDR <= address and end <= MEAS_BASE_ADDR + MEAS_SIZE:
        return REGION_NODE
    if STATUS_ADDR <= address and end <= STATUS_ADDR + STATUS_SIZE:
        return REGION_STATUS
    return None


def _getter(path: str) -> Callable[[Any], int]:
    """A reader of ``path`` (``a.b``, ``a[2]``) from a node; 0 where it passes through None."""
    steps: list[tuple[str, int | None]] = []
    for part in path.split("."):
        name, _, index = part.partition("[")
        steps.append((name, int(index.rstrip("]")) if index else None))

    def get(node: Any) -> int:
        obj = node
        for name, index in steps:
            obj = getattr(obj, name)
            if obj is None:
                return 0
            if index is not None:
                obj = obj[index]
        return int(obj)

    return get


_PACKERS = tuple(
    (struct.Struct(m.fmt).pack_into, m.offset, _getter(m.source))
    for m in NODE_MEASUREMENTS
    if m.source is not None
)


def sample(node: Any) -> bytes:
    """The measurement block of ``node`` now (a :class:`~firmware_model.node.FirmwareNode`).

    What the control task's end writes into RAM at ``MEAS_BASE_ADDR``; a value
    outside its row's C type raises ``struct.error`` (the table's types hold
    every value the node can keep).
    """
    img = bytearray(MEAS_SIZE)
    for pack_into, offset, get in _PACKERS:
        pack_into(img, offset, get(node))
    return bytes(img)
