"""The bench's two clocks, injected into the run loop.

- :class:`SimClock`: lock-step simulated time.  ``wait_until`` returns at
  once with the clock set to the deadline; runs are deterministic and as
  fast as the machine goes.
- :class:`WallClock`: real time on ``time.perf_counter``, absolute
  deadlines (drift-free, as python-can's cyclic send task keeps them).

Both expose ``now()`` (seconds since the run started) and
``wait_until(t)`` returning how late the clock already was (s, >= 0).
Tests use :class:`SimClock` or their own fake; nothing here is needed to
sleep in a test.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class SimClock:
    realtime = False

    def __init__(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def wait_until(self, t_s: float) -> float:
        late = max(self._t - t_s, 0.0)
        self._t = max(self._t, t_s)
        return late


class WallClock:
    realtime = True

    def __init__(
        self,
        *,
        perf_counter: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._perf = perf_counter
        self._sleep = sleep
        self._t0 = perf_counter()

    def now(self) -> float:
        return self._perf() - self._t0

    def restart(
        self, *, align_s: float | None = None, wall: Callable[[], float] = time.time
    ) -> None:
        """Time 0 is now, or (``align_s``) the next multiple of ``align_s`` of the wall clock
        (Unix time): the grid a node process keeps its own deadlines on."""
        self._t0 = self._perf()
        if align_s:
            unix = wall()
            self._t0 += math.ceil(unix / align_s) * align_s - unix

    def wait_until(self, t_s: float) -> float:
        remaining = t_s - self.now()
        if remaining > 0:
            self._sleep(remaining)
            return 0.0
        return -remaining
