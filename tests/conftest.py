"""Shared fixtures: the in-process transports every bus-facing test runs on, a bus pair."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

TRANSPORTS = ("virtual", "inprocess")
"""python-can's ``virtual`` interface and the project's zero-copy ``inprocess`` one
(host.inprocess_bus): a bus-facing test that takes the ``interface`` fixture runs on both."""


@pytest.fixture(params=TRANSPORTS)
def interface(request: pytest.FixtureRequest) -> str:
    """The python-can interface name of an in-process transport."""
    return request.param


@pytest.fixture
def buses(interface: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two connections to one in-process channel (on each transport)."""
    a = can.Bus(interface=interface, channel="bridge-test", preserve_timestamps=True)
    b = can.Bus(interface=interface, channel="bridge-test", preserve_timestamps=True)
    yield a, b
    a.shutdown()
    b.shutdown()
