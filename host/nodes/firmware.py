"""The firmware on the bench: its node process (``pneubench firmware``) and its figures.

Two triggers, as an MCU's control task can be scheduled:

- ``timer`` (default): a 100 Hz timer interrupt at the node's phase (3 ms
  after the plant's by default); each tick uses the newest valid position
  that arrived before it.  The reply waits for the timer.
- ``frame``: the control step runs on each PLANT_FEEDBACK arrival (a CAN
  receive interrupt); the timer still fires at mid-period and ticks the node
  when no position arrived in the period, so missing feedback is aged and
  times out exactly as with the timer.

Reply latency here is from the arrival of the position used to the send of
the VALVE_COMMAND computed from it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypedDict

import can

import dbc
from dbc.enums import NodeState
from dbc.experiment import ExperimentListener
from firmware_model.hal import CanFrame
from firmware_model.node import REJECT_REASONS, FirmwareNode
from host.analysis.metrics_types import FirmwareLearning
from host.base.errors import UsageError
from host.nodes import NodeLoop
from host.nodes.hal import PythonCanDriver
from host.nodes.realtime import OVERRUN_TOLERANCE_S, GridClock, Percentiles
from host.nodes.xcp_adapter import DaqEvents, XcpAdapter

TRIGGERS = ("timer", "frame")
TIMER_PHASE_S = 0.003
"""Default phase of the timer trigger: after the plant's feedback has arrived."""
FRAME_WATCHDOG_PHASE_S = 0.005
"""Phase of the frame trigger's fallback tick: mid-period, away from the frames."""


class FirmwareFigures(TypedDict):
    """The firmware node's figures in metrics.json (``nodes.firmware``, ``#/$defs/firmware``)."""

    implementation: str
    state: str
    fault_flags: int
    rejected: dict[str, int]
    timeouts: int
    model_overruns: int
    ignored_frames: int
    tx_failures: int
    dropped: dict[str, int]
    learning: FirmwareLearning


def firmware_summary(node: FirmwareNode, driver: PythonCanDriver) -> FirmwareFigures:
    """The firmware node's state and counters, and its driver's dropped frames, for metrics.json.

    ``implementation``: "c" for the C firmware's node (its class says so), else "python".
    """
    return {
        "implementation": getattr(node, "implementation", "python"),
        "state": NodeState(node.state).name,
        "fault_flags": node.fault_flags,
        "rejected": {r: n for r, n in zip(REJECT_REASONS, node.rejections, strict=True) if n},
        "timeouts": node.timeout_count,
        "model_overruns": node.overrun_count,  # its own CONTROLLER_STATUS.OverrunCount
        "ignored_frames": node.ignored_frames,
        "tx_failures": node.tx_failures,
        "dropped": dict(driver.dropped),
        "learning": {
            "trials": node.lilc.trials,
            "updates": node.lilc.updates,
            "frozen": node.lilc.frozen,
        },
    }


class QueuedDriver(PythonCanDriver):
    """The CAN driver fed by the node loop, which reads the bus and stamps arrivals itself.

    ``receive`` returns the frames pushed since the last call; it never reads the bus.
    """

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.pending: list[CanFrame] = []

    def push(self, msg: can.Message) -> None:
        frame = self.frame(msg)
        if frame is not None:
            self.pending.append(frame)

    def receive(self) -> list[CanFrame]:
        frames, self.pending = self.pending, []
        return frames


class FirmwareProgram(NodeLoop):
    name = "firmware"

    def __init__(
        self,
        bus: can.BusABC,
        node: FirmwareNode,
        driver: QueuedDriver,
        clock: GridClock,
        *,
        trigger: str = "timer",
        xcp: XcpAdapter | None = None,
        daq: DaqEvents | None = None,
        scenario_hash: int | None = None,
        on_mismatch: Callable[[str], None] | None = None,
        timing: bool = True,
        **kwargs: Any,
    ) -> None:
        if trigger not in TRIGGERS:
            raise UsageError(f"trigger must be one of {', '.join(TRIGGERS)}, got {trigger!r}")
        super().__init__(bus, clock, **kwargs)
        self.node = node
        self.driver = driver
        self.trigger = trigger
        self.xcp = xcp
        self.daq = daq
        self.feedback = self.counter("PLANT_FEEDBACK")
        self.reply_latency = Percentiles()
        self.step_cpu = Percentiles()
        self.slow_steps = 0
        self._rejected_seen: dict[str, int] = {}
        self._fb_at: float | None = None  # arrival of the newest position not yet used
        self._stepped = False  # frame trigger: a step ran since the last timer tick
        self._last_window: int | None = None  # frame trigger: the period of the last step
        self.watchdog_ticks = 0
        self._late_us = 0
        self._reply_us = 0
        self.scenario_hash = scenario_hash
        self.on_mismatch = on_mismatch
        self.listener = ExperimentListener()
        own = f"0x{scenario_hash:08X}" if scenario_hash is not None else None
        self.experiment: dict[str, object] = {"own_hash": own}
        if timing:  # stepped by a bench (--step): no timer of its own, no CONTROLLER_TIMING
            node.enable_timing(trigger_frame=trigger == "frame")
        # stats written at +3 ms (frame: watchdog at +5) or +8 ms (timer at +3): no reply pending
        self.stats_lead_s = 0.002 if trigger == "frame" else 0.005

    def on_frame(self, msg: can.Message, t: float) -> None:
        if msg.arbitration_id == dbc.XCP_MASTER_ID:
            # answered at once, from the receive path, as an MCU's CAN interrupt does
            if self.xcp is not None:
                try:
                    self.xcp.serve_one(msg)
                except can.CanError:
                    self.bus_errors += 1
            return
        if msg.arbitration_id == dbc.EXPERIMENT_INFO_ID:
            self._check_experiment(msg)  # the program's, not the firmware's: not passed on
            return
        self.driver.push(msg)
        if msg.arbitration_id == dbc.PLANT_FEEDBACK_ID:
            self.feedback.arrived()
            self._fb_at = t
            if self.trigger == "frame":
                self._step()
                self._stepped = True

    def _check_experiment(self, msg: can.Message) -> None:
        """Compare the host's scenario hash with the one this firmware was booted for."""
        self.listener.take(msg.arbitration_id, msg.data)
        host_hash = self.listener.hash
        if host_hash is None or "match" in self.experiment:
            return
        self.experiment["host_hash"] = f"0x{host_hash:08X}"
        if self.scenario_hash is None:
            return  # booted from NVM or the table's defaults: nothing to compare here
        match = host_hash == self.scenario_hash
        self.experiment["match"] = match
        if not match and self.on_mismatch is not None:
            name = self.listener.name or "another scenario"
            self.on_mismatch(
                f"the host runs {name} (scenario hash 0x{host_hash:08X}), this "
                f"firmware was booted with the gains of hash "
                f"0x{self.scenario_hash:08X}"
            )

    def _step(self) -> None:
        # the MCU's timer figures, in integer us, for the node's CONTROLLER_TIMING
        self.node.note_timing(self._late_us, self._reply_us)
        new_period = True
        if self.trigger == "frame":
            # two steps in a period when a position comes after the watchdog's tick: the
            # second is not a period for the alive-counter rule. A period is the window that
            # starts at the plant's send, FRAME_WATCHDOG_PHASE_S before the watchdog's phase
            lead = FRAME_WATCHDOG_PHASE_S * self.clock.time_scale
            window = self.clock.index_after(self.clock.now() + lead)
            new_period = window != self._last_window
            self._last_window = window
        rejected = sum(self.node.rejections)
        c0, w0 = self._cpu(), self.clock.now()
        self.node.tick(new_period)
        cpu = self._cpu() - c0
        if self.daq is not None:
            try:
                self.daq.after_tick()  # the DAQ events at the control task's end
            except can.CanError:
                self.bus_errors += 1
        if self.trigger == "frame":  # the timer's steps are within the loop's own measure
            self.note_stall(w0, self.clock.now() - w0, cpu)
        if sum(self.node.rejections) != rejected:
            self._note_rejections()
        self.step_cpu.add(cpu)
        if cpu > OVERRUN_TOLERANCE_S:  # the firmware's own work, not the bench's scheduling
            self.slow_steps += 1
            self.note_event(self.clock.now(), "slow_step", cpu_ms=round(cpu * 1e3, 3))
        if self._fb_at is not None:
            reply = self.clock.now() - self._fb_at
            self.reply_latency.add(reply)
            self._reply_us = round(reply * 1e6)
            self._fb_at = None

    def _note_rejections(self) -> None:
        """Log the frames this step rejected, by reason (the firmware's own counters)."""
        now = dict(zip(REJECT_REASONS, self.node.rejections, strict=True))
        for reason, n in now.items():
            new = n - self._rejected_seen.get(reason, 0)
            if new > 0:
                self.note_event(self.clock.now(), "rejected", reason=reason, n=new)
        self._rejected_seen = now

    def on_tick(self, k: int, late_s: float) -> bool:
        self.feedback.close(self.clock.deadline(k))
        self._late_us = round(late_s * 1e6)
        if self.trigger == "timer":
            if late_s > self.clock.overrun_tolerance_s:
                self.node.note_overrun()
            self._step()
        elif not self._stepped:
            self.watchdog_ticks += 1
            self._step()
        self._stepped = False
        return True

    def figures(self) -> dict[str, object]:
        return {
            "trigger": self.trigger,
            "reply_latency_ms": self.reply_latency.summary(),
            "missing_feedback": self.feedback.missing,
            "late_feedback": self.feedback.late,
            "watchdog_ticks": self.watchdog_ticks,
            "step_cpu_ms": self.step_cpu.summary(),
            "slow_steps": self.slow_steps,
            "node_ticks": self.node.ticks,
            "xcp_frames_in": self.xcp.frames_in if self.xcp is not None else 0,
            "daq_dtos_sent": self.xcp.dtos_sent if self.xcp is not None else 0,
            "experiment": dict(self.experiment),
            # "overruns" is the loop's (either trigger); the model's own counter
            # (CONTROLLER_STATUS.OverrunCount, timer trigger only) is "model_overruns"
            **firmware_summary(self.node, self.driver),
        }
