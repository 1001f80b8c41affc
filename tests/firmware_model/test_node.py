"""FirmwareNode: frame validation, state machine, timeouts, status frame."""

from __future__ import annotations

import pytest

from firmware_model import codec, e2e
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import (
    FAULT_FB_TIMEOUT,
    FAULT_OVERRUN,
    REJ_COUNTER,
    REJ_CRC,
    REJ_LENGTH,
    REJ_RANGE,
    REJ_RATE,
    STATE_INIT,
    STATE_READY,
    STATE_RUN,
    STATE_SAFE,
    FirmwareNode,
)
from firmware_model.params import Params
from tests.helpers.node import Bench, bad_frames


@pytest.fixture
def bench() -> Bench:
    b = Bench()
    b.run(2)
    assert b.node.state == STATE_RUN
    return b


def test_starts_in_init_and_goes_ready_on_first_valid_feedback() -> None:
    b = Bench()
    assert b.node.state == STATE_INIT
    b.tick(b.sp_frame(enable=0))
    assert b.node.state == STATE_INIT and b.valve_mv() == 0
    b.tick(b.sp_frame(enable=0), b.fb_frame())
    assert b.node.state == STATE_READY


def test_enable_runs_and_disable_returns_to_ready_with_zero_volts(bench: Bench) -> None:
    bench.run(1, sp_um=60_000)
    assert bench.valve_mv() == 600  # 60 V/m * 10 mm
    bench.run(1, sp_um=60_000, enable=0)
    assert bench.node.state == STATE_READY and bench.valve_mv() == 0


def test_each_tick_sends_valve_command_then_status_with_fresh_e2e(bench: Bench) -> None:
    n = len(bench.drv.tx)
    bench.run(1)
    vc, st = bench.drv.tx[n:]
    assert vc.can_id == codec.VALVE_COMMAND_FRAME_ID
    assert st.can_id == codec.CONTROLLER_STATUS_FRAME_ID
    assert e2e.check(vc.can_id, vc.data) and e2e.check(st.can_id, st.data)
    prev = codec.valve_command_unpack(bench.drv.tx[n - 2].data).alive_counter
    assert codec.valve_command_unpack(vc.data).alive_counter == (prev + 1) & 0xF


@pytest.mark.parametrize("reason", [REJ_LENGTH, REJ_CRC, REJ_COUNTER, REJ_RANGE])
def test_each_kind_of_bad_feedback_is_counted_by_reason_and_never_used(
    bench: Bench, reason: int
) -> None:
    frame = bad_frames(bench)[reason]
    u_before = bench.valve_mv()
    bench.tick(bench.sp_frame(sp_um=80_000), frame)
    assert bench.node.rejections[reason] == 1
    assert sum(bench.node.rejections) == 1
    assert bench.node.pos_um == 50_000
    assert bench.valve_mv() == u_before  # stale period: command held, law not stepped
    assert bench.status().rejected_frames == 1


def test_implausible_position_jump_is_rejected_as_rate(bench: Bench) -> None:
    bench.tick(bench.sp_frame(), bench.fb_frame(pos_um=50_000 + 10_001))
    assert bench.node.rejections[REJ_RATE] == 1
    bench.tick(bench.sp_frame(), bench.fb_frame(pos_um=50_000 + 9_000))
    assert bench.node.pos_um == 59_000


def test_bad_setpoints_are_rejected(bench: Bench) -> None:
    f = bench.sp_frame(select=codec.CONTROLLER_SELECT_RAW_MAX + 1)
    bench.tick(f, bench.fb_frame())
    assert bench.node.rejections[REJ_RANGE] == 1
    bad = bytearray(bench.sp_frame().data)
    bad[0] ^= 0xFF
    bench.tick(CanFrame(codec.SETPOINT_FRAME_ID, bytes(bad)), bench.fb_frame())
    assert bench.node.rejections[REJ_CRC] == 1


def test_xcp_and_foreign_ids_are_ignored_not_rejected(bench: Bench) -> None:
    bench.tick(bench.sp_frame(), bench.fb_frame(), CanFrame(0x7F0, bytes(8)), CanFrame(0x555, b""))
    assert sum(bench.node.rejections) == 0 and bench.node.ignored_frames == 2


def test_a_late_frame_and_the_current_one_in_one_period_the_newest_is_used(bench: Bench) -> None:
    bench.tick(bench.sp_frame())  # the feedback of this period comes late
    bench.tick(bench.sp_frame(), bench.fb_frame(pos_um=50_100), bench.fb_frame(pos_um=50_200))
    assert bench.node.pos_um == 50_200 and sum(bench.node.rejections) == 0


def test_a_frame_ahead_of_time_is_refused(bench: Bench) -> None:
    """Two new frames in one period after one in the last: the counter ran ahead of time."""
    bench.tick(bench.sp_frame(), bench.fb_frame(pos_um=50_100), bench.fb_frame(pos_um=50_200))
    assert bench.node.pos_um == 50_100 and bench.node.rejections[REJ_COUNTER] == 1


def test_a_frame_behind_time_is_refused_as_stale(bench: Bench) -> None:
    """After two periods without feedback, a frame one count on is two periods old."""
    bench.tick(bench.sp_frame())
    bench.tick(bench.sp_frame())
    bench.tick(bench.sp_frame(), bench.fb_frame(pos_um=50_100))  # counts on by one: stale
    assert bench.node.pos_um == 50_000 and bench.node.rejections[REJ_COUNTER] == 1


def test_three_periods_without_feedback_enter_safe_at_zero_volts(bench: Bench) -> None:
    bench.run(1, sp_um=60_000)
    for _ in range(2):
        bench.tick(bench.sp_frame(sp_um=60_000))
        assert bench.node.state == STATE_RUN and bench.valve_mv() == 600  # held
    bench.tick(bench.sp_frame(sp_um=60_000))
    assert bench.node.state == STATE_SAFE and bench.valve_mv() == 0
    st = bench.status()
    assert st.node_state == STATE_SAFE and st.fault_flags & FAULT_FB_TIMEOUT
    assert st.timeout_count == 1


def test_safe_freezes_the_integrator(bench: Bench) -> None:
    bench.run(5, sp_um=60_000, select=1)
    i = bench.node.pid.i_q32
    for _ in range(3):
        bench.tick(bench.sp_frame(sp_um=60_000, select=1))
    bench.run(20, sp_um=60_000, select=1)  # feedback back, Enable still high: stays SAFE
    assert bench.node.state == STATE_SAFE and bench.node.pid.i_q32 == i


def test_leaving_safe_needs_reenable_frames_and_enable_low_then_high(bench: Bench) -> None:
    for _ in range(3):
        bench.tick(bench.sp_frame())
    assert bench.node.state == STATE_SAFE
    bench.run(30)  # valid feedback, but Enable never went low
    assert bench.node.state == STATE_SAFE
    for _ in range(3):  # the count restarts
        bench.tick(bench.sp_frame(enable=0))
    # after the timeout the first frame only re-establishes the counter reference
    bench.run(1, enable=0)
    assert bench.node.rejections[REJ_COUNTER] == 2
    bench.run(9, enable=0)  # Enable low, 9 consecutive valid periods: not yet
    assert bench.node.state == STATE_SAFE
    bench.run(1, enable=0)  # the 10th
    assert bench.node.state == STATE_READY
    bench.run(1, enable=1)
    assert bench.node.state == STATE_RUN


def test_a_bad_frame_restarts_the_reenable_count(bench: Bench) -> None:
    for _ in range(3):
        bench.tick(bench.sp_frame())
    bench.run(9, enable=0)
    bench.tick(bench.sp_frame(enable=0), bad_frames(bench)[REJ_CRC])
    bench.run(9, enable=0)
    assert bench.node.state == STATE_SAFE
    bench.run(1, enable=0)
    assert bench.node.state == STATE_READY


def test_setpoint_timeout_enters_safe(bench: Bench) -> None:
    for _ in range(10):
        bench.tick(bench.fb_frame())
    assert bench.node.state == STATE_SAFE


def test_overrun_is_counted_and_flagged_once(bench: Bench) -> None:
    bench.node.note_overrun()
    bench.run(1)
    assert bench.status().overrun_count == 1 and bench.status().fault_flags & FAULT_OVERRUN
    bench.run(1)
    assert not bench.status().fault_flags & FAULT_OVERRUN


def test_switching_controllers_is_bumpless(bench: Bench) -> None:
    bench.pos_um = 50_000
    bench.run(30, sp_um=52_000, select=1)  # PID holds a 2 mm error: P 0.2 V + growing I
    u_pid = bench.valve_mv()
    bench.run(1, sp_um=52_000, select=0)
    assert bench.status().active_controller == 0
    # ILC continues from the PID's output: 0.75 u + 60 V/m * 2 mm * 2
    assert abs(bench.valve_mv() - (0.75 * u_pid + 240)) <= 1
    bench.run(1, sp_um=52_000, select=1)
    u_ilc = bench.valve_mv()
    bench.run(1, sp_um=52_000, select=1)
    assert abs(bench.valve_mv() - u_ilc) <= 1  # PID takes over at the ILC's output


def test_tracking_error_is_reported_in_10_um(bench: Bench) -> None:
    bench.run(1, sp_um=51_234)
    assert bench.status().tracking_error == 123


def test_refused_transmissions_are_counted(bench: Bench) -> None:
    bench.drv.accept_tx = False
    bench.run(1)
    assert bench.node.tx_failures == 2


def test_calibration_commit_is_applied_at_the_start_of_the_tick() -> None:
    class Cal:
        def __init__(self) -> None:
            self.pending: Params | None = None

        def take_commit(self) -> Params | None:
            p, self.pending = self.pending, None
            return p

        def fault_flags(self) -> int:
            return 0b1100

    b = Bench()
    cal = Cal()
    b.node.calibration = cal
    b.run(2)
    cal.pending = Params(ilc_m0_q16=120 << 16)
    b.run(1, sp_um=51_000)
    assert b.valve_mv() == 120  # the new m0 = 120 V/m acts in this very tick
    assert b.status().fault_flags & 0b1100 == 0b1100


def test_out_of_range_params_are_refused_at_construction() -> None:
    with pytest.raises(ValueError, match="u_max_mv"):
        FirmwareNode(MemoryDriver(), Params(u_max_mv=20_000))


def test_learning_ilc_trial_is_frozen_by_a_missing_period() -> None:
    b = Bench(Params(lilc_trial_len=20))
    b.run(2, select=2)
    b.run(1, select=2, trial=1)
    b.tick(b.sp_frame(select=2))  # no feedback: the trial is invalid
    assert b.node.lilc.trial_frozen and b.status().fault_flags & (1 << 5)
