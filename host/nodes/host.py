"""The host's setpoint sender as its own process: ``pneubench host``.

From the scenario's epoch on, it sends SETPOINT ``r_k`` at phase -3 ms
(before the plant's sample ``y_k`` at phase 0), so that within every period
the firmware has the setpoint and the position it pairs with it, as in the
in-process bench's tick.  It watches CONTROLLER_STATUS: periods without one
count as missing (a silent firmware), and when the firmware reports SAFE the
host re-arms it the documented way (Enable = 0 for one period, then 1),
counting each re-arm.  Scheduled gain changes are pushed over XCP from a
thread beside the ticking loop, as a calibration tool would.
"""

from __future__ import annotations

import sys
import threading
import time
from bisect import bisect_left, bisect_right
from collections.abc import Mapping
from typing import Any

import can

import dbc
from dbc.codec import codec
from dbc.enums import NodeState
from host.gains import read_active
from host.interfaces.busopts import open_bus
from host.nodes import NodeLoop
from host.nodes.calibrator import GainPusher
from host.nodes.realtime import GridClock
from host.nodes.sched import Granted
from host.nodes.sender import HostSender
from host.scenarios.scenario import Scenario, initial_params

SETPOINT_PHASE_S = -0.003
GAINS_CHECK_LEAD_S = 2.0
"""The firmware's active set is read over XCP before the experiment, never during it (the
XCP session beside the 100 Hz loop made the host's period error p99 30 ms instead of 8 at
load 13); the read needs up to about 1.5 s on a loaded machine, so it runs only with this
much time left before the epoch (a host without ``--epoch`` starts this much later)."""


class HostProgram(NodeLoop):
    """Parameters as :class:`NodeLoop`, plus the scenario, its epoch and bus options.

    ``bus_kwargs``: how a gain push opens its own bus connection.
    ``rearm``: re-enable the firmware after SAFE (default on).
    """

    name = "host"
    stats_lead_s = 0.002
    """Stats written at +5 ms of the plant's period, after the firmware's reply."""

    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        clock: GridClock,
        *,
        epoch: float,
        bus_kwargs: Mapping[str, object] | None = None,
        rearm: bool = True,
        check_gains: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(bus, clock, **kwargs)
        self.scenario = scenario
        self.epoch = epoch
        self.scenario_epoch = epoch
        self.sender = HostSender(bus, scenario, rearm=rearm)
        self.check_gains = check_gains
        self.firmware_gains: dict[str, object] | None = None
        """The firmware's active set against the scenario's starting set (read over XCP)."""
        self.pusher = GainPusher(lambda: open_bus(bus_kwargs))
        self.status = self.counter("CONTROLLER_STATUS")
        self.feedback = self.counter("PLANT_FEEDBACK")
        self._status = codec(dbc.CONTROLLER_STATUS_ID)
        self.states_seen: dict[str, int] = {}
        self._changes = list(scenario.gain_changes)
        self._pushers: list[threading.Thread] = []
        self._trial_starts = sorted(scenario.trial_starts)
        self._last_sent = -1
        """The period of the last SETPOINT the bus took."""
        self.trial_starts_carried = 0
        """Trial starts in periods the loop skipped, sent on the next frame instead."""

    def first_index(self) -> int:
        k0 = self.clock.index_after(self.epoch + self.clock.phase_s - self.clock.period_s)
        return max(k0, super().first_index())

    def on_frame(self, msg: can.Message, t: float) -> None:
        cid = msg.arbitration_id
        if cid == dbc.CONTROLLER_STATUS_ID and len(msg.data) == self._status.length:
            self.status.arrived()
            previous = self.sender.firmware_state
            state = self.sender.take_status(cid, msg.data)
            if state is None:  # a failed E2E check: not the firmware's word
                return
            if state != previous and state in NodeState._value2member_map_:
                name = NodeState(state).name
                self.states_seen[name] = self.states_seen.get(name, 0) + 1
        elif cid == dbc.PLANT_FEEDBACK_ID:
            self.feedback.arrived()

    def _missed_trial_starts(self, i: int) -> list[int]:
        """Trial starts after the last SETPOINT the bus took and before period ``i``: in
        periods the loop skipped (it fell behind, or began late) or whose SETPOINT the bus
        refused.  Period ``i``'s frame carries them, periods late, so that no trial is lost
        from the trace and the firmware's learning."""
        starts = self._trial_starts
        return starts[bisect_right(starts, self._last_sent) : bisect_left(starts, i)]

    def start_at(self, epoch: float, end_t: float | None) -> None:
        super().start_at(epoch, end_t)
        self.epoch = epoch

    def on_tick(self, k: int, late_s: float) -> bool:
        i = round((self.clock.deadline(k) - self.clock.phase_s - self.epoch) / self.clock.period_s)
        if i < 0:
            return True
        if i >= self.scenario.n_ticks:
            return False
        deadline = self.clock.deadline(k)
        self.status.close(deadline)
        self.feedback.close(deadline)
        missed = self._missed_trial_starts(i)
        sent = self.sender.send(i, self.clock.now(), trial_start=bool(missed))
        if any(m.arbitration_id == dbc.SETPOINT_ID for m in sent):
            self._last_sent = i  # else a trial start in it goes on the next frame
            if missed:
                self.trial_starts_carried += len(missed)
                self.note_event(deadline, "trial_start_carried", tick=missed[-1], sent_at_tick=i)
        t_i = i * self.clock.period_s
        if self._changes and self._changes[0].t_s <= t_i + 1e-9:
            change = self._changes.pop(0)
            pusher = threading.Thread(
                target=self.pusher.push, args=(change, i, t_i), name="gain-push", daemon=True
            )
            pusher.start()
            self._pushers.append(pusher)
        return True

    def run(self, granted: Granted | None = None) -> dict[str, object]:
        if self.check_gains:  # a scenario without [gains] starts from the table's defaults
            lead = self.epoch - time.time()
            if lead >= GAINS_CHECK_LEAD_S:
                self._check_firmware_gains()
            else:
                self.firmware_gains = {
                    "checked": False,
                    "why": f"{lead:.1f} s before the experiment's start, less than the "
                    f"{GAINS_CHECK_LEAD_S:g} s the check needs: give --epoch further ahead",
                }
        try:
            return super().run(granted)
        finally:
            for pusher in self._pushers:
                pusher.join(timeout=5.0)

    def _check_firmware_gains(self) -> None:
        """Read the firmware's active set over XCP before the experiment; say if it is not the
        scenario's starting set (a firmware booted without the scenario)."""

        want = initial_params(self.scenario)
        try:
            bus = self.pusher.open_bus()
            try:
                active = read_active(bus)
            finally:
                bus.shutdown()
        except (OSError, ValueError) as exc:
            self.firmware_gains = {"checked": False, "why": str(exc)}
            return
        differs = [k for k, v in want.as_dict().items() if active.as_dict()[k] != v]
        self.firmware_gains = {"checked": True, "match": not differs, "differs": differs}
        if differs:
            print(
                f"warning: the firmware does not run {self.scenario.name}'s starting gains "
                f"({', '.join(differs)} differ): was it booted with --scenario?",
                file=sys.stderr,
                flush=True,
            )

    def figures(self) -> dict[str, object]:
        return {
            "setpoints_sent": self.sender.sent,
            "send_errors": self.sender.send_errors,
            "trial_starts_carried": self.trial_starts_carried,
            "missing_status": self.status.missing,
            "late_status": self.status.late,
            "missing_feedback": self.feedback.missing,
            "firmware_state": (
                NodeState(self.sender.firmware_state).name
                if self.sender.firmware_state in NodeState._value2member_map_
                else None
            ),
            "firmware_state_entries": self.states_seen,
            "rearms": self.sender.rearms,
            "rearm_retries": self.sender.rearm_retries,
            "gain_changes": list(self.pusher.log),
            "firmware_gains": self.firmware_gains,
        }
