"""Control: tracking and disturbance with the shipped gains, the learning ILC, the selects.

The requirements are the bench's own measurements of the paper's experiments
(docs/modelling.md, README's results table), stated with their margins: a change that
makes the controller worse fails them, the bench's own numbers pass them.
"""

from __future__ import annotations

import bisect
import math

import pytest

from host.analysis.expect import Always, Tracks
from host.benchtest.session import BenchSession
from host.scenarios.scenario import load, with_trials

PERIOD_S = 0.01
BAND_M = 0.002
SETTLE_S = 2.0
"""paper-tracking's steps settle within +-2 mm in 0.35-1.3 s on the model."""
TRIAL_S = 4.0


def rms_error(bench: BenchSession, start_s: float, end_s: float) -> float:
    """RMS of PositionSetpoint - RodPosition over the window, m: each position against the
    newest setpoint at or before it (in lock-step the same tick's; in real time each frame
    has its own stamp); inf where the window holds no pair."""
    r = bench.samples("PositionSetpoint", start_s, end_s)
    y = bench.samples("RodPosition", start_s, end_s)
    errors = []
    for t, v in zip(y.t_s, y.values, strict=True):
        i = bisect.bisect_right(r.t_s, t + 1e-9) - 1
        if i >= 0:
            errors.append(r.values[i] - v)
    return math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else math.inf


@pytest.mark.requirement("FW-TRK-01")
def test_paper_tracking_settles_within_2mm_after_every_step(bench: BenchSession) -> None:
    bench.drive(enable=True)
    start, end = bench.play("paper-tracking")
    sc = load("paper-tracking")
    steps = [k for k in range(1, sc.n_ticks) if sc.reference[k] != sc.reference[k - 1]]
    for i, k in enumerate(steps):
        t_step = start + k * PERIOD_S
        t_next = start + steps[i + 1] * PERIOD_S if i + 1 < len(steps) else end
        bench.check(
            Tracks(
                "RodPosition", "PositionSetpoint", BAND_M, t_step + SETTLE_S, t_next,
                name=f"within +-2 mm from {SETTLE_S:g} s after the step at {t_step:g} s",
            )
        )  # fmt: skip
    bench.check(Always("NodeState", "==", "RUN", start + 0.01, end, name="RUN throughout"))


@pytest.mark.requirement("FW-DIST-01")
@pytest.mark.parametrize("payload_kg", [15.0, 5.0], ids=["+5kg", "-5kg"])
def test_a_payload_step_is_rejected(running: BenchSession, payload_kg: float) -> None:
    t = 3.0
    running.run_to(t)
    running.drive(payload=payload_kg)
    running.expect_band("RodPosition", 0.1 - 0.010, 0.1 + 0.010, for_s=1.5, name="peak < 10 mm")
    running.run_to(t + 3.0)
    running.check(
        Tracks("RodPosition", "PositionSetpoint", BAND_M, t + 1.5, t + 3.0,
               name="back within +-2 mm 1.5 s after the step")
    )  # fmt: skip


def _learning_run(bench: BenchSession, trials: int = 5) -> float:
    """Enable and play repetitive-cycle's cycle ``trials`` times, one trial each, without
    running it; its start."""
    bench.drive(enable=True)
    start, _ = bench.play(with_trials(load("repetitive-cycle"), trials), run=False)
    return start


@pytest.mark.requirement("FW-LILC-01")
def test_the_learning_ilc_learns_from_trial_to_trial(bench: BenchSession) -> None:
    start = _learning_run(bench)
    bench.run_to(start + 5 * TRIAL_S)
    rms = [rms_error(bench, start + i * TRIAL_S, start + (i + 1) * TRIAL_S) for i in range(5)]
    window = (start, start + 5 * TRIAL_S)
    for i in (2, 3, 4):  # trial 0 is never learned from; trial 1's lesson plays in trial 2
        bench.expect_value(
            f"trial {i} RMS error / trial 1's", rms[i] / rms[1], "<=", 0.5,
            signals=("RodPosition", "PositionSetpoint"), window=window,
        )  # fmt: skip
    bench.expect_value("trial 4 RMS error / trial 1's", rms[4] / rms[1], "<=", 0.2)
    bench.expect_value("trial 4 RMS error", rms[4], "<=", 0.001, unit="m")


@pytest.mark.requirement("FW-LILC-02")
@pytest.mark.faults("silent:node=plant,from=9.0,to=9.4")
def test_a_trial_with_a_safe_entry_is_not_learned_from(bench: BenchSession) -> None:
    start = _learning_run(bench)
    bench.run_to(9.0)  # trial 2; the feedback stops for 0.4 s
    bench.expect("FaultFlags", "has", "LEARNING_FROZEN", within=0.05)
    bench.expect("NodeState", "==", "SAFE", within=0.4, since=9.0)  # how fast: FW-SAFE-01
    bench.run_to(9.6)  # re-arm after the feedback is back: Enable = 0 for one period, then 1
    bench.drive(enable=False)
    bench.run(PERIOD_S)
    bench.drive(enable=True)
    bench.expect("NodeState", "==", "RUN", within=0.05)
    bench.run_to(start + 5 * TRIAL_S)
    rms = [rms_error(bench, start + i * TRIAL_S, start + (i + 1) * TRIAL_S) for i in range(5)]
    bench.expect_value("learning resumes: trial 4 RMS / trial 1's", rms[4] / rms[1], "<=", 0.5)


@pytest.mark.requirement("FW-LILC-02")
def test_a_set_failing_the_dc_condition_freezes_every_trial(bench: BenchSession) -> None:
    # Lp = 2000 V/m > 2 C(1) = 960 V/m: the commit is taken, the law must not learn with it
    bench.gains.expect_applied({"lilc_lp": 2000.0})
    start = _learning_run(bench, trials=4)
    bench.run_to(start + 4 * TRIAL_S)
    bench.check(
        Always("FaultFlags", "has", "LEARNING_FROZEN", start + TRIAL_S, start + 4 * TRIAL_S,
               name="LEARNING_FROZEN in every trial")
    )  # fmt: skip
    rms = [rms_error(bench, start + i * TRIAL_S, start + (i + 1) * TRIAL_S) for i in range(4)]
    bench.expect_value("nothing learned: trial 3 RMS / trial 1's", rms[3] / rms[1], ">=", 0.5)


@pytest.mark.requirement("FW-CTRL-01")
@pytest.mark.parametrize("controller", ["ILC", "PID", "LEARNING_ILC", "IT2_FUZZY", "TS_OBSERVER"])
def test_each_controller_select_takes_effect_bumplessly(
    running: BenchSession, controller: str
) -> None:
    if controller == "ILC":  # from another law: the one running now is the ILC
        running.drive(controller="PID")
        running.expect("ActiveController", "==", "PID", within=2 * PERIOD_S)
        running.run(1.0)
    t = running.now
    running.drive(controller=controller)
    running.expect("ActiveController", "==", controller, within=2 * PERIOD_S)
    running.run(0.1)
    u = running.samples("ValveVoltage", t - 0.05, t + 0.1)
    jump = max(abs(b - a) for a, b in zip(u.values, u.values[1:], strict=False))
    running.expect_value(
        "largest valve step around the switch", jump, "<=", 0.1, unit="V",
        signals=("ValveVoltage",), window=(t - 0.1, t + 0.2),
    )  # fmt: skip
    running.expect_always("NodeState", "==", "RUN", for_s=1.0)
    running.expect_band("RodPosition", 0.1 - BAND_M, 0.1 + BAND_M, for_s=0.5)
