"""The enumerations of the frame contract, built from the DBC at import.

- :data:`NodeState`: CONTROLLER_STATUS.NodeState's value table;
- :data:`Controller`: SETPOINT.ControllerSelect's value table (the same as
  CONTROLLER_STATUS.ActiveController's, checked here);
- :data:`Trigger`: CONTROLLER_TIMING.Trigger's value table;
- :data:`FaultFlag`: CONTROLLER_STATUS.FaultFlags' bits, named by the
  signal's ``BitNames`` attribute (bit 0 first).

Each is an ``IntEnum`` (``IntFlag`` for the fault bits) whose member names
are the DBC's; :func:`controller_name` gives the lower-case names that
scenarios and metrics use (``"ilc"``, ``"pid"``, ``"learning_ilc"``).
"""

from __future__ import annotations

import enum
from typing import Any

import dbc


def _signal(message: str, signal: str) -> Any:
    return dbc.load().get_message_by_name(message).get_signal_by_name(signal)


def _value_table(message: str, signal: str) -> dict[str, int]:
    choices = _signal(message, signal).choices or {}
    return {str(name): int(value) for value, name in sorted(choices.items())}


def _bit_names(message: str, signal: str) -> dict[str, int]:
    text = _signal(message, signal).dbc.attributes["BitNames"].value
    return {name: 1 << bit for bit, name in enumerate(str(text).split())}


def _int_enum(name: str, members: dict[str, int], kind: type[enum.Enum] = enum.IntEnum) -> Any:
    """An enum class built at import from the DBC (so typed Any: its members are data)."""
    return kind(name, members)  # type: ignore[call-arg]


NodeState: Any = _int_enum("NodeState", _value_table("CONTROLLER_STATUS", "NodeState"))
"""Firmware node state (INIT, READY, RUN, SAFE, FAULT)."""

Controller: Any = _int_enum("Controller", _value_table("SETPOINT", "ControllerSelect"))
"""Control law codes of SETPOINT.ControllerSelect and CONTROLLER_STATUS.ActiveController."""

Trigger: Any = _int_enum("Trigger", _value_table("CONTROLLER_TIMING", "Trigger"))
"""What starts the firmware's control step (TIMER, FRAME)."""

FaultFlag: Any = _int_enum("FaultFlag", _bit_names("CONTROLLER_STATUS", "FaultFlags"), enum.IntFlag)
"""CONTROLLER_STATUS.FaultFlags bits."""

if _value_table("CONTROLLER_STATUS", "ActiveController") != {c.name: c.value for c in Controller}:
    raise ImportError(
        f"{dbc.DBC_PATH}: ActiveController and ControllerSelect must share one value table"
    )


def controller_name(code: int) -> str:
    """Lower-case name of a controller code (``Controller.LEARNING_ILC`` -> ``learning_ilc``)."""
    return str(Controller(code).name.lower())


CONTROLLER_NAMES: dict[str, int] = {c.name.lower(): int(c) for c in Controller}
"""Controller names as scenarios write them, with their codes."""


def fault_names(flags: int) -> list[str]:
    """Names of the fault bits set in ``flags``, bit 0 first; unknown bits as ``BITn``."""
    out = []
    for bit in range(8):
        if flags >> bit & 1:
            try:
                out.append(str(FaultFlag(1 << bit).name))
            except ValueError:
                out.append(f"BIT{bit}")
    return out
