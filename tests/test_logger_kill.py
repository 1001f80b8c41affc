"""The logger killed at random times, per format (issue 12, finding 7 and the behaviour list).

Probe: a SIGKILLed real-time BLF run lost 245-444 frames (0.6-1.1 s) against the
README's "about a hundred".  The logger now hands its buffers to the kernel
within ``FLUSH_S`` of writing a frame; the README states the bound this test
holds: a killed trace reads whole, and lacks at most the frames of the last
``KILL_LOSS_MS`` (the flush interval, with room for a loaded machine); SIGTERM
loses nothing.  ``benchmarks/logger_kill.py`` measures the same many times.
"""

from __future__ import annotations

import random
import signal

import pytest
from procutil import Procs, cli

from host.faults.kill import Kill, logger_kills
from host.nodes.log import FLUSH_S

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc")
KILL_LOSS_MS = 3 * FLUSH_S * 1e3
"""What a SIGKILL may lose here: three flush intervals (the README's bound is one, measured)."""


@pytest.fixture
def bus_url():
    procs = Procs()
    try:
        server = procs.start("bus-server", cli("bus-server", "--port", "0"))
        yield server.wait_line(lambda ln: ln.startswith("ws://"))
    finally:
        procs.close()


def test_sigkill_loses_only_the_last_flush_interval_and_sigterm_nothing(bus_url, tmp_path) -> None:
    rng = random.Random(12)
    kills = [Kill(tmp_path / f"kill{s}", rng.uniform(0.6, 1.4)) for s in FORMATS]
    kills += [Kill(tmp_path / f"term{s}", rng.uniform(0.6, 1.4), signal.SIGTERM) for s in FORMATS]
    results = logger_kills(bus_url, kills)
    for r in results:
        assert r["readable"], r
        assert r["sent_before"] > 100, r  # the logger was recording when the signal came
        if r["signal"] == "SIGTERM":
            assert r["lost"] == 0, r
        else:  # of what the bus had delivered by the kill (a loaded relay lags)
            assert r["lost_held_ms"] <= KILL_LOSS_MS, r
