"""Numbers on the command line: every numeric option is parsed by a :class:`Number`, bounded.

An option's value is a number in a range the option states (a duration between one
period and an hour, a Unix time between 1970 and 2106, a probability in [0, 1], a
count from 1 up), finite always: NaN, infinities and values beyond the range are
refused by argparse in one line naming the option, before anything runs, so no node
waits for a NaN deadline and no integer conversion of an infinity traces back.  The
text is parsed with ``float`` or ``int`` after a length check, so a number of any
spelling costs nothing to refuse (``1e99999999`` is ``inf`` at once).

:mod:`host.commands` re-exports these for the subcommands (with ``DURATION``, a
scenario's); the node programs' shared options (:mod:`host.nodes.cli`) and python-can's
bus options (:mod:`host.interfaces.busopts`) use them too, which is why they live at the
bottom, beside :mod:`host.base.errors`.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

MAX_TEXT = 64
"""Longest text read as a number (a float's shortest repr is at most 24 characters)."""
UNIX_MAX_S = 2.0**32 - 1
"""Latest Unix time accepted (2106-02-07): what a trace's 32-bit second field holds."""
WALL_MAX_S = 7 * 24 * 3600.0
"""Longest wall-clock duration of a node program (a week)."""
TIMEOUT_MAX_S = 3600.0
"""Longest timeout of one wait (an hour)."""


@dataclass(frozen=True)
class Number:
    """An argparse ``type``: text -> a finite number in [lo, hi] (``lo_open``: (lo, hi]).

    ``integer``: a whole number (decimal or ``0x`` hex), returned as ``int``.
    ``unit`` is named in the refusal.  Instances compare equal by their bounds, and
    :attr:`bounds` is what tests read back.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    integer: bool = False
    unit: str = ""

    @property
    def __name__(self) -> str:  # argparse names a type in its messages by __name__
        return "integer" if self.integer else "number"

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        kind = "a whole number" if self.integer else "a number"
        if self.lo is None and self.hi is None:
            return f"{kind}{unit}"
        if self.hi is None:
            return f"{kind} {'>' if self.lo_open else '>='} {_fmt(self.lo)}{unit}"
        if self.lo is None:
            return f"{kind} <= {_fmt(self.hi)}{unit}"
        left = "(" if self.lo_open else "["
        return f"{kind} in {left}{_fmt(self.lo)}, {_fmt(self.hi)}]{unit}"

    def __call__(self, text: str) -> float | int:
        value = self.parse(text)
        if not self.admits(value):
            raise argparse.ArgumentTypeError(f"expected {self.describe()}, got {text!r}")
        return value

    def admits(self, value: float) -> bool:
        """Whether a number (parsed, or given in code) is within the bounds."""
        low = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        return not (low or self.hi is not None and value > self.hi)

    def parse(self, text: str) -> float | int:
        """The number the text spells, finite; ArgumentTypeError otherwise."""
        word = str(text).strip()
        if len(word) > MAX_TEXT:
            raise argparse.ArgumentTypeError(
                f"expected {self.describe()}, got a text of {len(word)} characters"
            )
        try:
            if self.integer:
                return int(word, 0)
            value = float(word)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {self.describe()}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected {self.describe()}, got {text!r}")
        return value


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def seconds(hi: float, *, lo: float = 0.0) -> Number:
    """A duration in (lo, hi] s."""
    return Number(lo, hi, lo_open=True, unit="s")


def count(lo: int = 1, hi: int = 1_000_000) -> Number:
    """A whole number in [lo, hi]."""
    return Number(lo, hi, integer=True)


def unix_time() -> Number:
    """A Unix time in [0, :data:`UNIX_MAX_S`] s."""
    return Number(0.0, UNIX_MAX_S, unit="s (Unix time)")


SEED = Number(0, 2**32 - 1, integer=True)
"""A random seed: what numpy's and Python's generators take whole."""
TIMEOUT = seconds(TIMEOUT_MAX_S)
STARTUP = seconds(600.0)
"""Time node processes get to start (10 minutes at most)."""
UNIX_TIME = unix_time()
WALL_DURATION = seconds(WALL_MAX_S)
PHASE_MS = Number(0.0, 10.0, unit="ms")
"""An offset within the 10 ms period."""
PORT = Number(0, 65535, integer=True)
PRESCALER = Number(1, 255, integer=True)
"""An XCP DAQ list's prescaler (its byte)."""
TIME_SCALE = Number(1.0, 100.0)
"""Wall seconds per second of scenario time (host.nodes.realtime.MAX_TIME_SCALE)."""
GAIN_V_M = Number(-20000.0, 20000.0, unit="V/m")
"""An ILC gain, within the firmware table's widest range (m1's; m0's own check is the
design's)."""
BITRATE = Number(1, 10_000_000, integer=True, unit="bit/s")
"""A CAN (FD data phase: up to 10 Mbit/s) bit rate."""
WEIGHT = Number(0.0, 1e9)
"""A cost weight: >= 0, and small enough that a weighted cost stays a finite float."""


@dataclass(frozen=True)
class Numbers:
    """An argparse ``type`` for ``A,B,...``: each item a :class:`Number` (``count`` items, or
    any number of them when None)."""

    item: Number
    count: int | None = None

    @property
    def __name__(self) -> str:
        return "list of numbers"

    def __call__(self, text: str) -> list[float | int]:
        if len(str(text)) > MAX_TEXT * 16:
            raise argparse.ArgumentTypeError("expected a comma-separated list, got a long text")
        items = [s for s in str(text).split(",") if s.strip()]
        if self.count is not None and len(items) != self.count:
            raise argparse.ArgumentTypeError(
                f"expected {self.count} comma-separated numbers, got {text!r}"
            )
        if not items:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
        return [self.item(s) for s in items]
