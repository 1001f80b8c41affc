"""The live page's bench without a page: runs, calibration from the page, stop, results whole."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import dbc
from host.analysis.trace import read
from host.base.errors import UsageError
from host.live.runs import LockstepRun
from host.live.session import LiveBench, Note, RunRequest
from tests.helpers.schema import validate

HANG_S = 60.0
"""Bounds a wait on something the bench does (only a hung bench reaches it)."""


def wait_for(what: Callable[[], object], timeout: float = HANG_S) -> object:
    deadline = time.monotonic() + timeout
    while not (got := what()):
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout:g} s")
        time.sleep(0.02)
    return got


def xcp_requests(bench: LiveBench) -> int:
    """XCP requests on the bus so far, once three more ticks have recorded what was sent."""
    run = bench.run
    assert isinstance(run, LockstepRun) and run.bench is not None
    k = run.ticks()
    wait_for(lambda: run.ticks() >= k + 3)
    return sum(1 for r in run.bench.recorder.records if r.can_id == dbc.XCP_MASTER_ID)


def note_after(bench: LiveBench, seen: int, status: str) -> Note:
    """The first note after the ``seen`` first with this status."""
    return wait_for(lambda: next((n for n in bench.notes[seen:] if n.status == status), None))


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """One paced run (1x) calibrated from the page's side, then stopped mid-run."""
    out = Path(tmp_path_factory.mktemp("live"))
    bench = LiveBench(out)
    got: dict = {"bench": bench}
    try:
        run = bench.start(RunRequest(scenario="paper-tracking", speed="1x"))
        wait_for(lambda: run.state == "running")
        wait_for(lambda: bench.active is not None)  # the set read over XCP at the start
        got["before_xcp"] = xcp_requests(bench)
        got["page_refusals"] = [
            bench.request_push("ilc_m0", "abc"),
            bench.request_push("ilc_m0", "30000"),
            bench.request_push("no_such", "1"),
        ]
        got["after_refusals_xcp"] = xcp_requests(bench)
        seen = len(bench.notes)
        bench.request_push("ilc_m0", "50")
        got["committed"] = note_after(bench, seen, "committed")
        got["active_after"] = bench.active
        seen = len(bench.notes)
        bench.request_push("ilc_m0", "5000")
        got["refused"] = note_after(bench, seen, "refused")
        got["second_start"] = pytest.raises(UsageError, bench.start, RunRequest())
        bench.stop()
        assert bench.wait(HANG_S)
        got["snapshot"] = bench.snapshot()
        yield got
    finally:
        bench.close()


@pytest.mark.slow
def test_a_value_refused_on_the_page_names_the_range_and_sends_nothing(calibrated) -> None:
    notes = calibrated["page_refusals"]
    assert [n.status for n in notes] == ["refused on the page"] * 3
    assert "'abc' is not a number (range 0 .. 20000 V/m)" in notes[0].detail
    assert "30000 V/m is outside its range 0 .. 20000 V/m" in notes[1].detail
    assert "unknown parameter 'no_such'" in notes[2].detail
    assert all(n.detail.endswith("nothing sent") for n in notes)
    assert calibrated["after_refusals_xcp"] == calibrated["before_xcp"]


@pytest.mark.slow
def test_a_push_is_committed_and_read_back_over_xcp(calibrated) -> None:
    assert calibrated["committed"].detail == (
        "committed: ilc_m0 = 50 V/m (read back over XCP, equal)"
    )
    assert calibrated["active_after"].ilc_m0_q16 == 50 << 16


@pytest.mark.slow
def test_a_set_the_firmware_refuses_shows_its_reason(calibrated) -> None:
    detail = calibrated["refused"].detail
    assert detail.startswith("firmware rejected the set: ilc_m0 = 5000 V/m")
    assert "saturation bound" in detail
    active = calibrated["snapshot"].active
    assert active.ilc_m0_q16 == 50 << 16  # the refused set changed nothing


@pytest.mark.slow
def test_one_run_at_a_time(calibrated) -> None:
    assert "a run is running: stop it first" in str(calibrated["second_start"].value)


@pytest.mark.slow
def test_a_stopped_run_writes_whole_results_with_the_pushes(calibrated) -> None:
    snap = calibrated["snapshot"]
    assert snap.state == "stopped"
    out = Path(snap.out_dir)
    m = json.loads((out / "metrics.json").read_text())
    validate(m)
    assert m["interrupted"] is True
    assert m["verdict"] == "FAIL"  # interrupted, and a refused change
    pushes = [(g["gains_raw"], g["applied"], g.get("source")) for g in m["gain_changes"]]
    assert pushes == [
        ({"ilc_m0_q16": 50 << 16}, True, "live"),
        ({"ilc_m0_q16": 5000 << 16}, False, "live"),
    ]
    frames = read(out / "trace.blf")
    ticks = round(m["sim_time_s"] / dbc.PERIOD_S)
    setpoints = sum(1 for r in frames if r.can_id == dbc.SETPOINT_ID)
    assert setpoints == ticks  # every tick the run ran is in the trace
    assert snap.ticks == ticks  # and in the page's samples


@pytest.mark.slow
def test_as_fast_as_it_goes_every_tick_is_a_sample(tmp_path: Path) -> None:
    bench = LiveBench(tmp_path)
    try:
        bench.start(RunRequest(scenario="paper-tracking", speed="max", duration_s=5.0))
        assert bench.wait(HANG_S)
        snap = bench.snapshot()
        assert snap.state == "finished"
        assert len(bench.feed.store) == 500 == snap.n_ticks
        assert snap.metrics["verdict"] == "PASS"
        assert snap.so_far is not None and snap.so_far.verdict == "PASS"
    finally:
        bench.close()
