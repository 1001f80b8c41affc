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
from dbc import e2e
from dbc.codec import codec


class ExcitationSender:
    """Sends ``volts[k]`` as EXCITATION at tick ``k`` (nothing where it is NaN or past the end)."""

    def __init__(self, bus: can.BusABC, volts: Sequence[float]) -> None:
        self.bus = bus
        self.volts = volts
        self._codec = codec(dbc.EXCITATION_ID)
        self._data_id = dbc.e2e_data_id(dbc.EXCITATION_ID)
        self._counter = 0
        self.sent = 0
        self.send_errors = 0

    def send(self, k: int, t_s: float) -> can.Message | None:
        if k >= len(self.volts) or math.isnan(self.volts[k]):
            return None
        data = bytearray(
            self._codec.encode(
                {"Crc": 0, "AliveCounter": 0, "ExcitationVoltage": float(self.volts[k])}
            )
        )
        e2e.protect(self._data_id, data, self._counter)
        self._counter = (self._counter + 1) & 0x0F
        msg = can.Message(
            timestamp=t_s, arbitration_id=dbc.EXCITATION_ID, data=data, is_extended_id=False
        )
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
            return None
        self.sent += 1
        return msg
