"""What a bench test records: its checks with their evidence, the events it caused, its failures.

A :class:`Judged` is one :class:`~host.analysis.verdict.Check` and the :class:`Evidence` its
plot shows (the signals, the window, the limits); an :class:`Event` is something the
test did (drove the setpoint, injected a fault, pushed gains, rebooted), marked on the
plots.  :class:`RequirementFailed` is how a FAIL stops a test; :class:`Unsupported` is
a step the bench cannot do (the test is skipped, with the reason); :class:`CannotMeasure`
a measurement the device cannot give (the test is INCONCLUSIVE).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from host.analysis.verdict import Check
from host.base.errors import PneubenchError


class RequirementFailed(AssertionError):
    """The device missed an expectation (FAIL); ``check`` says what, when, and by how much."""

    def __init__(self, check: Check) -> None:
        super().__init__(f"{check.name}: {check.detail}")
        self.check = check


class Unsupported(PneubenchError):
    """What the test asks cannot be done on this bench (an external device's NVM, say)."""


class CannotMeasure(PneubenchError):
    """The device cannot be measured over XCP DAQ as the test asks (no DAQ, no XCP, lists
    refused): the test is INCONCLUSIVE with the device's answer, never a pass."""


@dataclass(frozen=True)
class Event:
    """Something the test did, marked on the plots (s from tick 0)."""

    t_s: float
    text: str
    kind: str = "drive"
    until_s: float | None = None
    """A window's end (a fault's), None for an instant."""


@dataclass(frozen=True)
class Evidence:
    """What a check's plot shows: the signals, the window, the limits."""

    signals: tuple[str, ...]
    start_s: float
    end_s: float
    band: tuple[float, float] | None = None
    lines: tuple[float, ...] = ()
    message: str | None = None

    def to_json(self) -> dict[str, object]:
        return {
            "signals": list(self.signals),
            "start_s": self.start_s,
            "end_s": self.end_s,
            "band": list(self.band) if self.band else None,
            "lines": list(self.lines),
            "message": self.message,
        }


@dataclass
class Judged:
    """One check with its evidence (for the report)."""

    check: Check
    evidence: Evidence | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        return {
            **self.check.to_json(),
            "evidence": self.evidence.to_json() if self.evidence else None,
        }
