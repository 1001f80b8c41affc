"""The host's identification excitation: one EXCITATION frame per period while an experiment runs.

Used by the bench for ``pneubench identify``: the voltage of tick ``k`` is sent
before the firmware's tick, E2E-protected, which adds it to its control law's
output (see the DBC's comment on EXCITATION).  A tick whose voltage is NaN
sends nothing (before and after the experiment).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import can

import dbc
from dbc.codec import codec
from host.nodes.cyclic import CyclicSender


class ExcitationSender(CyclicSender):
    """Sends ``volts[k]`` as EXCITATION at tick ``k`` (nothing where it is NaN or past the end)."""

    def __init__(self, bus: can.BusABC, volts: Sequence[float]) -> None:
        super().__init__(bus, dbc.EXCITATION_ID)
        self.volts = volts

    def send(self, k: int, t_s: float) -> can.Message | None:
        if k >= len(self.volts) or math.isnan(self.volts[k]):
            return None
        volts = float(self.volts[k])
        data = bytearray(
            codec(dbc.EXCITATION_ID).encode(
                {"Crc": 0, "AliveCounter": 0, "ExcitationVoltage": volts}
            )
        )
        return self.send_data(data, t_s)
