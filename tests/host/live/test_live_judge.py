"""The verdict so far: a finished run's judgement of the part of a run that can be judged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from host.bench.lockstep import BenchOptions, simulate
from host.live.judge import (
    COST_FACTOR,
    MIN_INTERVAL_S,
    FrameLog,
    Pacer,
    judged_ticks,
    so_far,
    step_starts,
)
from host.scenarios.scenario import GainChange, load
from tests.helpers.hyp import light

SC = load("paper-tracking")


@given(done=st.integers(0, SC.n_ticks))
@light
def test_only_whole_steps_are_judged(done: int) -> None:
    n, steps = judged_ticks(SC, done)
    starts = step_starts(SC.reference)
    assert n <= done
    if done == SC.n_ticks:  # the run is over: every step is whole, the last one too
        assert (n, steps) == (done, len(starts))
        return
    assert n == 0 or n in starts  # the cut is where a step begins: every step before is whole
    assert steps == sum(1 for k in starts if k < n)


def test_a_scenario_without_steps_is_judged_to_the_newest_tick() -> None:
    hold = SC.replace(reference=(SC.reference[0],) * 500)
    assert judged_ticks(hold, 321) == (321, 0)


@pytest.fixture(scope="module")
def refused_run(tmp_path_factory: pytest.TempPathFactory):
    """paper-tracking whose gain change at 1 s the firmware refuses (saturation rule)."""
    sc = load("paper-tracking", duration_s=8.0).replace(
        gain_changes=(GainChange(1.0, {"ilc_m0_q16": 5000 << 16}),)
    )
    out = Path(tmp_path_factory.mktemp("refused"))
    return sc, simulate(BenchOptions(sc, out, trace_name=None, plots=False, plant="pure"))


def test_a_refused_commit_shows_in_the_verdict_so_far(refused_run) -> None:
    sc, result = refused_run
    first_step = step_starts(sc.reference)[1]
    judged = so_far(sc, result.records, done=first_step + 1, t0=result.t0,
                    gain_changes=result.metrics["gain_changes"])  # fmt: skip
    assert judged is not None
    assert judged.verdict == "FAIL"
    assert any(e["kind"] == "gain_change_refused" for e in judged.events)
    assert result.metrics["verdict"] == "FAIL"


@pytest.mark.parametrize("chunk", [1, 97, 5000])
def test_frames_converted_as_they_came_are_judged_as_the_records_are(refused_run, chunk) -> None:
    """The live judge converts each frame once, as it comes (FrameLog): the same judgement as
    the records', mid-run and at the end."""
    sc, result = refused_run
    records = result.records
    first_step = step_starts(sc.reference)[1]
    log = FrameLog()
    cut = 0
    for done in (first_step + 1, sc.n_ticks):
        upto = len(records) if done == sc.n_ticks else 6 * done
        while cut < upto:
            log.add(records[cut : min(cut + chunk, upto)])
            cut = min(cut + chunk, upto)
        assert len(log) == upto
        assert log.table().records() == list(records[:upto])
        kw = {"done": done, "t0": result.t0, "gain_changes": result.metrics["gain_changes"]}
        by_records = so_far(sc, records[:upto], **kw)
        by_log = so_far(sc, log.table(), **kw)
        assert by_records is not None and by_log is not None
        assert json.dumps(by_log.metrics, sort_keys=True, default=str) == json.dumps(
            by_records.metrics, sort_keys=True, default=str
        )
        assert by_log.verdict == by_records.verdict == "FAIL"


def test_nothing_is_judged_before_the_first_step_has_begun(refused_run) -> None:
    sc, result = refused_run
    assert so_far(sc, result.records, done=10, t0=result.t0) is None


def test_the_judgement_waits_cost_factor_times_its_own_cost() -> None:
    now = [100.0]
    pacer = Pacer(clock=lambda: now[0])
    assert pacer.due()
    started = pacer.now()
    now[0] += 0.2  # a judgement that took 0.2 s
    pacer.measure(started)
    now[0] += COST_FACTOR * 0.2 - 0.01
    assert not pacer.due()
    now[0] += 0.02
    assert pacer.due()
    pacer.measure(pacer.now())  # a cheap one: at most twice a second all the same
    now[0] += MIN_INTERVAL_S / 2
    assert not pacer.due()
