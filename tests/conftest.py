"""Shared fixtures: the in-process transports every bus-facing test runs on."""

from __future__ import annotations

import pytest

TRANSPORTS = ("virtual", "inprocess")
"""python-can's ``virtual`` interface and the project's zero-copy ``inprocess`` one
(host.inprocess_bus): a bus-facing test that takes the ``interface`` fixture runs on both."""


@pytest.fixture(params=TRANSPORTS)
def interface(request: pytest.FixtureRequest) -> str:
    """The python-can interface name of an in-process transport."""
    return request.param
