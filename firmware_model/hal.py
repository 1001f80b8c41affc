"""The firmware's CAN driver interface (its HAL), as MCU code sees its CAN peripheral.

The node only ever calls :meth:`CanDriver.send` and :meth:`CanDriver.receive`.
The bench's implementation on python-can lives outside this package
(``host.nodes.hal.PythonCanDriver``); tests use an in-memory driver.
Pure: standard library only.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class CanFrame(NamedTuple):
    """One classic CAN data frame: 11-bit identifier and 0..8 payload bytes."""

    can_id: int
    data: bytes


class CanDriver(Protocol):
    """What the firmware needs from a CAN peripheral driver."""

    def send(self, frame: CanFrame) -> bool:
        """Queue ``frame`` for transmission; False if the driver could not take it."""
        ...

    def receive(self) -> list[CanFrame]:
        """Take every frame received since the previous call, oldest first."""
        ...


class MemoryDriver:
    """In-memory CanDriver: a test double of the CAN peripheral.

    ``rx`` holds the frames the node will take on its next :meth:`receive`;
    ``tx`` collects every frame the node sent.  ``accept_tx = False`` makes
    :meth:`send` refuse frames (a full transmit mailbox).
    """

    def __init__(self) -> None:
        self.rx: list[CanFrame] = []
        self.tx: list[CanFrame] = []
        self.accept_tx = True

    def send(self, frame: CanFrame) -> bool:
        if not self.accept_tx:
            return False
        self.tx.append(frame)
        return True

    def receive(self) -> list[CanFrame]:
        frames, self.rx = self.rx, []
        return frames
