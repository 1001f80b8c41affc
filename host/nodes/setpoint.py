"""The host's setpoint sender: one SETPOINT frame per period from the scenario's reference.

Used by the in-process bench for its host node and by ``pneubench host``.
Each frame carries ``r_k``, Enable, the scenario's controller code and
TrialStart at the first tick of every trial, E2E-protected.

Re-arming: the firmware leaves SAFE only after it has seen Enable = 0
(docs/firmware.md, "State machine").  The sender is told the firmware's
state from each CONTROLLER_STATUS (:meth:`SetpointSender.note_state`);
when it reports SAFE the next frame carries Enable = 0, once per SAFE
entry, then Enable = 1 again (counted in ``rearms``).
"""

from __future__ import annotations

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.enums import CONTROLLER_NAMES, NodeState
from host.scenario import Scenario


class SetpointSender:
    """Sends the scenario's SETPOINT frames on ``bus``.

    ``send(k, t_s)`` sends tick ``k``'s frame stamped ``t_s`` and returns it
    (None if the bus refused it, counted in ``send_errors``).  ``rearm``:
    answer SAFE with one period of Enable = 0 (module docstring).
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario, *, rearm: bool = True) -> None:
        self.bus = bus
        self.scenario = scenario
        self._codec = codec(dbc.SETPOINT_ID)
        self._data_id = dbc.e2e_data_id(dbc.SETPOINT_ID)
        self._controller = CONTROLLER_NAMES[scenario.controller]
        self._trial_starts = frozenset(scenario.trial_starts)
        self._counter = 0
        self.sent = 0
        self.send_errors = 0
        self.rearm = rearm
        self.rearms = 0
        self.firmware_state: int | None = None
        self._rearming = False

    def note_state(self, state: int) -> None:
        """The firmware's NodeState from a CONTROLLER_STATUS frame."""
        self.firmware_state = state

    def _enable(self) -> bool:
        if self.rearm and self.firmware_state == NodeState.SAFE and not self._rearming:
            self._rearming = True  # SAFE is left only after Enable seen 0
            self.rearms += 1
            return False
        if self.firmware_state != NodeState.SAFE:
            self._rearming = False
        return True

    def send(self, k: int, t_s: float, *, enable: bool | None = None) -> can.Message | None:
        """Tick ``k``'s frame; ``enable`` None: the re-arm rule decides."""
        if enable is None:
            enable = self._enable()
        data = bytearray(
            self._codec.encode(
                {
                    "Crc": 0,
                    "AliveCounter": 0,
                    "Enable": int(enable),
                    "TrialStart": int(k in self._trial_starts),
                    "ControllerSelect": self._controller,
                    "PositionSetpoint": self.scenario.reference[k],
                },
                strict=False,
            )
        )
        e2e.protect(self._data_id, data, self._counter)
        self._counter = (self._counter + 1) & 0x0F
        msg = can.Message(
            timestamp=t_s, arbitration_id=dbc.SETPOINT_ID, data=data, is_extended_id=False
        )
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
            return None
        self.sent += 1
        return msg
