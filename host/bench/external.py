"""A device the bench does not start: a firmware on the bus given, as a real MCU on an adapter is.

:class:`ExternalDevice` stands at the firmware's place in a real-time loop
(:class:`~host.bench.lockstep.DeviceSlot`): a :class:`~host.bench.nodeproc.Link` joins the
firmware's connection on the bench's own bus to the device's bus (any python-can
configuration: a board behind socketcan, slcan or PCAN, an emulated MCU), so a point-to-point
link (an slcan adapter) works as well as a shared bus.  The device keeps its own clock; the
bench's frames go to it at the firmware's slot of each tick, its frames come back as they
arrive, stamped then with the bench's clock (the recorder takes those stamps for the frames
a firmware sends, :attr:`ExternalDevice.sends`).  When the bench opens, the device must show
itself: a CONTROLLER_STATUS within ``answer_timeout_s``, else a
:class:`~host.base.errors.BenchError` naming its bus, never a hang.  In lock-step a device that
ticks on each feedback frame is reached through :mod:`host.nodes.gateway` instead
(``BenchOptions.firmware_bus``).

:class:`RigPlant` is the plant's place on a rig with its own cylinder: nothing runs here.
"""

from __future__ import annotations

from typing import Any

import can

import dbc
from host.base.errors import BenchError
from host.bench.clock import SimClock, WallClock
from host.bench.nodeproc import FIRMWARE_SENDS, PLANT_SENDS, Link
from host.interfaces.busopts import open_bus


class ExternalDevice:
    """The firmware's place in a real-time loop for a device on a bus of its own."""

    def __init__(
        self,
        config: dict[str, Any],
        where: str,
        *,
        answer_timeout_s: float = 2.0,
        plant_too: bool = False,
    ) -> None:
        self.config = dict(config)
        self.where = where
        self.answer_timeout_s = answer_timeout_s
        self.sends = FIRMWARE_SENDS | (PLANT_SENDS if plant_too else frozenset())
        """What comes from the device's bus: the firmware's frames (and a rig's plant's)."""
        self.link: Link | None = None
        self.overruns = 0

    def open(self, bus: can.BusABC, clock: SimClock | WallClock) -> ExternalDevice:
        if not clock.realtime:
            raise BenchError(
                f"the device on {self.where} keeps its own clock: lock-step reaches a device "
                "that ticks on each feedback frame through the gateway (firmware_bus)"
            )
        self.link = Link(bus, open_bus(self.config), stamp=clock.now)
        if not self.link.wait_id(dbc.CONTROLLER_STATUS_ID, self.answer_timeout_s):
            raise BenchError(
                f"the device on {self.where} sent no CONTROLLER_STATUS within "
                f"{self.answer_timeout_s:g} s: is it powered, on this bus, at this bitrate? "
                "([device].answer_timeout_s)"
            )
        return self

    def tick(self, k: int, t: float) -> None:
        assert self.link is not None
        self.link.pump()

    def master_bus(self, inner: can.BusABC) -> can.BusABC:
        assert self.link is not None
        return self.link.master_bus(inner)

    def reboot(self) -> None:
        raise BenchError(f"the device on {self.where} is power-cycled by its rig, not the bench")

    def summary(self) -> dict[str, object]:
        link = self.link
        return {
            "external": self.where,
            "to_device": link.up if link else 0,
            "from_device": link.down if link else 0,
            "link_errors": list(link.errors) if link else [],
        }

    def note_overrun(self) -> None:
        self.overruns += 1

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None


class RigPlant:
    """The plant's place in the loop on a rig with its own cylinder: nothing runs here.

    The rig's own node sends PLANT_FEEDBACK on the bus; the slot only drains the plant's
    connection (nobody else reads it) and says so in the run's figures.
    """

    def __init__(self, where: str) -> None:
        self.where = where
        self.bus: can.BusABC | None = None

    def open(self, bus: can.BusABC, clock: SimClock | WallClock) -> RigPlant:
        self.bus = bus
        return self

    def tick(self, k: int, t: float) -> None:
        assert self.bus is not None
        while self.bus.recv(timeout=0) is not None:
            pass

    def reboot(self) -> None:
        raise BenchError(f"the plant on {self.where} is the rig's own")

    def summary(self) -> dict[str, object]:
        return {"rig": self.where}

    def note_overrun(self) -> None:
        pass

    def close(self) -> None:
        self.bus = None
