"""Shared fixtures: the in-process transports every bus-facing test runs on, a bus pair;
the compiled plant's cache made before the first test; the Hypothesis profiles."""

from __future__ import annotations

import os
from collections.abc import Iterator

import can
import pytest
from hypothesis import settings

# Example budgets: dev (the default: the unit tier stays quick) and ci
# (HYPOTHESIS_PROFILE=ci); a test that sets its own max_examples keeps it.
settings.register_profile("dev", max_examples=25, deadline=None)
settings.register_profile("ci", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

TRANSPORTS = ("virtual", "inprocess")
"""python-can's ``virtual`` interface and the project's zero-copy ``inprocess`` one
(host.interfaces.inprocess): a bus-facing test that takes the ``interface`` fixture runs on both."""


@pytest.fixture(scope="session", autouse=True)
def compiled_plant_cached() -> None:
    """The compiled plant compiled (or loaded) once, before any test, and its cache marked ready.

    The compile (seconds) happens here, not inside whichever test first builds
    a compiled plant, and tests/test_plant_compiled.py copies a cache that is
    ready (sim_bridge.compiled.ready).
    """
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
