"""The firmware node's identification excitation (EXCITATION) and its two fuzzy laws."""

from __future__ import annotations

from firmware_model import codec, e2e
from firmware_model.controllers import CTRL_IT2_FUZZY, CTRL_TS_OBSERVER, It2Fuzzy, TsObserver
from firmware_model.hal import CanFrame
from firmware_model.node import REJ_COUNTER, REJ_RANGE, STATE_RUN
from firmware_model.params import Params
from tests.helpers.node import Bench


class ExcBench(Bench):
    """The node's test bench with an EXCITATION sender beside the setpoint's."""

    def __init__(self, params: Params | None = None) -> None:
        super().__init__(params)
        self.ce = 0

    def exc_frame(self, mv: int, counter: int | None = None) -> CanFrame:
        if counter is None:
            self.ce = (self.ce + 1) & 0xF
            counter = self.ce
        b = bytearray(codec.excitation_pack(codec.Excitation(0, counter, mv)))
        e2e.protect(codec.EXCITATION_FRAME_ID, b, counter)
        return CanFrame(codec.EXCITATION_FRAME_ID, bytes(b))

    def command(self) -> codec.ValveCommand:
        return codec.valve_command_unpack(self.drv.tx[-2].data)


def _running(params: Params | None = None) -> ExcBench:
    b = ExcBench(params)
    b.run(2)
    assert b.node.state == STATE_RUN
    return b


def test_excitation_is_added_to_the_law_output_and_flagged() -> None:
    b = _running()  # setpoint = position: the ILC's output is 0
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(1500))
    assert b.command().valve_voltage == 1500
    assert b.command().excitation_applied == 1
    assert b.node.ilc.u_uv == 0  # the law never sees the excitation


def test_excitation_beyond_its_calibrated_limit_is_rejected_and_not_applied() -> None:
    b = _running(Params(exc_limit_mv=1000))
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(1001))
    assert b.node.rejections[REJ_RANGE] == 1
    assert b.command() == codec.ValveCommand(b.command().crc, b.command().alive_counter, 0, 0)


def test_a_repeated_excitation_counter_is_rejected() -> None:
    b = _running()
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(500))
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(700, counter=b.ce))
    assert b.node.rejections[REJ_COUNTER] == 1
    assert b.command().valve_voltage == 500  # still fresh: the last valid voltage


def test_stale_excitation_drops_to_zero_after_its_timeout() -> None:
    b = _running(Params(exc_timeout_periods=3))
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(800))
    applied = []
    for _ in range(4):
        b.run(1)
        applied.append(b.command().excitation_applied)
    assert applied == [1, 1, 0, 0]
    assert b.command().valve_voltage == 0
    # after the timeout a frame with any counter only resynchronises (the E2E rule of every
    # protected message): the next one in sequence is the first applied
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(300, counter=9))
    assert b.command().valve_voltage == 0
    b.tick(b.sp_frame(), b.fb_frame(), b.exc_frame(300, counter=10))
    assert b.command().valve_voltage == 300


def test_excitation_is_not_applied_outside_run() -> None:
    b = _running()
    b.tick(b.sp_frame(enable=0), b.fb_frame(), b.exc_frame(2000))
    assert b.command() == codec.ValveCommand(b.command().crc, b.command().alive_counter, 0, 0)


def test_sum_with_the_excitation_saturates_at_u_max() -> None:
    b = _running()
    b.tick(b.sp_frame(sp_um=200_000), b.fb_frame(), b.exc_frame(6000))
    assert b.command().valve_voltage == 12_000


def test_select_3_and_4_run_the_fuzzy_laws() -> None:
    for code, law in ((CTRL_IT2_FUZZY, It2Fuzzy), (CTRL_TS_OBSERVER, TsObserver)):
        b = ExcBench()
        b.run(2, select=code)
        ref = law(Params())
        ref.step(0)
        b.run(1, select=code, sp_um=70_000)
        assert b.node.active_controller == code
        assert b.status().active_controller == code
        assert b.command().valve_voltage == (ref.step(20_000) + 500) // 1000


def test_switch_onto_a_fuzzy_law_continues_from_the_applied_command() -> None:
    b = _running()
    b.run(5, sp_um=60_000)  # the ILC drives towards 10 mm of error
    before = b.command().valve_voltage
    b.run(1, sp_um=60_000, select=CTRL_IT2_FUZZY)
    assert b.node.active_controller == CTRL_IT2_FUZZY
    assert abs(b.command().valve_voltage - before) <= 1
