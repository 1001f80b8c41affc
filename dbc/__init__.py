"""The bench's frame contract: the CAN database and everything derived from it.

``pneubench.dbc`` is the one place where frame ids, layouts, scaling, ranges,
cycle times, value tables and the E2E data ids are written down.  This
package reads it once and gives the plant and the host what they need:

- :func:`load`: the cantools database (strict mode);
- the frame ids (``PLANT_FEEDBACK_ID`` ...), taken from the database by
  message name, and :data:`PERIOD_S`, the cycle time of the control frames;
- :mod:`dbc.enums`: ``NodeState``, ``Controller``, ``Trigger`` from the
  DBC's value tables and ``FaultFlag`` from the FaultFlags signal's
  ``BitNames`` attribute;
- :mod:`dbc.e2e`: CRC and alive counter protection of the cyclic frames,
  and the receiver's rule;
- :func:`frame_kind`: whether a received frame is one the contract can
  hold at all (a classic data frame with an 11-bit id);
- :mod:`dbc.codec`: encode/decode of a frame through bit layouts
  precomputed from the database (bit-exact with cantools, faster);
- :mod:`dbc.experiment`: the experiment frames (EXPERIMENT, EXPERIMENT_INFO)
  that tell every node, and the trace, which experiment the host runs.

The firmware does not import this package: it is the MCU's code and keeps a
dependency-free twin of the frames it uses (``firmware_model.codec``),
tested bit-for-bit against this layer.

Where things go: a new frame or signal goes into ``pneubench.dbc`` (its id
appears here by name, its layout in :mod:`dbc.codec`); a new controller is a
new entry of the ControllerSelect and ActiveController value tables (and
then :class:`dbc.enums.Controller` has it).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cantools

if TYPE_CHECKING:
    import cantools.database.can

DBC_PATH: Path = Path(str(resources.files(__package__).joinpath("pneubench.dbc")))


@lru_cache(maxsize=1)
def load() -> cantools.database.can.Database:
    """Return the database, parsed once per process (strict mode)."""
    db = cantools.database.load_file(str(DBC_PATH), database_format="dbc", strict=True)
    return db  # type: ignore[return-value]


def _frame_id(name: str) -> int:
    return int(load().get_message_by_name(name).frame_id)


PLANT_FEEDBACK_ID = _frame_id("PLANT_FEEDBACK")
VALVE_COMMAND_ID = _frame_id("VALVE_COMMAND")
SETPOINT_ID = _frame_id("SETPOINT")
EXCITATION_ID = _frame_id("EXCITATION")
CONTROLLER_STATUS_ID = _frame_id("CONTROLLER_STATUS")
CONTROLLER_TIMING_ID = _frame_id("CONTROLLER_TIMING")
EXPERIMENT_ID = _frame_id("EXPERIMENT")
EXPERIMENT_INFO_ID = _frame_id("EXPERIMENT_INFO")
XCP_MASTER_ID = _frame_id("XCP_MASTER")
XCP_SLAVE_ID = _frame_id("XCP_SLAVE")

CONTROL_FRAME_IDS = (PLANT_FEEDBACK_ID, VALVE_COMMAND_ID, SETPOINT_ID, CONTROLLER_STATUS_ID)
"""The frames of the 100 Hz control loop, one of each per period."""


def _protected() -> tuple[int, ...]:
    return tuple(
        int(m.frame_id)
        for m in load().messages
        if m.dbc is not None and "E2EDataId" in m.dbc.attributes
    )


PROTECTED_FRAME_IDS: tuple[int, ...] = _protected()
"""The cyclic frames with E2E protection (an ``E2EDataId``): CRC and alive counter."""


def _period_s() -> float:
    cycles = {load().get_message_by_frame_id(i).cycle_time for i in CONTROL_FRAME_IDS}
    ms = cycles.pop() if len(cycles) == 1 else None
    if ms is None:
        raise ImportError(f"{DBC_PATH}: the control frames must share one GenMsgCycleTime")
    return ms / 1000.0


PERIOD_S: float = _period_s()
"""The control period (s): GenMsgCycleTime of the control frames (10 ms)."""

PERIODIC_IDS: tuple[int, ...] = (*CONTROL_FRAME_IDS, EXPERIMENT_ID)
"""The frames every run sends once per control period: the control frames and EXPERIMENT
(EXCITATION is cyclic too, but only while ``pneubench identify`` runs)."""


def frame_length(frame_id: int) -> int:
    """The data length of a frame of the database (multiplexed ones included)."""
    return int(load().get_message_by_frame_id(frame_id).length)


def e2e_data_id(frame_id: int) -> int:
    """The E2E data id of a protected frame (its ``E2EDataId`` attribute)."""
    specifics = load().get_message_by_frame_id(frame_id).dbc
    if specifics is None or "E2EDataId" not in specifics.attributes:
        raise KeyError(f"frame 0x{frame_id:03X} has no E2EDataId in {DBC_PATH.name}")
    return int(specifics.attributes["E2EDataId"].value)


FRAME_KINDS = ("error", "remote", "extended", "fd")
"""What :func:`frame_kind` calls a frame that is not a classic 11-bit data frame."""


def frame_kind(msg: Any) -> str | None:
    """None for a classic data frame with an 11-bit id (every frame of this database).

    Otherwise the first of :data:`FRAME_KINDS` that applies to the
    ``can.Message``: a node drops such a frame whatever its id, and counts it
    under this name.
    """
    if msg.is_error_frame:
        return "error"
    if msg.is_remote_frame:
        return "remote"
    if msg.is_extended_id:
        return "extended"
    if msg.is_fd:
        return "fd"
    return None
