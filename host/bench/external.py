"""A device the bench does not start: a firmware on the bus given, as a real MCU on an adapter is.

:class:`ExternalDevice` stands at the firmware's place in the loop
(:class:`~host.bench.lockstep.DeviceSlot`) with the firmware's connection on that bus:

- **real time**: the device keeps its own clock; the slot checks, when the bench opens,
  that the device is there (a CONTROLLER_STATUS within ``answer_timeout_s``), and each tick
  waits up to :data:`REPLY_WAIT_S` for the device's reply of the period, so that the
  recorder, which collects after it, stamps the reply within a millisecond of its arrival
  (a later one is recorded with the next tick and counted in ``late_replies``);
- **lock-step**: for a device that steps on the arriving feedback frame (an emulated MCU
  on its frame trigger), each tick waits until the device's VALVE_COMMAND and
  CONTROLLER_STATUS have come (``reply_timeout_s`` each tick, ``answer_timeout_s`` for the
  first), then leaves :data:`SETTLE_S` for the other connections on the bus to have them.
  A tick without a reply is counted (``silent_ticks``), not waited for again.

A device that never answers is a :class:`~host.errors.BenchError` naming the bus, once,
within the deadline: never a hang.
"""

from __future__ import annotations

import time
from typing import Any

import can

import dbc
from host.bench.clock import SimClock, WallClock
from host.errors import BenchError

REPLY_WAIT_S = 0.006
"""Real time: how long a tick waits for the device's reply of its period."""
SETTLE_S = 0.001
"""Lock-step: after the device's reply on the slot's connection, time for the recorder's
connection on the same bus to have it too (a late one is counted as a late frame)."""
REPLY_IDS = frozenset((dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID))


class ExternalDevice:
    """The firmware's place in the loop for a device on a bus of its own (module docstring)."""

    def __init__(
        self, where: str, *, answer_timeout_s: float = 2.0, reply_timeout_s: float = 0.5
    ) -> None:
        self.where = where
        self.answer_timeout_s = answer_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.bus: can.BusABC | None = None
        self.stepped = False
        self.answered = False
        self.silent_ticks = 0
        self.late_replies = 0
        self.late_at: list[float] = []
        """Real time: the ticks (s from tick 0) whose reply came after the wait."""
        self.overruns = 0

    def open(self, bus: can.BusABC, clock: SimClock | WallClock) -> ExternalDevice:
        self.bus = bus
        self.stepped = not clock.realtime
        if not self.stepped:
            self._await({dbc.CONTROLLER_STATUS_ID}, self.answer_timeout_s)
            if not self.answered:
                raise self._silent("sent no CONTROLLER_STATUS")
        return self

    def _silent(self, what: str) -> BenchError:
        wait = self.answer_timeout_s
        return BenchError(
            f"the device on {self.where} {what} within {wait:g} s: is it powered, on this "
            "bus, at this bitrate? ([device].answer_timeout_s)"
        )

    def _await(self, ids: set[int], timeout: float) -> bool:
        """Take frames until every id in ``ids`` came or ``timeout`` passed."""
        assert self.bus is not None
        want = set(ids)
        deadline = time.monotonic() + timeout
        while want:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = self.bus.recv(timeout=left)
            if msg is None:
                continue
            if msg.arbitration_id == dbc.CONTROLLER_STATUS_ID:
                self.answered = True
            want.discard(msg.arbitration_id)
        return True

    def tick(self, k: int, t: float) -> None:
        assert self.bus is not None
        if not self.stepped:  # the reply of this period, so the recorder stamps it on arrival
            if self._await(set(REPLY_IDS), REPLY_WAIT_S):
                time.sleep(SETTLE_S)
            else:
                self.late_replies += 1
                self.late_at.append(t)
            while self.bus.recv(timeout=0) is not None:
                pass  # the recorder has its own connection: this one only must not fill up
            return
        timeout = self.reply_timeout_s if self.answered else self.answer_timeout_s
        if self._await(set(REPLY_IDS), timeout):
            time.sleep(SETTLE_S)
            return
        if not self.answered:
            raise self._silent("did not answer the bench's PLANT_FEEDBACK")
        self.silent_ticks += 1

    def reboot(self) -> None:
        raise BenchError(f"the device on {self.where} is power-cycled by its rig, not the bench")

    def summary(self) -> dict[str, Any]:
        return {
            "external": self.where,
            "silent_ticks": self.silent_ticks,
            "late_replies": self.late_replies,
        }

    def note_overrun(self) -> None:
        self.overruns += 1

    def close(self) -> None:
        self.bus = None  # the bench owns and shuts the connection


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

    def summary(self) -> dict[str, Any]:
        return {"rig": self.where}

    def note_overrun(self) -> None:
        pass

    def close(self) -> None:
        self.bus = None
