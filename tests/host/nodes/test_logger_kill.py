"""The logger killed at random times, per format (issue 12, finding 7 and the behaviour list).

Probe: a SIGKILLed real-time BLF run lost 245-444 frames (0.6-1.1 s) against the
README's "about a hundred".  The logger now hands its buffers to the kernel
within ``FLUSH_S`` of writing a frame.  The bound itself is held on an injected
clock (what is on disk at any instant); the live kills hold what a clock cannot:
a SIGKILLed trace reads whole, and SIGTERM loses nothing the bus had delivered.
How much a live SIGKILL loses also depends on how far a starved logger lags the
bus (measured, with the load, by ``benchmarks/logger_kill.py``).
"""

from __future__ import annotations

import random
import signal

import can
import pytest

from host.nodes.log import DRAIN_QUIET_S, FLUSH_S, LogProgram
from host.studies.faults.kill import SEQ, SEQ_ID, Kill, logger_kills, read_sequence
from tests.helpers.procutil import Procs, cli, load_average

pytestmark = [pytest.mark.processes]

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc")


@pytest.fixture
def bus_url():
    procs = Procs()
    try:
        server = procs.start("bus-server", cli("bus-server", "--port", "0"))
        yield server.wait_line(lambda ln: ln.startswith("ws://"))
    finally:
        procs.close()


@pytest.mark.slow
def test_a_sigkilled_trace_reads_and_sigterm_loses_nothing_delivered(bus_url, tmp_path) -> None:
    rng = random.Random(12)
    kills = [Kill(tmp_path / f"kill{s}", rng.uniform(0.6, 1.4)) for s in FORMATS]
    kills += [Kill(tmp_path / f"term{s}", rng.uniform(0.6, 1.4), signal.SIGTERM) for s in FORMATS]
    results = logger_kills(bus_url, kills)
    for r in results:
        assert r["readable"], r
    for r in results:
        if r["sent_before"] <= 100:  # 0.6 s at 400 frames/s is 240: the sender was held
            pytest.skip(
                f"the test's sender sent {r['sent_before']} frames in {r['at_s']} s (400/s "
                f"asked), not enough for the check; load average {load_average()}"
            )
        if r["signal"] == "SIGTERM" and r["lost_held"]:  # of what the bus had delivered
            if r["relay_gap_ms"] >= DRAIN_QUIET_S * 1e3:
                pytest.skip(
                    f"the bus relay delivered nothing for {r['relay_gap_ms']:.0f} ms, longer "
                    f"than the logger's {DRAIN_QUIET_S:g} s drain: {r}; load average "
                    f"{load_average()}"
                )
            pytest.fail(f"a SIGTERMed logger lost frames the bus had delivered: {r}")


class _ClockedBus:
    """Numbered frames every ``period_s`` on an injected clock; ``recv`` moves the clock.

    At each time in ``checks`` it copies the trace file as it is on disk (what a
    SIGKILL at that instant would leave) and notes the newest frame written by then.
    """

    def __init__(self, path, n: int, period_s: float, checks: list[float]) -> None:  # noqa: ANN001
        self.path, self.n, self.period_s = path, n, period_s
        self.t = 0.0
        self.sent = 0
        self.checks = sorted(checks)
        self.snapshots: list[tuple[float, int, bytes]] = []

    def now(self) -> float:
        return self.t

    def _advance(self, t: float) -> None:
        while self.checks and self.checks[0] <= t:
            check = self.checks.pop(0)
            self.snapshots.append((check, self.sent, self.path.read_bytes()))
        self.t = t

    def recv(self, timeout: float | None = None):  # noqa: ANN201
        due = self.sent * self.period_s
        if self.sent < self.n and due <= self.t + (timeout or 0.0):
            self._advance(max(self.t, due))
            self.sent += 1
            return can.Message(
                timestamp=due,
                arbitration_id=SEQ_ID,
                data=SEQ.pack(self.sent - 1),
                is_extended_id=False,
            )
        self._advance(self.t + max(timeout or 0.0, 1e-6))  # a real clock always moves on
        return None

    def shutdown(self) -> None:
        pass


def _on_disk(tmp_path, suffix: str, data: bytes) -> set[int]:  # noqa: ANN001
    snap = tmp_path / f"snapshot{suffix}"
    snap.write_bytes(data)
    return read_sequence(snap)[0]


@pytest.mark.slow
@pytest.mark.parametrize("suffix", FORMATS)
def test_every_frame_is_on_disk_one_flush_interval_after_it_was_written(tmp_path, suffix) -> None:
    """The bound docs/processes.md states, on an injected clock: at any instant the file on disk
    (what a SIGKILL leaves) holds every frame written more than ``FLUSH_S`` earlier; with
    python-can's buffers alone (``flush_s = 0``) it lacks far more."""
    rate, n = 400, 800
    checks = [0.3 + 0.1 * i + 0.0137 * (i % 3) for i in range(15)]
    lacking = {}
    for flush_s in (FLUSH_S, 0.0):
        path = tmp_path / f"flush{flush_s:g}{suffix}"
        bus = _ClockedBus(path, n, 1 / rate, checks)
        program = LogProgram(bus, path, max_frames=n, now=bus.now, flush_s=flush_s)  # type: ignore[arg-type]
        program.run()
        worst = 0
        for t, sent, data in bus.snapshots:
            have = _on_disk(tmp_path, suffix, data)
            old_enough = [s for s in range(sent) if s / rate < t - flush_s - 1 / rate]
            missing = [s for s in old_enough if s not in have]
            if flush_s:
                assert not missing, (t, missing[:5], len(missing))
            worst = max(worst, sent - len([s for s in range(sent) if s in have]))
        lacking[flush_s] = worst
    assert lacking[FLUSH_S] <= FLUSH_S * rate + 2
    assert lacking[0.0] > 2 * lacking[FLUSH_S], lacking
