"""Task timing kept by the firmware, and the CONTROLLER_TIMING frame it sends."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from firmware_model import codec, e2e
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import FirmwareNode
from firmware_model.timing import WINDOW_TICKS, TaskTiming, Top2


@pytest.mark.slow
@given(st.lists(st.integers(0, 100_000), min_size=WINDOW_TICKS, max_size=WINDOW_TICKS))
def test_second_largest_of_a_window_is_its_nearest_rank_p99(values: list[int]) -> None:
    top = Top2()
    for v in values:
        top.add(v)
    s = sorted(values)
    assert top.first == s[-1]
    assert top.second == s[math.ceil(0.99 * len(s)) - 1]


def test_window_figures_appear_once_the_window_completes() -> None:
    tm = TaskTiming()
    for i in range(WINDOW_TICKS - 1):
        tm.note(period_err_us=i, reply_us=2 * i)
        assert tm.close_tick(1) is False
    tm.note(period_err_us=5000, reply_us=-7)  # a late start; negative reply clipped to 0
    assert tm.close_tick(1) is True
    assert (tm.max_period_us, tm.p99_period_us, tm.p99_reply_us) == (5000, 98, 2 * 97)
    tm.note(1, 1)
    tm.close_tick(1)
    assert tm.period_err.first == 1  # the next window starts afresh


def test_late_and_missing_feedback_are_counted_from_the_first_frame() -> None:
    tm = TaskTiming()
    for n in (0, 0, 1, 1, 0, 2, 1, 0, 0, 1):  # two empty ticks before the first frame: not counted
        tm.close_tick(n)
    assert tm.missing == 3  # the 0s after the first frame
    assert tm.late == 1  # the 2 right after an empty tick


class _Harness:
    def __init__(self) -> None:
        self.drv = MemoryDriver()
        self.node = FirmwareNode(self.drv)
        self.counter = 0

    def tick_with_feedback(self) -> None:
        self.counter = (self.counter + 1) & 0xF
        b = bytearray(
            codec.plant_feedback_pack(
                codec.PlantFeedback(0, self.counter, 0, 0, 51_000, 5000, 5000)
            )
        )
        e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, b, self.counter)
        self.drv.rx.append(CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(b)))
        self.node.tick()

    def timing_frames(self) -> list[CanFrame]:
        return [f for f in self.drv.tx if f.can_id == codec.CONTROLLER_TIMING_FRAME_ID]


def test_the_in_process_firmware_sends_no_timing_frame() -> None:
    h = _Harness()
    for _ in range(3 * WINDOW_TICKS):
        h.tick_with_feedback()
    assert h.timing_frames() == []


def test_a_timed_firmware_sends_one_protected_timing_frame_per_second() -> None:
    h = _Harness()
    h.node.enable_timing(trigger_frame=True)
    for k in range(2 * WINDOW_TICKS):
        h.node.note_timing(period_err_us=150 if k != 10 else 12_345, reply_us=420)
        h.tick_with_feedback()
    frames = h.timing_frames()
    assert len(frames) == 2
    msg = dbc.load().get_message_by_frame_id(dbc.CONTROLLER_TIMING_ID)
    first = msg.decode(frames[0].data, decode_choices=False)
    assert all(e2e.check(codec.CONTROLLER_TIMING_FRAME_ID, f.data) for f in frames)
    assert first["Trigger"] == 1
    assert math.isclose(first["PeriodErrorMax"], 0.01235, abs_tol=1e-9)  # 12.345 ms, 10 us LSB
    assert math.isclose(first["PeriodErrorP99"], 0.00015, abs_tol=1e-9)
    assert math.isclose(first["ReplyLatencyP99"], 0.00042, abs_tol=1e-9)
    assert (first["LateFrames"], first["MissingFrames"]) == (0, 0)
    second = msg.decode(frames[1].data, decode_choices=False)
    assert math.isclose(second["PeriodErrorMax"], 0.00015, abs_tol=1e-9)  # window reset


def test_timing_figures_saturate_at_their_field_width() -> None:
    h = _Harness()
    h.node.enable_timing(trigger_frame=False)
    for _ in range(WINDOW_TICKS):
        h.node.note_timing(period_err_us=10**7, reply_us=10**7)
        h.tick_with_feedback()
    (frame,) = h.timing_frames()
    raw = codec.controller_timing_unpack(frame.data)
    assert raw.period_error_max == codec.TIMING_MAX_RAW_MAX
    assert raw.period_error_p99 == codec.TIMING_P99_RAW_MAX
    assert raw.reply_latency_p99 == codec.TIMING_P99_RAW_MAX
