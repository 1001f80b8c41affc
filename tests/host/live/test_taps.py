"""The live view's bus tap on a node process run's bus: closed whole, even after the bus went."""

from __future__ import annotations

import gc
import logging
import subprocess
from collections.abc import Iterator

import pytest

from host.interfaces.busopts import open_bus
from host.live.taps import BusTap
from tests.helpers.procutil import cli

HANG_S = 30.0


@pytest.fixture
def bus_server() -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``pneubench bus-server --port 0`` and its URL; stopped at teardown if still up."""
    proc = subprocess.Popen(cli("bus-server", "--port", "0"), stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        yield proc, proc.stdout.readline().strip()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=HANG_S)


@pytest.mark.slow
def test_a_tap_closed_after_its_bus_server_ended_is_shut_down_whole(
    bus_server: tuple[subprocess.Popen[str], str], caplog: pytest.LogCaptureFixture
) -> None:
    """A real-time run's feed closes its tap once the run has ended, when the run's bus server
    has already gone: python-can-remote's shutdown then raises before it marks the bus shut
    down, and python-can said "RemoteBus was not properly shut down" at exit (issue 27)."""
    proc, url = bus_server
    tap = BusTap(open_bus({"interface": "remote", "channel": url}))
    bus = tap.bus
    proc.terminate()
    proc.wait(timeout=HANG_S)
    with caplog.at_level(logging.WARNING, logger="can"):
        tap.close()
        assert bus._is_shutdown  # noqa: SLF001 - what python-can's __del__ looks at
        del tap, bus
        gc.collect()
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]


@pytest.mark.slow
def test_a_tap_closed_while_its_bus_server_runs_is_shut_down(
    bus_server: tuple[subprocess.Popen[str], str],
) -> None:
    _, url = bus_server
    tap = BusTap(open_bus({"interface": "remote", "channel": url}))
    tap.close()
    assert tap.bus._is_shutdown  # noqa: SLF001
