"""Expectations on signals named as the DBC names them, judged into checks with verdicts."""

from __future__ import annotations

import pytest

import dbc
from dbc import e2e
from dbc.codec import codec
from host.analysis.expect import Absent, Condition, InBand, Reaches, RunFrames
from host.analysis.signals import resolve, samples
from host.analysis.trace import Record
from host.analysis.verdict import Check, Judgement, Verdict, exit_status, worst
from host.base.errors import InputError


def _feedback(k: int, y: float, *, corrupt: bool = False) -> Record:
    c = codec(dbc.PLANT_FEEDBACK_ID)
    values = dict.fromkeys(c.signals, 0) | {"AliveCounter": k & 0xF, "RodPosition": y}
    data = bytearray(c.encode(values))
    e2e.protect(dbc.e2e_data_id(dbc.PLANT_FEEDBACK_ID), data, k & 0xF)
    if corrupt:
        data[2] ^= 0x01
    return Record(100.0 + k * dbc.PERIOD_S, dbc.PLANT_FEEDBACK_ID, bytes(data))


def _run(positions: list[float], **kw: bool) -> RunFrames:
    records = [_feedback(k, y, **kw) for k, y in enumerate(positions)]
    return RunFrames(records, 100.0, len(positions) * dbc.PERIOD_S)


@pytest.mark.slow
def test_the_worst_verdict_wins_and_sets_the_exit_status() -> None:
    assert worst([Verdict.PASS, Verdict.INCONCLUSIVE]) is Verdict.INCONCLUSIVE
    assert worst([Verdict.INCONCLUSIVE, Verdict.FAIL]) is Verdict.FAIL
    assert worst([Verdict.FAIL, Verdict.ERROR]) is Verdict.ERROR
    assert worst([]) is Verdict.PASS
    assert [exit_status(v) for v in Verdict] == [0, 3, 1, 2]


def test_a_note_is_shown_and_never_judged() -> None:
    j = Judgement((Check("declared", Verdict.PASS), Check("seen", Verdict.FAIL, note=True)))
    assert j.verdict is Verdict.PASS
    assert [c.name for c in j.notes] == ["seen"]
    assert j.to_json()["verdict"] == "PASS"


def test_an_unknown_signal_is_refused_naming_the_nearest() -> None:
    with pytest.raises(InputError, match="did you mean RodPosition"):
        resolve("RodPositon")


def test_a_signal_in_two_messages_must_be_named_with_its_message() -> None:
    assert resolve("PLANT_FEEDBACK.RodPosition").frame_id == dbc.PLANT_FEEDBACK_ID
    with pytest.raises(InputError, match="several messages"):
        resolve("Crc")


def test_an_enum_compares_by_its_value_table_name() -> None:
    cond = Condition.of("NodeState", "==", "SAFE")
    assert cond.limit == "== SAFE"
    with pytest.raises(InputError, match="has no value 'SAVE'"):
        Condition.of("NodeState", "==", "SAVE")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "x"])
def test_a_limit_that_is_not_a_finite_number_is_refused(bad: object) -> None:
    with pytest.raises(InputError):
        Condition.of("RodPosition", "<", bad)  # type: ignore[arg-type]


def test_frames_failing_their_e2e_check_give_no_samples() -> None:
    run = _run([0.1] * 5, corrupt=True)
    assert samples(run.records, resolve("RodPosition"), t0=run.t0).values == ()


def test_in_band_passes_with_the_farthest_sample_and_fails_at_the_first_violation() -> None:
    ok = InBand("RodPosition", 0.098, 0.102).judge(_run([0.1, 0.1015, 0.0995]))
    assert ok.verdict is Verdict.PASS and ok.measured == pytest.approx(0.1015, abs=1e-6)
    bad = InBand("RodPosition", 0.098, 0.102).judge(_run([0.1, 0.103, 0.09]))
    assert bad.verdict is Verdict.FAIL and bad.t_s == pytest.approx(0.01)
    assert bad.measured == pytest.approx(0.103, abs=1e-6)


def test_in_band_with_no_sample_in_its_window_fails_as_a_silent_node() -> None:
    check = InBand("RodPosition", 0.0, 0.2, start_s=1.0, end_s=2.0).judge(_run([0.1] * 10))
    assert check.verdict is Verdict.FAIL and "no PLANT_FEEDBACK frame" in check.detail


def test_reaches_measures_the_time_from_its_start() -> None:
    run = _run([0.0, 0.02, 0.05, 0.09, 0.1])
    check = Reaches("RodPosition", ">=", 0.09, by_s=0.05, after_s=0.01).judge(run)
    assert check.verdict is Verdict.PASS and check.measured == pytest.approx(0.02)
    late = Reaches("RodPosition", ">=", 0.09, by_s=0.02).judge(run)
    assert late.verdict is Verdict.FAIL


def test_absent_counts_the_frames_in_its_window() -> None:
    run = _run([0.1] * 10)
    assert Absent("PLANT_FEEDBACK", 0.0, 0.05).judge(run).measured == 5
    assert Absent("EXCITATION").judge(run).verdict is Verdict.PASS
