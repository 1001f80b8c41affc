"""A run with a node that never spoke, stopped speaking or spoke too late is never called clean.

Issue 22's first finding: a firmware silent from tick 0 (its frames never on the bus), one
silent for most of the run, a host whose SETPOINTs never reached the firmware, a plant that
never answered: each was a PASS, or a FAIL with ``clean: true``.  The silence rule is
tested here on every node, for a silence from the start, in the middle and to the end, on
the frames of a real run with one node's frames taken out; then the same on the bench,
with the fault layer silencing the node, through ``run``, ``report`` and ``faults``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from dbc.enums import NodeState
from host.analysis import results
from host.analysis.expect import RunFrames
from host.analysis.judge import judge
from host.analysis.results import RunResult
from host.analysis.trace import Record, open_record_writer, read
from host.analysis.verdict import Verdict
from host.bench.lockstep import BenchOptions, simulate
from host.commands.cli import main
from host.scenarios.scenario import Expectations, Scenario, loads
from tests.helpers.frames import protected

HOLD = """
name = "hold"
controller = "ilc"
duration_s = {duration}
expect = "clean"
start_m = 0.1
[[reference]]
hold = 0.1
for_s = {duration}
[plant]
orientation = "horizontal"
initial_position_m = 0.1
"""
"""The rod starts where the setpoint holds it: a dead controller tracks perfectly here, so
only the silence rule can tell that the run was not clean."""

N = 200
"""Ticks of the run the trace-level cases are cut from (2 s)."""

FRAMES_OF = {
    "plant": (dbc.PLANT_FEEDBACK_ID,),
    "firmware": (dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID),
    "host": (dbc.SETPOINT_ID, dbc.EXPERIMENT_ID),
}
WHERE = {"start": (0, 150), "middle": (80, 120), "end": (120, N)}
"""Ticks [from, to) of each silence."""


def hold(duration: float = N * PERIOD_S, extra: str = "") -> Scenario:
    return loads((HOLD.format(duration=duration) + extra).encode(), source="hold.toml")


@pytest.fixture(scope="module")
def whole() -> RunResult:
    """One clean run's frames (in memory, no files)."""
    res = simulate(BenchOptions(scenario=hold(), out_dir=Path("unused"), trace_name=None))
    assert res.metrics["clean"] is True and res.metrics["verdict"] == "PASS"
    return res


def judged(res: RunResult, records: list[Record], *, ours: bool = True) -> dict:
    """The metrics of these frames, as the run (``ours``) or ``report`` would compute them."""
    m, _ = results.assemble(
        hold() if ours else None,
        records,
        clock="lockstep",
        processes=False,
        wall_s=None,
        nodes=None,
        t0=res.t0 if ours else None,
    )
    return m


def without(res: RunResult, ids: tuple[int, ...], lo: int, hi: int) -> list[Record]:
    """The run's frames less those of ``ids`` in ticks [lo, hi)."""
    return [
        r
        for r in res.records
        if not (r.can_id in ids and lo <= round((r.t_s - res.t0) / PERIOD_S) < hi)
    ]


@pytest.mark.parametrize("ours", [True, False], ids=["run", "report"])
@pytest.mark.parametrize("where", list(WHERE))
@pytest.mark.parametrize("node", list(FRAMES_OF))
def test_a_silent_node_is_an_event_from_the_start_in_the_middle_and_to_the_end(
    whole: RunResult, node: str, where: str, ours: bool
) -> None:
    lo, hi = WHERE[where]
    m = judged(whole, without(whole, FRAMES_OF[node], lo, hi), ours=ours)
    silent = [e for e in m["events"] if e["kind"] == "silent"]
    assert [(e["node"], e["t_s"]) for e in silent] == [(node, lo * PERIOD_S)]
    detail = silent[0]["detail"]
    expected = {
        "start": f"from the start: first at {hi * PERIOD_S:.2f} s",
        "middle": f"back after {(hi - lo) * PERIOD_S:.2f} s",
        "end": "never came back (dead node)",
    }[where]
    assert expected in detail
    assert m["clean"] is False and m["verdict"] == "FAIL"
    assert "silent nodes: 1" in m["problems"]


@pytest.mark.parametrize("node", list(FRAMES_OF))
def test_a_node_never_heard_from_is_silent_for_the_whole_run(whole: RunResult, node: str) -> None:
    m = judged(whole, without(whole, FRAMES_OF[node], 0, N))
    silent = [e for e in m["events"] if e["kind"] == "silent"]
    assert [(e["node"], e["t_s"]) for e in silent] == [(node, 0.0)]
    assert "in the whole run (never heard from)" in silent[0]["detail"]
    assert m["clean"] is False and m["within_2mm"] is False


def test_two_missing_periods_are_not_a_silence(whole: RunResult) -> None:
    m = judged(whole, without(whole, (dbc.PLANT_FEEDBACK_ID,), 0, 2))
    assert not [e for e in m["events"] if e["kind"] == "silent"]


def test_a_trace_from_before_the_experiment_frames_needs_none(whole: RunResult) -> None:
    """A trace alone without EXPERIMENT or EXPERIMENT_INFO frames (an older bench) is judged on
    the frames it has: EXPERIMENT was never due."""
    old = [r for r in whole.records if r.can_id not in (dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID)]
    m = judged(whole, old, ours=False)
    assert m["clean"] is True, m["events"]


def _status(data: bytes, state: int, flags: int) -> bytes:
    c = codec(dbc.CONTROLLER_STATUS_ID)
    raw = c.decode_raw(data)
    raw.update(NodeState=state, FaultFlags=flags)
    return c.encode_raw(raw)


def _with_status(res: RunResult, states: dict[int, tuple[int, int]]) -> list[Record]:
    """The run's frames with CONTROLLER_STATUS of tick k replaced by (state, flags)."""

    out = []
    for r in res.records:
        k = round((r.t_s - res.t0) / PERIOD_S)
        if r.can_id == dbc.CONTROLLER_STATUS_ID and k in states:
            r = Record(r.t_s, r.can_id, protected(r.can_id, _status(r.data, *states[k])))
        out.append(r)
    return out


def test_a_firmware_that_never_leaves_ready_when_asked_to_run_is_an_event(
    whole: RunResult,
) -> None:
    sp_timeout = 2
    ready = {k: (int(NodeState.READY), sp_timeout) for k in range(N)}
    m = judged(whole, _with_status(whole, ready))
    found = [e for e in m["events"] if e["kind"] == "not_running"]
    assert [(e["node"], e["t_s"]) for e in found] == [("firmware", 0.0)]
    assert "stayed in READY to the end of the run: sp timeout" in found[0]["detail"]
    assert m["clean"] is False and m["within_2mm"] is False


def test_a_firmware_stuck_in_init_for_a_second_is_an_event(whole: RunResult) -> None:
    init = {k: (int(NodeState.INIT), 1) for k in range(50, 150)}
    m = judged(whole, _with_status(whole, init))
    found = [e for e in m["events"] if e["kind"] == "not_running"]
    assert [e["t_s"] for e in found] == [0.5]
    assert "stayed in INIT until 1.50 s: fb timeout" in found[0]["detail"]


def test_ready_for_the_first_period_is_no_event(whole: RunResult) -> None:
    m = judged(whole, _with_status(whole, {0: (int(NodeState.READY), 0)}))
    assert m["clean"] is True, m["events"]


def _with_valve_timeout(res: RunResult, ticks: range) -> list[Record]:

    fb = codec(dbc.PLANT_FEEDBACK_ID)
    out = []
    for r in res.records:
        k = round((r.t_s - res.t0) / PERIOD_S)
        if r.can_id == dbc.PLANT_FEEDBACK_ID and k in ticks:
            raw = fb.decode_raw(r.data)
            raw["ValveTimeout"] = 1
            r = Record(r.t_s, r.can_id, protected(r.can_id, fb.encode_raw(raw)))
        out.append(r)
    return out


def test_a_plant_without_a_command_from_the_start_says_valve_timeout(whole: RunResult) -> None:
    """ValveTimeout is set until the first command: set from tick 0 on for the whole run, it
    is the plant never having had a command (it was an edge rule: no edge, no event)."""
    m = judged(whole, _with_valve_timeout(whole, range(N)))
    found = [e for e in m["events"] if e["kind"] == "valve_timeout"]
    assert [(e["node"], e["t_s"]) for e in found] == [("plant", 0.0)]
    assert "from the start (for the whole run)" in found[0]["detail"]
    assert m["clean"] is False


def test_valve_timeout_in_the_first_period_only_is_no_event(whole: RunResult) -> None:
    m = judged(whole, _with_valve_timeout(whole, range(1)))
    assert m["clean"] is True, m["events"]


# -- a trace that ends before its experiment ---------------------------------------------------


def test_a_trace_that_ends_before_its_experiment_is_truncated(whole: RunResult) -> None:
    cut = [r for r in whole.records if r.t_s - whole.t0 < 1.2 - PERIOD_S / 2]
    m = judged(whole, cut, ours=False)
    found = [e for e in m["events"] if e["kind"] == "truncated"]
    assert len(found) == 1 and found[0]["t_s"] == 1.2
    assert "ends at 1.20 s, before its experiment's end at 2.00 s" in found[0]["detail"]
    assert m["clean"] is False and "truncated trace: 1" in m["problems"]
    assert not [e for e in m["events"] if e["kind"] == "silent"]  # the trace stopped, not a node


def test_report_of_a_partial_trace_file_is_inconclusive_as_truncated(
    whole: RunResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "partial.blf"
    writer = open_record_writer(path)
    for r in whole.records[: len(whole.records) * 2 // 3]:
        writer.write(r)
    writer.stop()
    status = main(["report", str(path), "--out", str(tmp_path / "rep"), "--no-plots"])
    out = capsys.readouterr().out
    assert "PASS" not in out and "truncated trace: 1" in out
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["clean"] is False and [e["kind"] for e in m["events"]] == ["truncated"]
    # the firmware did not fail: what it did in the part not recorded cannot be told
    assert m["verdict"] == "INCONCLUSIVE" and status == 3


def test_a_truncated_trace_is_inconclusive_even_where_clean_is_not_expected(
    whole: RunResult,
) -> None:
    cut = [r for r in whole.records if r.t_s - whole.t0 < 1.2 - PERIOD_S / 2]
    m = judged(whole, cut, ours=False)
    run = RunFrames(cut, whole.t0, float(m["sim_time_s"]), m)
    assert judge(run, Expectations(clean=False)).verdict is Verdict.INCONCLUSIVE
    assert judge(run, Expectations()).verdict is Verdict.INCONCLUSIVE


def test_the_trace_announces_the_experiments_length(whole: RunResult) -> None:
    from host.analysis.metrics import declared_ticks

    assert declared_ticks(whole.records) == N


# -- on the bench: the fault layer silences a node ---------------------------------------------

SILENT = '\n[[fault]]\nname = "silent"\nnode = "{node}"\n{window}'


def _silenced(node: str, window: str = "", duration: float = 2.0) -> Scenario:
    return hold(duration, SILENT.format(node=node, window=window))


@pytest.mark.slow
@pytest.mark.parametrize("node", ["firmware", "host", "plant"])
def test_a_node_silenced_from_tick_0_fails_a_clean_run(tmp_path: Path, node: str, capsys) -> None:  # noqa: ANN001
    path = tmp_path / "silent.toml"
    path.write_text(HOLD.format(duration=2.0) + SILENT.format(node=node, window=""))
    out = tmp_path / "run"
    rc = main(["run", "--scenario", str(path), "--out", str(out), "--epoch", "0", "--no-plots"])
    printed = capsys.readouterr().out
    assert rc != 0 and "PASS" not in printed and "silent nodes: 1" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["clean"] is False and m["verdict"] == "FAIL"
    silent = [e for e in m["events"] if e["kind"] == "silent"]
    assert [(e["node"], e["t_s"]) for e in silent] == [(node, 0.0)]
    main(["report", str(out / "trace.blf"), "--out", str(tmp_path / "rep"), "--no-plots"])
    assert "silent nodes: 1" in capsys.readouterr().out
    again = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert again["clean"] is False and again["events"] == [
        e for e in m["events"] if e["kind"] not in ("frames_late",)
    ]


@pytest.mark.slow
def test_a_firmware_silent_for_most_of_the_run_fails_it() -> None:
    res = simulate(
        BenchOptions(scenario=_silenced("firmware", "to = 1.5\n"), out_dir=Path("unused"),
                     trace_name=None)
    )  # fmt: skip
    m = res.metrics
    silent = [e for e in m["events"] if e["kind"] == "silent"]
    assert [(e["node"], e["t_s"]) for e in silent] == [("firmware", 0.0)]
    assert "first at 1.50 s" in silent[0]["detail"]
    assert m["clean"] is False and m["verdict"] == "FAIL"


@pytest.mark.slow
def test_frames_the_fault_layer_dropped_are_not_in_the_trace(tmp_path: Path) -> None:
    """A host silenced from 1 s on: its SETPOINTs after 1 s never reached the bus, so the trace
    (the bus as it was) has none; it used to log them as sent, and the firmware's setpoint
    timeout looked like a run without fault."""
    res = simulate(BenchOptions(scenario=_silenced("host", "from = 1.0\n"), out_dir=tmp_path))
    records = read(res.trace_path)
    setpoints = [r.t_s for r in records if r.can_id == dbc.SETPOINT_ID]
    assert len(setpoints) == 100 and max(setpoints) == pytest.approx(0.99)
    m = res.metrics
    assert [(e["node"], e["t_s"]) for e in m["events"] if e["kind"] == "silent"] == [("host", 1.0)]
    assert m["nodes"]["host"]["setpoints_sent"] == N  # what the host did, beside the bus's view
    assert m["clean"] is False


@pytest.mark.slow
def test_faults_reports_a_silent_firmware_as_detected(tmp_path: Path) -> None:
    from host.studies.faults.run import run_faults

    sc = hold(2.0)
    fault = _silenced("firmware").faults
    report = run_faults(sc, fault, seed=0, out_dir=tmp_path, plots=False)
    assert report["detected"]["events"]["silent"] == 1
    assert report["safe"]["recoveries"] == 0
