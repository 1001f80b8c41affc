"""A fake wall clock and a python-can bus on it, for node loops tested without waiting."""

from __future__ import annotations

import can

T0 = 1_700_000_000.0  # a wall time on the 10 ms grid (its floats resolve 0.24 us)


class FakeTime:
    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeBus:
    """recv(timeout) advances the fake clock to the next scheduled arrival or by the timeout;
    an arrival at or before the clock's time is already queued when the node first reads."""

    def __init__(
        self, now: FakeTime, arrivals: list[tuple[float, can.Message]] | None = None
    ) -> None:
        self.now = now
        self.arrivals = sorted(arrivals or [], key=lambda a: a[0])
        self.sent: list[tuple[float, can.Message]] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        assert timeout is not None and timeout >= 0
        if self.arrivals and self.arrivals[0][0] <= self.now.t + timeout:
            t, msg = self.arrivals.pop(0)
            self.now.t = max(self.now.t, t)
            return msg
        self.now.t += timeout
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.now.t, msg))

    def ids_sent(self) -> list[int]:
        return [m.arbitration_id for _, m in self.sent]
