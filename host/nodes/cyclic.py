"""What every host-side sender of a cyclic frame does: E2E-protect, count, send, stamp.

:class:`CyclicSender` holds one frame's codec, data id and alive counter;
:meth:`CyclicSender.send_data` writes the counter and CRC into a packed
payload, sends it and counts the frames sent and refused.  The setpoint
sender and the identification excitation build their payloads on it.
"""

from __future__ import annotations

import can

import dbc
from dbc import e2e
from dbc.codec import codec


class CyclicSender:
    """One E2E-protected cyclic frame sent on ``bus`` (``sent``, ``send_errors`` counted)."""

    def __init__(self, bus: can.BusABC, frame_id: int) -> None:
        self.bus = bus
        self.frame_id = frame_id
        multiplexed = dbc.load().get_message_by_frame_id(frame_id).is_multiplexed()
        self._codec = None if multiplexed else codec(frame_id)  # multiplexed: cantools packs
        self._data_id = dbc.e2e_data_id(frame_id)
        self._counter = 0
        self.sent = 0
        self.send_errors = 0

    def send_data(self, data: bytearray, t_s: float) -> can.Message | None:
        """Protect ``data`` with the next alive counter and send it at ``t_s``; None if refused."""
        e2e.protect(self._data_id, data, self._counter)
        self._counter = (self._counter + 1) & 0x0F
        msg = can.Message(
            timestamp=t_s, arbitration_id=self.frame_id, data=data, is_extended_id=False
        )
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
            return None
        self.sent += 1
        return msg
