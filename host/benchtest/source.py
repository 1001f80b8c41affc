"""The host's command in a bench test: set by the test, or played from a scenario's profiles.

:class:`LiveSource` is the bench host's :class:`~host.nodes.sender.HostSource`: the
setpoint, Enable, ControllerSelect and payload the test last drove, until the test plays a
scenario (its reference, controller, trial starts and payload profile from that tick on;
the last setpoint held after its end).  Values are checked against the DBC's ranges
when they are driven, in one line naming the signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.enums import Controller
from host.analysis.signals import resolve
from host.base.errors import InputError
from host.nodes.sender import HostCommand, ScenarioSource
from host.scenarios.scenario import Scenario


def controller_code(controller: str | int) -> int:
    """A ControllerSelect code from its value-table name (``"PID"``, ``"pid"``) or code."""
    if isinstance(controller, bool):
        raise InputError(f"ControllerSelect: not a controller: {controller!r}")
    if isinstance(controller, int):
        if controller not in {int(c) for c in Controller}:
            raise InputError(f"ControllerSelect: no controller {controller}")
        return controller
    try:
        return int(Controller[str(controller).upper()])
    except KeyError:
        names = ", ".join(c.name for c in Controller)
        raise InputError(f"ControllerSelect: no controller {controller!r} ({names})") from None


def _in_range(signal: str, value: float) -> float:
    ref = resolve(signal)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{ref.name}: expected a number in {ref.unit}, got {value!r}")
    lo, hi = ref.minimum, ref.maximum
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise InputError(f"{ref.name}: {value:g} {ref.unit} is outside [{lo:g}, {hi:g}]")
    return float(value)


@dataclass
class _Playing:
    source: ScenarioSource
    k0: int
    n: int


class LiveSource:
    """The command the test drives; a played scenario's command while it lasts."""

    def __init__(self, *, setpoint_m: float = 0.0, payload_kg: float = 10.0) -> None:
        self.setpoint_m = setpoint_m
        self.payload_kg = payload_kg
        self.controller = int(Controller.ILC)
        self.enable = False
        self._trial_start = False
        self._playing: _Playing | None = None

    def drive(
        self,
        *,
        setpoint: float | None = None,
        enable: bool | None = None,
        controller: str | int | None = None,
        payload: float | None = None,
        trial_start: bool = False,
    ) -> list[str]:
        """Change what the host sends from the next period on; what changed, in words."""
        said: list[str] = []
        if setpoint is not None:
            self.setpoint_m = _in_range("SETPOINT.PositionSetpoint", setpoint)
            self._playing = None
            said.append(f"setpoint {self.setpoint_m:g} m")
        if payload is not None:
            self.payload_kg = _in_range("EXPERIMENT.PayloadMass", payload)
            said.append(f"payload {self.payload_kg:g} kg")
        if controller is not None:
            self.controller = controller_code(controller)
            said.append(f"controller {Controller(self.controller).name}")
        if enable is not None:
            self.enable = bool(enable)
            said.append(f"Enable {int(self.enable)}")
        if trial_start:
            self._trial_start = True
            said.append("TrialStart")
        return said

    def play(self, scenario: Scenario, k0: int) -> None:
        """From tick ``k0`` on: the scenario's reference, controller, trials and payload."""
        self._playing = _Playing(ScenarioSource(scenario), k0, scenario.n_ticks)
        self.controller = ScenarioSource(scenario).command(0).controller

    def command(self, k: int) -> HostCommand:
        playing = self._playing
        if playing is not None:
            i = min(k - playing.k0, playing.n - 1)
            cmd = playing.source.command(max(i, 0))
            if k - playing.k0 >= playing.n:
                self.setpoint_m, self.payload_kg = cmd.setpoint_m, cmd.payload_kg
                self._playing = None  # over: its last setpoint and payload hold
            elif k >= playing.k0:
                trial = cmd.trial_start or self._trial_start
                self._trial_start = False
                return HostCommand(
                    cmd.setpoint_m, self.controller, trial, cmd.payload_kg, self.enable
                )
        trial, self._trial_start = self._trial_start, False
        return HostCommand(self.setpoint_m, self.controller, trial, self.payload_kg, self.enable)
