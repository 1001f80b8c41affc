"""Verdicts: PASS, FAIL, INCONCLUSIVE, ERROR, the worst wins, and the exit status that follows.

Every judgement pneubench makes (a run, a report, a comparison row, a learning run, a
fault experiment, a bench test and each of its expectations) is one of four, as a CANoe
test module's are:

- ``PASS``: every expectation that was declared was met;
- ``FAIL``: the device missed a declared requirement (the firmware's fault, as far as the
  bench can tell);
- ``INCONCLUSIVE``: the bench could not hold what the judgement needed (real-time
  deadlines missed by the bench's own processes, a plant that fell behind, a frame made
  late by the host machine, a trace that ends before its experiment), so it cannot tell
  whether the device met it;
- ``ERROR``: the test or the bench itself broke (an exception, a node that never started,
  a run that recorded no frame).

They are ordered PASS < INCONCLUSIVE < FAIL < ERROR and combine by taking the worst: an
inconclusive check never hides a failure, and no failure of the bench is shown as the
device's.  A judgement is made only on what was declared expected; every other
observation is a note beside it (:class:`Check` with ``note=True`` never moves the
verdict).

Exit statuses (:func:`exit_status`): PASS 0, FAIL 1, ERROR 2 (as a usage error: nothing
trustworthy was measured), INCONCLUSIVE 3.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass, field


class Verdict(enum.IntEnum):
    """A judgement; the integer order is the severity (the worst wins)."""

    PASS = 0
    INCONCLUSIVE = 1
    FAIL = 2
    ERROR = 3

    def __str__(self) -> str:
        return self.name

    @classmethod
    def parse(cls, text: str) -> Verdict:
        """``"pass"``, ``"FAIL"``, ...: the verdict of that name (ValueError otherwise)."""
        try:
            return cls[text.strip().upper()]
        except KeyError:
            raise ValueError(
                f"not a verdict: {text!r} (one of {', '.join(v.name for v in cls)})"
            ) from None


EXIT_STATUS = {Verdict.PASS: 0, Verdict.FAIL: 1, Verdict.ERROR: 2, Verdict.INCONCLUSIVE: 3}
"""The process exit status that each verdict gives (a CI reads this)."""


def worst(verdicts: Iterable[Verdict]) -> Verdict:
    """The most severe of ``verdicts``; PASS for none (nothing was declared, nothing missed)."""
    return max(verdicts, default=Verdict.PASS)


def exit_status(verdict: Verdict) -> int:
    """The exit status of a command whose judgement is ``verdict``."""
    return EXIT_STATUS[verdict]


@dataclass(frozen=True)
class Check:
    """One expectation judged: what was measured, against what limit, with what verdict.

    Parameters
    ----------
    name : str
        What was expected, in the user's words (``"within +-2 mm after every step"``).
    verdict : Verdict
        Its judgement; a note's verdict is what it would have been, shown but not counted.
    detail : str
        Why, in one line (the measured value against the limit, or what the bench missed).
    measured : float or None
        The value measured (in ``unit``), where a number says it.
    limit : str or None
        The limit as written (``"<= 0.002"``, ``"in [0.098, 0.102]"``).
    unit : str
        The unit of ``measured`` and ``limit`` (SI: m, s, V, Pa, or "" for counts).
    t_s : float or None
        When it was decided, seconds from tick 0 (the first violation for a FAIL).
    note : bool
        An observation nobody declared as expected: printed, never judged.
    """

    name: str
    verdict: Verdict
    detail: str = ""
    measured: float | None = None
    limit: str | None = None
    unit: str = ""
    t_s: float | None = None
    note: bool = False

    def to_json(self) -> dict[str, object]:
        return {
            "name": self.name,
            "verdict": self.verdict.name,
            "detail": self.detail,
            "measured": self.measured,
            "limit": self.limit,
            "unit": self.unit,
            "t_s": self.t_s,
            "note": self.note,
        }


@dataclass(frozen=True)
class Judgement:
    """The checks of one run (or test) and the verdict they give together."""

    checks: tuple[Check, ...] = field(default_factory=tuple)

    @property
    def verdict(self) -> Verdict:
        return worst(c.verdict for c in self.checks if not c.note)

    @property
    def notes(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if c.note)

    @property
    def judged(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.note)

    def reasons(self) -> list[str]:
        """One line per judged check that is not PASS (the first line of a summary says them)."""
        return [f"{c.name}: {c.detail}" if c.detail else c.name for c in self.judged if c.verdict]

    def to_json(self) -> dict[str, object]:
        return {
            "verdict": self.verdict.name,
            "checks": [c.to_json() for c in self.judged],
            "notes": [c.to_json() for c in self.notes],
        }
