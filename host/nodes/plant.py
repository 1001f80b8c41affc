"""The plant simulator as its own process: ``pneubench plant``.

At each deadline of its grid (phase 0) the node takes the VALVE_COMMAND
frames that arrived during the period, integrates the period with the
newest valid one held, and sends PLANT_FEEDBACK.  Its reply latency is the
time from sending PLANT_FEEDBACK to the arrival of the next VALVE_COMMAND:
the round trip through the bus and the firmware, as a hardware-in-the-loop
rig would measure it.
"""

from __future__ import annotations

from typing import Any

import can

import dbc
from host.nodes import NodeLoop
from host.nodes.realtime import GridClock, Percentiles
from sim_bridge.node import BridgeNode


class PlantProgram(NodeLoop):
    """Parameters as :class:`NodeLoop`, plus the bridge node and ``epoch``.

    ``epoch``: wall time of scenario time 0, for the payload profile (periods
    before it use the profile's first value).
    """

    name = "plant"

    def __init__(
        self, bus: can.BusABC, bridge: BridgeNode, clock: GridClock, *, epoch: float, **kwargs: Any
    ) -> None:
        super().__init__(bus, clock, **kwargs)
        self.bridge = bridge
        self.epoch = epoch
        self.scenario_epoch = epoch
        self.pending: list[can.Message] = []
        self.commands = self.counter("VALVE_COMMAND")
        self.reply_latency = Percentiles()
        self._fb_sent_at: float | None = None
        self._rejected_seen: dict[str, int] = {}

    def on_frame(self, msg: can.Message, t: float) -> None:
        if msg.arbitration_id in (dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID):
            self.pending.append(msg)  # the host's experiment: the bridge takes it at its tick
            return
        if msg.arbitration_id != dbc.VALVE_COMMAND_ID:
            return
        self.pending.append(msg)
        self.commands.arrived()
        if self._fb_sent_at is not None:
            self.reply_latency.add(t - self._fb_sent_at)
            self._fb_sent_at = None

    def start_at(self, epoch: float, end_t: float | None) -> None:
        super().start_at(epoch, end_t)
        self.epoch = epoch

    def on_tick(self, k: int, late_s: float) -> bool:
        deadline = self.clock.deadline(k)
        self.commands.close(deadline)
        frames, self.pending = self.pending, []
        t_rel = max(self.clock.scenario_s(self.clock.deadline(k) - self.epoch), 0.0)
        rejected = sum(self.bridge.rejected.values())
        self.bridge.tick(t_rel, frames)
        if sum(self.bridge.rejected.values()) != rejected:
            self._note_rejections(deadline)
        self._fb_sent_at = self.clock.now()
        return True

    def _note_rejections(self, deadline: float) -> None:
        """Log the VALVE_COMMAND frames this period rejected, by reason."""
        now = dict(self.bridge.rejected)
        for reason, n in now.items():
            new = n - self._rejected_seen.get(reason, 0)
            if new > 0:
                self.note_event(deadline, "rejected", frame="VALVE_COMMAND", reason=reason, n=new)
        self._rejected_seen = now

    def figures(self) -> dict[str, object]:
        b = self.bridge
        return {
            "reply_latency_ms": self.reply_latency.summary(),
            "missing_commands": self.commands.missing,
            "late_commands": self.commands.late,
            "commands_used": b.commands_used,
            "rejected": dict(b.rejected),
            "dropped": dict(b.dropped),
            "valve_timeouts": b.timeouts,
            "valve_timeout_now": b.valve_timeout,
            "send_errors": b.send_errors,
            "experiment": {**b.experiment, "payload_from": b.payload_source},
        }
