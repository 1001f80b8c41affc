"""Shared fixtures: the in-process transports every bus-facing test runs on, a bus pair;
the compiled plant's cache made before the first test; the socketcan tier skipped where
there is no vcan0 (everywhere but the VM that `.ci/run` boots for it)."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import can
import pytest

VCAN = "vcan0"
NO_VCAN = "no vcan here (runs in the VM tier)"


def vcan_up(channel: str = VCAN) -> bool:
    """Whether a raw CAN socket can be bound to ``channel`` (a kernel with vcan, the link up)."""
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except (AttributeError, OSError):  # no AF_CAN in this Python or this kernel, no vcan0
        return False
    return True


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked ``socketcan`` skip, with one reason, where vcan0 is not up: the normal
    run never boots a VM; `.ci/run` runs the tier inside one (.ci/vm/boot)."""
    if any(item.get_closest_marker("socketcan") for item in items) and not vcan_up():
        skip = pytest.mark.skip(reason=NO_VCAN)
        for item in items:
            if item.get_closest_marker("socketcan"):
                item.add_marker(skip)


TRANSPORTS = ("virtual", "inprocess")
"""python-can's ``virtual`` interface and the project's zero-copy ``inprocess`` one
(host.interfaces.inprocess): a bus-facing test that takes the ``interface`` fixture runs on both."""


@pytest.fixture(scope="session", autouse=True)
def compiled_plant_cached(request: pytest.FixtureRequest) -> None:
    """The compiled plant compiled (or loaded) once, before any test, and its cache marked ready.

    The compile (seconds) happens here, not inside whichever test first builds
    a compiled plant, and tests/test_plant_compiled.py copies a cache that is
    ready (sim_bridge.compiled.ready).  Not for the socketcan tier alone (`-m
    socketcan`, inside the VM): none of its tests builds a compiled plant.
    """
    if all(item.get_closest_marker("socketcan") for item in request.session.items):
        return
    from sim_bridge.plant import Plant

    Plant(implementation="auto")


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
