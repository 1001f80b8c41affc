"""tune stops when it is done and says why; its summary says which goals the best set meets
and names a run better on both plotted goals; every long job's bar shows an ETA."""

from __future__ import annotations

from types import SimpleNamespace

from rich.progress import TimeRemainingColumn

from host.studies import sweep_report, tune_report
from host.studies.tune import Stall, TuneSettings, _why_stopped


def _feed(stall: Stall, costs: list[float]) -> list[bool]:
    return [stall(SimpleNamespace(fun=c)) for c in costs]


def test_a_search_whose_best_cost_stops_improving_stops() -> None:
    """The issue's ILC tune: 0.005523 -> 0.005483 over 4.5 minutes, under 1 %."""
    stall = Stall(patience=5, min_improvement=0.01)
    stops = _feed(stall, [0.0096, 0.0060, 0.005523, 0.00551, 0.0055, 0.00549, 0.005485, 0.005483])
    assert stops == [False] * 7 + [True]
    why = _why_stopped(False, SimpleNamespace(success=False), stall, TuneSettings(), 19)
    assert why["reason"] == "stalled" and "over the last 5 generations" in why["text"]


def test_a_search_still_improving_runs_on() -> None:
    stall = Stall(patience=3, min_improvement=0.01)
    assert not any(_feed(stall, [1.0, 0.9, 0.8, 0.7, 0.6, 0.5]))
    assert not any(_feed(Stall(patience=0, min_improvement=0.5), [1.0] * 20))


def test_the_reason_is_said_for_convergence_the_budget_and_an_interruption() -> None:
    improving = Stall(patience=3, min_improvement=0.01)
    _feed(improving, [1.0, 0.5, 0.25])
    settings = TuneSettings()
    assert (
        _why_stopped(False, SimpleNamespace(success=True), improving, settings, 9)["reason"]
        == "converged"
    )
    assert (
        _why_stopped(False, SimpleNamespace(success=False), improving, settings, 3)["reason"]
        == "budget"
    )
    assert _why_stopped(True, None, improving, settings, 9)["reason"] == "interrupted"


def _entry(n: int, settle: float, os_pct: float, cost: float, **m: object) -> dict:
    metrics = {"settling_time_s": settle, "overshoot_pct": os_pct, "ise_m2s": cost,
               "tracking_within_2mm": True, "clean": True} | m  # fmt: skip
    return {"n": n, "gains": {"ilc_m0": 50.0}, "gains_raw": {"ilc_m0_q16": 50 << 16},
            "cost": cost, "metrics": metrics}  # fmt: skip


def test_a_run_better_on_both_plotted_goals_than_the_best_is_found() -> None:
    best = _entry(1, 0.57, 10.6, 0.0055)
    evaluations = [
        best,
        _entry(2, 0.45, 6.0, 0.0061),  # better on both: named
        _entry(3, 0.45, 12.0, 0.0060),  # better on one only
        _entry(4, 0.40, 5.0, 0.0070, clean=False),  # not clean: never offered
    ]
    found = tune_report.dominating(evaluations, best)
    assert [d["evaluation"] for d in found] == [2]


def test_the_goals_the_best_set_meets_are_said() -> None:
    met = dict(tune_report.goals_met(_entry(1, 0.57, 10.6, 0.0033)["metrics"]))
    assert met["ISE <= 0.0044 m^2 s (the paper's ILC)"] is True
    assert met["first step 2 % settling <= 0.5 s"] is False
    assert met["first step overshoot <= 5 %"] is False


def test_the_tune_and_sweep_bars_show_an_eta() -> None:
    for bar, _ in (tune_report._progress(600, False), sweep_report._progress(200, False)):
        assert any(isinstance(c, TimeRemainingColumn) for c in bar.columns)
