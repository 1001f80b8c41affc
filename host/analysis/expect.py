"""Expectations on a run's signals, each judged into a :class:`~host.analysis.verdict.Check`.

The primitives that scenario expectations and bench tests are both written in:

- :class:`InBand`: a signal stays within ``[lo, hi]`` over a window (every sample; no
  sample at all in the window is a FAIL: the node that sends it was silent);
- :class:`Reaches`: a signal meets a condition (``<``, ``<=``, ``==``, ``!=``, ``>=``,
  ``>``, or in a band) by a deadline, after a start time;
- :class:`Absent`: no frame of a message in a window;
- :class:`Always`: a condition holds at every sample of a window (no sample: FAIL);
- :class:`Tracks`: one signal follows another within a tolerance at every sample of a
  window (``RodPosition`` against ``PositionSetpoint``, each sample against the newest
  sample of the reference at or before it);
- :class:`Value`: a number the test computed from the frames (a trial's RMS error, a
  count's increase) against a limit.

and the expectations a scenario declares (``[expect]``, docs/expectations.md), on the
run's metrics and series:

- :class:`Clean`: no problem event (:data:`host.analysis.events.PROBLEMS`), one check per
  kind of problem found;
- :class:`SettlesAfterSteps`: after every setpoint step the position settles within
  ``+- band_m`` and stays (the ``within_2mm`` rule of :mod:`host.analysis.metrics`);
- :class:`LearningGoal`: the trials' RMS error falls by a factor, or to a level;
- :class:`BenchHealth`: in real time, the bench kept its deadlines and delivered every
  frame on time (else INCONCLUSIVE, naming the side that missed: the bench's own loop or
  node processes, or the firmware's own timer as its CONTROLLER_TIMING and overrun
  reports tell).

A :class:`Condition` compares a signal with a number or with a value-table name
(``NodeState == "SAFE"``), or tests bits of a bit-field signal by the DBC's names
(``FaultFlags has "LEARNING_FROZEN"``, ``lacks``).  Each expectation records when it
was decided, the measured value and its limit, in the signal's unit.  Times are seconds
from tick 0; a window ``[start_s, end_s)``; ``end_s`` None runs to the end of the
recorded frames.
"""

from __future__ import annotations

import math
import operator
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

from host.analysis import metrics as run_metrics
from host.analysis.events import KIND_TEXT, PROBLEMS
from host.analysis.frames import Frames, FrameTable
from host.analysis.metrics import Series
from host.analysis.metrics_types import as_metrics
from host.analysis.signals import Samples, SignalRef, frame_times, message_id, resolve, samples
from host.analysis.trace import Record
from host.analysis.verdict import Check, Verdict
from host.base.errors import InputError

OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<": operator.lt,
    "<=": operator.le,
    "==": operator.eq,
    "!=": operator.ne,
    ">=": operator.ge,
    ">": operator.gt,
}
BIT_OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "has": lambda x, mask: int(x) & int(mask) == int(mask),
    "lacks": lambda x, mask: int(x) & int(mask) == 0,
}
"""Bit tests of a bit-field signal: every bit of the mask set, or none of them."""


class HasFrames(Protocol):
    """A run's result as expectations need it (:class:`host.analysis.results.RunResult`)."""

    records: list[Record]
    t0: float
    metrics: dict[str, Any]
    series: Series | None


@dataclass(frozen=True)
class RunFrames:
    """What expectations are judged on: the records, the time of tick 0, and (for the
    scenario's expectations) the run's metrics and per-tick series."""

    records: Frames
    """The run's frames: records, or the kernel engine's :class:`FrameTable`."""
    t0: float
    end_s: float
    """The end of the recorded run, seconds from tick 0 (a window's default end)."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    series: Series | None = None

    @classmethod
    def of(cls, result: HasFrames) -> RunFrames:
        """The frames of a run's result (its ticks' span is the default window)."""
        m = result.metrics
        return cls(result.records, result.t0, float(m.get("sim_time_s") or 0.0), m, result.series)

    def record_list(self) -> Sequence[Record]:
        """The frames as records (a frame table's made only when a check reads frames)."""
        r = self.records
        return r.records() if isinstance(r, FrameTable) else r

    def samples(self, ref: SignalRef) -> Samples:
        return samples(self.record_list(), ref, t0=self.t0)

    def decoded(self) -> Series:
        """The per-tick series (decoded from the records if the run did not keep it)."""
        if self.series is not None:
            return self.series
        n = round(self.end_s / run_metrics.PERIOD_S) or None
        return run_metrics.decode(self.records, t0=self.t0, n=n)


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
        if op not in (*OPERATORS, "in", *BIT_OPERATORS):
            raise InputError(
                f"unknown comparison {op!r}; one of {', '.join(OPERATORS)}, in, has, lacks"
            )
        if op in BIT_OPERATORS:
            if not isinstance(value, str):
                raise InputError(f"{ref.name} {op} needs bit names, got {value!r}")
            return cls(ref, op, float(ref.mask_of(value)))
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
        if self.op in BIT_OPERATORS:
            return BIT_OPERATORS[self.op](x, self.value)
        return OPERATORS[self.op](x, self.value)

    @property
    def limit(self) -> str:
        if self.op == "in":
            return f"in [{self.value:g}, {self.hi:g}]"
        if self.op in BIT_OPERATORS:
            mask = int(self.value)
            names = [b for i, b in enumerate(self.ref.bits) if mask >> i & 1]
            return f"{self.op} {'|'.join(names)}"
        named = dict(self.ref.choices).get(int(self.value)) if self.ref.choices else None
        return f"{self.op} {named or format(self.value, 'g')}"

    def text(self) -> str:
        return f"{self.ref.signal} {self.limit}"


def _label(ref: SignalRef, x: float) -> str:
    if ref.bits and float(x).is_integer():
        names = [b for i, b in enumerate(ref.bits) if int(x) >> i & 1]
        return f"{int(x)} ({'|'.join(names) or 'none'})"
    named = dict(ref.choices).get(int(x)) if ref.choices and float(x).is_integer() else None
    return named or f"{x:g}"


def _every_sample(
    cond: Condition, run: RunFrames, start_s: float, end_s: float | None, name: str
) -> tuple[str, Samples, Check | None]:
    """The window's title and samples, and the FAIL check if a sample of ``[start_s, end_s)``
    breaks ``cond`` or the window holds none (None: every sample holds it)."""
    ref = cond.ref
    end = run.end_s if end_s is None else end_s
    title = name or f"{cond.text()} from {start_s:g} to {end:g} s"
    got = run.samples(ref).between(start_s, end)
    if not got.values:
        return title, got, Check(
            title, Verdict.FAIL, f"no {ref.message} frame in the window", limit=cond.limit,
            unit=ref.unit, t_s=start_s,
        )  # fmt: skip
    for t, x in zip(got.t_s, got.values, strict=True):
        if not cond.holds(x):
            return title, got, Check(
                title, Verdict.FAIL, f"{ref.signal} = {_label(ref, x)} {ref.unit} at {t:g} s",
                measured=x, limit=cond.limit, unit=ref.unit, t_s=t,
            )  # fmt: skip
    return title, got, None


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
        title, got, failed = _every_sample(cond, run, self.start_s, self.end_s, self.name)
        if failed is not None:
            return failed
        centre = (self.lo + self.hi) / 2
        worst_i = max(range(len(got.values)), key=lambda i: abs(got.values[i] - centre))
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
                    measured=round(t - self.after_s, 9), limit=f"<= {self.by_s - self.after_s:g}",
                    unit="s",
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
            t
            for t in frame_times(run.record_list(), frame_id, t0=run.t0)
            if self.start_s <= t < end
        ]
        if times:
            return Check(
                title, Verdict.FAIL, f"{len(times)} frame(s), the first at {times[0]:g} s",
                measured=float(len(times)), limit="== 0", t_s=times[0],
            )  # fmt: skip
        return Check(title, Verdict.PASS, "none", measured=0.0, limit="== 0")


@dataclass(frozen=True)
class Clean:
    """No problem event: PASS, or one FAIL check per kind of problem the run had."""

    name: str = "clean run"

    def judge_all(self, run: RunFrames) -> list[Check]:
        return [check for _, check in self.judge_kinds(run)]

    def judge_kinds(self, run: RunFrames) -> list[tuple[str | None, Check]]:
        """Each check with the kind of problem it is about (None: the PASS check)."""
        events = [e for e in run.metrics.get("events") or [] if e["kind"] in PROBLEMS]
        if not events:
            return [
                (None, Check(
                    self.name, Verdict.PASS, "no SAFE entry, FAULT, refused change, silent node, "
                    "lost or rejected frame", measured=0.0, limit="== 0",
                ))
            ]  # fmt: skip
        out = []
        for kind, n in Counter(e["kind"] for e in events).items():
            first = next(e for e in events if e["kind"] == kind)
            nodes = sorted({e["node"] for e in events if e["kind"] == kind})
            detail = (
                f"{KIND_TEXT.get(kind, kind)}: {n}, first at {first['t_s']:.2f} s "
                f"({', '.join(nodes)}): {first['detail']}"
            )
            check = Check(self.name, Verdict.FAIL, detail, float(n), "== 0", t_s=first["t_s"])
            out.append((kind, check))
        return out


@dataclass(frozen=True)
class SettlesAfterSteps:
    """After every setpoint step the position enters ``target +- band_m`` and stays there
    (1 s, or half the step if shorter): the rule of metrics.json's ``within_2mm``."""

    band_m: float = run_metrics.BAND_2MM_M
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        mm = self.band_m * 1e3
        title = self.name or f"within +-{mm:g} mm after every step"
        steps = run_metrics.settling(run.decoded(), self.band_m)
        if not steps:
            return Check(
                title, Verdict.INCONCLUSIVE, "the run has no setpoint step (it ended before "
                "the first?)", limit=">= 1 step",
            )  # fmt: skip
        missed = [st for st in steps if not st.held]
        limit = f"== {len(steps)}"
        if not missed:
            last = max(st.settled_s or 0.0 for st in steps)
            return Check(
                title, Verdict.PASS, f"{len(steps)} of {len(steps)} steps held; the slowest "
                f"settled {last:.2f} s after its step", float(len(steps)), limit,
            )  # fmt: skip
        first = missed[0]
        how = (
            "never settled"
            if first.settled_s is None
            else f"settled only {first.settled_s:.2f} s after it, "
            f"{first.end_s - first.t_s - first.settled_s:.2f} s before the next"
        )
        return Check(
            title, Verdict.FAIL, f"{len(missed)} of {len(steps)} steps not held; the first, "
            f"{first.from_m:.3f} -> {first.to_m:.3f} m at {first.t_s:.2f} s, {how}",
            float(len(steps) - len(missed)), limit, t_s=first.t_s,
        )  # fmt: skip


@dataclass(frozen=True)
class Always:
    """``signal OP value`` (or in ``[value, hi]``) at every sample of ``[start_s, end_s)``."""

    signal: str
    op: str
    value: float | str
    start_s: float = 0.0
    end_s: float | None = None
    hi: float | None = None
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        cond = Condition.of(self.signal, self.op, self.value, self.hi)
        ref = cond.ref
        title, got, failed = _every_sample(cond, run, self.start_s, self.end_s, self.name)
        if failed is not None:
            return failed
        x = got.values[-1]
        return Check(
            title, Verdict.PASS, f"{len(got.values)} samples, the last {_label(ref, x)}",
            measured=x, limit=cond.limit, unit=ref.unit, t_s=got.t_s[-1],
        )  # fmt: skip


@dataclass(frozen=True)
class LearningGoal:
    """Over the trials (metrics.json's ``trials``): trial 0's RMS error over the best later
    trial's at least ``rms_reduction``, and/or the last trial's RMS error at most
    ``final_rms_m``.  Fewer than two trials: INCONCLUSIVE (nothing to learn from)."""

    rms_reduction: float | None = None
    final_rms_m: float | None = None

    def judge_all(self, run: RunFrames) -> list[Check]:
        rms = [float(t["rms_error_m"]) for t in run.metrics.get("trials") or []]
        out = []
        if self.rms_reduction is not None:
            title = f"learning: RMS error {self.rms_reduction:g}x lower than trial 0"
            if len(rms) < 2:
                out.append(
                    Check(title, Verdict.INCONCLUSIVE, f"{len(rms)} trial(s): none to compare")
                )
            else:
                best = min(rms[1:])
                k = 1 + rms[1:].index(best)
                ratio = rms[0] / best if best > 0 else math.inf
                verdict = Verdict.PASS if ratio >= self.rms_reduction else Verdict.FAIL
                out.append(
                    Check(
                        title,
                        verdict,
                        f"{ratio:.1f}x: {rms[0] * 1e3:.2f} mm in trial 0, "
                        f"{best * 1e3:.2f} mm in trial {k}",
                        ratio,
                        f">= {self.rms_reduction:g}",
                    )  # fmt: skip
                )
        if self.final_rms_m is not None:
            title = f"learning: last trial's RMS error <= {self.final_rms_m * 1e3:g} mm"
            if len(rms) < 2:
                out.append(
                    Check(title, Verdict.INCONCLUSIVE, f"{len(rms)} trial(s): nothing learned yet")
                )
            else:
                verdict = Verdict.PASS if rms[-1] <= self.final_rms_m else Verdict.FAIL
                out.append(
                    Check(
                        title,
                        verdict,
                        f"{rms[-1] * 1e3:.2f} mm in trial {len(rms) - 1}",
                        rms[-1],
                        f"<= {self.final_rms_m:g}",
                        unit="m",
                    )  # fmt: skip
                )
        return out


@dataclass(frozen=True)
class BenchHealth:
    """In real time: the bench kept its deadlines and made no frame late, else INCONCLUSIVE.

    Two sides can miss, and the check names each: the bench (its own loop's deadline misses
    and the frames its loop made late, in-process; the plant's, host's and logger's
    processes' overruns and skipped periods, and any process's receive queue that overflowed
    while it was not scheduled, with ``--processes``) and the firmware (its own
    timer's overruns and its CONTROLLER_TIMING reports, from a firmware on its own timer).
    Both run on this machine's scheduler, so either makes the run INCONCLUSIVE: what the
    firmware would have done with its deadlines kept cannot be told.  Lock-step: PASS
    (simulated time has no deadline).
    """

    name: str = "bench kept real time"

    def judge(self, run: RunFrames) -> Check:
        bench, firmware = bench_misses(run.metrics)
        if not bench and not firmware:
            if run.metrics.get("clock") != "realtime":
                return Check(self.name, Verdict.PASS, "lock-step: simulated time")
            return Check(self.name, Verdict.PASS, "no deadline missed, no frame late", 0.0, "== 0")
        parts = []
        if bench:
            parts.append("the bench missed " + ", ".join(bench))
        if firmware:
            parts.append("the firmware missed " + ", ".join(firmware))
        return Check(self.name, Verdict.INCONCLUSIVE, "; ".join(parts), limit="== 0")


def bench_misses(m: Mapping[str, object]) -> tuple[list[str], list[str]]:
    """What the bench's side and the firmware's side missed in a real-time run, in words."""
    if m.get("clock") != "realtime":
        return [], []
    m = as_metrics(m)
    # timing and nodes are free-form JSON to the types (no TypedDicts of their own yet)
    timing = cast("dict[str, Any]", m.get("timing") or {})
    nodes = cast("dict[str, Any]", m.get("nodes") or {})
    bench: list[str] = []
    firmware: list[str] = []
    if not m.get("processes"):
        loop = timing.get("bench") or {}
        misses = int(loop.get("overruns") or m.get("deadline_misses") or 0)
        worst = (loop.get("period_error_ms") or {}).get("max")
        if misses:
            late = f" (up to {worst:.1f} ms late)" if worst is not None else ""
            bench.append(f"{misses} deadline(s) of its 10 ms loop{late}")
        host = nodes.get("host") or {}
        late_frames = int(host.get("late_frames") or 0)
        if late_frames:
            bench.append(f"{late_frames} frame(s) not in by the end of their tick")
        if dropped := _queue_dropped(host):
            bench.append(f"{dropped} frame(s) dropped by the bench's full receive queue (the "
                         "trace is incomplete)")  # fmt: skip
        return bench, firmware
    for name in ("plant", "host", "log"):
        t = timing.get(name) or {}
        n = int(t.get("overruns") or 0) + int(t.get("skipped_periods") or 0)
        if n:
            first = t.get("first_miss")
            why = f" (first: {first})" if first else ""
            bench.append(f"{n} deadline(s) of the {name} process{why}")
    for name in ("log", "plant", "firmware", "host", "measure"):
        if dropped := _queue_dropped(nodes.get(name) or {}):
            what = "the trace is incomplete" if name == "log" else "frames it never read"
            bench.append(f"{dropped} frame(s) dropped by the {name} process's full receive "
                         f"queue ({what})")  # fmt: skip
    reported = timing.get("firmware_reported") or {}
    late_fb = int(reported.get("late_frames") or 0) + int(reported.get("missing_frames") or 0)
    if late_fb:
        bench.append(f"{late_fb} feedback frame(s) late or missing at the firmware (its "
                     "CONTROLLER_TIMING)")  # fmt: skip
    fw = timing.get("firmware") or {}
    by_side = fw.get("misses_by_side")
    if isinstance(by_side, dict):  # attributed: the process's misses its own work did not cause
        own = int(by_side.get("firmware") or 0)  # are the bench's (it was not scheduled)
        theirs = int(by_side.get("bench") or 0) + int(by_side.get("unknown") or 0)
        firsts = fw.get("first_miss_by_side") or {}
        if theirs:
            first = firsts.get("bench") or firsts.get("unknown")
            why = f" (first: {first})" if first else ""
            bench.append(f"{theirs} deadline(s) of the firmware process{why}")
    else:
        own = int(fw.get("overruns") or 0) + int(fw.get("skipped_periods") or 0)
    if own:
        firmware.append(f"{own} deadline(s) of its own timer (its count)")
    late_out = sum(
        int((timing.get(node) or {}).get(key) or 0)
        for node, key in (("plant", "late_commands"), ("host", "late_status"))
    )
    if late_out:  # the firmware's frames came late: its own lateness, else the bus's relay
        (firmware if own else bench).append(f"{late_out} of the firmware's frame(s) late")
    return bench, firmware


def _queue_dropped(figures: Mapping[str, Any]) -> int:
    """Frames the kernel dropped from a process's full receive queue (its figures'
    ``receive_queue``; 0 where it has none): the kernel's count, never the device's."""
    return int((figures.get("receive_queue") or {}).get("dropped") or 0)


@dataclass(frozen=True)
class Tracks:
    """``|signal - reference| <= tol`` at every sample of ``signal`` in ``[start_s, end_s)``.

    Each sample is paired with the newest ``reference`` sample at or before it (in
    lock-step the same tick's).  Both signals must share a unit.
    """

    signal: str
    reference: str
    tol: float
    start_s: float = 0.0
    end_s: float | None = None
    name: str = ""

    def judge(self, run: RunFrames) -> Check:
        ref, against = resolve(self.signal), resolve(self.reference)
        tol = _finite(self.tol, f"{ref.name} tolerance")
        if ref.unit != against.unit:
            raise InputError(
                f"{ref.name} ({ref.unit}) cannot track {against.name} ({against.unit})"
            )
        end = run.end_s if self.end_s is None else self.end_s
        title = self.name or (
            f"{ref.signal} within +-{tol:g} {ref.unit} of {against.signal} "
            f"from {self.start_s:g} to {end:g} s"
        )
        limit = f"<= {tol:g}"
        got = run.samples(ref).between(self.start_s, end)
        refs = run.samples(against)
        if not got.values:
            return Check(
                title, Verdict.FAIL, f"no {ref.message} frame in the window", limit=limit,
                unit=ref.unit, t_s=self.start_s,
            )  # fmt: skip
        worst_err, worst_t, j = 0.0, got.t_s[0], -1
        for t, x in zip(got.t_s, got.values, strict=True):
            while j + 1 < len(refs.t_s) and refs.t_s[j + 1] <= t + 1e-9:
                j += 1
            if j < 0:
                return Check(
                    title, Verdict.FAIL, f"no {against.signal} before {t:g} s", limit=limit,
                    unit=ref.unit, t_s=t,
                )  # fmt: skip
            err = abs(x - refs.values[j])
            if err > worst_err:
                worst_err, worst_t = err, t
            if err > tol + 1e-12:
                return Check(
                    title, Verdict.FAIL,
                    f"{err:.6g} {ref.unit} off at {t:g} s ({ref.signal} {x:g}, "
                    f"{against.signal} {refs.values[j]:g})",
                    measured=err, limit=limit, unit=ref.unit, t_s=t,
                )  # fmt: skip
        return Check(
            title, Verdict.PASS, f"{len(got.values)} samples, largest {worst_err:.6g} {ref.unit}",
            measured=worst_err, limit=limit, unit=ref.unit, t_s=worst_t,
        )  # fmt: skip


@dataclass(frozen=True)
class Value:
    """A number computed from the frames (``measured``, in ``unit``) ``OP limit``."""

    name: str
    measured: float
    op: str
    limit: float
    unit: str = ""
    t_s: float | None = None

    def judge(self, run: RunFrames | None = None) -> Check:
        if self.op not in OPERATORS:
            raise InputError(f"unknown comparison {self.op!r}; one of {', '.join(OPERATORS)}")
        x = _finite(self.measured, self.name)
        lim = _finite(self.limit, f"{self.name} limit")
        ok = OPERATORS[self.op](x, lim)
        unit = f" {self.unit}" if self.unit else ""
        return Check(
            self.name, Verdict.PASS if ok else Verdict.FAIL,
            f"{x:.6g}{unit} ({'meets' if ok else 'misses'} {self.op} {lim:g}{unit})",
            measured=x, limit=f"{self.op} {lim:g}", unit=self.unit, t_s=self.t_s,
        )  # fmt: skip


Expectation = InBand | Reaches | Absent | Always | Tracks | Value | SettlesAfterSteps | BenchHealth
"""Anything with ``judge(RunFrames) -> Check``."""
