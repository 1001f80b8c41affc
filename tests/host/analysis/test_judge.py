"""A run's verdict is a function of what its scenario declares; the rest are notes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import e2e
from dbc.codec import codec
from host.analysis import metrics
from host.analysis.expect import BenchHealth, RunFrames, SettlesAfterSteps
from host.analysis.judge import described, judge
from host.analysis.trace import Record
from host.analysis.verdict import Verdict
from host.scenarios.scenario import (
    Band,
    Expectations,
    LearningGoal,
    ScenarioError,
    expectations,
    parse,
)


def _feedback(k: int, y: float) -> Record:
    c = codec(dbc.PLANT_FEEDBACK_ID)
    data = bytearray(c.encode(dict.fromkeys(c.signals, 0) | {"AliveCounter": k & 0xF,
                                                             "RodPosition": y}))  # fmt: skip
    e2e.protect(dbc.e2e_data_id(dbc.PLANT_FEEDBACK_ID), data, k & 0xF)
    return Record(k * dbc.PERIOD_S, dbc.PLANT_FEEDBACK_ID, bytes(data))


def _run(m: dict, positions: tuple[float, ...] = (0.1,) * 10) -> RunFrames:
    records = [_feedback(k, y) for k, y in enumerate(positions)]
    m = {"sim_time_s": len(positions) * dbc.PERIOD_S, "events": [], "clock": "lockstep"} | m
    return RunFrames(records, 0.0, m["sim_time_s"], m)


def _event(kind: str, t: float = 1.0, node: str = "plant") -> dict:
    return {"t_s": t, "node": node, "kind": kind, "detail": f"a {kind}"}


def test_a_run_declaring_nothing_is_judged_clean_and_a_problem_fails_it() -> None:
    ok = judge(_run({}), None)
    assert ok.verdict is Verdict.PASS and [c.name for c in ok.judged] == ["clean run"]
    bad = judge(_run({"events": [_event("safe_entry")]}), None)
    assert bad.verdict is Verdict.FAIL and "SAFE entries: 1" in bad.reasons()[0]


def test_clean_false_turns_the_problems_into_notes() -> None:
    j = judge(_run({"events": [_event("safe_entry")]}), Expectations(clean=False, declared=True))
    assert j.verdict is Verdict.PASS
    assert [c.verdict for c in j.notes] == [Verdict.FAIL]


def test_an_undeclared_tracking_miss_is_a_note_not_a_fail() -> None:
    """The paper-disturbance case: no steps, |error| up to 8 mm, nothing of it declared."""
    m = {"steps": [], "max_abs_error_m": 0.0081, "tracking_within_2mm": False}
    j = judge(_run(m), Expectations(declared=True))
    assert j.verdict is Verdict.PASS
    assert j.notes[0].verdict is Verdict.FAIL and "8.10 mm" in j.notes[0].detail


def test_an_interrupted_run_is_inconclusive_unless_it_had_failed() -> None:
    j = judge(_run({"events": [_event("interrupted")], "interrupted": True}), None)
    assert j.verdict is Verdict.INCONCLUSIVE
    both = judge(_run({"events": [_event("interrupted"), _event("fault")]}), None)
    assert both.verdict is Verdict.FAIL


def test_a_bench_stall_in_real_time_is_inconclusive_and_names_the_bench() -> None:
    """The issue's case: three 'silent nodes' on a lossless trace, the bench 9 deadlines late."""
    m = {
        "clock": "realtime",
        "processes": False,
        "deadline_misses": 9,
        "timing": {"bench": {"overruns": 9, "period_error_ms": {"max": 71.6}}},
        "events": [_event("silent", 10.98, n) for n in ("plant", "firmware", "host")],
    }
    j = judge(_run(m), None)
    assert j.verdict is Verdict.INCONCLUSIVE
    health = next(c for c in j.judged if c.name == "bench kept real time")
    assert health.detail == "the bench missed 9 deadline(s) of its 10 ms loop (up to 71.6 ms late)"
    assert "not the firmware's" in next(c for c in j.judged if c.name == "clean run").detail


def test_a_firmware_kept_out_of_run_by_a_stalled_bench_is_inconclusive() -> None:
    """The emulated MCU's case (issue 29): asked for RUN, it stayed in READY with its feedback
    and setpoint timeouts set while the bench missed its deadlines: not the firmware's FAIL."""
    m = {
        "clock": "realtime",
        "timing": {"bench": {"overruns": 5, "period_error_ms": {"max": 30.0}}},
        "events": [_event("not_running", 0.02, "firmware")],
    }
    j = judge(_run(m), None)
    assert j.verdict is Verdict.INCONCLUSIVE
    assert "not the firmware's" in next(c for c in j.judged if c.name == "clean run").detail
    kept = m | {"timing": {"bench": {"overruns": 0}}, "nodes": {"host": {}}}
    assert judge(_run(kept), None).verdict is Verdict.FAIL  # on a bench that kept time: FAIL


def test_a_firmware_kept_out_of_run_and_a_short_trace_while_the_bench_missed_are_inconclusive() -> (
    None
):
    """Measured with --sched off at a load of 17 on 2 cores: the firmware stayed in READY (its
    inputs timed out) and the trace ended 60 ms early, with 4263 deadline misses of the bench:
    neither is the firmware's FAIL."""
    m = {
        "clock": "realtime",
        "processes": True,
        "timing": {"plant": {"overruns": 2979}, "host": {"overruns": 2882}},
        "events": [_event("not_running", 0.01, "firmware"), _event("truncated", 29.94, "trace")],
    }
    j = judge(_run(m), None)
    assert j.verdict is Verdict.INCONCLUSIVE
    assert all("not the firmware's" in c.detail for c in j.judged if c.name == "clean run")
    kept = {"clock": "realtime", "processes": True, "timing": {"plant": {"overruns": 0}},
            "nodes": {"host": {}}, "events": [_event("not_running", 0.01, "firmware")]}  # fmt: skip
    assert judge(_run(kept), None).verdict is Verdict.FAIL  # the bench kept time: the firmware's


def test_a_failure_timing_cannot_cause_stays_the_firmwares_fail() -> None:
    m = {
        "clock": "realtime",
        "timing": {"bench": {"overruns": 2, "period_error_ms": {"max": 4.0}}},
        "events": [_event("commit_refused", node="firmware")],
    }
    assert judge(_run(m), None).verdict is Verdict.FAIL


def test_a_real_time_run_that_kept_time_passes_its_health_check() -> None:
    m = {"clock": "realtime", "timing": {"bench": {"overruns": 0}}, "nodes": {"host": {}}}
    j = judge(_run(m), None)
    assert j.verdict is Verdict.PASS and j.judged[-1].name == "bench kept real time"


def test_across_processes_each_side_is_named() -> None:
    timing = {
        "plant": {"overruns": 1},
        "host": {"overruns": 0},
        "firmware": {"overruns": 3, "skipped_periods": 0},
        "firmware_reported": {"late_frames": 2, "missing_frames": 0},
    }
    check = BenchHealth().judge(_run({"clock": "realtime", "processes": True, "timing": timing}))
    assert check.verdict is Verdict.INCONCLUSIVE
    bench, firmware = check.detail.split("; ")
    assert "1 deadline(s) of the plant process" in bench and "2 feedback frame(s)" in bench
    assert firmware == "the firmware missed 3 deadline(s) of its own timer (its count)"


def test_the_firmware_processs_misses_it_was_not_scheduled_for_are_the_benches() -> None:
    # attributed (host/bench/lateness.py): 2 not scheduled (the bench's), 1 after its own work
    timing = {
        "firmware": {
            "overruns": 3,
            "misses_by_side": {"bench": 2, "firmware": 1},
            "first_miss_by_side": {
                "bench": "the firmware process not scheduled 2.6 ms at 1.00 s",
                "firmware": "the firmware process late 3.0 ms after its own work at 2.00 s",
            },
        },
    }
    check = BenchHealth().judge(_run({"clock": "realtime", "processes": True, "timing": timing}))
    bench, firmware = check.detail.split("; ")
    assert bench == (
        "the bench missed 2 deadline(s) of the firmware process (first: the firmware process "
        "not scheduled 2.6 ms at 1.00 s)"
    )
    assert firmware == "the firmware missed 1 deadline(s) of its own timer (its count)"
    only_bench = {"firmware": {"overruns": 1, "misses_by_side": {"bench": 1}}}
    check = BenchHealth().judge(
        _run({"clock": "realtime", "processes": True, "timing": only_bench})
    )
    assert check.verdict is Verdict.INCONCLUSIVE and "the firmware missed" not in check.detail


def test_lock_step_needs_no_health_check() -> None:
    assert all(c.name != "bench kept real time" for c in judge(_run({}), None).checks)


def test_a_band_the_run_did_not_reach_is_inconclusive_never_pass() -> None:
    band = Band("RodPosition", 0.098, 0.102, from_s=0.0, to_s=5.0)
    cut = judge(_run({}), Expectations(bands=(band,), declared=True))  # 0.1 s of a 5 s window
    assert cut.verdict is Verdict.INCONCLUSIVE and "the window at 5 s" in cut.reasons()[0]
    late = Band("RodPosition", 0.098, 0.102, from_s=6.0)
    after = judge(_run({}), Expectations(bands=(late,), declared=True))
    assert after.verdict is Verdict.INCONCLUSIVE and "before the window" in after.reasons()[0]


def test_a_band_left_is_a_fail_at_the_sample() -> None:
    positions = (0.1,) * 5 + (0.095,) + (0.1,) * 4
    band = Band("RodPosition", 0.098, 0.102, to_s=0.1, name="held")
    j = judge(_run({}, positions), Expectations(bands=(band,), declared=True))
    assert j.verdict is Verdict.FAIL and j.judged[1].t_s == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("rms_mm", "verdict"),
    [
        ((6.75, 5.9, 0.35), Verdict.PASS),
        ((6.75, 5.9, 1.2), Verdict.FAIL),
        ((6.75,), Verdict.INCONCLUSIVE),
    ],
)
def test_the_learning_goal_is_judged_on_the_trials(rms_mm: tuple, verdict: Verdict) -> None:
    trials = [{"rms_error_m": r * 1e-3} for r in rms_mm]
    goal = LearningGoal(rms_reduction=10.0, final_rms_m=0.001)
    j = judge(_run({"trials": trials}), Expectations(learning=goal, declared=True))
    assert j.verdict is verdict


def test_describe_judges_nothing() -> None:
    j = described(judge(_run({"events": [_event("fault")]}), None))
    assert j.judged == () and j.verdict is Verdict.PASS and j.to_json()["checks"] == []


def test_expect_clean_is_still_the_shorthand_and_a_table_declares_more() -> None:
    assert expectations("clean", "x") == Expectations(clean=True, declared=True)
    table = {
        "clean": True,
        "settle_within_m": 0.002,
        "band": [{"signal": "RodPosition", "lo": 0.098, "hi": 0.102, "from_s": 1, "to_s": 2}],
        "learning": {"rms_reduction": 10},
    }
    got = expectations(table, "x", duration_s=5.0)
    assert got.settle_within_m == 0.002 and got.bands[0].to_s == 2.0
    assert expectations(got.to_toml_dict(), "x") == got  # what a frozen scenario carries


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("tidy", 'x: expected "clean" or a table'),
        ({"clen": True}, "x: unknown field 'clen'"),
        ({"band": [{"signal": "RodPosition", "lo": 1, "hi": 0}]}, "x.band[0]: lo must be <= hi"),
        ({"band": [{"signal": "RodPosition", "lo": 0, "hi": 1, "from_s": 9}]}, "not before"),
        ({"settle_within_m": -1}, "x.settle_within_m: must be > 0"),
        ({"learning": {"rms_reduction": 0.5}}, "x.learning.rms_reduction: must be >= 1"),
    ],
)
def test_a_bad_expectation_is_one_line_naming_the_field(value: object, message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")):
        expectations(value, "x", duration_s=5.0)


def test_settling_needs_a_step_in_the_scenarios_own_reference() -> None:
    data = {
        "name": "h",
        "reference": [{"hold": 0.1, "for_s": 1.0}],
        "expect": {"settle_within_m": 0.002},
    }
    with pytest.raises(ScenarioError, match="no setpoint step"):
        parse(data)


@given(
    st.lists(st.floats(0.0, 0.2, allow_nan=False), min_size=2, max_size=4),
    st.lists(st.floats(-0.01, 0.01), min_size=60, max_size=60),
)
def test_settling_at_2mm_is_the_metrics_within_2mm_rule(levels: list, noise: list) -> None:
    """One rule, one place: the expectation at 2 mm holds exactly the steps metrics.json holds."""
    n = len(noise)
    sp = [levels[min(k * len(levels) // n, len(levels) - 1)] for k in range(n)]
    y = [r + e for r, e in zip(sp, noise, strict=True)]
    s = metrics.Series(
        [k * 0.01 for k in range(n)], sp, y, *([[math.nan] * n] * 4), trial_starts=[], controller=0
    )
    held = [x.held for x in metrics.settling(s, metrics.BAND_2MM_M)]
    steps = [metrics._step_metrics(y, *step)["within_2mm"] for step in metrics._steps(sp)]
    assert held == steps
    run = RunFrames([_feedback(0, 0.0)], 0.0, n * 0.01, {}, s)
    check = SettlesAfterSteps().judge(run)
    assert (check.verdict is Verdict.PASS) == (bool(steps) and all(steps))
