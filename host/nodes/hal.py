"""python-can implementation of the firmware's CAN driver interface.

The bench's stand-in for the MCU's CAN peripheral: :class:`PythonCanDriver`
wraps any ``can.BusABC`` and satisfies ``firmware_model.hal.CanDriver``.
"""

from __future__ import annotations

from collections import Counter

import can

import dbc
from firmware_model.hal import CanFrame


class PythonCanDriver:
    """CanDriver on a python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        An open bus; the driver does not own it (the caller shuts it down).

    ``receive`` drains every frame already queued (``recv(timeout=0)`` until it
    returns None); a frame that is not a classic data frame (error, remote,
    extended id, CAN FD: :func:`dbc.frame_kind`) is dropped and counted by kind
    in ``dropped``, as the MCU's acceptance filter and classic CAN controller
    would never deliver it.  ``send`` returns False on ``can.CanError`` and
    counts it in ``send_errors``.
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.send_errors = 0
        self.dropped: Counter[str] = Counter()

    def send(self, frame: CanFrame) -> bool:
        msg = can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0)
        except can.CanError:
            self.send_errors += 1
            return False
        return True

    def frame(self, msg: can.Message) -> CanFrame | None:
        """The classic data frame the node can take, or None (dropped, counted)."""
        kind = dbc.frame_kind(msg)
        if kind is not None:
            self.dropped[kind] += 1
            return None
        return CanFrame(msg.arbitration_id, bytes(msg.data))

    def receive(self) -> list[CanFrame]:
        out: list[CanFrame] = []
        recv = self.bus.recv
        while True:
            msg = recv(timeout=0)
            if msg is None:
                return out
            frame = self.frame(msg)
            if frame is not None:
                out.append(frame)
