"""SAFE: the node stops the valve when its inputs stop, and comes back only when told.

docs/firmware.md, "State machine": fb_timeout_periods = 3, sp_timeout_periods = 10,
reenable_frames = 10 (the parameter table's defaults, which the bench boots with).
"""

from __future__ import annotations

import pytest

from host.benchtest.session import BenchSession

PERIOD_S = 0.01
FB_TIMEOUT_S = 3 * PERIOD_S
SP_TIMEOUT_S = 10 * PERIOD_S
REENABLE_S = 10 * PERIOD_S


@pytest.mark.requirement("FW-SAFE-01")
@pytest.mark.faults("silent:node=plant,from=2.5,to=3.0")
def test_feedback_loss_gives_safe_and_0v_within_the_timeout(running: BenchSession) -> None:
    running.run_to(2.5)  # the plant falls silent here
    running.expect("NodeState", "==", "SAFE", within=FB_TIMEOUT_S)
    running.expect("ValveVoltage", "==", 0.0, within=FB_TIMEOUT_S, since=2.5)
    running.expect_always("ValveVoltage", "==", 0.0, for_s=0.3, name="0 V held while SAFE")


@pytest.mark.requirement("FW-SAFE-02")
@pytest.mark.faults("silent:node=host,ids=0x120,from=2.5,to=3.0")
def test_setpoint_loss_gives_safe_and_0v_within_the_timeout(running: BenchSession) -> None:
    running.run_to(2.5)  # the host's SETPOINT stops here (its EXPERIMENT goes on)
    running.expect_always("NodeState", "==", "RUN", for_s=SP_TIMEOUT_S - 2 * PERIOD_S)
    running.expect("NodeState", "==", "SAFE", within=SP_TIMEOUT_S, since=2.5)
    running.expect("ValveVoltage", "==", 0.0, within=SP_TIMEOUT_S, since=2.5)


@pytest.mark.requirement("FW-SAFE-03")
@pytest.mark.faults("silent:node=plant,from=2.5,to=2.8")
def test_safe_is_not_left_while_enable_stays_high(running: BenchSession) -> None:
    running.run_to(2.5)
    running.expect("NodeState", "==", "SAFE", within=0.3)  # how fast: FW-SAFE-01
    running.run_to(2.8)  # the feedback is back; the host keeps Enable = 1
    running.expect_always("NodeState", "==", "SAFE", for_s=0.5, name="SAFE held without Enable = 0")


@pytest.mark.requirement("FW-SAFE-03")
@pytest.mark.faults("silent:node=plant,from=2.5,to=2.8")
def test_safe_is_left_after_enable_low_and_good_feedback_then_runs(running: BenchSession) -> None:
    running.run_to(2.5)
    running.expect("NodeState", "==", "SAFE", within=0.3)  # how fast: FW-SAFE-01
    running.run_to(2.8)  # the feedback is back from here
    running.drive(enable=False)
    # the first frame after a timeout only resynchronises its counter: the count starts after it
    running.expect_always(
        "NodeState", "==", "SAFE", for_s=REENABLE_S - PERIOD_S, name="SAFE until 10 good periods"
    )
    running.expect("NodeState", "==", "READY", within=3 * PERIOD_S)
    running.drive(enable=True)
    running.expect("NodeState", "==", "RUN", within=2 * PERIOD_S)
    running.expect("ValveVoltage", "!=", 0.0, within=0.1, name="the valve is driven again")
