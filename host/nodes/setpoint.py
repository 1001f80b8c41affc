"""The host's setpoint sender: one SETPOINT frame per period from the scenario's reference.

Used by the in-process bench for its host node and by ``pneubench host``.
Each frame carries ``r_k``, Enable, the scenario's controller code and
TrialStart at the first tick of every trial, E2E-protected.
"""

from __future__ import annotations

import can

import dbc
from dbc.enums import CONTROLLER_NAMES
from host.nodes.cyclic import CyclicSender
from host.scenario import Scenario


class SetpointSender(CyclicSender):
    """Sends the scenario's SETPOINT frames on ``bus``.

    ``send(k, t_s)`` sends tick ``k``'s frame stamped ``t_s`` and returns it
    (None if the bus refused it, counted in ``send_errors``).
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario) -> None:
        super().__init__(bus, dbc.SETPOINT_ID)
        self.scenario = scenario
        self._controller = CONTROLLER_NAMES[scenario.controller]
        self._trial_starts = frozenset(scenario.trial_starts)

    def send(self, k: int, t_s: float, *, enable: bool = True) -> can.Message | None:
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
        return self.send_data(data, t_s)
