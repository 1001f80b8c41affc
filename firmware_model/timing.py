"""Timing figures of the control task, kept as an MCU keeps them: integers, O(1) per tick.

The runtime's timer gives, per tick, how late the task started (us) and the
reply latency of the previous step (us, position frame received to valve
command sent).  Over each window of :data:`WINDOW_TICKS` ticks the node keeps
the two largest of each, which for 100 samples are the maximum and the 99th
percentile (nearest rank), so no sample buffer is needed.  Late and missing
feedback periods are counted from the frames the node itself took each tick.

Pure: standard library only, integers only.
"""

from __future__ import annotations

WINDOW_TICKS = 100
"""One CONTROLLER_TIMING frame per this many ticks (1 s at 100 Hz)."""
COUNT_MAX = 255


class Top2:
    """The two largest values seen since :meth:`reset` (0 if fewer)."""

    __slots__ = ("first", "second")

    def __init__(self) -> None:
        self.first = 0
        self.second = 0

    def reset(self) -> None:
        self.first = 0
        self.second = 0

    def add(self, value: int) -> None:
        if value > self.first:
            self.second = self.first
            self.first = value
        elif value > self.second:
            self.second = value


class TaskTiming:
    """Window figures and since-start counters of the control task."""

    __slots__ = ("period_err", "reply", "ticks", "late", "missing", "_prev_empty", "_started",
                 "p99_period_us", "max_period_us", "p99_reply_us")

    def __init__(self) -> None:
        self.period_err = Top2()
        self.reply = Top2()
        self.ticks = 0
        self.late = 0
        self.missing = 0
        self._prev_empty = False
        self._started = False
        self.p99_period_us = 0   # figures of the last completed window
        self.max_period_us = 0
        self.p99_reply_us = 0

    def note(self, period_err_us: int, reply_us: int) -> None:
        """The timer's figures for this tick (negative lateness counts as 0)."""
        self.period_err.add(max(period_err_us, 0))
        self.reply.add(max(reply_us, 0))

    def close_tick(self, feedback_frames: int) -> bool:
        """Count this tick's feedback; True when a window has just completed."""
        if feedback_frames > 0:
            self._started = True
        if self._started:
            if feedback_frames == 0:
                if self.missing < COUNT_MAX:
                    self.missing += 1
            elif feedback_frames >= 2 and self._prev_empty and self.late < COUNT_MAX:
                self.late += 1
            self._prev_empty = feedback_frames == 0
        self.ticks += 1
        if self.ticks < WINDOW_TICKS:
            return False
        self.p99_period_us = self.period_err.second
        self.max_period_us = self.period_err.first
        self.p99_reply_us = self.reply.second
        self.period_err.reset()
        self.reply.reset()
        self.ticks = 0
        return True
