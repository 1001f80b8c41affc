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


class ArrivalCount:
    """Missing and late periods of one expected cyclic frame, from its first arrival on.

    :meth:`close` at each tick with the number of frames the period held: a
    period with none is *missing*; when the next period then holds two, the
    frame was *late* (it slipped past the tick it was meant for) rather than
    lost.  Counts saturate at ``limit`` (None: never, as the host counts).
    """

    __slots__ = ("missing", "late", "limit", "_prev_empty", "_started")

    def __init__(self, limit: int | None = COUNT_MAX) -> None:
        self.missing = 0
        self.late = 0
        self.limit = limit
        self._prev_empty = False
        self._started = False

    def close(self, frames: int) -> None:
        if frames > 0:
            self._started = True
        if not self._started:
            return
        if frames == 0:
            if self.limit is None or self.missing < self.limit:
                self.missing += 1
        elif frames >= 2 and self._prev_empty and (self.limit is None or self.late < self.limit):
            self.late += 1
        self._prev_empty = frames == 0


class TaskTiming:
    """Window figures of the control task and its feedback's since-start counts."""

    __slots__ = (
        "period_err",
        "reply",
        "ticks",
        "feedback",
        "p99_period_us",
        "max_period_us",
        "p99_reply_us",
    )

    def __init__(self) -> None:
        self.period_err = Top2()
        self.reply = Top2()
        self.ticks = 0
        self.feedback = ArrivalCount()
        self.p99_period_us = 0  # figures of the last completed window
        self.max_period_us = 0
        self.p99_reply_us = 0

    @property
    def late(self) -> int:
        return self.feedback.late

    @property
    def missing(self) -> int:
        return self.feedback.missing

    def note(self, period_err_us: int, reply_us: int) -> None:
        """The timer's figures for this tick (negative lateness counts as 0)."""
        self.period_err.add(max(period_err_us, 0))
        self.reply.add(max(reply_us, 0))

    def close_tick(self, feedback_frames: int) -> bool:
        """Count this tick's feedback; True when a window has just completed."""
        self.feedback.close(feedback_frames)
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
