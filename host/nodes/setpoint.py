"""The host's setpoint sender: one SETPOINT frame per period from the scenario's reference.

Used by the in-process bench for its host node and by ``pneubench host``.
Each frame carries ``r_k``, Enable, the scenario's controller code and
TrialStart at the first tick of every trial, E2E-protected.
"""

from __future__ import annotations

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.enums import CONTROLLER_NAMES
from host.scenario import Scenario


class SetpointSender:
    """Sends the scenario's SETPOINT frames on ``bus``.

    ``send(k, t_s)`` sends tick ``k``'s frame stamped ``t_s`` and returns it
    (None if the bus refused it, counted in ``send_errors``).
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario) -> None:
        self.bus = bus
        self.scenario = scenario
        self._codec = codec(dbc.SETPOINT_ID)
        self._pack = self._codec.packer(
            ("Enable", "TrialStart", "ControllerSelect", "PositionSetpoint")
        )  # Crc and AliveCounter 0 until e2e.protect
        self._data_id = dbc.e2e_data_id(dbc.SETPOINT_ID)
        self._controller = CONTROLLER_NAMES[scenario.controller]
        self._trial_starts = frozenset(scenario.trial_starts)
        self._counter = 0
        self.sent = 0
        self.send_errors = 0

    def send(self, k: int, t_s: float, *, enable: bool = True) -> can.Message | None:
        data = self._pack(
            int(enable), int(k in self._trial_starts), self._controller, self.scenario.reference[k]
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
