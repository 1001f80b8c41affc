"""The host's cyclic frames: SETPOINT for the firmware and the experiment for every node.

Used by the in-process bench for its host node and by ``pneubench host``.
Each period ``k`` the host sends, in this order:

- SETPOINT: ``r_k``, Enable, the scenario's controller code, and TrialStart
  at the first tick of every trial;
- EXPERIMENT: the tick ``k`` and the payload on the rod from ``t_k`` on;
- at tick 0 and once a second, the EXPERIMENT_INFO frames: the scenario's
  hash and name and the plant's realism options (:mod:`dbc.experiment`).

Every frame is E2E-protected with its own alive counter.
"""

from __future__ import annotations

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.enums import CONTROLLER_NAMES
from dbc.experiment import INFO_EVERY_TICKS, RealismOptions, encode_info, info_frames
from host.scenario import Scenario, scenario_hash
from sim_bridge.params import PlantParams


def realism_of(scenario: Scenario) -> RealismOptions:
    """The plant's realism options a scenario sets (defaults: all off)."""
    p = PlantParams.from_mapping(dict(scenario.plant))
    return RealismOptions(
        p.sensor_noise_std_m,
        p.sensor_quantum_m,
        int(p.sensor_delay_periods),
        p.valve_offset_v,
        int(p.noise_seed),
    )


class HostSender:
    """Sends the scenario's SETPOINT, EXPERIMENT and EXPERIMENT_INFO frames on ``bus``.

    ``send(k, t_s)`` sends tick ``k``'s frames stamped ``t_s`` and returns the
    ones the bus took (a refused frame is counted in ``send_errors``).
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario) -> None:
        self.bus = bus
        self.scenario = scenario
        self._setpoint = codec(dbc.SETPOINT_ID)
        self._experiment = codec(dbc.EXPERIMENT_ID)
        self._controller = CONTROLLER_NAMES[scenario.controller]
        self._trial_starts = frozenset(scenario.trial_starts)
        self._info = info_frames(scenario_hash(scenario), scenario.name, realism_of(scenario))
        self._counters = {dbc.SETPOINT_ID: 0, dbc.EXPERIMENT_ID: 0, dbc.EXPERIMENT_INFO_ID: 0}
        self.sent = 0
        """SETPOINT frames the bus took."""
        self.send_errors = 0

    def send(self, k: int, t_s: float, *, enable: bool = True) -> list[can.Message]:
        sc = self.scenario
        sent = []
        setpoint = self._setpoint.encode(
            {
                "Crc": 0,
                "AliveCounter": 0,
                "Enable": int(enable),
                "TrialStart": int(k in self._trial_starts),
                "ControllerSelect": self._controller,
                "PositionSetpoint": sc.reference[k],
            },
            strict=False,
        )
        if self._send(dbc.SETPOINT_ID, bytearray(setpoint), t_s, sent):
            self.sent += 1
        experiment = self._experiment.encode(
            {
                "Crc": 0,
                "AliveCounter": 0,
                "ExperimentTick": k,
                "PayloadMass": sc.payload_at(k * dbc.PERIOD_S),
            },
            strict=False,
        )
        self._send(dbc.EXPERIMENT_ID, bytearray(experiment), t_s, sent)
        if k % INFO_EVERY_TICKS == 0:
            for values in self._info:
                data = encode_info(values, 0)
                self._send(dbc.EXPERIMENT_INFO_ID, data, t_s, sent)
        return sent

    def _send(self, frame_id: int, data: bytearray, t_s: float, sent: list[can.Message]) -> bool:
        counter = self._counters[frame_id]
        e2e.protect(dbc.e2e_data_id(frame_id), data, counter)
        self._counters[frame_id] = (counter + 1) & 0x0F
        msg = can.Message(timestamp=t_s, arbitration_id=frame_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
            return False
        sent.append(msg)
        return True
