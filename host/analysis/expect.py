"""Expectations on a run's signals, each judged into a :class:`~host.analysis.verdict.Check`.

The primitives that scenario expectations and bench tests are both written in:

- :class:`InBand`: a signal stays within ``[lo, hi]`` over a window (every sample; no
  sample at all in the window is a FAIL: the node that sends it was silent);
- :class:`Reaches`: a signal meets a condition (``<``, ``<=``, ``==``, ``!=``, ``>=``,
  ``>``, or in a band) by a deadline, after a start time;
- :class:`Absent`: no frame of a message in a window.

A :class:`Condition` compares a signal with a number or with a value-table name
(``NodeState == "SAFE"``).  Each expectation records when it was decided, the measured
value and its limit, in the signal's unit.  Times are seconds from tick 0; a window
``[start_s, end_s)``; ``end_s`` None runs to the end of the recorded frames.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass

from host.analysis.results import RunResult
from host.analysis.signals import Samples, SignalRef, frame_times, message_id, resolve, samples
from host.analysis.trace import Record
from host.analysis.verdict import Check, Verdict
from host.errors import InputError

OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<": operator.lt,
    "<=": operator.le,
    "==": operator.eq,
    "!=": operator.ne,
    ">=": operator.ge,
    ">": operator.gt,
}


@dataclass(frozen=True)
class RunFrames:
    """The frames expectations are judged on: the records and the time of tick 0."""

    records: list[Record]
    t0: float
    end_s: float
    """The end of the recorded run, seconds from tick 0 (a window's default end)."""

    @classmethod
    def of(cls, result: RunResult) -> RunFrames:
        """The frames of a run's result (its ticks' span is the default window)."""
        return cls(result.records, result.t0, float(result.metrics.get("sim_time_s") or 0.0))

    def samples(self, ref: SignalRef) -> Samples:
        return samples(self.records, ref, t0=self.t0)


def _finite(x: float, what: str) -> float:
    if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
        raise InputError(f"{what} must be a finite number, got {x!r}")
    return float(x)


@dataclass(frozen=True)
class Condition:
    """``signal OP value`` (value a number or a value-table name), or ``lo <= signal <= hi``."""

    ref: SignalRef
    op: str
    value: float
    hi: float | None = None

    @classmethod
    def of(cls, signal: str, op: str, value: float | str, hi: float | None = None) -> Condition:
        ref = resolve(signal)
        if op not in (*OPERATORS, "in"):
            raise InputError(f"unknown comparison {op!r}; one of {', '.join(OPERATORS)}, in")
        v = ref.value_of(value) if isinstance(value, str) else _finite(value, f"{ref.name} limit")
        if op == "in":
            if hi is None:
                raise InputError(f"{ref.name} in [lo, hi] needs both limits")
            hi = _finite(hi, f"{ref.name} upper limit")
            if not v <= hi:
                raise InputError(f"{ref.name} in [{v:g}, {hi:g}]: need lo <= hi")
        return cls(ref, op, float(v), hi)

    def holds(self, x: float) -> bool:
        if self.op == "in":
            assert self.hi is not None
            return self.value <= x <= self.hi
        return OPERATORS[self.op](x, self.value)

    @property
    def limit(self) -> str:
        if self.op == "in":
            return f"in [{self.value:g}, {self.hi:g}]"
        named = dict(self.ref.choices).get(int(self.value)) if self.ref.choices else None
        return f"{self.op} {named or format(self.value, 'g')}"

    def text(self) -> str:
        return f"{self.ref.signal} {self.limit}"


def _label(ref: SignalRef, x: float) -> str:
    named = dict(ref.choices).get(int(x)) if ref.choices and float(x).is_integer() else None
    return named or f"{x:g}"


@dataclass(frozen=True)
class InBand:
    """``signal`` within ``[lo, hi]`` at every sample of ``[start_s, end_s)``."""

    signal: str
    lo: float
    hi: float
    start_s: float = 0.0
    end_s: float | None = None
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        cond = Condition.of(self.signal, "in", self.lo, self.hi)
        ref = cond.ref
        end = run.end_s if self.end_s is None else self.end_s
        title = self.name or f"{cond.text()} from {self.start_s:g} to {end:g} s"
        got = run.samples(ref).between(self.start_s, end)
        if not got.values:
            return Check(
                title, Verdict.FAIL, f"no {ref.message} frame in the window", limit=cond.limit,
                unit=ref.unit, t_s=self.start_s,
            )  # fmt: skip
        centre = (self.lo + self.hi) / 2
        worst_i = max(range(len(got.values)), key=lambda i: abs(got.values[i] - centre))
        for t, x in zip(got.t_s, got.values, strict=True):
            if not cond.holds(x):
                return Check(
                    title, Verdict.FAIL, f"{ref.signal} = {_label(ref, x)} {ref.unit} at {t:g} s",
                    measured=x, limit=cond.limit, unit=ref.unit, t_s=t,
                )  # fmt: skip
        x = got.values[worst_i]
        return Check(
            title, Verdict.PASS, f"{len(got.values)} samples, farthest {x:g} {ref.unit}",
            measured=x, limit=cond.limit, unit=ref.unit, t_s=got.t_s[worst_i],
        )  # fmt: skip


@dataclass(frozen=True)
class Reaches:
    """``signal OP value`` (or in ``[value, hi]``) at some sample in ``[after_s, by_s]``."""

    signal: str
    op: str
    value: float | str
    by_s: float
    after_s: float = 0.0
    hi: float | None = None
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        cond = Condition.of(self.signal, self.op, self.value, self.hi)
        ref = cond.ref
        title = self.name or f"{cond.text()} by {self.by_s:g} s (after {self.after_s:g} s)"
        got = run.samples(ref).between(self.after_s, self.by_s + 1e-6)
        for t, x in zip(got.t_s, got.values, strict=True):
            if cond.holds(x):
                return Check(
                    title, Verdict.PASS, f"at {t:g} s ({t - self.after_s:.3f} s after the start)",
                    measured=t - self.after_s, limit=f"<= {self.by_s - self.after_s:g}", unit="s",
                    t_s=t,
                )  # fmt: skip
        last = f"; last {_label(ref, got.values[-1])} {ref.unit}" if got.values else ""
        return Check(
            title, Verdict.FAIL, f"not by {self.by_s:g} s ({len(got.values)} samples{last})",
            limit=f"<= {self.by_s - self.after_s:g}", unit="s", t_s=self.by_s,
        )  # fmt: skip


@dataclass(frozen=True)
class Absent:
    """No frame of ``message`` in ``[start_s, end_s)``."""

    message: str
    start_s: float = 0.0
    end_s: float | None = None
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        frame_id = message_id(self.message)
        end = run.end_s if self.end_s is None else self.end_s
        title = self.name or f"no {self.message} from {self.start_s:g} to {end:g} s"
        times = [
            t for t in frame_times(run.records, frame_id, t0=run.t0) if self.start_s <= t < end
        ]
        if times:
            return Check(
                title, Verdict.FAIL, f"{len(times)} frame(s), the first at {times[0]:g} s",
                measured=float(len(times)), limit="== 0", t_s=times[0],
            )  # fmt: skip
        return Check(title, Verdict.PASS, "none", measured=0.0, limit="== 0")


Expectation = InBand | Reaches | Absent
"""Anything with ``judge(RunFrames) -> Check``."""
