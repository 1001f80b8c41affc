"""What the suite's tests share: a bench running the ILC, settled at 0.1 m."""

from __future__ import annotations

import pytest

from host.benchtest.session import BenchSession

SETTLE_S = 2.0
"""From rest to 0.1 m at 10 kg the ILC settles within +-2 mm in 1.3 s (paper-tracking)."""


@pytest.fixture
def running(bench: BenchSession) -> BenchSession:
    """The firmware in RUN with the ILC at 0.1 m, settled (the bench at about 2 s)."""
    bench.start(setpoint=0.1)
    bench.run(SETTLE_S)
    return bench
