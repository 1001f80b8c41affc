"""The sim_bridge CAN node: the plant on the bus.

Each 100 Hz tick it takes the VALVE_COMMAND frames received since the last
tick, holds the newest valid voltage over the period that just ended
(zero-order hold), steps the plant, and sends PLANT_FEEDBACK.

Frames go through the protocol layer (:mod:`dbc`): the command is checked
by the E2E receiver of :mod:`dbc.e2e` (length, CRC, the alive-counter rule,
once per period), decoded and range-checked against the DBC; the feedback
is encoded with the DBC's layout, clamped to its signals' ranges and
E2E-protected.  A frame that is not a classic data frame (extended id,
remote, CAN FD, error; :func:`dbc.frame_kind`) is dropped and counted by
kind in :attr:`BridgeNode.dropped`; a command it cannot use is counted by
reason in :attr:`BridgeNode.rejected` and ignored.  With no valid command for
:data:`VALVE_TIMEOUT_PERIODS` periods it applies 0 V, the closed-centre
neutral that holds position, and sets ``PLANT_FEEDBACK.ValveTimeout``; the
next good command then only re-establishes the counter reference, and the
one after it is the first applied.

The experiment comes from the host (:mod:`dbc.experiment`): the payload of
each period is the one EXPERIMENT announced for it (the node's own profile
only while no EXPERIMENT frame has arrived), and EXPERIMENT_INFO's scenario
hash is compared with the one the node was configured with: a mismatch is
recorded (:attr:`BridgeNode.experiment`) and reported once through
``on_mismatch``.  The valve sees the command plus ``valve_offset_v``; the
reported position goes through the sensor model (:mod:`sim_bridge.sensor`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.experiment import ExperimentListener
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant, PlantOutput
from sim_bridge.sensor import PositionSensor

VALVE_TIMEOUT_PERIODS = 3
FEEDBACK_SIGNALS = (
    "ValveTimeout", "HardStopContact", "ExperimentMismatch", "RodPosition", "PressureA",
    "PressureB",
)  # fmt: skip
"""The PLANT_FEEDBACK signals the node packs, in the order it passes them (the E2E fields
are written by :func:`dbc.e2e.protect`)."""
COMMAND_SIGNALS = ("ValveVoltage",)
"""The VALVE_COMMAND signal the node reads."""


class BridgeNode:
    """The plant simulator as a CAN node.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus; the node only sends PLANT_FEEDBACK and reads
        VALVE_COMMAND.
    plant : Plant
        The actuator model, stepped once per tick.
    payload_kg : callable(t_s) -> float, optional
        The node's own payload profile (the mass during the period starting at
        ``t_s``), used only until the host's EXPERIMENT frames arrive.
    scenario_hash : int, optional
        The hash of the scenario this node was configured with, compared with
        the host's EXPERIMENT_INFO.
    on_mismatch : callable(str), optional
        Called once with a one-line message when the host runs another scenario.
    io_params : PlantParams, optional
        The sensor and valve-input options (and the initial position); the
        plant's own parameters if it has them (a test plant may not).
    """

    def __init__(
        self,
        bus: can.BusABC,
        plant: Plant,
        *,
        payload_kg: Callable[[float], float] | None = None,
        scenario_hash: int | None = None,
        on_mismatch: Callable[[str], None] | None = None,
        io_params: PlantParams | None = None,
    ) -> None:
        self.bus = bus
        self.plant = plant
        self.payload_kg = payload_kg
        self.scenario_hash = scenario_hash
        self.on_mismatch = on_mismatch
        self.listener = ExperimentListener()
        io = io_params if io_params is not None else getattr(plant, "params", PlantParams())
        self.sensor = PositionSensor(io)
        self.valve_offset_v = io.valve_offset_v
        self.payload_source = "own profile" if payload_kg is not None else "plant parameters"
        own = f"0x{scenario_hash:08X}" if scenario_hash is not None else None
        self.experiment: dict[str, object] = {"own_hash": own}
        """What the node knows of the host's experiment: hashes and whether they match."""
        self.position_reported_m = io.initial_position_m
        self._fb = codec(dbc.PLANT_FEEDBACK_ID)
        self._cmd = codec(dbc.VALVE_COMMAND_ID)
        self._fb_data_id = dbc.e2e_data_id(dbc.PLANT_FEEDBACK_ID)
        self._rx = e2e.Receiver(dbc.e2e_data_id(dbc.VALVE_COMMAND_ID), self._cmd.length)
        # Crc and AliveCounter 0 until e2e.protect
        self._pack_fb = self._fb.packer(FEEDBACK_SIGNALS)
        self._volts = self._cmd.unpacker(COMMAND_SIGNALS)
        self._pos_limits = self._fb.limits("RodPosition")
        self._pa_limits = self._fb.limits("PressureA")
        self._pb_limits = self._fb.limits("PressureB")
        self.voltage_v = 0.0
        self.valve_timeout = True  # no command seen yet: 0 V
        self.periods_without_command = VALVE_TIMEOUT_PERIODS
        self.rejected: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.commands_used = 0
        self.timeouts = 0
        self._tx_counter = 0
        self.output: PlantOutput | None = None
        self.send_errors = 0

    # -- receive -------------------------------------------------------
    def _drain(self) -> Iterable[can.Message]:
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            yield msg

    def _take_frames(self, frames: Iterable[can.Message] | None) -> bool:
        """Use the period's frames; True if a valid VALVE_COMMAND was among them.

        The commands go through the E2E receiver once for the whole period;
        the newest accepted one within the DBC's range is held.
        """
        commands = []
        for msg in self._drain() if frames is None else frames:
            kind = dbc.frame_kind(msg)
            if kind is not None:
                self.dropped[kind] += 1
            elif msg.arbitration_id == dbc.VALVE_COMMAND_ID:
                commands.append(bytes(msg.data))
            elif self.listener.take(msg.arbitration_id, msg.data):
                self._check_experiment()
        accepted, refused = self._rx.period(commands)
        self.rejected.update(refused)
        got = False
        for data in accepted:
            (volts,) = self._volts(data)
            if not self._cmd.in_range("ValveVoltage", volts):
                self.rejected["range"] += 1
                continue
            self.voltage_v = volts
            self.commands_used += 1
            got = True
        return got

    def _check_experiment(self) -> None:
        host_hash = self.listener.hash
        if host_hash is None or self.scenario_hash is None or "match" in self.experiment:
            return
        match = host_hash == self.scenario_hash
        self.experiment.update(host_hash=f"0x{host_hash:08X}", match=match)
        if not match and self.on_mismatch is not None:
            name = self.listener.name or "another scenario"
            self.on_mismatch(
                f"the host runs {name} (scenario hash 0x{host_hash:08X}), this "
                f"plant was configured with hash 0x{self.scenario_hash:08X}: its "
                "initial state and options are not the host's experiment"
            )

    def _payload_for(self, t_s: float) -> float | None:
        """The payload of the period that starts at ``t_s``: the host's, else the node's own."""
        tick = round(t_s / dbc.PERIOD_S)
        announced = self.listener.payload_for(tick)
        if announced is not None:
            self.payload_source = "EXPERIMENT"
            return announced
        return self.payload_kg(t_s) if self.payload_kg else None

    # -- tick ----------------------------------------------------------
    def tick(self, t_s: float, frames: Iterable[can.Message] | None = None) -> can.Message:
        """One period: take commands, integrate the period that ended, send feedback.

        ``frames``: the frames received during the period, when the caller
        reads the bus itself (a node process stamping arrivals); None drains
        the bus here.
        """
        self.periods_without_command, self.valve_timeout, expired = valve_watchdog(
            self._take_frames(frames),
            self.output is not None,
            self.periods_without_command,
            self.valve_timeout,
        )
        if expired:
            self.timeouts += 1
            self._rx.lost()
        if self.valve_timeout:
            self.voltage_v = 0.0
        if self.output is None:  # first tick: report the initial state, nothing to integrate
            self.output = self.plant.output()
            self.position_reported_m = self.sensor.read(self.output.position_m)
        else:
            payload = self._payload_for(t_s - dbc.PERIOD_S)
            volts = self.voltage_v + self.valve_offset_v if self.valve_offset_v else self.voltage_v
            self.output = self.plant.step(volts, payload_kg=payload)
            self.position_reported_m = self.sensor.read(self.output.position_m)
        msg = self.feedback_message(t_s)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
        return msg

    def feedback_message(self, t_s: float) -> can.Message:
        """PLANT_FEEDBACK of the current output, each value clamped to its signal's range."""
        out = self.output
        assert out is not None
        data = self._pack_fb(
            int(self.valve_timeout),
            int(out.hard_stop_contact),
            int(self.experiment.get("match") is False),
            clamp(self.position_reported_m, self._pos_limits),
            clamp(out.p_a_pa, self._pa_limits),
            clamp(out.p_b_pa, self._pb_limits),
        )
        e2e.protect(self._fb_data_id, data, self._tx_counter)
        self._tx_counter = (self._tx_counter + 1) & 0x0F
        return can.Message(
            timestamp=t_s, arbitration_id=dbc.PLANT_FEEDBACK_ID, data=data, is_extended_id=False
        )


# module-level functions of numbers and tuples: the compiled bench loop
# (host/bench/kernel_loop.py) compiles these same functions
def valve_watchdog(
    got_command: bool, started: bool, periods_without: int, timed_out: bool
) -> tuple[int, bool, bool]:
    """The valve's timeout after a period: (periods without a command, timed out, expired now).

    A usable command ends a timeout; once the node has reported a state
    (``started``), every period without one counts, and the
    :data:`VALVE_TIMEOUT_PERIODS`-th expires the command (``expired now``:
    the node counts it and tells its E2E receiver).
    """
    if got_command:
        return 0, False, False
    if not started:
        return periods_without, timed_out, False
    periods_without += 1
    if periods_without >= VALVE_TIMEOUT_PERIODS and not timed_out:
        return periods_without, True, True
    return periods_without, timed_out, False


def clamp(value: float, limits: tuple[float, float]) -> float:
    """``value`` within ``limits`` (lo, hi)."""
    lo, hi = limits
    return min(max(value, lo), hi)
