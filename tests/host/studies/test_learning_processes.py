"""The learning ILC across processes: trials the bench disturbed are marked and left out of the
goals; the firmware's own freeze rule is untouched (host/studies/learn.py)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from host.scenarios.scenario import load, with_trials
from host.studies.learn import (
    TRIAL_EDGE_TICKS,
    bench_report,
    disturbed_trials,
    frozen_trials,
    goals,
)
from tests.helpers.procutil import (
    assert_verdict_or_bench_missed,
    cli,
    expect_in_real_time,
    run_processes_cli,
)

TRIALS = 30


def _metrics(spans: list[list[float]], frames: list[dict]) -> dict:
    return {
        "processes": True,
        "timing": {"bench_disturbed_s": spans, "late_frames": frames},
        "scheduling": {"note": "SCHED_FIFO priority 10 (plant)", "real_time": True},
    }


def test_a_trial_is_disturbed_where_a_frame_the_bench_made_late_reached_a_node() -> None:
    sc = with_trials(load("fast-cycle"), 5)  # trials of 170 periods: 1.7 s
    frame = {
        "t_s": 3.5, "frame": "PLANT_FEEDBACK", "at": "firmware", "what": "missing",
        "side": "bench", "cause": "the plant process not scheduled 9.0 ms at 3.49 s",
    }  # fmt: skip
    m = _metrics([[3.49, 3.5], [6.79, 6.81]], [frame])
    found = disturbed_trials(sc, m)
    # 3.49-3.5 s lies in trial 2 (3.4-5.1 s); 6.79-6.81 s spans the end of trial 3 and
    # the start of trial 4 (6.8 s)
    assert sorted(found) == [2, 3, 4]
    assert "PLANT_FEEDBACK missing at the firmware at 3.50 s" in found[2]
    assert found[3].startswith("the bench missed at 6.79 s")


def test_a_miss_just_after_a_trials_start_disturbs_the_trial_before_it_too() -> None:
    """The firmware starts its trial on the TrialStart it receives, a period or more after
    the bench's schedule: a miss 20 ms into trial 2 may have fallen in its trial 1 (CI: the
    firmware froze the trial after two disturbed ones, which the bench had not marked)."""
    sc = with_trials(load("fast-cycle"), 5)  # trial 2 starts at 3.4 s
    assert sorted(disturbed_trials(sc, _metrics([[3.42, 3.43]], []))) == [1, 2]
    assert sorted(disturbed_trials(sc, _metrics([[3.6, 3.61]], []))) == [2]  # well inside


def test_the_trials_the_firmware_spent_in_safe_after_the_benchs_stall_are_disturbed() -> None:
    """CI, quiet machine: a 0.4 s stall in trial 10 (17.0-18.7 s) sent the firmware to SAFE
    at 18.44 s, out of it at 19.45 s; it 'froze' trial 11, which the bench had not marked.
    A SAFE entry of the firmware's own, away from any miss, disturbs nothing."""
    sc = with_trials(load("fast-cycle"), 14)
    m = _metrics([[17.997, 18.0], [18.405, 18.514]], [])
    m["events"] = [
        {"t_s": 18.44, "node": "firmware", "kind": "safe_entry", "detail": "fb timeout"},
        {"t_s": 19.45, "node": "firmware", "kind": "safe_exit", "detail": "SAFE -> READY"},
        {"t_s": 20.9, "node": "firmware", "kind": "safe_entry", "detail": "its own"},
        {"t_s": 21.5, "node": "firmware", "kind": "safe_exit", "detail": "SAFE -> READY"},
    ]
    found = disturbed_trials(sc, m)
    assert sorted(found) == [10, 11]
    assert found[11].startswith("the firmware was out of control from 18.44 to 19.50 s")


def test_a_trial_whose_trial_start_came_late_is_disturbed() -> None:
    """The host fell 8 periods behind and caught up (measured at load 8: trial 27's
    TrialStart 8 periods late): the firmware started that trial late and the next
    TrialStart cut it short, which froze it; no frame was late at a node near it."""
    sc = with_trials(load("fast-cycle"), 4)  # trials of 170 periods
    m = _metrics([], [])
    m["trials"] = [{"trial": i, "t_s": t} for i, t in enumerate((0.0, 1.7, 3.48, 5.1))]
    found = disturbed_trials(sc, m)
    assert sorted(found) == [2]
    assert found[2].startswith("its TrialStart reached the bus 8 period(s) late, at 3.48 s")
    m["trials"][2]["t_s"] = 3.4  # on time: nothing
    assert disturbed_trials(sc, m) == {}


class _Path:
    """A run's series: the cylinder on its setpoint but where ``off`` says (tick -> error)."""

    def __init__(self, n: int, off: dict[int, float]) -> None:
        self.setpoint_m = [0.1] * n
        self.position_m = [0.1 - off.get(k, 0.0) for k in range(n)]


def test_a_trial_that_began_where_a_disturbed_one_left_the_cylinder_is_disturbed() -> None:
    """CI: a 0.44 s stall of every node in trial 6 left the cylinder 16.7 mm short when
    trial 7 began; the valve saturated and the firmware froze trial 7 by its own rule,
    which the bench had not marked.  A trial that began on the path, after a disturbed
    one or not, is not disturbed by it."""
    sc = with_trials(load("fast-cycle"), 5)  # trials of 170 periods: 2 starts at 340
    n = 5 * 170
    m = _metrics([[2.0, 2.45]], [])  # a stall in trial 1 (1.7-3.4 s)
    off = {k: 0.0167 for k in range(335, 345)}  # 16.7 mm short at trial 2's start
    found = disturbed_trials(sc, m, _Path(n, off))
    assert sorted(found) == [1, 2]
    assert found[2] == (
        "it began 16.7 mm off the setpoint, where disturbed trial 1 left the cylinder "
        "(more than the +-2 mm band)"
    )
    # back on the path by trial 2's start: only the stalled trial is disturbed
    assert sorted(disturbed_trials(sc, m, _Path(n, {k: 0.0015 for k in off}))) == [1]
    # the same miss in trial 2 carried on: trial 3 began off it too, and so on
    chained = {**off, **{k: 0.004 for k in range(505, 515)}}
    assert sorted(disturbed_trials(sc, m, _Path(n, chained))) == [1, 2, 3]
    # an offset at a trial's start after an undisturbed trial is the firmware's own
    assert sorted(disturbed_trials(sc, _metrics([], []), _Path(n, off))) == []
    # no position seen before it began: the bench cannot say it was on the path
    blind = _Path(n, {})
    for k in range(335, 340):
        blind.position_m[k] = float("nan")
    assert "no position seen" in disturbed_trials(sc, m, blind)[2]


class _Flags:
    def __init__(self, flagged: set[int], n: int) -> None:
        self.fault_flags = [32.0 if k in flagged else 0.0 for k in range(n)]  # bit 5


def test_a_frozen_flag_running_on_into_the_next_trials_first_samples_is_the_earlier_trials() -> (
    None
):
    n = 20  # samples per trial
    carried = set(range(20, 40)) | set(range(40, 40 + TRIAL_EDGE_TICKS - 2))
    assert frozen_trials(_Flags(carried, 100), n) == [1]
    # the next trial flagged from its start and on: its own freeze
    assert frozen_trials(_Flags(set(range(20, 60)), 100), n) == [1, 2]
    # a flag of the trial's own, later in it, or at its start after an unflagged trial
    assert frozen_trials(_Flags({65, 66}, 100), n) == [3]
    assert frozen_trials(_Flags({80, 81}, 100), n) == [4]
    assert frozen_trials(_Flags(set(), 100), n) == []


def test_only_the_benches_late_frames_disturb_not_its_bus_stamps() -> None:
    sc = with_trials(load("fast-cycle"), 3)
    late_send = {
        "t_s": 0.5, "frame": "SETPOINT", "at": "bus", "what": "late_send 2.4 ms",
        "side": "bench", "cause": "the host process late",
    }  # fmt: skip
    assert disturbed_trials(sc, _metrics([], [late_send])) == {}


def test_the_goals_leave_the_disturbed_trials_out() -> None:
    rms = [10.0, 5.0, 2.0, 0.5] + [0.5] * 20 + [0.9] + [0.5] * 5  # trial 24: a bench stall
    peak = [3 * v for v in rms]
    design = {"done": False, "reason": "not here"}
    kept = goals(rms, peak, robust=False, design=design, skip={24})
    every = goals(rms, peak, robust=False, design=design)
    assert [g["met"] for g in kept[:3]] == [True, True, True]
    assert every[1]["met"] is False  # the stall's 80 % growth, had it been counted
    assert "the bench did not disturb" in kept[1]["measured"]
    assert goals(rms, peak, robust=False, design=design, skip={0})[0]["met"] is None


def test_the_bench_report_tells_who_froze_which_trial() -> None:
    report = bench_report(_metrics([], []), {2: "why", 5: "why"}, [2, 7], trials=10)
    assert report["frozen_by_bench"] == [2] and report["frozen_by_firmware"] == [7]
    assert report["disturbed_fraction"] == 0.2 and report["undisturbed_trials"] == 8


def test_the_disturbed_fraction_is_of_the_scenarios_trials_not_of_those_the_trace_marked() -> None:
    # measured with --sched off at a load of 17: 50 of 50 trials disturbed, the trace marked
    # only 20 trial starts (SETPOINT frames lost), and the fraction came out as 250 %
    report = bench_report(
        _metrics([], []), {k: "why" for k in range(50)}, [], trials=50, measured=20
    )
    assert report["disturbed_fraction"] == 1.0 and report["undisturbed_trials"] == 0
    assert report["trials_measured"] == 20


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.realtime
def test_learn_across_processes_marks_disturbed_trials_and_learns(tmp_path: Path) -> None:
    out = tmp_path / "learn"
    r = run_processes_cli(
        "learn", "--processes", "--scenario", "fast-cycle", "--trials", str(TRIALS),
        "--out", str(out), "--quiet", timeout=600,
    )  # fmt: skip
    report = json.loads((out / "learn.json").read_text())
    m = json.loads((out / "metrics.json").read_text())
    assert_verdict_or_bench_missed(r, m, allowed=("PASS", "FAIL"))
    bench = report["bench"]
    assert bench["scheduling"]
    # a trial cut off at the end by nodes that fell behind is the bench's (CI: 29 of 30)
    expect_in_real_time(len(report["rms_error_m"]) == TRIALS, "every trial measured", m)
    assert set(bench["frozen_by_bench"]) <= set(bench["disturbed_trials"])
    # the firmware froze nothing of its own in an undisturbed trial: the learning is sound
    assert bench["frozen_by_firmware"] == [], bench
    kept = [v for k, v in enumerate(report["rms_error_m"]) if k not in bench["disturbed_trials"]]
    expect_in_real_time(len(kept) >= TRIALS // 2, "half of the trials undisturbed", m)
    assert min(kept) * 5 < report["rms_error_m"][0] or 0 in bench["disturbed_trials"]
    spans = m["timing"]["bench_disturbed_s"]
    assert (spans == []) is (bench["disturbed_trials"] == [])


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [(["--sched", "off"], "--processes runs only"), (["--processes", "--epoch", "0"], "--epoch")],
)
def test_learn_refuses_real_time_options_where_they_do_not_apply(
    tmp_path: Path, args: list[str], message: str
) -> None:
    r = subprocess.run(
        cli("learn", *args, "--out", str(tmp_path / "x"), "--quiet"),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
