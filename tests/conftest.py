"""Fixtures more than one test module uses."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a = can.Bus(interface="virtual", channel="bridge-test", preserve_timestamps=True)
    b = can.Bus(interface="virtual", channel="bridge-test", preserve_timestamps=True)
    yield a, b
    a.shutdown()
    b.shutdown()
