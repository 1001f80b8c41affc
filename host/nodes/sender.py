"""The host's cyclic frames: SETPOINT for the firmware and the experiment for every node.

Used by the in-process bench for its host node and by ``pneubench host``.
Each period ``k`` the host sends, in this order:

- SETPOINT: ``r_k``, Enable, the scenario's controller code, and TrialStart
  at the first tick of every trial;
- EXPERIMENT: the tick ``k`` and the payload on the rod from ``t_k`` on;
- at tick 0 and once a second, the EXPERIMENT_INFO frames: the scenario's
  hash and name, the plant's realism options and the experiment's length
  (:mod:`dbc.experiment`).

Each frame goes through its :class:`~host.nodes.cyclic.CyclicSender` (E2E
protection with its own alive counter, counted sends), packed by the
protocol layer's generated packers.

Re-arming: the firmware leaves SAFE only after it has seen Enable = 0
(docs/firmware.md, "State machine").  The sender is told the firmware's
state from each CONTROLLER_STATUS whose E2E check passes
(:meth:`HostSender.take_status`); when it
reports SAFE the next SETPOINT carries Enable = 0, once per SAFE entry, then
Enable = 1 again (counted in ``rearms``).  That one frame may itself be lost or
refused (a burst after a machine stall): while the firmware still reports SAFE
:data:`REARM_RETRY_PERIODS` later, the pulse is sent again (``rearm_retries``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.enums import CONTROLLER_NAMES, NodeState
from dbc.experiment import INFO_EVERY_TICKS, RealismOptions, encode_info, info_frames
from host.nodes.cyclic import CyclicSender
from host.scenarios.scenario import Scenario, scenario_hash
from sim_bridge.params import PlantParams

REARM_RETRY_PERIODS = 100
"""Periods after a re-arm pulse before it is repeated while the firmware still reports SAFE.

The firmware latches the pulse, so a repeat while it counts its ``reenable_frames``
periods of good feedback changes nothing; one that crosses its READY status keeps it in
READY one period more."""


SETPOINT_SIGNALS = ("Enable", "TrialStart", "ControllerSelect", "PositionSetpoint")
"""The SETPOINT signals the host packs, in the order it passes them (the E2E fields are
written by its :class:`~host.nodes.cyclic.CyclicSender`)."""
EXPERIMENT_SIGNALS = ("ExperimentTick", "PayloadMass")
"""The EXPERIMENT signals the host packs, in that order."""
STATUS_SIGNALS = ("NodeState",)
"""The CONTROLLER_STATUS signal the host reads."""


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


@dataclass(frozen=True, slots=True)
class HostCommand:
    """What the host sends in one period, in the DBC's terms.

    ``setpoint_m``: SETPOINT.PositionSetpoint (m); ``controller``: the
    ControllerSelect code; ``trial_start``: SETPOINT.TrialStart; ``payload_kg``:
    EXPERIMENT.PayloadMass; ``enable``: SETPOINT.Enable, None to let the re-arm
    rule decide (Enable = 1 but for the re-arm pulse).
    """

    setpoint_m: float
    controller: int
    trial_start: bool
    payload_kg: float
    enable: bool | None = None


class HostSource(Protocol):
    """Where the host's command of each period comes from."""

    def command(self, k: int) -> HostCommand:
        """The command of period ``k``."""
        ...


class ScenarioSource:
    """A scenario's reference, controller, trial starts and payload profile, period by period."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._controller = CONTROLLER_NAMES[scenario.controller]
        self._trial_starts = frozenset(scenario.trial_starts)

    def command(self, k: int) -> HostCommand:
        sc = self.scenario
        return HostCommand(
            sc.reference[k],
            self._controller,
            k in self._trial_starts,
            sc.payload_at(k * dbc.PERIOD_S),
        )


class HostSender:
    """Sends the scenario's SETPOINT, EXPERIMENT and EXPERIMENT_INFO frames on ``bus``.

    ``send(k, t_s)`` sends tick ``k``'s frames stamped ``t_s`` and returns the
    ones the bus took; ``sent`` counts SETPOINT frames, ``send_errors`` every
    frame the bus refused.  ``rearm``: answer SAFE with one period of
    Enable = 0 (module docstring).  ``source``: where each period's command
    comes from (default: the scenario's profiles, :class:`ScenarioSource`; a
    bench test drives its own, :class:`host.benchtest`); the scenario still names
    the experiment in EXPERIMENT_INFO.
    """

    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        *,
        rearm: bool = True,
        source: HostSource | None = None,
    ) -> None:
        self.scenario = scenario
        self.rearm = rearm
        self.source: HostSource = source if source is not None else ScenarioSource(scenario)
        self.rearms = 0
        self.rearm_retries = 0
        self.firmware_state: int | None = None
        self._rearming = False
        self._since_pulse = 0
        self._setpoint = CyclicSender(bus, dbc.SETPOINT_ID)
        self._experiment = CyclicSender(bus, dbc.EXPERIMENT_ID)
        self._info_sender = CyclicSender(bus, dbc.EXPERIMENT_INFO_ID)
        # Crc and AliveCounter 0 until the sender protects the frame
        self._pack_setpoint = codec(dbc.SETPOINT_ID).packer(SETPOINT_SIGNALS)
        self._pack_experiment = codec(dbc.EXPERIMENT_ID).packer(EXPERIMENT_SIGNALS)
        self._info = info_payloads(scenario)
        status = codec(dbc.CONTROLLER_STATUS_ID)
        self._node_state = status.unpacker(STATUS_SIGNALS)
        self._status_length = status.length
        self._status_data_id = dbc.e2e_data_id(dbc.CONTROLLER_STATUS_ID)

    @property
    def sent(self) -> int:
        return self._setpoint.sent

    @property
    def send_errors(self) -> int:
        return (
            self._setpoint.send_errors
            + self._experiment.send_errors
            + self._info_sender.send_errors
        )

    def note_state(self, state: int) -> None:
        """The firmware's NodeState from a CONTROLLER_STATUS frame."""
        self.firmware_state = state

    def take_status(self, can_id: int, data: bytes | bytearray) -> int | None:
        """Note the NodeState of a CONTROLLER_STATUS frame whose length and E2E CRC check.

        Returns that state, or None for any other frame (a corrupt status is
        not taken as the firmware's word: it could start a re-arm pulse that
        interrupts a running controller).
        """
        if (
            can_id != dbc.CONTROLLER_STATUS_ID
            or len(data) != self._status_length
            or not e2e.check(self._status_data_id, data)
        ):
            return None
        (state,) = self._node_state(data)
        self.note_state(state)
        return int(state)

    def _enable(self) -> bool:
        safe = self.rearm and self.firmware_state == NodeState.SAFE
        enable, self._rearming, self._since_pulse, pulse, retry = rearm_step(
            safe, self._rearming, self._since_pulse
        )
        self.rearms += pulse
        self.rearm_retries += retry
        return enable

    def send(
        self, k: int, t_s: float, *, enable: bool | None = None, trial_start: bool = False
    ) -> list[can.Message]:
        """Tick ``k``'s frames; ``enable`` None: the source's, else the re-arm rule decides;
        ``trial_start``: set TrialStart whatever the source says (a start carried over)."""
        cmd = self.source.command(k)
        if enable is None:
            enable = cmd.enable
        if enable is None:
            enable = self._enable()
        frames = [
            self._setpoint.send_data(
                self._pack_setpoint(
                    int(enable),
                    int(cmd.trial_start or trial_start),
                    cmd.controller,
                    cmd.setpoint_m,
                ),
                t_s,
            ),
            self._experiment.send_data(self._pack_experiment(k, cmd.payload_kg), t_s),
        ]
        if k % INFO_EVERY_TICKS == 0:
            frames += [self._info_sender.send_data(bytearray(v), t_s) for v in self._info]
        return [m for m in frames if m is not None]


def info_payloads(scenario: Scenario) -> list[bytes]:
    """The scenario's EXPERIMENT_INFO payloads, in sending order (alive counter 0, its CRC).

    The sender writes each frame's own counter and CRC when it sends it.
    """
    values = info_frames(
        scenario_hash(scenario), scenario.name, realism_of(scenario), ticks=scenario.n_ticks
    )
    return [bytes(encode_info(v, 0)) for v in values]


# a function of booleans and ints: the compiled bench loop (host/bench/kernel_loop.py)
# compiles this same function
def rearm_step(safe: bool, rearming: bool, since_pulse: int) -> tuple[bool, bool, int, int, int]:
    """The re-arm rule for one SETPOINT (module docstring).

    ``safe``: the firmware's last status was SAFE (and re-arming is on).
    Returns (Enable, rearming, periods since the pulse, pulses started (0/1),
    pulses repeated (0/1)).
    """
    if not safe:
        return True, False, since_pulse, 0, 0
    if not rearming:  # SAFE is left only after Enable seen 0
        return False, True, 0, 1, 0
    since_pulse += 1
    if since_pulse >= REARM_RETRY_PERIODS:  # the pulse did not get through
        return False, True, 0, 0, 1
    return True, True, since_pulse, 0, 0
