"""A run's judgement: what its scenario declares it expects, judged; everything else a note.

:func:`judge` turns a scenario's :class:`~host.scenarios.scenario.Expectations` (its ``[expect]``
table, docs/expectations.md) into checks on the run (:mod:`host.analysis.expect`) and
gives their :class:`~host.analysis.verdict.Judgement`:

- judged, as declared: ``clean`` (on by default), ``settle_within_m`` (after every step),
  each ``[[expect.band]]``, the ``[expect.learning]`` goals;
- judged always in real time: :class:`~host.analysis.expect.BenchHealth`.  When the bench
  (or the firmware's process, on this machine's scheduler) missed deadlines, a failure
  that late frames can cause (:data:`TIMING_KINDS`, and every tracking, band and learning
  expectation) is INCONCLUSIVE, not the firmware's FAIL, and says so; a failure timing
  cannot cause (a refused commit, a FAULT, a corrupt frame, another experiment) stays FAIL;
- notes, never judged: what was observed but not declared (within +-2 mm after the steps,
  or at every tick of a run without steps; the learning curve; with ``clean = false``, the
  problems).

An interrupted run, or a trace that ends before its experiment, is INCONCLUSIVE (it did
not run, or was not recorded, to its end), unless something it did record had already
failed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from host.analysis.expect import (
    BenchHealth,
    Clean,
    InBand,
    LearningGoal,
    RunFrames,
    SettlesAfterSteps,
)
from host.analysis.metrics import BAND_2MM_M
from host.analysis.signals import resolve
from host.analysis.verdict import Check, Judgement, Verdict
from host.scenarios.scenario import Band, Expectations

TIMING_KINDS = frozenset(
    {
        "safe_entry",
        "silent",
        "frames_lost",
        "frames_rejected",
        "valve_timeout",
        "rearm",
        "not_running",
        "truncated",
    }
)
"""Problems that frames made late by the bench can cause (a timeout, a gap, a refusal; a
firmware kept out of RUN by its inputs' timeouts; a trace that ends early because the
nodes that fell behind skipped their last periods)."""
INCONCLUSIVE_KINDS = frozenset({"interrupted", "truncated"})
"""Problems that leave the run unfinished rather than failed: it was stopped, or its trace
ends before its experiment (a cut file, a killed logger, nodes that skipped their last
periods); what the device did in the part not recorded cannot be told."""


def check_declared(expect: Expectations) -> None:
    """InputError (one line, the nearest names) for a band on a signal the DBC does not have;
    called before a run starts, so a typo costs nothing."""
    for band in expect.bands:
        resolve(band.signal)


def judge(run: RunFrames, expect: Expectations | None) -> Judgement:
    """The checks of the declared expectations (default: clean alone) and the notes."""
    expect = expect if expect is not None else Expectations()
    judged: list[tuple[Check, bool]] = []  # (check, could late frames have caused it)
    notes: list[Check] = []
    if not run.records:
        if run.metrics.get("interrupted"):
            why = "interrupted before its first tick: nothing to judge"
            return Judgement((Check("frames recorded", Verdict.INCONCLUSIVE, why),))
        return Judgement((Check("frames recorded", Verdict.ERROR, "the run recorded no frame"),))
    for kind, check in Clean().judge_kinds(run):
        if kind in INCONCLUSIVE_KINDS:
            check = dataclasses.replace(check, verdict=Verdict.INCONCLUSIVE)
        if expect.clean or kind in INCONCLUSIVE_KINDS:
            judged.append((check, kind in TIMING_KINDS))
        else:
            notes.append(check)
    judged += [(c, True) for c in _tracking(run, expect, notes)]
    judged += [(_band(run, band), True) for band in expect.bands]
    if expect.learning is not None:
        goal = LearningGoal(expect.learning.rms_reduction, expect.learning.final_rms_m)
        judged += [(c, True) for c in goal.judge_all(run)]
    else:
        notes += _learning_note(run)
    checks = _attributed(run, judged)
    return Judgement(tuple(checks) + tuple(dataclasses.replace(c, note=True) for c in notes))


def described(judgement: Judgement) -> Judgement:
    """Every check as a note: what ``report --describe`` shows (nothing judged)."""
    return Judgement(tuple(dataclasses.replace(c, note=True) for c in judgement.checks))


def _attributed(run: RunFrames, judged: Iterable[tuple[Check, bool]]) -> list[Check]:
    """The checks, with the bench's health; timing-caused failures INCONCLUSIVE if it missed
    (and the timing-caused INCONCLUSIVE ones, a truncated trace, say so too)."""
    out = [c for c, _ in judged]
    if run.metrics.get("clock") != "realtime":
        return out
    health = BenchHealth().judge(run)
    if health.verdict is Verdict.PASS:
        return [*out, health]
    why = "the bench did not keep real time (see 'bench kept real time'): not the firmware's"
    out = [
        dataclasses.replace(c, verdict=Verdict.INCONCLUSIVE, detail=f"{c.detail}; {why}")
        if c.verdict in (Verdict.FAIL, Verdict.INCONCLUSIVE) and sensitive
        else c
        for c, sensitive in judged
    ]
    return [*out, health]


def _tracking(run: RunFrames, expect: Expectations, notes: list[Check]) -> list[Check]:
    """The declared settling check; undeclared, the +-2 mm observation as a note."""
    m = run.metrics
    if expect.settle_within_m is not None:
        return [SettlesAfterSteps(expect.settle_within_m).judge(run)]
    if m.get("steps"):
        notes.append(SettlesAfterSteps(BAND_2MM_M).judge(run))
    elif m.get("max_abs_error_m") is not None:
        err = float(m["max_abs_error_m"])
        ok = bool(m.get("tracking_within_2mm"))
        notes.append(
            Check(
                "|error| <= 2 mm at every tick (a run without steps)",
                Verdict.PASS if ok else Verdict.FAIL,
                f"largest |error| {err * 1e3:.2f} mm",
                err,
                f"<= {BAND_2MM_M:g}",
                "m",
            )
        )
    return []


def _band(run: RunFrames, band: Band) -> Check:
    """A declared band; a window the run did not reach, or cut short, cannot PASS."""
    end = band.to_s if band.to_s is not None else run.end_s
    check = InBand(band.signal, band.lo, band.hi, band.from_s, min(end, run.end_s), band.name)
    if band.from_s >= run.end_s:
        title = band.name or f"{band.signal} in [{band.lo:g}, {band.hi:g}] from {band.from_s:g} s"
        return Check(
            title,
            Verdict.INCONCLUSIVE,
            f"the run ended at {run.end_s:g} s, before the window",
            limit=f"in [{band.lo:g}, {band.hi:g}]",
            t_s=band.from_s,
        )
    got = check.judge(run)
    if got.verdict is Verdict.PASS and end > run.end_s + 1e-9:
        return dataclasses.replace(
            got,
            verdict=Verdict.INCONCLUSIVE,
            detail=f"{got.detail}; the run ended at {run.end_s:g} s, the window at {end:g} s",
        )
    return got


def _learning_note(run: RunFrames) -> list[Check]:
    trials = run.metrics.get("trials") or []
    if len(trials) < 2:
        return []
    first, last = float(trials[0]["rms_error_m"]), float(trials[-1]["rms_error_m"])
    ratio = first / last if last > 0 else float("inf")
    return [
        Check(
            "learning curve",
            Verdict.PASS,
            f"RMS error {first * 1e3:.2f} mm in trial 0, {last * 1e3:.2f} mm in trial "
            f"{len(trials) - 1} ({ratio:.1f}x lower)",
            ratio,
        )
    ]
