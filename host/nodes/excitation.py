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
        data = self.payload(k)
        return None if data is None else self.send_data(data, t_s)

    def payload(self, k: int) -> bytearray | None:
        """Tick ``k``'s payload before its E2E fields are written (None: no frame this tick)."""
        return excitation_payload(self.volts, k)


def excitation_payload(volts: Sequence[float], k: int) -> bytearray | None:
    """EXCITATION of tick ``k`` with its alive counter and CRC 0 (None where ``volts[k]`` is NaN
    or past the end); strict encode: a voltage beyond the DBC's range raises."""
    if k >= len(volts) or math.isnan(volts[k]):
        return None
    return bytearray(
        codec(dbc.EXCITATION_ID).encode(
            {"Crc": 0, "AliveCounter": 0, "ExcitationVoltage": float(volts[k])}
        )
    )
